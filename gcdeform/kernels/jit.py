"""Numba settings shared by every kernel: compile options, threading layer, worker count, worker pool.

Import this module before launching a kernel. The kernels are compiled without
parfors: :func:`run_workers` runs their workers on a thread pool, as many as
numba's thread count (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``).

- pymeshlab ships an old libtbb that numba would pick (and warn about) as its
  threading layer; prefer OpenMP, then numba's own workqueue. A user's
  NUMBA_THREADING_LAYER(_PRIORITY) still wins.
- JIT caches: next to the modules when their ``__pycache__`` is writable, else
  numba's user-wide cache directory, else a private per-user temporary one,
  else none (kernels compile on every run). A read-only install with no
  writable HOME (a system-wide install in a CI image or a container) works, and
  :func:`cache_note` says once where the cache went. A user's NUMBA_CACHE_DIR
  still wins. This runs at import, before any kernel module is imported: numba
  picks a function's cache locator when its ``@njit(cache=True)`` is applied.
"""

import os
import stat
import tempfile
import threading

import numba
import numba.core.event

from . import notice

if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

#: Every kernel: cached on disk, and numpy's error model, so that a division by
#: zero in one lane gives inf/NaN in that lane (masked later) instead of raising
#: inside a worker thread and abandoning its whole block. The GIL released, so
#: that another thread (a bind's chunk writer) runs beside a kernel.
KERNEL = dict(cache=True, error_model="numpy", nogil=True)

#: The same, with fused multiply-adds where LLVM finds them: the Green kernels'
#: accuracy (1e-15 against quadrature) is measured with them.
KERNEL_FMA = dict(KERNEL, fastmath={"contract"})


def _writable_dir(path):
    """Whether ``path`` is (or can be made) a directory this process can create files in.

    The same test as numba's locators (create, then write a temporary file), so
    that the answer matches the locator numba will pick.
    """
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def _private_temp_dir():
    """``<tmp>/gcdeform-numba-<uid>``, created 0700; None if unusable.

    A shared temporary directory is writable by all: refuse a path that is a
    symlink, not a directory, owned by another user or writable by others, so
    that nobody else can plant compiled code that this user then loads.
    """
    path = os.path.join(tempfile.gettempdir(), f"gcdeform-numba-{os.getuid()}")
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError:
        return None
    try:
        st = os.lstat(path)
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o022:
        return None
    return path if _writable_dir(path) else None


def _choose_cache():
    """Where numba caches the kernels: ``(caching, note)``, and numba's config set to match.

    ``note`` is None when the cache is where numba would put it by itself (or
    where the user's NUMBA_CACHE_DIR says), else one line saying where it is.
    """
    if numba.config.CACHE_DIR and _writable_dir(numba.config.CACHE_DIR):
        return True, None  # the user's NUMBA_CACHE_DIR: numba's first choice
    if _writable_dir(os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__")):
        return True, None  # numba's in-tree locator
    from numba.misc.appdirs import AppDirs

    if _writable_dir(AppDirs(appname="numba", appauthor=False).user_cache_dir):
        return True, None  # numba's user-wide locator
    temp = _private_temp_dir()
    if temp is not None:
        numba.config.CACHE_DIR = temp
        return True, (f"the install and HOME are read-only: compiled kernels are cached in {temp} "
                      "(set NUMBA_CACHE_DIR to keep them elsewhere)")
    # cache=True cannot be undone once a kernel is decorated: turn it off before any is
    for options in (KERNEL, KERNEL_FMA):
        options["cache"] = False
    return False, ("no writable cache directory for compiled kernels: they compile on every run "
                   "(set NUMBA_CACHE_DIR to a writable directory to cache them)")


#: Whether the kernels are cached on disk at all, and the one line that says where if unusual.
CACHING, _NOTE = _choose_cache()


def cache_note():
    """The line saying where the kernel cache went when it is not the usual place, once per process; else None."""
    global _NOTE
    note, _NOTE = _NOTE, None
    return note


def worker_count():
    """Parallel tasks per kernel call: one per numba thread.

    Each task takes a contiguous run of point blocks and allocates its scratch
    once; contiguous runs keep two threads from faulting in the same fresh page
    of a large output.
    """
    return numba.get_num_threads()


_pool = {"threads": 0, "pool": None, "lock": threading.Lock()}  # run_workers' threads, made on first use


def _forget_pool():
    """In a forked child: the parent's pool threads do not exist there; the next call makes new ones."""
    _pool.update(threads=0, pool=None, lock=threading.Lock())


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def run_workers(kernel, workers, *args):
    """``kernel(worker, workers, *args)`` for each ``worker`` in ``range(workers)``, in parallel: a kernel
    compiled without ``parallel=True``, on threads of a pool (the kernels release the GIL), the calling
    thread taking the last worker.

    numba's parfors (``prange``) double a kernel's compile time; a worker loop in Python costs little
    per call (figures: bench/NOTES.md). Each worker takes its own
    contiguous run of blocks, as ``prange`` over workers did. The first exception is raised once all
    workers are done, so no worker still writes into the caller's arrays.
    """
    if workers <= 1:
        kernel(0, 1, *args)
        return
    from concurrent.futures import ThreadPoolExecutor, wait

    threads = workers - 1
    with _pool["lock"]:  # callers in several threads (a bind's readers) share one pool; a larger one replaces it
        if _pool["threads"] < threads:
            _pool.update(threads=threads, pool=ThreadPoolExecutor(threads, thread_name_prefix="gcdeform-kernel"))
        futures = [_pool["pool"].submit(kernel, w, workers, *args) for w in range(threads)]
    error = None
    try:
        kernel(threads, workers, *args)
    except BaseException as e:  # noqa: BLE001 (re-raised below, once the other workers are done)
        error = e
    while True:  # every worker done before anything returns or raises, a Ctrl-C while waiting included
        try:
            wait(futures)
            break
        except BaseException as e:  # noqa: BLE001
            error = error or e
    for f in futures:
        error = error or f.exception()
    if error is not None:
        raise error


class _FirstCompile(numba.core.event.Listener):
    """numba's ``numba:compile`` event, which starts on a cache miss only (a load from the cache is no
    compile): the first compile of a gcdeform kernel calls what :mod:`.notice` holds armed."""

    def on_start(self, event):
        func = getattr(event.data.get("dispatcher"), "py_func", None)
        if getattr(func, "__module__", "").startswith("gcdeform."):  # not someone else's numba code
            notice.fire()

    def on_end(self, event):
        pass


numba.core.event.register("numba:compile", _FirstCompile())  # once per process; inert until armed


def is_cold(*names):
    """Whether a kernel named here has no compiled version in its cache yet: for kernels that run in
    other processes (a cluster's workers), whose compiles :mod:`.notice` does not see.

    A name is ``"module"`` (every kernel of ``gcdeform.kernels.module``) or
    ``"module.function"``. Then its first call compiles (seconds, once per
    install); a front end can say so. Inlined stage functions compile inside
    their callers and are not checked. If numba's cache internals differ from
    what this reads, the answer is False: better say nothing than something wrong.
    With no cache at all, every run compiles: True.
    """
    import importlib

    if not CACHING:
        return bool(names)

    from numba.core.registry import CPUDispatcher

    for name in names:
        module, _, function = name.partition(".")
        mod = importlib.import_module(f"{__package__}.{module}")
        for key, obj in vars(mod).items():
            if function and key != function:
                continue
            if not isinstance(obj, CPUDispatcher) or obj.targetoptions.get("inline", "never") != "never":
                continue
            try:
                if not obj._cache._cache_file._load_index():
                    return True
            except Exception:
                return False
    return False
