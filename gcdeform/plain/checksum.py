"""ROT64 row checksums in plain numpy: :func:`gcdeform.bindfile.checksums.row_checksums` without a compiler.

The definition (:mod:`gcdeform.bindfile.checksums`), all arithmetic modulo 2^64 in
numpy's uint64 (which wraps), on whole arrays::

    k_i   = (i + 1) G
    h_r   = sum_i rotl(u_{r,i} xor k_i, k_i >> 58)
    row_r = fmix64(h_r + (r + 1) G)

Integer arithmetic is exact, so the values are the kernel's bit for bit, on
every CPU and in any order of the sum.
"""

import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1, _M2 = np.uint64(0xFF51AFD7ED558CCD), np.uint64(0xC4CEB9FE1A85EC53)
_S33, _S58, _S63, _S64 = np.uint64(33), np.uint64(58), np.uint64(63), np.uint64(64)


def word_terms(u):
    """``rotl(u_{r,i} xor k_i, k_i >> 58)`` of (n, c) uint64 words, (n, c) uint64."""
    key = np.arange(1, u.shape[1] + 1, dtype=np.uint64) * GOLDEN
    t = u ^ key
    s = key >> _S58
    return (t << s) | (t >> ((_S64 - s) & _S63))


def row_values(h, rows):
    """``fmix64(h + (r + 1) G)`` of the rows' sums ``h`` (n,) uint64, ``rows`` (n,) their indices."""
    x = h + (rows.astype(np.uint64) + np.uint64(1)) * GOLDEN
    x ^= x >> _S33
    x *= _M1
    x ^= x >> _S33
    x *= _M2
    return x ^ (x >> _S33)


def row_checksums(a, row0=0):
    """``row_r`` (n,) uint64 of each row of ``a`` (n, c) float64 or float32, rows numbered from ``row0``."""
    a = np.ascontiguousarray(a)
    u = a.view(np.uint64 if a.dtype == np.float64 else np.uint32).astype(np.uint64, copy=False)
    with np.errstate(over="ignore"):
        h = word_terms(u).sum(axis=1, dtype=np.uint64)
        return row_values(h, np.arange(row0, row0 + len(a), dtype=np.uint64))
