"""``gcdeform warmup``: compile the kernels of the common jobs (or of every job) ahead of them."""

import click

from ._common import Console, command, out, quiet_option


@click.command(short_help="Compile the kernels jobs need, once, ahead of them.")
@click.option("--all", "every", is_flag=True,
              help="Every kind of job (also compare, exit faces, 2D cages, cage generation), not only "
                   "bind, apply, deform, report and check on triangle and quad cages.")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=None,
              help="Kinds of job compiled at once, one process each (default: one per core).")
@quiet_option
@command
def warmup(every, jobs, quiet):
    """Compile the kernels the common jobs run (with --all, every job), so that no later run compiles.

    Each kind of job runs on a tiny problem, in parallel across cores; the
    kernels go to numba's cache (NUMBA_CACHE_DIR if set), where every later run
    loads them. For CI, keep that folder between jobs (see the README).

    \b
    Example:
      NUMBA_CACHE_DIR=.cache/numba gcdeform warmup --all
    """
    from ..warmup import warmup as run_warmup

    con = Console(quiet)
    update = con.progress(None, "warmup", "kind")
    seconds = run_warmup("all" if every else None, processes=jobs, progress=lambda done, total: update(done))
    con.done("warmup")
    compiled = sum(n for _, n in seconds.values())
    out(f"{len(seconds)} kind(s) of job warmed ({', '.join(seconds)}): {compiled} kernel(s) compiled, the rest "
        "loaded from the cache")
