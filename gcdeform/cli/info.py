"""``gcdeform info``: what a bind file holds."""

import click

from ._common import command, echo_json, out, quiet_option


@click.command()
@click.argument("coords")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output (schema gcdeform.info/1).")
@click.option("--faces", is_flag=True,
              help="Also list the cage's triangles as bind numbers them (what --exit-faces takes), each with "
                   "the cage file's face it comes from; corners marked * are face centres (--quads split4).")
@quiet_option
@command
def info(coords, as_json, faces, quiet):
    """Print what a bind file holds: sizes, dtype, sources, hashes, version.

    \b
    Examples:
      gcdeform info arm.npz --json
      gcdeform info arm.npz --faces
    """
    from ..pipeline import info_file

    d = info_file(coords, faces=faces).as_dict()
    if as_json:
        echo_json(d)
        return
    table = d.pop("faces", None)
    d = {k: v for k, v in d.items() if k != "schema"}
    width = max(map(len, d))
    for k, v in d.items():
        out(f"{k:<{width}}  {v}")
    if table is not None:
        nv = d["cage_vertices"]
        out("face  corners  <- cage file face: its corners")
        for t in table:
            corners = " ".join(f"{c}*" if c >= nv else str(c) for c in t["corners"])
            out(f"{t['face']:>4}  {corners}  <- {t['polygon']}: {' '.join(map(str, t['polygon_corners']))}")
