"""ROT64 in numba: the row checksum kernels, and the pieces the apply kernel inlines.

The definition and the dispatch are in :mod:`gcdeform.bindfile.checksums`;
:func:`word_term` and :func:`row_value` are its two steps, inlined by
:func:`gcdeform.kernels.apply.apply_run` into the product's loop.
"""

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from .jit import KERNEL, run_workers, worker_count

#: 2^64 / golden ratio: odd, so (i + 1) G runs through distinct keys
GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1, _M2 = np.uint64(0xFF51AFD7ED558CCD), np.uint64(0xC4CEB9FE1A85EC53)
_S33, _S58, _S63 = np.uint64(33), np.uint64(58), np.uint64(63)


@intrinsic
def float_bits(typingctx, x):
    """The IEEE-754 bits of a float64 (float32) as a uint64 (uint32): a register move, no load."""
    if not isinstance(x, types.Float):
        return None
    out = types.uint64 if x.bitwidth == 64 else types.uint32

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(out.bitwidth))
    return out(x), codegen


@numba.njit(inline="always", **KERNEL)
def word_term(u, key):
    """``rotl(u xor key, key >> 58)`` for uint64 ``u`` and ``key``: one word's term of a row's sum."""
    t = u ^ key
    s = key >> _S58
    return (t << s) | (t >> ((np.uint64(64) - s) & _S63))


@numba.njit(inline="always", **KERNEL)
def row_value(h, row):
    """``fmix64(h + (row + 1) G)``: a row's sum ``h`` bound to its index ``row`` (uint64) and mixed."""
    x = h + (row + np.uint64(1)) * GOLDEN
    x ^= x >> _S33
    x *= _M1
    x ^= x >> _S33
    x *= _M2
    return x ^ (x >> _S33)


@numba.njit(inline="always", **KERNEL)
def _row_checksum(u, r, row0):
    h = np.uint64(0)
    key = np.uint64(0)
    for i in range(u.shape[1]):
        key += GOLDEN
        h += word_term(np.uint64(u[r, i]), key)
    return row_value(h, np.uint64(row0 + r))


@numba.njit(**KERNEL)
def _row_checksums(worker, nworkers, u, row0, out):
    n = u.shape[0]
    for r in range(worker * n // nworkers, (worker + 1) * n // nworkers):
        out[r] = _row_checksum(u, r, row0)


def row_checksums_kernel(a, row0, out, parallel=True):
    """Fill ``out`` (n,) uint64 with ``row_r`` of each row of ``a`` (n, c) float64 or float32 (C-contiguous),
    rows numbered from ``row0``; ``parallel=False``: in the calling thread, without the GIL."""
    workers = max(1, min(len(a) // 1024, worker_count())) if parallel else 1  # 1024 rows a worker at least
    run_workers(_row_checksums, workers, a.view(np.uint64 if a.dtype == np.float64 else np.uint32), int(row0), out)
