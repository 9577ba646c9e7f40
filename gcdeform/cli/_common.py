"""What every command shares: the error wrapper and exit codes, the console, options, hints.

Exit codes: 0 success; 1 bad input (one line on stderr, no traceback, no output
file); 2 usage error (one line too); 3 a ``report`` gate failed; 70 internal
error (a bug: one line, the traceback with ``--debug`` or ``GCDEFORM_DEBUG=1``);
130 interrupted (SIGINT), 143 terminated (SIGTERM), no output written (see :mod:`._signals`);
141 stdout closed early.

Only click is imported here, so that ``gcdeform --help`` stays fast; each
command imports the pipeline when it runs.
"""

import functools
import json
import os
import re
import sys

import click

from ..constants import PROGRESS_DELAY
from . import _signals

EXIT_BAD_INPUT = 1
EXIT_USAGE = 2
EXIT_GATE = 3
EXIT_INTERNAL = 70  # EX_SOFTWARE (sysexits.h)
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE


def debug_enabled():
    return os.environ.get("GCDEFORM_DEBUG", "") not in ("", "0")


def hint(err):
    """The command-line advice for a library error, keyed by its ``reason`` ('' if none)."""
    reason = getattr(err, "reason", None)
    hints = {
        "outside": "bind them with --exit-faces auto, or name the exit faces: --exit-faces I,J,...",
        "inverted": "or bind with --fix-orientation",
        "uv_seams": "--merge does that",
        "exists": "drop --no-force to replace it",
        "mvc_2d": "use --coords green",
        "vrange": "see --vmin/--vmax",
        "kinds": "see --coords",
    }
    if reason in hints:
        return hints[reason]
    path = getattr(err, "path", None)
    if path and type(err).__name__ == "CageError":
        return f"run 'gcdeform check {path}' for every finding"
    return ""


#: library spellings of options (arguments) and the command line's (flags), see :func:`flags`
_ARGUMENTS = (
    (re.compile(r"\binfo_file\('([^']*)', faces=True\)"), r"gcdeform info \1 --faces"),
    (re.compile(r"\bquads='([\w-]+)'"), r"--quads \1"),
    (re.compile(r"\bkind='([\w-]+)'"), r"--coords \1"),
    (re.compile(r"\bexit_faces\b"), "--exit-faces"),
    (re.compile(r"\bfix_orientation\b"), "--fix-orientation"),
    (re.compile(r"\(start, markers\)"), "(--start, --markers)"),
    (re.compile(r"\braise regularize\b"), "raise --regularize"),
    (re.compile(r"\bwith fixed\b"), "with --fixed"),
    (re.compile(r"^regularize must\b"), "--regularize must"),
    (re.compile(r"^(fixed|temporal)( must|:)"), r"--\1\2"),
    (re.compile(r"\(surface\)"), "(--surface)"),
)


def flags(message):
    """A library message as the command line says it: arguments (``quads='split4'``) become flags
    (``--quads split4``).

    >>> flags("bind it with quads='split4'; exit_faces number the triangles")
    'bind it with --quads split4; --exit-faces number the triangles'
    """
    for pattern, replacement in _ARGUMENTS:
        message = pattern.sub(replacement, message)
    return message


def fail(message, code=EXIT_BAD_INPUT):
    _signals.finish()  # the exit code is decided
    click.echo(f"gcdeform: error: {message}", err=True)
    sys.exit(code)


def _first_line(e):
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def command(fn):
    """Run a command body and map what escapes it to one stderr line and an exit code."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from ..errors import GcdeformError
        from ..io import atomic
        from ._noise import hold_noise

        _signals.begin()
        atomic.before_commit(_signals.check)  # an interrupt something swallowed still stops the command
        atomic.on_commit(_signals.finish)  # the outputs are in place: the command is done
        _CONSOLES.clear()
        noise = hold_noise(debug_enabled())  # library warnings and log records: one line at the end
        try:
            code = fn(*args, **kwargs)
            for con in _CONSOLES:
                con.flush()
            if noise is not None and not kwargs.get("quiet"):
                noise.report(lambda line: click.echo(line, err=True))
            sys.stdout.flush()  # a closed pipe shows here, inside the handlers below
            _signals.finish()
            return code
        except KeyboardInterrupt:  # SIGINT or SIGTERM (see _signals): every temporary is gone by now
            _signals.exit_interrupted()
        except BrokenPipeError:  # stdout closed early (| head): stop quietly, as Unix tools do
            _signals.finish()
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            sys.exit(EXIT_BROKEN_PIPE)
        except GcdeformError as e:
            h = hint(e)
            _CONSOLES.clear()  # the warnings held back (see Console) would only bury the error
            fail(flags(_first_line(e)) + (f" ({h})" if h else ""))
        except MemoryError:
            fail("out of memory")
        except OSError as e:  # the environment: permissions, a full disk, ...
            where = f"{e.filename}: " if getattr(e, "filename", None) else ""
            fail(f"{where}{e.strerror or _first_line(e)}")
        except (click.exceptions.Exit, click.ClickException, click.exceptions.Abort):
            raise  # click's own: usage errors exit 2
        except Exception as e:  # a bug, or the interrupt wrapped by Python (RuntimeError from __set_name__)
            if _signals.interrupted(e):
                _signals.exit_interrupted()
            _signals.finish()
            if debug_enabled():
                import traceback

                traceback.print_exc()
            else:
                click.echo(f"gcdeform: internal error: {type(e).__name__}: {_first_line(e)} "
                           "(run with --debug or GCDEFORM_DEBUG=1 for a traceback)", err=True)
            sys.exit(EXIT_INTERNAL)
        finally:
            if noise is not None:
                noise.close()

    return wrapper


_CONSOLES = []  # the command's consoles, flushed when it succeeds (see command)


class Console:
    """The pipeline's events on stderr: warnings, and progress bars on a terminal only; silent with --quiet.

    Warnings and notices are held back until a progress bar shows (a job that
    lasts more than ``delay`` seconds), a result line is printed, or the command
    ends well: a command that fails on its inputs prints its one error line and
    nothing else.
    """

    def __init__(self, quiet, delay=PROGRESS_DELAY):
        self.quiet = quiet
        self.delay = delay  # seconds before a bar shows
        self._bars = {}
        self._held = []
        _CONSOLES.append(self)

    def flush(self):
        held, self._held = self._held, None
        for line in held or ():
            click.echo(line, err=True)

    def _say(self, line):
        if self.quiet:
            return
        if self._held is not None:
            self._held.append(line)
        elif self._bars:  # above the bars, not over them (a kernel compiling in the middle of the work)
            from tqdm import tqdm

            tqdm.write(line, file=sys.stderr)
        else:
            click.echo(line, err=True)

    def info(self, msg):
        if not self.quiet:
            self.flush()
            click.echo(msg, err=True)

    def notice(self, msg):
        self._say(f"gcdeform: {flags(msg)}")

    def warning(self, msg):
        self._say(f"gcdeform: warning: {flags(msg)}")

    def progress(self, total, desc, unit):
        import time

        shows = time.monotonic() + self.delay
        bar = None
        if not self.quiet and sys.stderr.isatty():
            from tqdm import tqdm

            bar = self._bars[desc] = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                                          delay=self.delay, ncols=_bar_width())

        def update(done):
            if self._held is not None and time.monotonic() >= shows:
                self.flush()  # the work lasts (a bar is about to show): what was held back is news now
            if bar is not None:
                bar.update(done - bar.n)

        return update

    def done(self, desc):
        bar = self._bars.pop(desc, None)
        if bar is not None:
            bar.close()


def _bar_width():
    """None (tqdm follows the terminal's width), or 80 columns where the terminal says it has none: a
    pseudo-terminal nobody sized (``script`` in a CI job, a pty of a test) reports 0, and tqdm would
    then draw bars of no characters."""
    try:
        return None if os.get_terminal_size(sys.stderr.fileno()).columns > 0 else 80
    except (OSError, ValueError, AttributeError):
        return 80


def out(text, chunk=1 << 16):
    """A result on stdout, in pipe-sized writes, so that a reader that stops early (``| head``)
    shows as a BrokenPipeError (exit 141) and not as one big half-done write."""
    text += "\n"
    for s in range(0, len(text), chunk):
        sys.stdout.write(text[s:s + chunk])
        sys.stdout.flush()


def echo_json(doc):
    if isinstance(doc.get("warnings"), list):  # as stderr says them: with the command line's flags
        doc = dict(doc, warnings=[flags(w) for w in doc["warnings"]])
    out(json.dumps(doc, indent=2))


def parse_exit_faces(text):
    """``--exit-faces``: None, 'auto' or a comma-separated list of face indices."""
    if text is None or text == "auto":
        return text
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise click.BadParameter("a comma-separated list of face indices, or 'auto'") from None


def require_extension(path, ext, option):
    if path and not path.lower().endswith(ext):
        raise click.BadParameter(f"{path}: writes {ext} files; name it *{ext}", param_hint=option)


quiet_option = click.option("-q", "--quiet", is_flag=True,
                            help="Nothing on stderr but errors: no progress, notices or warnings "
                                 "(results still go to stdout).")
def _memory_size(ctx, param, value):
    """--memory's bytes, a bad size a usage error (exit 2) like click's own bad values."""
    from ..budget import parse_memory
    from ..errors import OptionError

    try:
        return None if value is None else parse_memory(value)
    except OptionError as e:
        raise click.BadParameter(str(e)) from None


memory_option = click.option(
    "--memory", metavar="SIZE", envvar="GCDEFORM_MEMORY", default=None, callback=_memory_size,
    help="Memory budget for the working buffers, e.g. 512MB, 4GB (default 1GB; env GCDEFORM_MEMORY). "
         "The mesh, the cage and one group of poses' outputs come on top.")
force_option = click.option(
    "--force/--no-force", default=True, show_default=True,
    help="Replace existing output files (atomically). --no-force refuses to.")
def _scheduler(ctx, param, value):
    """--scheduler as given, a ``local:N`` with no worker count N >= 1 a usage error (exit 2)."""
    if value is not None and value.startswith("local:"):
        n = value.removeprefix("local:")
        if not (n.isdigit() and int(n) >= 1):
            raise click.BadParameter(f"{value!r}: local:N needs a worker count N >= 1")
    return value


scheduler_option = click.option(
    "--scheduler", metavar="ADDRESS|local:N", envvar="DASK_SCHEDULER_ADDRESS", default=None, callback=_scheduler,
    help="Run the chunks as tasks on a Dask cluster: a scheduler address (tcp://host:8786), or local:N for N "
         "single-threaded worker processes here (env DASK_SCHEDULER_ADDRESS; needs gcdeform[dask]).")
# the options bind and deform share (deform is bind + apply in one pass)
exit_faces_option = click.option(
    "--exit-faces", "--exit-edges", "exit_faces", metavar="LIST|auto",
    help="Let vertices outside the cage use these cage faces (edges of a 2D cage; 0-based, e.g. 3,17,18), "
         "or 'auto' for every face; each outside vertex uses one (see README).")
fix_orientation_option = click.option("--fix-orientation", is_flag=True,
                                      help="Flip an inside-out cage instead of refusing it.")
quads_option = click.option(
    "--quads", type=click.Choice(["split4", "fan", "bilinear"]), default=None,
    help="How cage faces of more than 3 corners are taken: bilinear (the default for a cage of triangles and "
         "quads with Green Coordinates and no --exit-faces): each quad a bilinear patch with four normal "
         "coordinates (Thiery & Boubekeur 2022), nothing split; split4 (the default otherwise) into triangles "
         "around each face's centre, so no corner is preferred; fan into triangles from each face's first "
         "corner (older binds). gcdeform info --faces lists the faces.")
coords_option = click.option("--coords", type=click.Choice(["green", "mvc"]), default="green", show_default=True,
                             help="Green Coordinates, or mean value coordinates (3D; the affine-invariant baseline).")
# ... and the ones apply and deform share
poses_output_option = click.option(
    "-o", "--output", required=True,
    help="Output mesh; with several cages a pattern with {stem} and/or {index} (format spec allowed), or one "
         "animation file: .glb, or a point cache .pc2 .mdd .usd .usdc .usda.")
frames_option = click.option(
    "--frames", type=click.IntRange(min=2), default=None,
    help="Write N frames evenly spaced along the linear path through the given cages (in order).")
fps_option = click.option(
    "--fps", type=click.FloatRange(min=0, min_open=True), default=None,
    help="The frame rate of an animation output: several cages (or --frames) into one .glb name (a morph "
         "target per frame), an .mdd's times, a USD stage's time codes (a .pc2 counts frames). Default: the "
         "rate of the cage animation given (.mdd .usd .glb), else 24.")
def gate_option(ctx, param, value):
    """--gate checked as the library parses it: a usage error (exit 2) naming the bad part."""
    from ..analysis.gates import parse_gate
    from ..errors import OptionError

    try:
        for g in value:
            parse_gate(g)
    except OptionError as e:
        raise click.BadParameter(str(e)) from None
    return value


def _frame_range(ctx, param, value):
    """--frame-range checked as the library parses it: a usage error (exit 2) when malformed."""
    from ..errors import OptionError
    from ..pipeline._inputs import parse_frame_range

    try:
        parse_frame_range(value)
    except OptionError as e:
        raise click.BadParameter(str(e).replace("frame range ", "")) from None
    return value


frame_range_option = click.option(
    "--frame-range", metavar="A:B[:STEP]", default=None, callback=_frame_range,
    help="Frames A, A+STEP, ... before B of each point cache or animation given as cages (.pc2 .mdd .usd "
         ".usdc .usda, an animated .glb), counted from 0; either end may be left out.")
usd_options = (
    click.option("--up-axis", type=click.Choice(["Y", "Z"], case_sensitive=False), default=None,
                 help="The up axis a USD output states. Default: a USD cage animation's, else Y."),
    click.option("--meters-per-unit", type=click.FloatRange(min=0, min_open=True), default=None,
                 help="The length of one unit in metres, as a USD output states it (0.01: centimetres). "
                      "Default: a USD cage animation's, else 1."),
)


def usd_option(fn):
    """The options of a USD output's stage: --up-axis and --meters-per-unit."""
    for opt in reversed(usd_options):
        fn = opt(fn)
    return fn
float32_positions_option = click.option(
    "--float32", is_flag=True, help="Write float32 positions (smaller files; ~1e-7 relative precision).")
merge_option = click.option("--merge", is_flag=True,
                            help="Merge vertices a loader splits (PLY per-face UVs at seams) back to the file's "
                                 "positions; OBJ UV seams need no merge (UVs are kept per face corner).")
normals_option = click.option(
    "--normals", type=click.Choice(["jacobian", "recompute", "keep", "drop"]), default=None,
    help="What becomes of the mesh's normals: moved by the map (jacobian: cof(J) n, the default when the mesh "
         "has normals; hard edges stay hard), recomputed from the new positions (the default otherwise), "
         "kept unchanged, or dropped.")
