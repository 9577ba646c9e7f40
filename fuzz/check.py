"""What counts as a defect, in process and out of process.

In process (:func:`call`), a reader call on a mutated input must:

* return, or raise :class:`gcdeform.errors.GcdeformError` (any other
  exception is a defect, and so is a GcdeformError raised while handling a
  MemoryError or RecursionError, which the reader's broad ``except`` hid);
* name the input file in its error, when the entry point reads that file;
* emit no Python warning, no logging record at WARNING or above, and
  nothing on ``sys.stdout``/``sys.stderr`` (what would reach a user's
  terminal besides gcdeform's own lines);
* leave the input unchanged, and no file behind in the output folder but
  the declared outputs (none after an error);
* finish within a per-call time limit.

Out of process (:func:`cli`), the real command on the mutated input must end
in exit 0 (every stderr line gcdeform's own) or exit 1/2 with exactly one
stderr line ``gcdeform: ...``; never a traceback, a warning line, another exit
code (70 is an internal error), a timeout, a changed input, or a stray file.

A :class:`Defect` has a signature, its symptom and its place in the code
(the innermost gcdeform frame, and the library frame that raised), so that
one bug found by many inputs counts once.
"""

import contextlib
import fnmatch
import gc
import hashlib
import io
import logging
import os
import pathlib
import re
import signal
import subprocess
import sys
import traceback
import warnings

from gcdeform.errors import GcdeformError

PACKAGE = pathlib.Path(__import__("gcdeform").__file__).resolve().parent
ROOT = PACKAGE.parent


class CallTimeout(BaseException):
    """The per-call time limit ran out (a BaseException, so no ``except Exception`` in a reader hides it)."""


class Defect(Exception):
    """A defect: ``symptom`` (what went wrong), ``where`` (its place in the code), ``detail`` (the text)."""

    def __init__(self, symptom, where, detail=""):
        self.symptom, self.where, self.detail = symptom, where, detail
        super().__init__(f"{self.signature}\n{detail}")

    @property
    def signature(self):
        return f"{self.symptom} @ {self.where}"


_KINDS = {}


def raise_distinct(defect):
    """Raise ``defect`` as a subclass of its own per signature: Hypothesis tells failures apart by
    exception type and place, and all defects are raised at this one place."""
    cls = _KINDS.setdefault(defect.signature, type("Defect_" + str(len(_KINDS)), (Defect,), {}))
    err = cls.__new__(cls)
    err.__dict__.update(defect.__dict__)
    err.args = defect.args
    raise err


def _short(filename):
    p = pathlib.Path(filename)
    try:
        return str(p.resolve().relative_to(ROOT))
    except ValueError:
        parts = p.parts
        return "/".join(parts[parts.index("site-packages") + 1:]) if "site-packages" in parts else p.name


def _machinery(filename):
    """The fuzzer's own frames, and those of the warning and logging machinery that report a defect."""
    return _short(filename).startswith("fuzz/") or filename.endswith("/warnings.py") or "/logging/" in filename


def where_in_stack(frames):
    """Where a defect shows: ``gcdeform/x.py:N (func)``, the innermost gcdeform frame (the code to fix),
    or ``lib/y.py:M`` when no gcdeform frame is on the stack. One bug reached by several paths into a
    library (numpy's lines differ by dtype) is so one signature."""
    frames = [f for f in frames if not _machinery(f.filename)]
    ours = [f for f in frames if str(PACKAGE) in str(pathlib.Path(f.filename).resolve())]
    if ours:
        return f"{_short(ours[-1].filename)}:{ours[-1].lineno} ({ours[-1].name})"
    return f"{_short(frames[-1].filename)}:{frames[-1].lineno}" if frames else "?"


def fingerprint(path):
    """sha256 over the names and bytes of a file, or of every file under a folder."""
    h = hashlib.sha256()
    p = pathlib.Path(path)
    files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
    for q in files:
        h.update(str(q.relative_to(p) if p.is_dir() else q.name).encode() + b"\0")
        h.update(q.read_bytes() if q.exists() else b"(missing)")
    return h.hexdigest()


def stray_files(folder, allowed):
    """Names in ``folder`` that match none of the glob patterns ``allowed``."""
    return sorted(n for n in os.listdir(folder) if not any(fnmatch.fnmatch(n, a) for a in allowed))


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.records = []

    def emit(self, record):
        self.records.append((record, traceback.extract_stack()[:-1]))


@contextlib.contextmanager
def _time_limit(seconds):
    def alarm(signum, frame):
        raise CallTimeout

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _hidden(exc):
    """A MemoryError or RecursionError in the context chain of ``exc`` (one a broad except turned into
    a GcdeformError)."""
    seen = set()
    e = exc.__context__
    while e is not None and id(e) not in seen:
        if isinstance(e, (MemoryError, RecursionError)):
            return e
        seen.add(id(e))
        e = e.__context__
    return None


def call(fn, path, *, timeout=10.0, names=None, out=None, outputs=(), collect=False):
    """Run ``fn()`` (a reader call on the input ``path``) and return its defects (empty: it behaved).

    names   : the text the error must contain (the input's file name), or None
    out     : the output folder the call writes into (checked, then emptied), or None
    outputs : glob patterns of the names allowed in ``out`` after a success
    collect : run the garbage collector before and after the call, so that what it leaves behind and
              reports when collected (zarr's asyncio tasks, "Task exception was never retrieved") is
              seen with it; 20-120 ms a call, hence only for the targets that need it
    """
    found = []
    before = fingerprint(path)
    if collect:
        gc.collect()  # the previous call's leftovers are its own (found there)
    rec, seen = _Records(), []
    root = logging.getLogger()
    root.addHandler(rec)
    old_level, root.level = root.level, min(root.level, logging.WARNING)
    err, outp = io.StringIO(), io.StringIO()
    ok = False
    try:
        with warnings.catch_warnings(), contextlib.redirect_stderr(err), contextlib.redirect_stdout(outp):
            warnings.simplefilter("always")
            warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: seen.append(
                (category, str(message), filename, lineno, traceback.extract_stack()[:-1]))
            try:
                with _time_limit(timeout):
                    fn()
                ok = True
            except GcdeformError as e:
                hidden = _hidden(e)
                if hidden is not None:
                    found.append(Defect(f"{type(hidden).__name__} hidden in {type(e).__name__}",
                                        where_in_stack(traceback.extract_tb(hidden.__traceback__)), str(e)))
                text = str(e)
                if "\n" in text.strip():
                    found.append(Defect("multi-line error", where_in_stack(traceback.extract_tb(e.__traceback__)),
                                        text))
                if names and names not in text:
                    found.append(Defect(f"{type(e).__name__} does not name the file",
                                        where_in_stack(traceback.extract_tb(e.__traceback__)), text))
            except CallTimeout as e:
                found.append(Defect(f"timeout ({timeout:g} s)", where_in_stack(traceback.extract_tb(e.__traceback__))))
            except Exception as e:  # MemoryError included: a huge allocation under the fuzzer's RLIMIT_AS
                found.append(Defect(type(e).__name__, where_in_stack(traceback.extract_tb(e.__traceback__)),
                                    "".join(traceback.format_exception(e))[-3000:]))
            if collect:
                gc.collect()  # what the call left behind logs now (zarr's unretrieved asyncio tasks)
    finally:
        root.removeHandler(rec)
        root.level = old_level
    for category, message, filename, lineno, stack in seen:
        stack = [f for f in stack if not _machinery(f.filename)]
        found.append(Defect(f"{category.__name__}", where_in_stack(stack),
                            f"{_short(filename)}:{lineno}: {message}\n" + "".join(traceback.format_list(stack[-5:]))))
    for record, stack in rec.records:
        found.append(Defect(f"log {record.levelname} from {record.name}", where_in_stack(stack),
                            record.getMessage()[:2000]))
    for stream, text in (("stderr", err.getvalue()), ("stdout", outp.getvalue())):
        if text.strip():
            found.append(Defect(f"writes to {stream}", "?", text[:2000]))
    if fingerprint(path) != before:
        found.append(Defect("input changed", "?"))
    if out is not None:
        stray = stray_files(out, outputs if ok else ())
        if stray:
            found.append(Defect("files left behind" + ("" if ok else " after an error"), "?", " ".join(stray)))
        for n in os.listdir(out):
            _remove(os.path.join(out, n))
    return found


def _remove(p):
    import shutil

    if os.path.isdir(p) and not os.path.islink(p):
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            os.remove(p)


# gcdeform's own stderr lines: its messages, and the result lines of bind, apply, deform and report
OWN_LINES = ("gcdeform: ", "wrote ", "bound ", "deformed ", "heatmap of ")
_WARNING_LINE = re.compile(r"^(\S+?):(\d+): (\w*Warning): ")
_FILE_LINE = re.compile(r'^\s*File "([^"]+)", line (\d+), in (\S+)')


def _normal(text):
    return re.sub(r"\d+", "#", text)[:90]


def cli(argv, path, out, outputs, *, timeout=120.0, memory=None):
    """Run ``python -m gcdeform ARGV`` (the mutated input is ``path``, outputs go to ``out``); its defects.

    The child inherits this process's RLIMIT_AS (:func:`fuzz.run` sets one); ``memory`` sets another.
    """
    before = fingerprint(path)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               GCDEFORM_DEBUG="", COLUMNS="200")

    def limit():
        if memory:
            import resource

            resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    found = []
    try:
        r = subprocess.run([sys.executable, "-m", "gcdeform", *map(str, argv)], capture_output=True, text=True,
                           errors="replace", timeout=timeout, cwd=out, env=env, preexec_fn=limit)
    except subprocess.TimeoutExpired:
        found.append(Defect(f"cli {argv[0]}: timeout ({timeout:g} s)", "?"))
        r = None
    if r is not None:
        lines = r.stderr.strip().splitlines()
        foreign = [ln for ln in lines if not ln.startswith(OWN_LINES)]
        if "Traceback (most recent call last)" in r.stderr:
            frames = [m.groups() for m in map(_FILE_LINE.match, lines) if m]
            ours = [f for f in frames if str(PACKAGE) in f[0]]
            at = f"{_short(ours[-1][0])}:{ours[-1][1]} ({ours[-1][2]})" if ours else \
                f"{_short(frames[-1][0])}:{frames[-1][1]}" if frames else "?"
            last = next((ln for ln in reversed(lines) if ln and not ln.startswith(" ")), "?")
            found.append(Defect(f"cli {argv[0]}: traceback {last.split(':')[0]}", at, r.stderr[-3000:]))
        elif any(_WARNING_LINE.match(ln) for ln in foreign):
            m = next(m for m in map(_WARNING_LINE.match, foreign) if m)
            found.append(Defect(f"cli {argv[0]}: {m.group(3)} line", f"{_short(m.group(1))}:{m.group(2)}",
                                r.stderr[-3000:]))
        elif foreign:
            found.append(Defect(f"cli {argv[0]}: foreign stderr line {_normal(foreign[0])!r}", "?",
                                r.stderr[-3000:]))
        if r.returncode in (1, 2):
            findings_only = r.returncode == 1 and not lines and r.stdout.strip()  # check: the cage's findings
            if not findings_only and (len(lines) != 1 or not lines[0].startswith("gcdeform: ")):
                many = "no stderr line" if not lines else "several stderr lines" if len(lines) > 1 else "a foreign line"
                found.append(Defect(f"cli {argv[0]}: exit {r.returncode} with {many}", "?", r.stderr[-3000:]))
        elif r.returncode == 70:
            msg = lines[-1] if lines else ""
            found.append(Defect(f"cli {argv[0]}: internal error", _normal(msg.split("(run with")[0]), r.stderr))
        elif r.returncode != 0:
            found.append(Defect(f"cli {argv[0]}: exit {r.returncode}", "?", r.stderr[-3000:]))
        ok = r.returncode == 0
        stray = stray_files(out, outputs if ok else ())
        if stray:
            found.append(Defect(f"cli {argv[0]}: files left behind" + ("" if ok else " after an error"), "?",
                                " ".join(stray)))
    if fingerprint(path) != before:
        found.append(Defect(f"cli {argv[0]}: input changed", "?"))
    for n in os.listdir(out):
        _remove(os.path.join(out, n))
    return found
