"""The ``gcdeform`` command line: one small module per command over :mod:`._common`.

Each command parses its options, calls one function of :mod:`gcdeform.pipeline`
and renders the result; nothing else. Shell completion comes with click: e.g.
``eval "$(_GCDEFORM_COMPLETE=bash_source gcdeform)"`` in ``~/.bashrc``.
"""

from . import _signals  # noqa: I001  (first: SIGINT/SIGTERM are handled before anything slow is imported)
import sys

import click

from .. import __version__
from ._common import EXIT_USAGE


class _Group(click.Group):
    """click's group, but a usage error is one line too: ``gcdeform: error: ...`` and exit 2."""

    # A signal while click parses: exit here, before click's own handler adds an empty line to stderr.
    def make_context(self, *args, **kwargs):
        try:
            return super().make_context(*args, **kwargs)
        except KeyboardInterrupt:
            _signals.exit_interrupted()

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            _signals.exit_interrupted()

    def main(self, args=None, prog_name=None, **extra):
        extra.pop("standalone_mode", None)
        _signals.start()
        try:
            code = super().main(args=args, prog_name=prog_name, standalone_mode=False, **extra)
            _signals.finish()  # from here on a signal changes nothing: the exit code is the command's
        except click.UsageError as e:
            _signals.finish()
            where = f" (see '{e.ctx.command_path} --help')" if e.ctx is not None else ""
            click.echo(f"gcdeform: error: {e.format_message()}{where}", err=True)
            sys.exit(EXIT_USAGE)
        except click.ClickException as e:
            _signals.finish()
            e.show()
            sys.exit(e.exit_code)
        except (click.exceptions.Abort, KeyboardInterrupt):  # click turns a KeyboardInterrupt into Abort
            _signals.exit_interrupted()
        sys.exit(code if isinstance(code, int) else 0)


def _debug(ctx, param, value):
    if value:
        import os

        os.environ["GCDEFORM_DEBUG"] = "1"


@click.group(cls=_Group, context_settings=dict(help_option_names=["-h", "--help"], max_content_width=100))
@click.version_option(__version__, prog_name="gcdeform")
@click.option("--debug", is_flag=True, expose_value=False, is_eager=True, callback=_debug,
              help="Show the traceback of an internal error (also GCDEFORM_DEBUG=1).")
def main():
    """Shape-preserving cage deformation with Green Coordinates.

    \b
    Bind a mesh to a cage once, then deform it by any number of cage poses:
      gcdeform bind arm.obj arm_cage.obj -o arm.npz
      gcdeform apply arm.npz pose.obj -o arm_posed.ply
      gcdeform apply arm.npz poses/*.obj -o 'out/{stem}.ply'

    \b
    No cage yet? Generate one:
      gcdeform cage arm.obj -o arm_cage.obj

    \b
    Or both in one pass, nothing stored (one-off jobs, meshes of any size):
      gcdeform deform arm.obj arm_cage.obj pose.obj -o arm_posed.ply

    \b
    A target shape instead of a pose? Fit the pose that makes it:
      gcdeform fit arm.npz sculpted.obj -o pose.obj

    Exit codes: 0 ok, 1 bad input, 2 usage, 3 a report gate failed, 70 internal error,
    130 interrupted (SIGINT), 143 terminated (SIGTERM), 141 stdout closed early.
    """


from .apply import apply  # noqa: E402  (the commands register on main)
from .bind import bind  # noqa: E402
from .cage import cage  # noqa: E402
from .check import check  # noqa: E402
from .compare import compare  # noqa: E402
from .deform import deform  # noqa: E402
from .fit import fit  # noqa: E402
from .info import info  # noqa: E402
from .report import report  # noqa: E402
from .warmup import warmup  # noqa: E402

for _cmd in (cage, bind, apply, deform, fit, report, check, info, compare, warmup):
    main.add_command(_cmd)
