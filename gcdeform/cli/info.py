"""``gcdeform info``: what a bind file holds."""

import click

from ._common import Console, command, echo_json, out, quads_option, quiet_option


@click.command(short_help="What a bind file (or a cage file) holds.")
@click.argument("coords")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output (schema gcdeform.info/1).")
@click.option("--faces", is_flag=True,
              help="Also list the cage's triangles as bind numbers them (what --exit-faces takes), each with "
                   "the cage file's face it comes from; corners marked * are face centres (--quads split4, the "
                   "split --exit-faces numbers).")
@quads_option
@quiet_option
@command
def info(coords, as_json, faces, quads, quiet):
    """Print what a bind file holds: sizes, dtype, sources, hashes, version.

    COORDS may also be a cage file: its vertices and faces as bind would split
    them (--quads), so that --exit-faces can be chosen before binding.

    \b
    Examples:
      gcdeform info arm.npz --json
      gcdeform info arm.npz --faces
      gcdeform info quad_cage.obj --faces
    """
    from ..pipeline import info_file

    d = info_file(coords, faces=faces, quads=quads, events=Console(quiet)).as_dict()
    if as_json:
        echo_json(d)
        return
    table = d.pop("faces", None)
    d = {k: v for k, v in d.items() if k != "schema"}
    if "bind_split" in d:  # a cage file: say which split is which
        d["split"] = f"{d['split']} (the faces listed, as --exit-faces numbers them)"
        d["bind_split"] = f"{d['bind_split']} (how bind takes them without --exit-faces or --quads)"
    width = max(map(len, d))
    for k, v in d.items():
        out(f"{k:<{width}}  {v}")
    if table is not None:
        nv = d["cage_vertices"]
        out("face  corners  <- cage file face: its corners")
        for t in table:
            corners = " ".join(f"{c}*" if c >= nv else str(c) for c in t["corners"])
            out(f"{t['face']:>4}  {corners}  <- {t['polygon']}: {' '.join(map(str, t['polygon_corners']))}")
