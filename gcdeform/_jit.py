"""Numba settings shared by every kernel module (import it before launching a kernel).

pymeshlab ships an old libtbb that numba would pick (and warn about) as its
threading layer; prefer OpenMP, then numba's own workqueue. A user's
NUMBA_THREADING_LAYER(_PRIORITY) still wins. JIT caches use numba's own
locators: next to the module when writable, else the user-wide cache directory,
so a read-only install works too.
"""

import os

import numba

if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
