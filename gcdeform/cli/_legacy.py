"""The ``gcdeform`` command line: a thin layer over the library.

Exit codes: 0 success; 1 bad input (one line on stderr, no traceback, no output
file); 2 usage error (one line too); 3 a ``report`` gate failed; 130
interrupted; 141 stdout closed early.
Heavy modules (numpy, numba, trimesh) are imported inside the commands so that
``gcdeform --help`` stays fast.
"""

import functools
import os
import signal
import sys

import click

from .. import __version__

EXIT_BAD_INPUT = 1
EXIT_GATE = 3
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE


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
        except BrokenPipeError:  # stdout closed early (| head): stop quietly, as Unix tools do
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            sys.exit(EXIT_BROKEN_PIPE)
        except (Failure, ValueError, OSError, MemoryError) as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            click.echo(f"gcdeform: error: {msg}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except (click.exceptions.Exit, click.ClickException):
            raise  # click's own: usage errors exit 2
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
        self._said = set()

    def warn_once(self, msgs):
        """Warn about each distinct message once (e.g. what an output format cannot store)."""
        for m in msgs or ():
            key = m.split(": ", 1)[-1]
            if key not in self._said:
                self._said.add(key)
                self.warn(m)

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


class _Group(click.Group):
    """click's group, but a usage error is one line too: ``gcdeform: error: ...`` and exit 2."""

    def main(self, args=None, prog_name=None, **extra):
        extra.pop("standalone_mode", None)
        try:
            code = super().main(args=args, prog_name=prog_name, standalone_mode=False, **extra)
        except click.UsageError as e:
            where = f" (see '{e.ctx.command_path} --help')" if e.ctx is not None else ""
            click.echo(f"gcdeform: error: {e.format_message()}{where}", err=True)
            sys.exit(2)
        except click.ClickException as e:
            e.show()
            sys.exit(e.exit_code)
        except click.exceptions.Abort:
            click.echo("gcdeform: interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        sys.exit(code if isinstance(code, int) else 0)


@click.group(cls=_Group, context_settings=dict(help_option_names=["-h", "--help"], max_content_width=100))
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


def _require_extension(path, ext, option):
    if path and not path.lower().endswith(ext):
        raise click.BadParameter(f"{path}: writes {ext} files; name it *{ext}", param_hint=option)


def _distinct_outputs(paths, inputs, force):
    """Check every output path, and that no two outputs are the same file."""
    real = [os.path.realpath(p) for p in paths]
    for p, r in zip(paths, real):
        if real.count(r) > 1:
            raise Failure(f"{p}: named for two different outputs")
        _check_output(p, inputs, force)


def _load_cage(path, con):
    """A cage file -> (vertices (V,d), faces (T,3) or edges (E,2)); d = 2 for polygon cages."""
    from ..io import is_polygon_cage_file, read_cage, read_polygon_cage

    if is_polygon_cage_file(path):
        return read_polygon_cage(path)
    vertices, faces, info = read_cage(path)
    for w in info.warnings:  # each names the file already
        con.warn(w)
    return vertices, faces


def _planar(points, dim, path):
    """The first ``dim`` coordinates of mesh vertices; a 3D mesh bound to a 2D cage must be planar."""
    import numpy as np

    if dim == 3:
        if points.shape[1] != 3:
            raise Failure(f"{path}: a 3D cage needs 3D mesh vertices, got {points.shape[1]} columns")
        return points
    if points.shape[1] == 3:
        spread = float(np.ptp(points[:, 2])) if len(points) else 0.0
        if spread > 1e-12 * max(1.0, float(np.abs(points).max())):
            raise Failure(f"{path}: a 2D cage needs a planar mesh (constant z), but z varies by {spread:.3g}")
    return np.ascontiguousarray(points[:, :2])


def _stores_normals(path):
    """Recompute vertex normals for the formats that store them (OBJ, PLY, glTF)."""
    return os.path.splitext(path)[1].lower() in (".obj", ".ply", ".glb", ".gltf")


def _output_faces(b):
    """The faces to write for a bind: its polygons when the mesh had any, else its triangles (None: a point set)."""
    import numpy as np

    sizes = b.extra.get("mesh_polygon_sizes")
    if sizes is not None:
        return np.split(b.extra["mesh_polygon_corners"], np.cumsum(sizes)[:-1])
    return b.mesh_faces if len(b.mesh_faces) else None


def _with_z(positions, rest):
    """Deformed (..., N, 2) positions of a planar mesh get its constant z back."""
    import numpy as np

    if positions.shape[-1] == rest.shape[1]:
        return positions
    z = np.broadcast_to(rest[:, 2:3], positions.shape[:-1] + (1,))
    return np.concatenate([positions, z], axis=-1)


# ----------------------------------------------------------------------------- bind


def _parse_exit_faces(text):
    if text is None or text == "auto":
        return text
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise click.BadParameter("a comma-separated list of face indices, or 'auto'") from None


def _checked_cage(path, con, fix_orientation):
    """Read a cage, refuse what Green Coordinates can't use, warn about the rest.

    Returns (vertices, faces or edges, flipped)."""
    from ..analysis.check import check_cage, check_polygon_cage

    cv, cf = _load_cage(path, con)
    checks = check_polygon_cage if cv.shape[1] == 2 else check_cage
    flipped = False
    findings = checks(cv, cf)
    if fix_orientation and any(x.code == "inverted" for x in findings):
        cf, flipped = cf[:, ::-1].copy(), True
        con.warn(f"{path}: cage was inside out; its {'edges' if cv.shape[1] == 2 else 'faces'} "
                 "were flipped (--fix-orientation)")
        findings = [x for x in findings if x.code != "inverted"]
    for x in findings:
        if x.level == "error":
            raise Failure(f"{path}: {x.message} (run 'gcdeform check {path}')")
        if x.level == "warning":
            con.warn(f"{path}: {x.message}")
    return cv, cf, flipped


@main.command()
@click.argument("mesh")
@click.argument("cage")
@click.option("-o", "--output", required=True, help="The bind file (.npz) to write.")
@click.option("--float32", is_flag=True, help="Store coordinates as float32 (computed in float64); halves the file.")
@click.option("--exit-faces", "--exit-edges", "exit_faces", metavar="LIST|auto",
              help="Let vertices outside the cage use these cage faces (edges of a 2D cage; 0-based, "
                   "e.g. 3,17,18), or 'auto' for every face; each outside vertex uses one (see README).")
@click.option("--fix-orientation", is_flag=True, help="Flip an inside-out cage instead of refusing it.")
@click.option("--merge", is_flag=True,
              help="Merge vertices a loader splits (e.g. OBJ UV seams) back to the file's positions.")
@click.option("--coords", type=click.Choice(["green", "mvc"]), default="green", show_default=True,
              help="Green Coordinates, or mean value coordinates (3D; the affine-invariant baseline).")
@force_option
@quiet_option
@command
def bind(mesh, cage, output, float32, exit_faces, fix_orientation, merge, coords, force, quiet):
    """Compute the Green Coordinates of every MESH vertex w.r.t. CAGE.

    CAGE is a closed, manifold triangle (or polygon) cage, outward oriented.
    Vertices outside it are an error unless --exit-faces is given; vertices on
    it get the limit from the inside. MESH may be a point set (.xyz, .npy,
    vertex-only .obj/.ply).

    \b
    Examples:
      gcdeform bind fixtures/arm/arm.obj fixtures/arm/arm_cage.obj -o arm.npz
      gcdeform bind body.ply partial_cage.obj --exit-faces 3,17,18 -o body.npz
    """
    import numpy as np

    from ..coordinates import bind_kind
    from ..io import atomic_write, read_mesh
    from ..io import bindfile as schema

    con = Console(quiet)
    exits = _parse_exit_faces(exit_faces)
    _require_extension(output, ".npz", "-o")
    _check_output(output, [mesh, cage], force)
    m = read_mesh(mesh, merge=merge)
    for w in getattr(m, "warnings", []) or []:
        con.warn(w)
    cv, cf, flipped = _checked_cage(cage, con, fix_orientation)
    pts = _planar(m.vertices, cv.shape[1], mesh)
    update, close = con.progress(len(pts), "bind")
    try:
        phi, psi, where = bind_kind(coords, pts, cv, cf, exit_faces=exits,
                                    dtype=np.float32 if float32 else np.float64, progress=update)
    finally:
        close()
    extra = dict(exterior=where["exterior"], exit_face=where["exit_face"], on_surface=where["on_surface"],
                 cage_flipped=np.bool_(flipped))
    if getattr(m, "polygons", None) is not None:  # quads etc.: written back as they are
        extra["mesh_polygon_sizes"] = np.array([len(q) for q in m.polygons], dtype=np.int64)
        extra["mesh_polygon_corners"] = np.concatenate([np.asarray(q, dtype=np.int64) for q in m.polygons])
    if getattr(m, "uv", None) is not None:
        extra["mesh_uv"] = np.asarray(m.uv, dtype=np.float64)
    if getattr(m, "colors", None) is not None:
        extra["mesh_colors"] = np.asarray(m.colors, dtype=np.uint8)
    b = schema.Bind(phi=phi, psi=psi, mesh_vertices=m.vertices, mesh_faces=m.faces, kind=coords,
                    cage_vertices=cv, cage_faces=cf, mesh_source=mesh, cage_source=cage, extra=extra)
    with atomic_write(output, "wb") as fh:
        schema.save(fh, b)
    n_out, n_on = int(where["exterior"].sum()), int(where["on_surface"].sum())
    notes = "".join([f", {n_out} outside through exit faces" if n_out else "",
                     f", {n_on} on the cage surface" if n_on else ""])
    con.info(f"bound {len(phi)} vertices{notes} to a cage of {len(cv)} vertices / {len(cf)} faces -> {output}")


# ----------------------------------------------------------------------------- check


@main.command()
@click.argument("cage")
@click.argument("mesh", required=False)
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option("--merge", is_flag=True, help="As for bind: merge vertices a loader splits.")
@quiet_option
@command
def check(cage, mesh, as_json, merge, quiet):
    """Validate CAGE (and how it encloses MESH) before binding. Exit 1 on errors.

    Checks: closed, edge-manifold, consistently and outward oriented; zero-area
    faces, duplicate and unreferenced vertices, self-intersections; with MESH,
    the fraction of its vertices inside, the ones outside and their largest
    distance, and the smallest clearance between mesh vertices and the cage.

    \b
    Example:
      gcdeform check fixtures/arm/arm_cage.obj fixtures/arm/arm.obj
    """
    import json

    import numpy as np

    from ..analysis.check import Finding, check_cage, check_polygon_cage
    from ..coordinates import green_coordinates
    from ..kernels.distance import distance_to_cage

    con = Console(True)
    cv, cf = _load_cage(cage, con)
    findings = (check_polygon_cage if cv.shape[1] == 2 else check_cage)(cv, cf)
    doc = dict(cage=cage, dim=int(cv.shape[1]), vertices=int(len(cv)), faces=int(len(cf)))
    if mesh and not any(x.level == "error" for x in findings):
        from ..io import read_mesh

        m = read_mesh(mesh, merge=merge)
        pts = _planar(m.vertices, cv.shape[1], mesh)
        winding, on = np.empty(len(pts)), np.empty(len(pts), dtype=bool)
        for s in range(0, len(pts), 16384):  # only the winding number is needed: bounded memory
            phi, _, on[s:s + 16384] = green_coordinates(pts[s:s + 16384], cv, cf, on_cage="mask")
            winding[s:s + 16384] = phi.sum(axis=1)
        inside = ~on & (winding > 0.5)
        dist, _ = distance_to_cage(pts, cv, cf)
        out = np.flatnonzero(~inside & ~on)
        doc.update(mesh=mesh, mesh_vertices=int(len(m.vertices)), inside_fraction=float(inside.mean()),
                   outside=int(out.size), on_surface=int(on.sum()),
                   max_outside_distance=float(dist[out].max()) if out.size else 0.0,
                   min_clearance=float(dist[inside].min()) if inside.any() else None)
        if out.size:
            findings.append(Finding("error", "outside",
                                    f"{out.size} of {len(m.vertices)} mesh vertices lie outside the cage "
                                    f"(up to {doc['max_outside_distance']:.4g} away, e.g. index {out[np.argmax(dist[out])]}); "
                                    "bind them with --exit-faces", int(out.size)))
        else:
            on_msg = f" ({int(on.sum())} on the cage surface)" if on.any() else ""
            findings.append(Finding("ok", "inside", f"no mesh vertex outside the cage{on_msg}; "
                                                    f"smallest clearance {doc['min_clearance']:.4g}"))
    doc["findings"] = [x.as_dict() for x in findings]
    doc["ok"] = not any(x.level == "error" for x in findings)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        for x in findings:
            click.echo(f"{x.level:>7}  {x.code:<18} {x.message}")
    if not doc["ok"]:
        sys.exit(EXIT_BAD_INPUT)


# ----------------------------------------------------------------------------- apply


def _read_poses(paths, b):
    """Deformed cages from files -> ((K,V,d) stack, [stem per pose], [label per pose]).

    Topology is checked against the bind's rest cage. A label is the file as
    given, with ``[k]`` appended for the poses of a (K,V,d) stack.
    """
    import numpy as np

    from ..io import is_polygon_cage_file, read_cage_stack, read_polygon_cage

    stacks, stems, labels = [], [], []
    for p in paths:
        if is_polygon_cage_file(p) and not p.endswith(".npy"):
            v, faces = read_polygon_cage(p)
            stack = v[None]
        else:
            stack, faces = read_cage_stack(p)
        if stack.shape[1:] != b.cage_vertices.shape:
            raise Failure(f"{p}: cage has {stack.shape[1]} vertices of dimension {stack.shape[2]}, "
                          f"the bind's rest cage {b.cage_vertices.shape[0]} of dimension {b.cage_vertices.shape[1]}")
        if faces is not None and b.extra.get("cage_flipped", False):
            faces = faces[:, ::-1]  # bind flipped the rest cage (--fix-orientation): flip poses alike
        if faces is not None and not np.array_equal(faces, b.cage_faces):
            bad = np.flatnonzero(np.any(faces != b.cage_faces, axis=1)) if faces.shape == b.cage_faces.shape else None
            what = (f"face {bad[0]} differs" if bad is not None and bad.size
                    else f"{len(faces)} faces instead of {len(b.cage_faces)}")
            raise Failure(f"{p}: cage topology differs from the bind's rest cage ({what})")
        if not np.all(np.isfinite(stack)):
            raise Failure(f"{p}: cage contains NaN or inf coordinates")
        _check_pose_cells(p, stack, b.cage_faces)
        stem = os.path.splitext(os.path.basename(p))[0]
        stacks.append(stack)
        stems += [stem] * len(stack)
        labels += [p] if len(stack) == 1 else [f"{p}[{k}]" for k in range(len(stack))]
    return np.concatenate(stacks), stems, labels


def _check_pose_cells(path, stack, cells):
    """A deformed cage with a collapsed face (edge) has no normal there: refuse it by name."""
    import numpy as np

    from ..cage import bounding_diagonal, face_cross

    if cells.shape[1] == 3:
        size = np.linalg.norm(face_cross(stack, cells), axis=-1)  # twice the areas
        scale = np.array([bounding_diagonal(c) for c in stack]) ** 2
    else:
        size = np.linalg.norm(stack[:, cells[:, 1]] - stack[:, cells[:, 0]], axis=-1)
        scale = np.array([bounding_diagonal(c) for c in stack])
    bad = np.argwhere(size <= 1e-14 * scale[:, None])
    if len(bad):
        k, j = bad[0]
        what = "face" if cells.shape[1] == 3 else "edge"
        where = f" (cage {k} of the stack)" if len(stack) > 1 else ""
        raise Failure(f"{path}: deformed cage has {len(bad)} collapsed {what}(s), e.g. {what} {j}{where}; "
                      f"a {what} needs a normal")


def interpolate_frames(stack, frames):
    """``frames`` cages evenly spaced along the piecewise-linear path through ``stack`` (K,V,d)."""
    import numpy as np

    t = np.linspace(0.0, len(stack) - 1, frames)
    i = np.minimum(np.floor(t).astype(int), len(stack) - 2)
    w = (t - i)[:, None, None]
    return (1.0 - w) * stack[i] + w * stack[i + 1]


def _output_names(pattern, stems, many):
    """Output paths from a pattern with {stem} and/or {index}; several outputs need one."""
    if "{" not in pattern:
        if many:
            raise Failure(f"{pattern}: several cages need an output pattern with {{stem}} or {{index}}, "
                          "e.g. 'out/{stem}.ply' or 'frames/f{index:04d}.ply'")
        return [pattern]
    try:
        names = [pattern.format(stem=s, index=i) for i, s in enumerate(stems)]
    except (KeyError, IndexError, ValueError) as e:
        raise Failure(f"{pattern}: bad output pattern ({e}); use {{stem}} and/or {{index}}") from None
    if len(set(names)) != len(names):
        raise Failure(f"{pattern}: gives the same file name to several cages; add {{index}}")
    return names


@main.command()
@click.argument("coords")
@click.argument("cages", nargs=-1, required=True)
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
    from ..deformation import deform
    from ..io import bindfile as schema
    from ..io import write_mesh

    con = Console(quiet)
    b = schema.load(coords)
    stack, stems, _ = _read_poses(cages, b)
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
        out = _with_z(deform(b.phi, b.psi, b.cage_vertices, stack[s:s + group], b.cage_faces), b.mesh_vertices)
        for k, pos in enumerate(out):
            con.warn_once(write_mesh(names[s + k], pos, faces=_output_faces(b),
                                     uv=extra.get("mesh_uv"), colors=extra.get("mesh_colors"),
                                     float32=float32, normals=_stores_normals(names[s + k])))
    con.info(f"wrote {len(names)} mesh(es): {names[0]}" + (f" ... {names[-1]}" if len(names) > 1 else ""))


# ----------------------------------------------------------------------------- info


@main.command()
@click.argument("coords")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@quiet_option
@command
def info(coords, as_json, quiet):
    """Print what a bind file holds: sizes, dtype, sources, hashes, version.

    \b
    Example:
      gcdeform info arm.npz --json
    """
    import json

    import numpy as np

    from ..io import bindfile as schema

    b = schema.load(coords)
    d = dict(
        file=coords, format_version=schema.FORMAT_VERSION, kind=b.kind, dim=b.dim,
        points=int(b.phi.shape[0]), mesh_faces=int(len(b.mesh_faces)),
        cage_vertices=int(b.cage_vertices.shape[0]), cage_faces=int(b.cage_faces.shape[0]),
        exterior=int(b.extra.get("exterior", np.zeros(0, bool)).sum()),
        on_surface=int(b.extra.get("on_surface", np.zeros(0, bool)).sum()),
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
@click.argument("coords")
@click.argument("cages", nargs=-1, required=True)
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON (schema gcdeform.report/1).")
@click.option("--per-vertex",
              help="Write per-vertex data (.npz): jacobian, singular_values and each metric; "
                   "a leading cage axis when several cages are given.")
@click.option("--heatmap", help="Write the deformed mesh coloured by a metric (.ply with a MeshLab 'quality' "
                                "property); a {stem}/{index} pattern for several cages.")
@click.option("--metric", type=click.Choice(["conformal", "det", "isometric", "symmetric_dirichlet"]),
              default="conformal", show_default=True, help="The metric of --heatmap and --plot.")
@click.option("--vmin", type=float, help="Colour range start (default: the data's minimum).")
@click.option("--vmax", type=float, help="Colour range end (default: the data's 99th percentile).")
@click.option("--plot", help="Write histograms of the metric, one per cage (.png).")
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

    from ..analysis import report as rp
    from ..coordinates import jacobians_kind
    from ..deformation import deform
    from ..io import atomic_write, write_mesh
    from ..io import bindfile as schema
    from ..metrics import distortion

    con = Console(quiet)
    if vmin is not None and vmax is not None and not vmin < vmax:
        raise click.BadParameter(f"--vmin {vmin} must be below --vmax {vmax}", param_hint="--vmin")
    _require_extension(plot, ".png", "--plot")
    _require_extension(per_vertex, ".npz", "--per-vertex")
    b = schema.load(coords)
    stack, stems, labels = _read_poses(cages, b)
    heat_names = _output_names(heatmap, stems, len(stack) > 1) if heatmap else []
    _distinct_outputs(heat_names + [x for x in (per_vertex, plot) if x], [coords, *cages], force)
    update, close = con.progress(len(b.mesh_vertices), "report")
    try:
        jac = jacobians_kind(b.kind, b.mesh_vertices[:, :b.dim], b.cage_vertices, b.cage_faces, stack,
                             progress=update, exit_face=b.extra.get("exit_face"),
                             on_surface=b.extra.get("on_surface"))
    finally:
        close()
    metrics = distortion(jac)
    has_faces = len(b.mesh_faces) > 0
    weights = rp.vertex_areas(b.mesh_vertices, b.mesh_faces) if has_faces else None
    summaries = [rp.cage_summary(labels[k], k, {m: metrics[m][k] for m in rp.METRICS}, weights,
                                 max_distortion, no_inversions) for k in range(len(stack))]
    doc = dict(schema=rp.SCHEMA, coords=coords, points=int(len(b.mesh_vertices)),
               exterior=int(b.extra.get("exterior", np.zeros(0, bool)).sum()),
               on_surface=int(b.extra.get("on_surface", np.zeros(0, bool)).sum()),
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
        positions = _with_z(deform(b.phi, b.psi, b.cage_vertices, stack, b.cage_faces), b.mesh_vertices)
        for k, name in enumerate(heat_names):
            con.warn_once(write_mesh(name, positions[k], faces=_output_faces(b),
                                     colors=rp.colormap(values[k], lo, hi), quality=values[k]))
        con.info(f"heatmap of {metric} in [{lo:.6g}, {hi:.6g}]: {', '.join(heat_names)}")
    if plot:
        with atomic_write(plot, "wb") as fh:
            rp.plot_histograms(fh, labels, list(metrics[metric]), weights, metric)
    if not all(rp.passed(s) for s in summaries):
        sys.exit(EXIT_GATE)


# ----------------------------------------------------------------------------- compare


@main.command()
@click.argument("mesh")
@click.argument("cage")
@click.argument("poses", nargs=-1, required=True)
@click.option("--coords", "kinds", default="green,mvc", show_default=True,
              help="Comma-separated coordinate kinds to compare: green, mvc.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON (schema gcdeform.compare/1).")
@click.option("--plot", help="Write the K histograms of the kinds overlaid, one panel per pose (.png).")
@click.option("--output", help="Write each deformed mesh: a pattern with {kind} (and {stem}/{index} "
                               "for several poses), e.g. 'out/{stem}_{kind}.ply'.")
@click.option("--exit-faces", metavar="LIST|auto", help="As for bind (Green Coordinates only).")
@click.option("--merge", is_flag=True, help="As for bind: merge vertices a loader splits.")
@force_option
@quiet_option
@command
def compare(mesh, cage, poses, kinds, as_json, plot, output, exit_faces, merge, force, quiet):
    """Deform MESH by each pose with several coordinate kinds and compare their distortion.

    Binds MESH to CAGE with each kind in memory, applies every pose and prints
    the conformal distortion K = sigma_1/|sigma_3| (median, p95, max) and the
    inverted vertices side by side, per pose and kind. Mean value coordinates
    are affine invariant, so shear and anisotropic stretch pass into the mesh;
    Green Coordinates stay close to conformal.

    \b
    Example:
      gcdeform compare fixtures/arm/arm.obj fixtures/arm/arm_cage.obj \\
          fixtures/arm/arm_cage_pose1.obj --plot compare.png
    """
    import json
    from types import SimpleNamespace

    from ..analysis import report as rp
    from ..coordinates import KINDS, bind_kind, jacobians_kind
    from ..deformation import deform
    from ..io import atomic_write, read_mesh, write_mesh
    from ..metrics import distortion

    con = Console(quiet)
    chosen = [k.strip() for k in kinds.split(",") if k.strip()]
    bad = [k for k in chosen if k not in KINDS]
    if bad or not chosen:
        raise click.BadParameter(f"unknown kind(s) {', '.join(bad) or '(none)'}; choose from {', '.join(KINDS)}",
                                 param_hint="--coords")
    m = read_mesh(mesh, merge=merge)
    cv, cf, _ = _checked_cage(cage, con, False)
    pts = _planar(m.vertices, cv.shape[1], mesh)
    rest = SimpleNamespace(cage_vertices=cv, cage_faces=cf, extra={})
    stack, stems, labels = _read_poses(poses, rest)
    names = {}
    if output:
        if "{kind}" not in output:
            raise Failure(f"{output}: the output pattern needs {{kind}}")
        for kind in chosen:
            names[kind] = _output_names(output.replace("{kind}", kind), stems, len(stack) > 1)
            for n in names[kind]:
                _check_output(n, [mesh, cage, *poses], force)
    _require_extension(plot, ".png", "--plot")
    if plot:
        _check_output(plot, [mesh, cage, *poses], force)
    has_faces = len(m.faces) > 0
    weights = rp.vertex_areas(m.vertices, m.faces) if has_faces else None
    exits = _parse_exit_faces(exit_faces)
    results = {}
    on_surface = None  # from the Green bind: left out of every kind's statistics
    for kind in sorted(chosen, key=lambda k: k != "green"):
        con.info(f"binding with {kind} coordinates")
        phi, psi, where = bind_kind(kind, pts, cv, cf, exit_faces=exits if kind == "green" else None)
        on_surface = where["on_surface"] if kind == "green" else on_surface
        jac = jacobians_kind(kind, pts, cv, cf, stack, exit_face=where["exit_face"], on_surface=on_surface)
        results[kind] = distortion(jac)
        if output:
            positions = _with_z(deform(phi, psi, cv, stack, cf), m.vertices)
            for k, name in enumerate(names[kind]):
                con.warn_once(write_mesh(name, positions[k], faces=m.faces if has_faces else None,
                                         normals=_stores_normals(name)))
    doc = dict(schema="gcdeform.compare/1", mesh=mesh, cage=cage, points=int(len(pts)),
               weighting="vertex-area" if has_faces else "uniform", kinds=chosen, poses=[])
    for k, label in enumerate(labels):
        doc["poses"].append(dict(cage=label, index=k, kinds={
            kind: rp.cage_summary(label, k, {x: results[kind][x][k] for x in rp.METRICS}, weights)
            for kind in chosen}))
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        click.echo(rp.format_comparison(doc))
    if plot:
        with atomic_write(plot, "wb") as fh:
            rp.plot_comparison(fh, labels, {kind: list(results[kind]["conformal"]) for kind in chosen}, weights)
