"""``gcdeform fit``: the cage pose that best produces each target."""

import click

from ._common import (
    Console,
    command,
    echo_json,
    force_option,
    fps_option,
    frame_range_option,
    memory_option,
    quiet_option,
    usd_option,
)


def _regularize(ctx, param, value):
    if value == "auto":
        return value
    try:
        lam = float(value)
    except ValueError:
        lam = float("nan")
    if not (lam >= 0 and lam < float("inf")):
        raise click.BadParameter(f"'auto' or a number >= 0, not {value!r}")
    return lam


@click.command(short_help="Fit the cage pose that produces a target (the inverse of apply).")
@click.argument("coords")
@click.argument("targets", nargs=-1)
@click.option("-o", "--output", required=True,
              help="The pose file (.obj .ply .off: the rest cage's polygons; .npy), a {stem}/{index} pattern for "
                   "several targets, or one .npy for a (K,V,d) stack that apply takes as K poses, or one point "
                   "cache (.pc2 .mdd .usd .usdc .usda) of every pose.")
@click.option("--markers", help="Fit to markers instead: CSV (index,x,y,z or rest_x,rest_y,rest_z,x,y,z) or JSON.")
@click.option("--surface", help="Fit the bound mesh onto a surface of any topology (a scan) by iterated closest "
                                "points, from --start, --markers or the rest cage.")
@click.option("--start", help="A cage pose to start from (default: the best similarity to the target).")
@click.option("--regularize", default="auto", show_default=True, callback=_regularize,
              help="lambda, the weight of the as-similar-as-possible prior on the cage; auto: 0 where a pose "
                   "reproduces the target exactly, else 0.01.")
@click.option("--fixed", help="Cage vertices held at rest, e.g. 0,4,7-9.")
@click.option("--weights", help="Per-vertex weights of the targets (.npy or text, one number >= 0 per vertex).")
@click.option("--temporal", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="mu, smoothness between a sequence's frames (each fit starts from the last).")
@click.option("--json", "as_json", is_flag=True, help="Print the fits as JSON (schema gcdeform.fit/1).")
@frame_range_option
@fps_option
@usd_option
@force_option
@memory_option
@quiet_option
@command
def fit(coords, targets, output, markers, surface, start, regularize, fixed, weights, temporal, as_json, frame_range,
        fps, up_axis, meters_per_unit, force, memory, quiet):
    """Fit the cage pose whose deformation best produces each TARGET.

    A target has the bound mesh's vertices in its order (a mesh format apply
    writes, but STL, which keeps no vertex order; a .npy of (N,3) or
    (K,N,3); or an animation of the mesh, .pc2 .mdd .usd .usdc .usda or an
    animated .glb, a target per frame);
    several are a sequence, each fit started from the last two
    poses extrapolated. The pose applies with 'gcdeform apply'. Residuals
    are reported as fractions of the mesh's bounding-box diagonal, with the
    part of the target no pose can reach.

    \b
    Examples:
      gcdeform fit arm.npz sculpted.obj -o pose.obj
      gcdeform fit arm.npz frames/*.ply -o cage_anim.npy
      gcdeform fit arm.npz arm_anim.pc2 -o cage_anim.pc2
      gcdeform fit arm.npz --markers markers.csv -o pose.obj
      gcdeform fit arm.npz --surface scan.ply --markers markers.csv -o pose.obj
    """
    from ..pipeline import fit_files

    con = Console(quiet)
    r = fit_files(coords, targets, output, markers=markers, surface=surface, start=start, regularize=regularize,
                  fixed=fixed, weights=weights, temporal=temporal, frame_range=frame_range, fps=fps, up_axis=up_axis,
                  meters_per_unit=meters_per_unit, force=force, memory=memory, events=con)
    if as_json:
        echo_json(r.as_dict())
        return
    shown = r.frames if len(r.frames) <= 30 else []  # a long sequence: one line for all (--json has each)
    for f in shown:
        floor = f" (no pose gets below {f.unreachable:.3g})" if f.unreachable else ""
        con.info(f"{f.target}: rms {f.rms:.3g}, max {f.max:.3g} of the diagonal{floor}, {f.iterations} steps, "
                 f"lambda {f.regularize:g}")
    if not shown:
        worst = max(r.frames, key=lambda f: f.rms)
        con.info(f"{len(r.frames)} targets: rms up to {worst.rms:.3g} of the diagonal ({worst.target}), max up to "
                 f"{max(f.max for f in r.frames):.3g}, {sum(f.iterations for f in r.frames)} steps in all")
    names = r.outputs
    if len(names) == 1 and (len(r.frames) > 1 or not names[0].lower().endswith(".npy")):
        what = "stack" if names[0].lower().endswith(".npy") else "animation"
        con.info(f"wrote {len(r.frames)} poses as one {what}: {names[0]}")
    else:
        con.info(f"wrote {len(names)} pose(s): {names[0]}" + (f" ... {names[-1]}" if len(names) > 1 else ""))
