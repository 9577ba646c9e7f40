"""The row kernel of :func:`gcdeform.deformation.apply_rows` for few output columns.

``out[r, k] = sum_i phi[r, i] bt[k, i] + sum_j psi[r, j] bt[k, V + j] + shift[k]``:
each thread takes a contiguous run of rows; a row of phi and psi is read from
memory once (its first column) and from L1 for the others, the dot products
are vectorized (reassociated sums), in the coordinates' dtype.
"""

import numba
from numba import prange

from .jit import KERNEL

#: reassociation vectorizes the dot products (the order of a sum, nothing else)
_FAST = dict(KERNEL, fastmath={"reassoc", "contract", "nsz"})


@numba.njit(parallel=True, **_FAST)
def apply_rows_kernel(phi, psi, bt, shift, out, sums, tasks):
    """``out = phi @ bt[:, :V].T + psi @ bt[:, V:].T + shift``; the row sums of phi
    into ``sums`` (float64) unless it is empty; ``tasks`` contiguous runs of rows
    (:func:`gcdeform.kernels.jit.worker_count`).

    phi (c,V), psi (c,T) one dtype; bt (K*d, V+T) the transposed pose matrix
    in that dtype; shift (K*d,) float64; out (c, K*d) float64 or float32.
    """
    c, nv = phi.shape
    nt = psi.shape[1]
    kd = bt.shape[0]
    want = sums.shape[0] > 0
    zero = phi.dtype.type(0)
    for task in prange(tasks):
        for r in range(task * c // tasks, (task + 1) * c // tasks):
            for k in range(kd):
                acc = zero
                if k == 0 and want:  # the row sum in the same pass as the first column
                    w = zero
                    for i in range(nv):
                        p = phi[r, i]
                        acc += p * bt[k, i]
                        w += p
                    sums[r] = w
                else:
                    for i in range(nv):
                        acc += phi[r, i] * bt[k, i]
                for j in range(nt):
                    acc += psi[r, j] * bt[k, nv + j]
                out[r, k] = acc + shift[k]
