"""``gcdeform compare``: Green Coordinates against mean value coordinates, pose by pose."""

import sys

import click

from ._common import (
    EXIT_GATE,
    Console,
    command,
    echo_json,
    force_option,
    frame_range_option,
    gate_option,
    merge_option,
    out,
    parse_exit_faces,
    quiet_option,
    require_extension,
)


@click.command(short_help="Green against mean value coordinates, pose by pose.")
@click.argument("mesh")
@click.argument("cage")
@click.argument("poses", nargs=-1, required=True)
@click.option("--coords", "kinds", default="green,mvc", show_default=True,
              help="Comma-separated coordinate kinds to compare: green, mvc (mvc is 3D only).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON (schema gcdeform.compare/1).")
@click.option("--plot", help="Write the K histograms of the kinds overlaid, one panel per pose (.png).")
@click.option("--output", help="Write each deformed mesh: a pattern with {kind} (and {stem}/{index} "
                               "for several poses), e.g. 'out/{stem}_{kind}.ply'.")
@click.option("--exit-faces", metavar="LIST|auto", help="As for bind (Green Coordinates only).")
@merge_option
@click.option("--quads", default=None, metavar="SCHEMES",
              help="How the cage's faces of more than 3 corners are taken: split4, fan or bilinear, or several side "
                   "by side, e.g. bilinear,split4,fan (each kind with each; mvc skips bilinear). Default: each "
                   "kind as bind takes it (green: bilinear on a cage of triangles and quads without --exit-faces, "
                   "split4 otherwise; mvc: split4).")
@click.option("--gate", "gates", multiple=True, metavar="EXPR", callback=gate_option,
              help="Gate: exit 3 if a pose fails METRIC.STAT OP NUMBER with any kind, as in report --gate.")
@click.option("--junit", metavar="FILE.xml", help="Write the gates as JUnit XML: a testcase per pose, kind "
                                                  "and gate (also when they fail), for CI test reports.")
@frame_range_option
@force_option
@quiet_option
@command
def compare(mesh, cage, poses, kinds, as_json, plot, output, exit_faces, merge, quads, gates, junit, frame_range,
            force, quiet):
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
    from ..analysis.report import format_comparison
    from ..binders import KINDS
    from ..pipeline import compare_files

    require_extension(plot, ".png", "--plot")
    bad = [k for k in kinds.split(",") if k.strip() not in KINDS]
    if bad or not kinds.strip():
        raise click.BadParameter(f"unknown kind(s) {', '.join(bad) or '(none)'}; choose from {', '.join(KINDS)}",
                                 param_hint="--coords")
    con = Console(quiet)
    r = compare_files(mesh, cage, poses, kinds=kinds, plot=plot, output=output,
                      exit_faces=parse_exit_faces(exit_faces), merge=merge, quads=quads, frame_range=frame_range,
                      gates=gates, junit=junit, force=force, events=con)
    echo_json(r.doc) if as_json else out(format_comparison(r.doc))
    if r.gate_failures:
        sys.stdout.flush()
        for f in r.gate_failures:  # always, even with --quiet: this is why the command fails
            click.echo(f"gcdeform: gate failed (--gate {f.gate}): {f}", err=True)
        sys.exit(EXIT_GATE)
