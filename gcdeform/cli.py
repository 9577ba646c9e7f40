"""The ``gcdeform`` command line: a thin layer over the library.

Exit codes: 0 success; 1 bad input (one line on stderr, no traceback, no output
file); 2 usage error; 3 a ``report`` gate failed; 130 interrupted.
Heavy modules (numpy, numba, trimesh) are imported inside the commands so that
``gcdeform --help`` stays fast.
"""

import functools
import os
import signal
import sys

import click

from . import __version__

EXIT_BAD_INPUT = 1
EXIT_GATE = 3
EXIT_INTERRUPTED = 130


class Failure(Exception):
    """An error to report as one line on stderr."""


def _on_sigterm(signum, frame):
    # Turn SIGTERM into an exception so that atomic writes remove their temp files.
    raise KeyboardInterrupt


def command(fn):
    """Run a command body: known errors -> one line on stderr and exit 1; Ctrl-C -> 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        signal.signal(signal.SIGTERM, _on_sigterm)
        try:
            return fn(*args, **kwargs)
        except KeyboardInterrupt:
            click.echo("gcdeform: interrupted; no output was written for the unfinished file", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except (Failure, ValueError, OSError, MemoryError) as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            click.echo(f"gcdeform: error: {msg}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except click.exceptions.Exit:
            raise
        except click.ClickException:
            raise
        except Exception as e:  # a bug: one line, and a traceback on request
            if os.environ.get("GCDEFORM_DEBUG"):
                raise
            click.echo(f"gcdeform: internal error: {type(e).__name__}: {e} "
                       "(set GCDEFORM_DEBUG=1 for a traceback)", err=True)
            sys.exit(EXIT_BAD_INPUT)

    return wrapper


class Console:
    """Messages and progress bars on stderr; silent with --quiet, bars only on a TTY."""

    def __init__(self, quiet):
        self.quiet = quiet

    def info(self, msg):
        if not self.quiet:
            click.echo(msg, err=True)

    def warn(self, msg):
        if not self.quiet:
            click.echo(f"gcdeform: warning: {msg}", err=True)

    def progress(self, total, desc):
        """A ``progress(done, total)`` callback and a ``close()``; no-ops when not wanted."""
        if self.quiet or total < 20000 or not sys.stderr.isatty():
            return (lambda done, total: None), (lambda: None)
        from tqdm import tqdm

        bar = tqdm(total=total, desc=desc, unit="pt", file=sys.stderr, leave=False)

        def update(done, _total):
            bar.update(done - bar.n)

        return update, bar.close


quiet_option = click.option("-q", "--quiet", is_flag=True, help="Print nothing but errors.")
force_option = click.option(
    "--force/--no-force", default=True, show_default=True,
    help="Replace existing output files (atomically). --no-force refuses to.")


@click.group(context_settings=dict(help_option_names=["-h", "--help"], max_content_width=100))
@click.version_option(__version__, prog_name="gcdeform")
def main():
    """Shape-preserving cage deformation with Green Coordinates.

    \b
    Bind a mesh to a cage once, then deform it by any number of cage poses:
      gcdeform bind arm.obj arm_cage.obj -o arm.npz
      gcdeform apply arm.npz pose.obj -o arm_posed.ply
      gcdeform apply arm.npz poses/*.obj -o 'out/{stem}.ply'

    Exit codes: 0 ok, 1 bad input, 2 usage, 3 a report gate failed.
    """


# ----------------------------------------------------------------------------- helpers


def _check_output(path, inputs, force):
    """Refuse outputs that would clobber an input, land in a missing folder or (with --no-force) exist."""
    out = os.path.abspath(path)
    for p in inputs:
        if os.path.exists(p) and os.path.exists(out) and os.path.samefile(p, out):
            raise Failure(f"{path}: output would overwrite the input {p}")
    folder = os.path.dirname(out)
    if not os.path.isdir(folder):
        raise Failure(f"{path}: output folder {os.path.dirname(path) or '.'} does not exist")
    if os.path.isdir(out):
        raise Failure(f"{path}: is a directory")
    if not force and os.path.exists(out):
        raise Failure(f"{path}: exists (use --force to replace it)")


def _load_cage(path, con):
    from .meshio import read_cage

    vertices, faces, info = read_cage(path)
    if info.get("polygons_split"):
        con.warn(f"{path}: triangulated {info['polygons_split']} polygon face(s) "
                 f"({info.get('rule', 'fan from the first corner')})")
    return vertices, faces


# ----------------------------------------------------------------------------- bind


@main.command()
@click.argument("mesh", type=click.Path(dir_okay=False))
@click.argument("cage", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The bind file (.npz) to write.")
@click.option("--float32", is_flag=True, help="Store coordinates as float32 (computed in float64); halves the file.")
@click.option("--merge", is_flag=True,
              help="Merge vertices a loader splits (e.g. OBJ UV seams) back to the file's positions.")
@force_option
@quiet_option
@command
def bind(mesh, cage, output, float32, merge, force, quiet):
    """Compute the Green Coordinates of every MESH vertex w.r.t. CAGE.

    CAGE is a closed triangle (or polygon) cage, outward oriented, enclosing the
    mesh. MESH may be a point set (.xyz, .npy, vertex-only .obj/.ply).

    \b
    Example:
      gcdeform bind fixtures/arm/arm.obj fixtures/arm/arm_cage.obj -o arm.npz
    """
    import numpy as np

    from . import schema
    from .cage import signed_volume
    from .coordinates import green_coordinates
    from .meshio import atomic_write, read_mesh

    con = Console(quiet)
    _check_output(output, [mesh, cage], force)
    m = read_mesh(mesh, merge=merge)
    for w in getattr(m, "warnings", []) or []:
        con.warn(w)
    cv, cf = _load_cage(cage, con)
    if signed_volume(cv, cf) <= 0:
        raise Failure(f"{cage}: cage is inside out (negative signed volume); flip its faces")
    update, close = con.progress(len(m.vertices), "bind")
    try:
        phi, psi, on = green_coordinates(m.vertices, cv, cf, dtype=np.float32 if float32 else np.float64,
                                         on_cage="mask", progress=update)
    finally:
        close()
    if on.any():
        idx = np.flatnonzero(on)
        raise Failure(f"{mesh}: {idx.size} vertices lie on the cage surface (e.g. {', '.join(map(str, idx[:5]))})")
    outside = np.flatnonzero(np.abs(phi.sum(axis=1) - 1.0) > 0.5)
    if outside.size:
        raise Failure(f"{mesh}: {outside.size} of {len(phi)} vertices lie outside the cage "
                      f"(e.g. {', '.join(map(str, outside[:5]))})")
    extra = {}
    if getattr(m, "uv", None) is not None:
        extra["mesh_uv"] = np.asarray(m.uv, dtype=np.float64)
    if getattr(m, "colors", None) is not None:
        extra["mesh_colors"] = np.asarray(m.colors, dtype=np.uint8)
    b = schema.Bind(phi=phi, psi=psi, mesh_vertices=m.vertices, mesh_faces=m.faces,
                    cage_vertices=cv, cage_faces=cf, mesh_source=mesh, cage_source=cage, extra=extra)
    with atomic_write(output, "wb") as fh:
        schema.save(fh, b)
    con.info(f"bound {len(phi)} vertices to a cage of {len(cv)} vertices / {len(cf)} faces -> {output}")


# ----------------------------------------------------------------------------- apply


def _read_poses(paths, b, con):
    """Deformed cages from files -> ((K,V,d) stack, [stem per pose], [label per pose]).

    Topology is checked against the bind's rest cage. A label is the file as
    given, with ``[k]`` appended for the poses of a (K,V,d) stack.
    """
    import numpy as np

    from .meshio import read_cage_stack

    stacks, stems, labels = [], [], []
    for p in paths:
        stack, faces = read_cage_stack(p)
        if stack.shape[1:] != b.cage_vertices.shape:
            raise Failure(f"{p}: cage has {stack.shape[1]} vertices of dimension {stack.shape[2]}, "
                          f"the bind's rest cage {b.cage_vertices.shape[0]} of dimension {b.cage_vertices.shape[1]}")
        if faces is not None and not np.array_equal(faces, b.cage_faces):
            bad = np.flatnonzero(np.any(faces != b.cage_faces, axis=1)) if faces.shape == b.cage_faces.shape else None
            what = (f"face {bad[0]} differs" if bad is not None and bad.size
                    else f"{len(faces)} faces instead of {len(b.cage_faces)}")
            raise Failure(f"{p}: cage topology differs from the bind's rest cage ({what})")
        if not np.all(np.isfinite(stack)):
            raise Failure(f"{p}: cage contains NaN or inf coordinates")
        stem = os.path.splitext(os.path.basename(p))[0]
        stacks.append(stack)
        stems += [stem] * len(stack)
        labels += [p] if len(stack) == 1 else [f"{p}[{k}]" for k in range(len(stack))]
    return np.concatenate(stacks), stems, labels


def interpolate_frames(stack, frames):
    """``frames`` cages evenly spaced along the piecewise-linear path through ``stack`` (K,V,d)."""
    import numpy as np

    t = np.linspace(0.0, len(stack) - 1, frames)
    i = np.minimum(np.floor(t).astype(int), len(stack) - 2)
    w = (t - i)[:, None, None]
    return (1.0 - w) * stack[i] + w * stack[i + 1]


def _output_names(pattern, stems, many):
    if not many:
        return [pattern]
    if "{" not in pattern:
        raise Failure(f"{pattern}: several cages need an output pattern with {{stem}} or {{index}}, "
                      "e.g. 'out/{stem}.ply' or 'frames/f{index:04d}.ply'")
    try:
        names = [pattern.format(stem=s, index=i) for i, s in enumerate(stems)]
    except (KeyError, IndexError, ValueError) as e:
        raise Failure(f"{pattern}: bad output pattern ({e}); use {{stem}} and/or {{index}}") from None
    if len(set(names)) != len(names):
        raise Failure(f"{pattern}: gives the same file name to several cages; add {{index}}")
    return names


@main.command()
@click.argument("coords", type=click.Path(dir_okay=False))
@click.argument("cages", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True,
              help="Output mesh; with several cages a pattern with {stem} and/or {index} (format spec allowed).")
@click.option("--frames", type=click.IntRange(min=2), default=None,
              help="Write N frames evenly spaced along the linear path through the given cages (in order).")
@click.option("--float32", is_flag=True, help="Write float32 positions (smaller files; ~1e-7 relative precision).")
@force_option
@quiet_option
@command
def apply(coords, cages, output, frames, float32, force, quiet):
    """Deform the bound mesh by each deformed cage in CAGES.

    A cage is a mesh file with the rest cage's vertices and faces, or a .npy of
    shape (V,3) or (K,V,3) (K cages). The output keeps the mesh's faces and
    vertex order; its format follows the extension (.ply .obj .off .stl .glb
    .npy .xyz). All poses are applied with one batched product.

    \b
    Examples:
      gcdeform apply arm.npz pose.obj -o posed.ply
      gcdeform apply arm.npz rest.obj pose.obj --frames 24 -o 'frames/f{index:03d}.ply'
    """
    from . import schema
    from .deformation import deform
    from .meshio import write_mesh

    con = Console(quiet)
    b = schema.load(coords)
    stack, stems, _ = _read_poses(cages, b, con)
    if frames is not None:
        if len(stack) < 2:
            raise Failure("--frames needs at least two cages to interpolate between")
        stack = interpolate_frames(stack, frames)
        stems = [f"frame{i}" for i in range(frames)]
        if "{stem}" in output and "{index" not in output:
            raise Failure(f"{output}: with --frames the pattern needs {{index}}")
    names = _output_names(output, stems, len(stack) > 1 or frames is not None)
    for n in names:
        _check_output(n, [coords, *cages], force)
    extra = b.extra
    group = 64  # poses per batched product: bounds memory at 64 x N x 3 doubles
    for s in range(0, len(stack), group):
        out = deform(b.phi, b.psi, b.cage_vertices, stack[s:s + group], b.cage_faces)
        for k, pos in enumerate(out):
            write_mesh(names[s + k], pos, faces=b.mesh_faces if len(b.mesh_faces) else None,
                       uv=extra.get("mesh_uv"), colors=extra.get("mesh_colors"), float32=float32)
    con.info(f"wrote {len(names)} mesh(es): {names[0]}" + (f" ... {names[-1]}" if len(names) > 1 else ""))


# ----------------------------------------------------------------------------- info


@main.command()
@click.argument("coords", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@command
def info(coords, as_json):
    """Print what a bind file holds: sizes, dtype, sources, hashes, version.

    \b
    Example:
      gcdeform info arm.npz --json
    """
    import json

    from . import schema

    b = schema.load(coords)
    d = dict(
        file=coords, format_version=schema.FORMAT_VERSION, kind=b.kind, dim=b.dim,
        points=int(b.phi.shape[0]), mesh_faces=int(len(b.mesh_faces)),
        cage_vertices=int(b.cage_vertices.shape[0]), cage_faces=int(b.cage_faces.shape[0]),
        dtype=str(b.phi.dtype), mesh_source=b.mesh_source, cage_source=b.cage_source,
        mesh_sha256=b.mesh_sha256, cage_sha256=b.cage_sha256, written_by=b.version,
        size_bytes=os.path.getsize(coords),
    )
    if as_json:
        click.echo(json.dumps(d, indent=2))
        return
    width = max(map(len, d))
    for k, v in d.items():
        click.echo(f"{k:<{width}}  {v}")


# ----------------------------------------------------------------------------- report


@main.command()
@click.argument("coords", type=click.Path(dir_okay=False))
@click.argument("cages", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON (schema gcdeform.report/1).")
@click.option("--per-vertex", type=click.Path(dir_okay=False),
              help="Write per-vertex data (.npz): jacobian, singular_values and each metric; "
                   "a leading cage axis when several cages are given.")
@click.option("--heatmap", help="Write the deformed mesh coloured by a metric (.ply with a MeshLab 'quality' "
                                "property); a {stem}/{index} pattern for several cages.")
@click.option("--metric", type=click.Choice(["conformal", "det", "isometric", "symmetric_dirichlet"]),
              default="conformal", show_default=True, help="The metric of --heatmap and --plot.")
@click.option("--vmin", type=float, help="Colour range start (default: the data's minimum).")
@click.option("--vmax", type=float, help="Colour range end (default: the data's 99th percentile).")
@click.option("--plot", type=click.Path(dir_okay=False), help="Write histograms of the metric, one per cage (.png).")
@click.option("--max-distortion", type=float, help="Gate: exit 3 if a cage's maximum conformal distortion exceeds X.")
@click.option("--no-inversions", is_flag=True, help="Gate: exit 3 if a cage inverts any vertex (det DF <= 0).")
@force_option
@quiet_option
@command
def report(coords, cages, as_json, per_vertex, heatmap, metric, vmin, vmax, plot, max_distortion,
           no_inversions, force, quiet):
    """Distortion of the deformation by each cage in CAGES, from the singular values
    of its Jacobian at every bound vertex.

    Metrics: conformal distortion K = sigma_1/|sigma_3|, det DF, isometric
    distortion max(sigma_1, 1/|sigma_3|), symmetric Dirichlet sum(sigma^2 + sigma^-2);
    sigma_3 < 0 where det DF < 0. Exit 3 when a gate fails (after printing).

    \b
    Examples:
      gcdeform report arm.npz pose.obj
      gcdeform report arm.npz poses/*.obj --json --max-distortion 6 --no-inversions
      gcdeform report arm.npz pose.obj --heatmap pose_K.ply --vmin 1 --vmax 3 --plot K.png
    """
    import json

    import numpy as np

    from . import report as rp
    from . import schema
    from .deformation import deform
    from .jacobian import distortion, jacobians
    from .meshio import atomic_write, write_mesh

    con = Console(quiet)
    b = schema.load(coords)
    if b.dim != 3:
        raise Failure(f"{coords}: report supports 3D binds only for now")
    stack, stems, labels = _read_poses(cages, b, con)
    heat_names = _output_names(heatmap, stems, len(stack) > 1) if heatmap else []
    for n in heat_names + [x for x in (per_vertex, plot) if x]:
        _check_output(n, [coords, *cages], force)
    update, close = con.progress(len(b.mesh_vertices), "report")
    try:
        jac = jacobians(b.mesh_vertices, b.cage_vertices, b.cage_faces, stack, progress=update)
    finally:
        close()
    metrics = distortion(jac)
    has_faces = len(b.mesh_faces) > 0
    weights = rp.vertex_areas(b.mesh_vertices, b.mesh_faces) if has_faces else None
    summaries = [rp.cage_summary(labels[k], k, {m: metrics[m][k] for m in rp.METRICS}, weights,
                                 max_distortion, no_inversions) for k in range(len(stack))]
    doc = dict(schema=rp.SCHEMA, coords=coords, points=int(len(b.mesh_vertices)),
               weighting="vertex-area" if has_faces else "uniform", cages=summaries)
    click.echo(json.dumps(doc, indent=2) if as_json else rp.format_table(doc))
    if per_vertex:
        data = dict(jacobian=jac, **metrics)
        if len(stack) == 1:
            data = {k: v[0] for k, v in data.items()}
        data["cages"] = np.array(labels, dtype=np.str_)
        with atomic_write(per_vertex, "wb") as fh:
            np.savez(fh, **data)
    if heatmap:
        values = metrics[metric]
        lo = float(np.nanmin(values)) if vmin is None else vmin
        hi = float(np.nanquantile(values, 0.99)) if vmax is None else vmax
        positions = deform(b.phi, b.psi, b.cage_vertices, stack, b.cage_faces)
        for k, name in enumerate(heat_names):
            write_mesh(name, positions[k], faces=b.mesh_faces if has_faces else None,
                       colors=rp.colormap(values[k], lo, hi), quality=values[k])
        con.info(f"heatmap of {metric} in [{lo:.6g}, {hi:.6g}]: {', '.join(heat_names)}")
    if plot:
        with atomic_write(plot, "wb") as fh:
            rp.plot_histograms(fh, labels, list(metrics[metric]), weights, metric)
    if not all(rp.passed(s) for s in summaries):
        sys.exit(EXIT_GATE)
