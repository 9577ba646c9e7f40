"""ROT64: the 64-bit checksum of coordinate rows that the apply kernel computes as it multiplies them.

A bind file's CRC-32Cs cost a second pass over the coordinates, ~25% of an
apply from a warm .npz here (the product itself reads them once, at memory
speed). This checksum is built from vector integer operations that ride along
in the product's loop (:func:`gcdeform.kernels.apply.apply_run`), for ~3%.

For an array a (n, c) of float64 (float32), u_{r,i} the bits of a[r, i] as an
unsigned 64-bit (zero-extended 32-bit) integer, G = 0x9E3779B97F4A7C15 (2^64
over the golden ratio) and all arithmetic modulo 2^64::

    k_i   = (i + 1) G                                  a key per column
    h_r   = sum_i rotl(u_{r,i} xor k_i, k_i >> 58)     the row's sum (vectorizes: any order)
    row_r = fmix64(h_r + (r + 1) G)                    r the row's index in the whole array
    H_c   = sum of row_r over the rows of chunk c      what a bind file stores per chunk

fmix64 is MurmurHash3's finalizer (a bijection that mixes every input bit
into every output bit). Properties: any change to one word changes h_r (the
term is a bijection of u), so every single-word error, every bit flip
included, is caught; words moved within a row meet other keys and rotations;
rows swapped or moved meet other row indices, and rows' values are mixed
before they are summed, so errors in different rows do not cancel but by
chance (2^-64). Two errors in one row cancel only if their terms' changes are
opposite: two one-bit flips landing on the same bit after rotation (about
1 in 128 pairs). It is a checksum against corruption, not a cryptographic
hash: the file's CRC-32Cs stay, for every other reader.

:func:`row_checksums` is the reference computation (used by the writers);
the apply kernel inlines :func:`word_term` and :func:`row_value`.
"""

import numba
import numpy as np
from llvmlite import ir
from numba import prange, types
from numba.extending import intrinsic

from ..constants import PLAIN_MAX_WORDS
from ..plain import small
from .jit import KERNEL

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


@numba.njit(parallel=True, **KERNEL)
def _row_checksums_parallel(u, row0, out):
    for r in prange(u.shape[0]):
        out[r] = _row_checksum(u, r, row0)


@numba.njit(**KERNEL)
def _row_checksums_serial(u, row0, out):
    for r in range(u.shape[0]):
        out[r] = _row_checksum(u, r, row0)


def row_checksums(a, row0=0, *, parallel=True, plain=None, whole=None):
    """``row_r`` (n,) uint64 of each row of ``a`` (n, c) float64 or float32, ``row0`` the index of its first.

    ``parallel=False``: in the calling thread, without the GIL (for a reader that
    may run in several threads). ``plain``: by :mod:`gcdeform.plain.checksum`
    (numpy, nothing compiled; the same bits); None: when the whole array the rows
    belong to (``whole`` words, default ``a``'s) has at most
    :data:`~gcdeform.constants.PLAIN_MAX_WORDS`, whose checksums numpy computes in
    less time than the kernel takes to compile (a chunk of a big file: the kernel).

    >>> a = np.arange(6.0).reshape(3, 2)
    >>> bool((row_checksums(a[1:], 1) == row_checksums(a)[1:]).all())
    True
    """
    a = np.ascontiguousarray(a)
    if a.dtype not in (np.float64, np.float32) or a.ndim != 2:
        raise ValueError(f"row checksums take a 2-d float64 or float32 array, not {a.dtype} {a.shape}")
    if plain or (plain is None and small(a.size if whole is None else whole, PLAIN_MAX_WORDS)):
        from ..plain.checksum import row_checksums as plain_row_checksums

        return plain_row_checksums(a, row0)
    out = np.empty(len(a), np.uint64)
    kernel = _row_checksums_parallel if parallel else _row_checksums_serial
    kernel(a.view(np.uint64 if a.dtype == np.float64 else np.uint32), int(row0), out)
    return out


def chunk_rot64(a, rows):
    """``H_c`` (chunks,) uint64 of each run of ``rows`` rows of ``a`` (n, c) float64 or float32: what a
    bind file stores (``phi_rot64``, ``psi_rot64``).

    >>> a = np.random.default_rng(0).random((5, 3))
    >>> c = chunk_rot64(a, 2)
    >>> c.shape, bool(c[2] == row_checksums(a)[4])
    ((3,), True)
    """
    return chunk_sums(row_checksums(a), 0, rows)


def chunk_sums(values, start, rows):
    """Sums modulo 2^64 of (n,) uint64 ``values`` of rows ``start``.. over each chunk of ``rows`` they
    touch (chunk boundaries at multiples of ``rows``): (chunks,) uint64.

    >>> chunk_sums(np.array([1, 2, 3], np.uint64), 1, 2).tolist()
    [1, 5]
    """
    n = len(values)
    if not n:
        return np.zeros(0, np.uint64)
    cuts = np.arange(-(start % rows), n, rows)
    cuts[0] = 0
    return np.add.reduceat(values, cuts)
