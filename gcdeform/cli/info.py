"""``gcdeform info``: what a bind file holds."""

import click

from ._common import command, echo_json, out, quiet_option


@click.command()
@click.argument("coords")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output (schema gcdeform.info/1).")
@quiet_option
@command
def info(coords, as_json, quiet):
    """Print what a bind file holds: sizes, dtype, sources, hashes, version.

    \b
    Example:
      gcdeform info arm.npz --json
    """
    from ..pipeline import info_file

    d = info_file(coords).as_dict()
    if as_json:
        echo_json(d)
        return
    d = {k: v for k, v in d.items() if k != "schema"}
    width = max(map(len, d))
    for k, v in d.items():
        out(f"{k:<{width}}  {v}")
