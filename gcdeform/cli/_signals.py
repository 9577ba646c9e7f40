"""Signals: SIGINT ends a command with exit 130, SIGTERM with 143 (128 + the signal), nothing written.

:func:`install` runs first thing when :mod:`gcdeform.cli` is imported, before
click or numpy, so that a signal is never met by the default action (which
would end the process as "killed by signal 15" and skip the clean-up). While
the CLI is still being imported the handler prints the line and exits at once
(nothing was written yet); once a command runs it raises :class:`Interrupted`
(a :class:`KeyboardInterrupt`) once: the temporaries of the unfinished outputs
are removed as it unwinds, and a second signal meanwhile is only noted, so that
nothing cuts the clean-up short.

A command is finished once its outputs are committed (renamed into place
together, see :mod:`gcdeform.io.atomic`) or, for one without outputs, once its
body has returned: a signal that lands after that is noted and the command
exits with its own code. So 130/143 always means: no output of the command was
written, existing files are as they were.
"""

import contextlib
import signal
import sys

#: Exit code of a command interrupted by SIGINT (Ctrl-C), and by SIGTERM.
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM

_state = {"received": None, "phase": "starting"}  # -> "running" (a command) -> "finished"


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived while a command was running."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _handler(signum, frame):
    phase, first = _state["phase"], _state["received"] is None
    if phase == "finished" and first:
        _state["received"] = signum  # noted: the outputs are in place, the exit code stays the command's
        return
    if not first and phase != "finished":
        return  # noted once: the clean-up under way is not cut short
    _state["received"] = signum
    if phase == "starting":  # still importing: nothing to clean up, and no handler of a command's to unwind to
        print(message(), file=sys.stderr, flush=True)
        raise SystemExit(exit_code())
    _quiet_unraisable()
    raise Interrupted(signum)  # (a second signal after the end, too: an in-process caller can still be stopped)


def _quiet_unraisable():
    """Hold back the 'Exception ignored in ...' reports of objects the interrupt cut off half-built (an
    llvmlite buffer in a kernel's compile: its ``__del__`` fails as it is collected): the command's one
    line is all it prints. ``--debug`` shows them."""
    import os

    if os.environ.get("GCDEFORM_DEBUG", "") in ("", "0") and "hook" not in _state:
        _state["hook"] = sys.unraisablehook  # put back when the next command begins
        sys.unraisablehook = lambda unraisable: None


def install():
    """Handle SIGINT and SIGTERM (a signal ignored by the parent, as ``nohup`` does, stays ignored)."""
    if not _state.get("at_exit"):
        # The interpreter's shutdown puts back the default action of every signal it handles (which would end
        # the process as "killed by signal 15"), but leaves an ignored one ignored: ignore them at exit.
        import atexit

        atexit.register(_ignore)
        _state["at_exit"] = True
    for s in (signal.SIGINT, signal.SIGTERM):
        try:
            if signal.getsignal(s) is not signal.SIG_IGN:
                signal.signal(s, _handler)
        except ValueError:  # not the main thread: the program that imported us handles signals
            return


def start():
    """The command line runs (its entry point is called): a signal now unwinds to it."""
    if _state["phase"] == "starting":
        _state["phase"] = "running"


def begin():
    """A command starts (in-process callers may run several): no signal seen, not finished."""
    _state.update(received=None, phase="running")
    if "hook" in _state:  # an earlier command's interrupt held the reports back: the caller's hook again
        sys.unraisablehook = _state.pop("hook")
    install()


def check():
    """Raise :class:`Interrupted` if a signal arrived while the command ran and yet it goes on: a library
    caught the interrupt (a compile in progress, a class being built). Called before the outputs are committed,
    so that a signal always means nothing was written."""
    if _state["phase"] == "running" and _state["received"] is not None:
        raise Interrupted(_state["received"])


def interrupted(exc):
    """Whether an exception was caused by the interrupt (Python wraps it in a RuntimeError when it lands
    in a class's creation, say)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def finish():
    """The command's work is done (its outputs committed) or its exit code decided (an error): a signal from
    now on changes nothing."""
    _state["phase"] = "finished"
    _state["received"] = None


def _ignore():
    for s in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):
            signal.signal(s, signal.SIG_IGN)


def exit_code():
    """128 + the signal that interrupted the command (SIGINT if none was seen, e.g. click's Abort)."""
    return 128 + (_state["received"] or signal.SIGINT)


def exit_interrupted():
    """Print the one line of an interrupted command and exit with its signal's code."""
    code, line = exit_code(), message()
    finish()
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
    sys.exit(code)


def message():
    """The one line an interrupted command prints."""
    return f"gcdeform: interrupted ({signal.Signals(_state['received'] or signal.SIGINT).name}); no output was written"


install()
