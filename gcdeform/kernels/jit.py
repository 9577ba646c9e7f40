"""Numba settings shared by every kernel: compile options, threading layer, worker count.

Import this module before launching a kernel.

- pymeshlab ships an old libtbb that numba would pick (and warn about) as its
  threading layer; prefer OpenMP, then numba's own workqueue. A user's
  NUMBA_THREADING_LAYER(_PRIORITY) still wins.
- JIT caches use numba's own locators: next to the module when writable, else
  the user-wide cache directory, so a read-only install works too.
"""

import os

import numba

if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

#: Every kernel: cached on disk, and numpy's error model, so that a division by
#: zero in one lane gives inf/NaN in that lane (masked later) instead of raising
#: inside a worker thread and abandoning its whole block.
KERNEL = dict(cache=True, error_model="numpy")

#: The same, with fused multiply-adds where LLVM finds them: the Green kernels'
#: accuracy (1e-15 against quadrature) is measured with them.
KERNEL_FMA = dict(KERNEL, fastmath={"contract"})


def worker_count():
    """Parallel tasks per kernel call: one per numba thread.

    Each task takes a contiguous run of point blocks and allocates its scratch
    once; contiguous runs keep two threads from faulting in the same fresh page
    of a large output.
    """
    return numba.get_num_threads()


def is_cold(*names):
    """Whether a kernel named here has no compiled version in its cache yet.

    A name is ``"module"`` (every kernel of ``gcdeform.kernels.module``) or
    ``"module.function"``. Then its first call compiles (seconds, once per
    install); a front end can say so. Inlined stage functions compile inside
    their callers and are not checked. If numba's cache internals differ from
    what this reads, the answer is False: better say nothing than something wrong.
    """
    import importlib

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
