"""The row kernel of :func:`gcdeform.deformation.apply_rows` for few output columns.

``out[r, k] = sum_i phi[r, i] bt[k, i] + sum_j psi[r, j] bt[k, V + j] + shift[k]``:
each thread takes a contiguous run of rows, four rows at a time (one from each
quarter of the run) against three
columns of the pose matrix at a time (twelve accumulators), so a row is read
from memory once and each load of B serves four rows. Three columns because
one pose in 3D has exactly three (no padding column to read) and because
three rows of B (46 KB in float64) leave room in L1 for the four rows being
read; four rows because B, not the coordinates, is what the inner loop loads
most (other shapes, 2 x 4 or 4 x 4 or one row, are slower). The twelve vector
accumulators and seven loads fit AVX-512VL's 32 registers (no spills in the
inner loops); 256-bit vectors are no slower than 512-bit ones. The dot products are
vectorized (reassociated sums), in the coordinates' dtype.
B's three rows are read through views (``bt[k, off:off + c]``, indexed from 0): indexed as
``bt[k, off + i]`` with a run-time ``off`` (psi's columns), numba's negative-index wraparound makes LLVM
load them with gathers, three per vector step.

A caller that reads a bind file's rows unchecked (:func:`gcdeform.streaming.positions_read`) has the
first pass over each row compute its checksum as well (:mod:`gcdeform.kernels.checksum`,
:func:`_dot4x3_summed`), from the same loads: cheaper than a CRC-32C pass over the rows.

The timings behind these choices are in ``bench/NOTES.md`` ("The apply kernel").
"""

import numba
import numpy as np

from .checksum import GOLDEN, float_bits, row_value, word_term
from .jit import KERNEL
from .simdmath import prefer_512bit_vectors

#: reassociation vectorizes the dot products (the order of a sum, nothing else)
_FAST = dict(KERNEL, fastmath={"reassoc", "contract", "nsz"})

#: Columns of the pose matrix per pass: bt is padded with zero rows to a multiple.
COLUMN_GROUP = 3


@numba.njit(**_FAST)
def _dot4x3(a, off, r0, r1, r2, r3, bt, k, acc):
    """``acc`` (the 12 sums of rows r0..r3 x columns k..k+2) plus ``a[r] . bt[k + j, off:off + c]``
    for each row r of the four and j < 3; ``a`` (m, c) phi or psi, ``off`` its first column in bt."""
    a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = acc
    n = a.shape[1]
    # views, so that the index is provably non-negative: vector loads, not gathers (see the module)
    t0, t1, t2 = bt[k, off:off + n], bt[k + 1, off:off + n], bt[k + 2, off:off + n]
    for i in range(n):
        x = a[r0, i]
        y = a[r1, i]
        z = a[r2, i]
        w = a[r3, i]
        u = t0[i]
        a0 += x * u
        b0 += y * u
        c0 += z * u
        d0 += w * u
        u = t1[i]
        a1 += x * u
        b1 += y * u
        c1 += z * u
        d1 += w * u
        u = t2[i]
        a2 += x * u
        b2 += y * u
        c2 += z * u
        d2 += w * u
    return a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2


@numba.njit(**_FAST)
def _dot4x3_summed(a, off, r0, r1, r2, r3, bt, k, acc):
    """:func:`_dot4x3`, and the four rows' checksum sums h_r (:mod:`gcdeform.kernels.checksum`) from
    the same loads: ``(acc, h0, h1, h2, h3)``. Vector integer work beside the multiply-adds (the
    words' bits by a register move, the keys by an induction): ~3% of an apply, not a second pass.
    In 512-bit vectors: half the integer instructions, so faster (``bench/NOTES.md``).
    The multiply-adds are :func:`_dot4x3`'s, written again on purpose: one loop each, so that a pass
    without checksums carries no integer work."""
    prefer_512bit_vectors()
    a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = acc
    h0 = h1 = h2 = h3 = np.uint64(0)
    key = np.uint64(0)
    n = a.shape[1]
    t0, t1, t2 = bt[k, off:off + n], bt[k + 1, off:off + n], bt[k + 2, off:off + n]
    for i in range(n):
        x = a[r0, i]
        y = a[r1, i]
        z = a[r2, i]
        w = a[r3, i]
        key += GOLDEN
        h0 += word_term(np.uint64(float_bits(x)), key)
        h1 += word_term(np.uint64(float_bits(y)), key)
        h2 += word_term(np.uint64(float_bits(z)), key)
        h3 += word_term(np.uint64(float_bits(w)), key)
        u = t0[i]
        a0 += x * u
        b0 += y * u
        c0 += z * u
        d0 += w * u
        u = t1[i]
        a1 += x * u
        b1 += y * u
        c1 += z * u
        d1 += w * u
        u = t2[i]
        a2 += x * u
        b2 += y * u
        c2 += z * u
        d2 += w * u
    return (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2), h0, h1, h2, h3


@numba.njit(**_FAST)
def _add_checks(checks, m, row0, rows, end, quarter, r0, h0, h1, h2, h3):
    """Add the four rows' checksums (their sums bound to their indices) to their chunks' in ``checks[m]``;
    rows past the run's end (repeats of its last row) are not added."""
    for j, h in enumerate((h0, h1, h2, h3)):
        r = r0 + j * quarter
        if r < end:
            checks[m, (row0 + r) // rows] += row_value(h, np.uint64(row0 + r))


@numba.njit(**_FAST)
def apply_run(phi, psi, bt, shift, out, sums, checks, row0, rows, start, end):
    """Rows ``[start, end)`` of :func:`apply_rows_kernel`, in the calling thread (no GIL held): the one
    loop both :func:`apply_rows_kernel`'s workers and a caller's own threads run (each on rows of its own).

    ``checks`` (2, K) uint64, unless it has no columns: each row's checksum ``row_r``
    (:func:`gcdeform.bindfile.checksums.row_checksums`) of phi and of psi, the rows numbered
    from ``row0``, computed in the product's first pass over them, is added to its chunk's
    (chunks of ``rows`` rows counted from row 0: a whole chunk's sum is its ROT64). Sums,
    not per-row values, so that a reader checks all its chunks in one comparison."""
    nv = phi.shape[1]
    kd = out.shape[1]
    want = sums.shape[0] > 0
    check = checks.shape[1] > 0
    zero = phi.dtype.type(0)
    quarter = (end - start + 3) // 4
    for r0 in range(start, start + quarter):
        # row j of each quarter of the run: four sequential streams that the
        # hardware prefetcher follows (four adjacent rows are slower: bench/NOTES.md);
        # past the end, repeat the last row (same values)
        r1 = min(r0 + quarter, end - 1)
        r2 = min(r0 + 2 * quarter, end - 1)
        r3 = min(r0 + 3 * quarter, end - 1)
        for k in range(0, bt.shape[0], 3):
            acc = (zero, zero, zero, zero, zero, zero, zero, zero, zero, zero, zero, zero)
            if check and k == 0:
                acc, h0, h1, h2, h3 = _dot4x3_summed(phi, 0, r0, r1, r2, r3, bt, k, acc)
                _add_checks(checks, 0, row0, rows, end, quarter, r0, h0, h1, h2, h3)
                acc, h0, h1, h2, h3 = _dot4x3_summed(psi, nv, r0, r1, r2, r3, bt, k, acc)
                _add_checks(checks, 1, row0, rows, end, quarter, r0, h0, h1, h2, h3)
            else:
                acc = _dot4x3(phi, 0, r0, r1, r2, r3, bt, k, acc)
                acc = _dot4x3(psi, nv, r0, r1, r2, r3, bt, k, acc)
            a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = acc
            out[r3, k] = d0 + shift[k]
            out[r2, k] = c0 + shift[k]
            out[r1, k] = b0 + shift[k]
            out[r0, k] = a0 + shift[k]
            if k + 1 < kd:
                out[r3, k + 1] = d1 + shift[k + 1]
                out[r2, k + 1] = c1 + shift[k + 1]
                out[r1, k + 1] = b1 + shift[k + 1]
                out[r0, k + 1] = a1 + shift[k + 1]
            if k + 2 < kd:
                out[r3, k + 2] = d2 + shift[k + 2]
                out[r2, k + 2] = c2 + shift[k + 2]
                out[r1, k + 2] = b2 + shift[k + 2]
                out[r0, k + 2] = a2 + shift[k + 2]
        if want:
            # a separate loop, not four more accumulators in the one above (register
            # pressure); the four rows are still in cache, so it costs no memory read
            for r in (r0, r1, r2, r3):
                s = 0.0
                for i in range(nv):
                    s += phi[r, i]
                sums[r] = s


@numba.njit(**_FAST)
def apply_rows_kernel(task, tasks, phi, psi, bt, shift, out, sums):
    """``out = phi @ bt[:K*d, :V].T + psi @ bt[:K*d, V:].T + shift``; the row sums of
    phi into ``sums`` (float64) unless it is empty: run ``task`` of ``tasks`` contiguous
    runs of rows (:func:`gcdeform.kernels.jit.run_workers`), by :func:`apply_run`.

    phi (c,V), psi (c,T) one dtype; bt (3m, V+T) the transposed pose matrix in
    that dtype, padded with zero rows to a multiple of 3 (3m >= K*d); shift
    (K*d,) float64; out (c, K*d) float64 or float32.
    """
    c = phi.shape[0]
    none = np.zeros((2, 0), np.uint64)  # no checksums
    apply_run(phi, psi, bt, shift, out, sums, none, 0, 1, task * c // tasks, (task + 1) * c // tasks)
