"""The row kernel of :func:`gcdeform.deformation.apply_rows` for few output columns.

``out[r, k] = sum_i phi[r, i] bt[k, i] + sum_j psi[r, j] bt[k, V + j] + shift[k]``:
each thread takes a contiguous run of rows, four rows at a time (one from each
quarter of the run) against three
columns of the pose matrix at a time (twelve accumulators), so a row is read
from memory once and each load of B serves four rows. Three columns because
one pose in 3D has exactly three (no padding column to read) and because
three rows of B (46 KB in float64) leave room in L1 for the four rows being
read; four rows because B, not the coordinates, is what the inner loop loads
most: two rows x four columns (the previous kernel) measured 1.35-1.7x slower
in float64, 1 row or 4 x 4 slower too. The twelve vector accumulators and
seven loads fit AVX-512VL's 32 registers (no spills in the inner loops);
256-bit vectors measured as fast as or faster than 512-bit ones here. The dot products are
vectorized (reassociated sums), in the coordinates' dtype.
"""

import numba
from numba import prange

from .jit import KERNEL

#: reassociation vectorizes the dot products (the order of a sum, nothing else)
_FAST = dict(KERNEL, fastmath={"reassoc", "contract", "nsz"})

#: Columns of the pose matrix per pass: bt is padded with zero rows to a multiple.
COLUMN_GROUP = 3


@numba.njit(nogil=True, **_FAST)
def apply_run(phi, psi, bt, shift, out, sums, start, end):
    """Rows ``[start, end)`` of :func:`apply_rows_kernel`, in the calling thread (no GIL held): the one
    loop both the parallel kernel's tasks and a caller's own threads run (each on rows of its own)."""
    nv = phi.shape[1]
    nt = psi.shape[1]
    kd = out.shape[1]
    want = sums.shape[0] > 0
    zero = phi.dtype.type(0)
    quarter = (end - start + 3) // 4
    for r0 in range(start, start + quarter):
        # row j of each quarter of the run: four sequential streams that the
        # hardware prefetcher follows (four adjacent rows measured up to 2.5x
        # slower in float32); past the end, repeat the last row (same values)
        r1 = min(r0 + quarter, end - 1)
        r2 = min(r0 + 2 * quarter, end - 1)
        r3 = min(r0 + 3 * quarter, end - 1)
        for k in range(0, bt.shape[0], 3):
            a0 = a1 = a2 = b0 = b1 = b2 = c0 = c1 = c2 = d0 = d1 = d2 = zero
            for i in range(nv):
                x = phi[r0, i]
                y = phi[r1, i]
                z = phi[r2, i]
                w = phi[r3, i]
                u = bt[k, i]
                a0 += x * u
                b0 += y * u
                c0 += z * u
                d0 += w * u
                u = bt[k + 1, i]
                a1 += x * u
                b1 += y * u
                c1 += z * u
                d1 += w * u
                u = bt[k + 2, i]
                a2 += x * u
                b2 += y * u
                c2 += z * u
                d2 += w * u
            for j in range(nt):
                x = psi[r0, j]
                y = psi[r1, j]
                z = psi[r2, j]
                w = psi[r3, j]
                u = bt[k, nv + j]
                a0 += x * u
                b0 += y * u
                c0 += z * u
                d0 += w * u
                u = bt[k + 1, nv + j]
                a1 += x * u
                b1 += y * u
                c1 += z * u
                d1 += w * u
                u = bt[k + 2, nv + j]
                a2 += x * u
                b2 += y * u
                c2 += z * u
                d2 += w * u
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


@numba.njit(parallel=True, **_FAST)
def apply_rows_kernel(phi, psi, bt, shift, out, sums, tasks):
    """``out = phi @ bt[:K*d, :V].T + psi @ bt[:K*d, V:].T + shift``; the row sums of
    phi into ``sums`` (float64) unless it is empty; ``tasks`` contiguous runs of
    rows (:func:`gcdeform.kernels.jit.worker_count`), each :func:`apply_run`.

    phi (c,V), psi (c,T) one dtype; bt (3m, V+T) the transposed pose matrix in
    that dtype, padded with zero rows to a multiple of 3 (3m >= K*d); shift
    (K*d,) float64; out (c, K*d) float64 or float32.
    """
    c = phi.shape[0]
    for task in prange(tasks):
        apply_run(phi, psi, bt, shift, out, sums, task * c // tasks, (task + 1) * c // tasks)
