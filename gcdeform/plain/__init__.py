"""The kernels in plain numpy: the path of small jobs, and the readable reference of the compiled ones.

A job whose arithmetic costs less than compiling its kernel (the arm fixture:
2,089 points x 112 faces, 234k point-face pairs) runs these instead of the
numba kernels of :mod:`gcdeform.kernels`: nothing is compiled, and numba is not
imported. They are written from the
closed forms of the spec (each stage one array expression over points x cage
elements) rather than from the kernels' optimised forms, so that the tests compare two independent computations of
the same integrals (to an error bound, ``tests/bounds.py``).

:data:`gcdeform.constants.PLAIN_MAX_PAIRS` is where the compiled kernels take
over (measured in ``bench/``); :func:`small` makes the choice, :func:`compiled_only`
turns it off, :func:`thread_count` is the kernels' thread count for code that
need not load them.
"""

import contextlib
import os
import sys

_forced = None  # set by compiled_only() (False) and plain_only() (True): every job's path, whatever its size


def small(work, limit):
    """Whether a job of ``work`` units (pairs, words, faces) runs in plain numpy: at most ``limit`` of them,
    unless :func:`compiled_only` or :func:`plain_only` is in force."""
    return work <= limit if _forced is None else _forced


def row_function(module, name, plain, points, cells, chunk_size):
    """``(function, chunk_size)``: the row function ``name`` of ``gcdeform.plain.<module>`` or of its compiled
    twin ``gcdeform.kernels.<module>`` (the same signature), for a job of ``points`` points against
    ``cells`` cage faces or edges; ``plain`` None: by :func:`small` of their pairs against
    :data:`~gcdeform.constants.PLAIN_MAX_PAIRS`. A plain function's chunks are capped by its module's
    ``rows_per_chunk`` (numpy's planes stay in cache). The kernel module is imported only when chosen."""
    import importlib

    from ..constants import PLAIN_MAX_PAIRS

    if plain is None:
        plain = small(points * cells, PLAIN_MAX_PAIRS)
    mod = importlib.import_module(f"{__package__.rpartition('.')[0]}.{'plain' if plain else 'kernels'}.{module}")
    return getattr(mod, name), (min(chunk_size, mod.rows_per_chunk(cells)) if plain else chunk_size)


def thread_count():
    """The threads the kernels run on, without importing numba: numba's own count once it is loaded
    (``numba.set_num_threads`` may have lowered it), else what it starts with (``NUMBA_NUM_THREADS``, else
    the CPUs this process may run on)."""
    if "numba" in sys.modules:
        return sys.modules["numba"].get_num_threads()
    try:
        return max(1, int(os.environ["NUMBA_NUM_THREADS"]))
    except (KeyError, ValueError):
        return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


@contextlib.contextmanager
def _forcing(value):
    global _forced
    before, _forced = _forced, value
    try:
        yield
    finally:
        _forced = before


def compiled_only():
    """Within it, every job takes the compiled kernels, whatever its size: what ``gcdeform warmup`` compiles
    for the big jobs, and how the tests run the compiled path of a small problem."""
    return _forcing(False)


def plain_only():
    """Within it, every job that has a plain-numpy path takes it, whatever its size (the tests' other path)."""
    return _forcing(True)
