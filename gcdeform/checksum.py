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

:func:`row_checksums` computes it for the writers and readers: in numpy for
small arrays (:mod:`gcdeform.plain.checksum`, nothing compiled), else by
:mod:`gcdeform.kernels.checksum`; the apply kernel inlines the same two steps
(:func:`gcdeform.kernels.checksum.word_term`, :func:`~gcdeform.kernels.checksum.row_value`).
"""

import numpy as np

from .constants import PLAIN_MAX_WORDS
from .plain import small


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
        from .plain.checksum import row_checksums as plain_row_checksums

        return plain_row_checksums(a, row0)
    from .kernels.checksum import row_checksums_kernel

    out = np.empty(len(a), np.uint64)
    row_checksums_kernel(a, row0, out, parallel)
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
