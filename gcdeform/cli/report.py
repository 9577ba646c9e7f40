"""``gcdeform report``: distortion of each pose, from the Jacobian's singular values."""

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
    memory_option,
    out,
    quiet_option,
    require_extension,
    scheduler_option,
)


@click.command(short_help="Distortion of the deformation by each cage.")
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
@click.option("--plot", help="Write a picture of the metric (.png): histograms for up to 6 cages, "
                             "else its median / p95 / max per cage.")
@click.option("--max-distortion", type=float, help="Gate: exit 3 if a cage's maximum conformal distortion exceeds X.")
@click.option("--no-inversions", is_flag=True, help="Gate: exit 3 if a cage inverts any vertex (det DF <= 0).")
@click.option("--gate", "gates", multiple=True, metavar="EXPR", callback=gate_option,
              help="Gate: exit 3 if a cage fails METRIC.STAT OP NUMBER, e.g. 'conformal.p95<=1.5', 'det.min>0', "
                   "'conformal.above(2)<=0.01', 'inverted.fraction<=0.001' (repeatable; stats min max mean median "
                   "pNN above(X); inverted count fraction).")
@click.option("--junit", metavar="FILE.xml", help="Write the gates as JUnit XML: a testcase per cage and gate "
                                                  "(also when they fail), for CI test reports.")
@frame_range_option
@force_option
@memory_option
@scheduler_option
@quiet_option
@command
def report(coords, cages, as_json, per_vertex, heatmap, metric, vmin, vmax, plot, max_distortion,
           no_inversions, gates, junit, frame_range, force, memory, scheduler, quiet):
    """Distortion of the deformation by each cage in CAGES, from the singular values
    of its Jacobian at every bound vertex.

    Metrics: conformal distortion K = sigma_1/|sigma_3|, det DF, isometric
    distortion max(sigma_1, 1/|sigma_3|), symmetric Dirichlet sum(sigma^2 + sigma^-2);
    sigma_3 < 0 where det DF < 0. When a gate fails, each failing cage is named
    on stderr and the exit code is 3 (after printing the report).

    \b
    Examples:
      gcdeform report arm.npz pose.obj
      gcdeform report arm.npz poses/*.obj --json --max-distortion 6 --no-inversions
      gcdeform report arm.npz poses/*.obj --gate 'conformal.p95<=1.5' --gate 'det.min>0'
      gcdeform report arm.npz pose.obj --heatmap pose_K.ply --vmin 1 --vmax 3 --plot K.png
      gcdeform report arm.npz cage_anim.pc2 --frame-range 0:100:10
    """
    from ..analysis.report import format_table
    from ..pipeline import report_files

    if vmin is not None and vmax is not None and not vmin < vmax:
        raise click.BadParameter(f"--vmin {vmin} must be below --vmax {vmax}", param_hint="--vmin")
    require_extension(plot, ".png", "--plot")
    require_extension(per_vertex, ".npz", "--per-vertex")
    con = Console(quiet)
    r = report_files(coords, cages, per_vertex=per_vertex, heatmap=heatmap, metric=metric, vmin=vmin, vmax=vmax,
                     plot=plot, max_distortion=max_distortion, no_inversions=no_inversions, gates=gates, junit=junit,
                     frame_range=frame_range, force=force, memory=memory, scheduler=scheduler, events=con)
    echo_json(r.doc) if as_json else out(format_table(r.doc))
    h = r.doc.get("heatmap")
    if h:
        con.info(f"heatmap of {h['metric']} in [{h['vmin']:.6g}, {h['vmax']:.6g}]: {', '.join(h['files'])}")
    if r.gate_failures:
        sys.stdout.flush()
        flags = {"max_distortion": f"--max-distortion {max_distortion:g}" if max_distortion is not None else "",
                 "no_inversions": "--no-inversions"}
        for f in r.gate_failures:  # always, even with --quiet: this is why the command fails
            click.echo(f"gcdeform: gate failed ({flags.get(f.gate, f'--gate {f.gate}')}): {f}", err=True)
        sys.exit(EXIT_GATE)
