"""``gcdeform check``: what is wrong with a cage, and how it encloses a mesh."""

import sys

import click

from ._common import EXIT_BAD_INPUT, Console, command, echo_json, flags, out, quads_option, quiet_option

# advice for findings that a flag of `bind` answers
_FLAG_HINTS = {"outside": "bind them with --exit-faces", "inverted": "or bind with --fix-orientation"}


@click.command(short_help="Validate a cage, and how it encloses a mesh.")
@click.argument("cage")
@click.argument("mesh", required=False)
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output (schema gcdeform.check/1).")
@click.option("--merge", is_flag=True, hidden=True, help="Accepted for symmetry with bind; check reads positions only.")
@quads_option
@quiet_option
@command
def check(cage, mesh, as_json, merge, quads, quiet):
    """Validate CAGE (and how it encloses MESH) before binding. Exit 1 on errors.

    Checks: closed, edge-manifold, consistently and outward oriented; zero-area
    faces, duplicate and unreferenced vertices, self-intersections; with MESH,
    the fraction of its vertices inside, the ones outside and their largest
    distance, and the smallest clearance between mesh vertices and the cage.

    \b
    Example:
      gcdeform check fixtures/arm/arm_cage.obj fixtures/arm/arm.obj
    """
    from ..pipeline import check_files

    r = check_files(cage, mesh=mesh, quads=quads, events=Console(quiet))
    if as_json:
        echo_json(r.as_dict())
    else:
        for x in r.findings:
            h = _FLAG_HINTS.get(x.code) if x.level == "error" else None
            out(f"{x.level:>7}  {x.code:<18} {flags(x.message)}" + (f"; {h}" if h else ""))
    if not r.ok:
        sys.stdout.flush()
        sys.exit(EXIT_BAD_INPUT)
