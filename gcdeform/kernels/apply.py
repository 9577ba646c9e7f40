"""The row kernel of :func:`gcdeform.deformation.apply_rows` for few output columns.

``out[r, k] = sum_i phi[r, i] bt[k, i] + sum_j psi[r, j] bt[k, V + j] + shift[k]``:
each thread takes a contiguous run of rows, two rows at a time against four
columns of the pose matrix at a time (eight accumulators: each load of B
serves two rows, each load of a row four columns), so a row is read from
memory once (and from L1 for columns beyond four). The dot products are
vectorized (reassociated sums), in the coordinates' dtype.
"""

import numba
from numba import prange

from .jit import KERNEL

#: reassociation vectorizes the dot products (the order of a sum, nothing else)
_FAST = dict(KERNEL, fastmath={"reassoc", "contract", "nsz"})


@numba.njit(parallel=True, **_FAST)
def apply_rows_kernel(phi, psi, bt, shift, out, sums, tasks):
    """``out = phi @ bt[:K*d, :V].T + psi @ bt[:K*d, V:].T + shift``; the row sums of
    phi into ``sums`` (float64) unless it is empty; ``tasks`` contiguous runs of
    rows (:func:`gcdeform.kernels.jit.worker_count`).

    phi (c,V), psi (c,T) one dtype; bt (4m, V+T) the transposed pose matrix in
    that dtype, padded with zero rows to a multiple of 4 (4m >= K*d); shift
    (K*d,) float64; out (c, K*d) float64 or float32.
    """
    c, nv = phi.shape
    nt = psi.shape[1]
    kd = out.shape[1]
    want = sums.shape[0] > 0
    zero = phi.dtype.type(0)
    for task in prange(tasks):
        end = (task + 1) * c // tasks
        for r in range(task * c // tasks, end, 2):
            q = r + 1 if r + 1 < end else r
            for k in range(0, bt.shape[0], 4):
                a0 = a1 = a2 = a3 = b0 = b1 = b2 = b3 = w0 = w1 = zero
                for i in range(nv):
                    x = phi[r, i]
                    y = phi[q, i]
                    w0 += x
                    w1 += y
                    u = bt[k, i]
                    a0 += x * u
                    b0 += y * u
                    u = bt[k + 1, i]
                    a1 += x * u
                    b1 += y * u
                    u = bt[k + 2, i]
                    a2 += x * u
                    b2 += y * u
                    u = bt[k + 3, i]
                    a3 += x * u
                    b3 += y * u
                for j in range(nt):
                    x = psi[r, j]
                    y = psi[q, j]
                    u = bt[k, nv + j]
                    a0 += x * u
                    b0 += y * u
                    u = bt[k + 1, nv + j]
                    a1 += x * u
                    b1 += y * u
                    u = bt[k + 2, nv + j]
                    a2 += x * u
                    b2 += y * u
                    u = bt[k + 3, nv + j]
                    a3 += x * u
                    b3 += y * u
                if k == 0 and want:
                    sums[r] = w0
                    sums[q] = w1
                out[q, k] = b0 + shift[k]
                out[r, k] = a0 + shift[k]
                if k + 1 < kd:
                    out[q, k + 1] = b1 + shift[k + 1]
                    out[r, k + 1] = a1 + shift[k + 1]
                if k + 2 < kd:
                    out[q, k + 2] = b2 + shift[k + 2]
                    out[r, k + 2] = a2 + shift[k + 2]
                if k + 3 < kd:
                    out[q, k + 3] = b3 + shift[k + 3]
                    out[r, k + 3] = a3 + shift[k + 3]
