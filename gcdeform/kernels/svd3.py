"""Signed singular values, determinant and distortion metrics of 3x3 and 2x2 matrices.

One pass per matrix, no LAPACK call: batched ``np.linalg.svd`` on millions of
tiny matrices spends most of its time in per-matrix overhead.

3x3: one-sided (Hestenes) Jacobi. Plane rotations V_k applied on the right
make the columns of W = A V_1 V_2 ... mutually orthogonal; then W = U Sigma
with sigma_i = ||w_i||. A rotation of columns x, y with
alpha = x.x, beta = y.y, gamma = x.y is

    zeta = (beta - alpha) / (2 gamma),  t = sign(zeta) / (|zeta| + sqrt(1 + zeta^2)),
    c = 1 / sqrt(1 + t^2),  s = c t,    x <- c x - s y,  y <- s x + c y,

which zeroes x.y. Sweeps over the pairs (0,1), (0,2), (1,2) repeat until
every |gamma| <= TOL sqrt(alpha beta); convergence is quadratic (4 to 6
sweeps, the last one only checking). The method is backward stable -- each
sigma_i is within a few ulp of sigma_1 of the exact one, as LAPACK's -- and
unlike closed forms through the characteristic polynomial of A^T A it keeps
that accuracy for repeated singular values (where the polynomial's roots are
only sqrt(eps) accurate) and for nearly rank-1 A (where 2x2 minors cancel).
A block of LANES matrices is rotated together, branch-free, until none of
them rotates: the lanes are independent, which hides the latency of the
square roots and divisions and lets LLVM vectorize.

det A = det W (each rotation has det 1) = w_0 . (w_1 x w_2); its sign is
taken from that triple product and its magnitude from sigma_1 sigma_2 sigma_3,
so that sigma_3 < 0 exactly where det < 0.

2x2: the closed form. With E = (a+d)/2, F = (a-d)/2, G = (c+b)/2,
H = (c-b)/2 for A = [[a, b], [c, d]], A is a rotation-scaling by Q =
sqrt(E^2+H^2) plus a reflection-scaling by R = sqrt(F^2+G^2), so

    sigma_1 = Q + R,  sigma_2 = Q - R (signed: det = Q^2 - R^2 = sigma_1 sigma_2).

Both: A = J / m with m = max |J_ij| first, so that no square over- or
underflows for entries anywhere in the float64 range; the singular values are
scaled back by m, the ratio sigma_1 / |sigma_d| is formed before it.
Non-finite J (points on the cage) gives NaN everywhere.
"""

import math

import numpy as np
from numba import njit

from ..constants import LANES
from .jit import KERNEL, run_workers, worker_count

#: Rotate while |x.y| > TOL ||x|| ||y||: a few ulp, below which rotations only shuffle rounding.
TOL = 4.0 * np.finfo(np.float64).eps
#: Sweeps before giving up (never reached in the tests; convergence takes at most 6 or so).
MAX_SWEEPS = 30


@njit(**KERNEL, inline="always")
def _max_abs(j, i, d):
    """m = max |J_ij| of matrix ``i`` of the (N, d, d) stack ``j``, NaN if any entry is not finite."""
    m = 0.0
    for r in range(d):
        for c in range(d):
            x = j[i, r, c]
            if not math.isfinite(x):
                return math.nan
            m = max(m, abs(x))
    return m


@njit(**KERNEL, inline="always")
def _rotate_lanes(w, x, y):
    """One Jacobi rotation of columns x and y (rows x..x+2, y..y+2 of the (9, LANES) block ``w``) in every lane.

    t = sign(beta - alpha) 2 gamma / (|beta - alpha| + sqrt((beta - alpha)^2 + 4 gamma^2)) is
    sign(zeta) / (|zeta| + sqrt(1 + zeta^2)) without the division by gamma; lanes with
    |gamma| <= TOL sqrt(alpha beta) get t = 0 (the identity) by a select, so that the
    loop has no branch and vectorizes. Returns how many lanes rotated.
    """
    count = 0
    for lane in range(w.shape[1]):
        x0, x1, x2 = w[x, lane], w[x + 1, lane], w[x + 2, lane]
        y0, y1, y2 = w[y, lane], w[y + 1, lane], w[y + 2, lane]
        alpha = x0 * x0 + x1 * x1 + x2 * x2
        beta = y0 * y0 + y1 * y1 + y2 * y2
        gamma = x0 * y0 + x1 * y1 + x2 * y2
        diff = beta - alpha
        t = 2.0 * gamma / (abs(diff) + math.sqrt(diff * diff + 4.0 * gamma * gamma))
        t = -t if diff < 0.0 else t
        rotate = abs(gamma) > TOL * math.sqrt(alpha * beta)
        t = t if rotate else 0.0
        count += 1 if rotate else 0
        c = 1.0 / math.sqrt(1.0 + t * t)
        sn = c * t
        w[x, lane], w[y, lane] = c * x0 - sn * y0, sn * x0 + c * y0
        w[x + 1, lane], w[y + 1, lane] = c * x1 - sn * y1, sn * x1 + c * y1
        w[x + 2, lane], w[y + 2, lane] = c * x2 - sn * y2, sn * x2 + c * y2
    return count


@njit(**KERNEL, inline="always")
def _sort3(a, b, c):
    """(a, b, c) in decreasing order."""
    if a < b:
        a, b = b, a
    if b < c:
        b, c = c, b
    if a < b:
        a, b = b, a
    return a, b, c


@njit(**KERNEL, inline="always")
def _write_metrics(i, m, s1, s2, s3, sign, s_out, det_out, conf_out, iso_out, sd_out):
    """Store sigma (scaled back by m, the last one signed), det and the three metrics of matrix ``i``.

    ``s1 >= s2 >= s3 >= 0`` are the singular values of J / m, ``sign`` that of det J.
    conformal = sigma_1 / |sigma_d|, isometric = max(sigma_1, 1 / |sigma_d|),
    symmetric Dirichlet = sum(sigma^2 + sigma^-2); 1/0 = inf as numpy gives it.
    """
    d = s_out.shape[1]
    a1, a2, a3 = s1 * m, s2 * m, s3 * m
    s_out[i, 0] = a1
    if d == 3:
        s_out[i, 1] = a2
    s_out[i, d - 1] = -a3 if sign < 0.0 else a3
    if d == 3:
        det = (a1 * a3) * a2  # largest x smallest first: no needless overflow
        sd = a1 * a1 + a2 * a2 + a3 * a3 + 1.0 / (a1 * a1) + 1.0 / (a2 * a2) + 1.0 / (a3 * a3)
    else:
        det = a1 * a3
        sd = a1 * a1 + a3 * a3 + 1.0 / (a1 * a1) + 1.0 / (a3 * a3)
    det_out[i] = -det if sign < 0.0 else det
    conf_out[i] = s1 / s3  # before the scale: no overflow of a1 or a3 matters
    iso_out[i] = max(a1, 1.0 / a3)
    sd_out[i] = sd


@njit(**KERNEL, inline="always")
def _nan_row(i, s_out, det_out, conf_out, iso_out, sd_out):
    for k in range(s_out.shape[1]):
        s_out[i, k] = math.nan
    det_out[i] = math.nan
    conf_out[i] = math.nan
    iso_out[i] = math.nan
    sd_out[i] = math.nan


@njit(**KERNEL, inline="always")
def _load_block(j, lo, w, scale):
    """Columns of A = J / m of matrices lo, lo+1, ... into the (9, LANES) block ``w``; m into ``scale``.

    Lanes past the end, non-finite J and J = 0 get A = 0 (which never rotates)
    and m = NaN, m = NaN, m = 0 respectively.
    """
    n = j.shape[0] - lo
    j = j[lo:]  # lanes index from 0: loads, not gathers (lo + lane compiled to gathers)
    for lane in range(w.shape[1]):
        i = lane
        m = _max_abs(j, i, 3) if i < n else math.nan
        scale[lane] = m
        r = 1.0 / m if m > 0.0 else 0.0
        for c in range(3):
            for k in range(3):
                w[3 * c + k, lane] = j[i, k, c] * r if r > 0.0 else 0.0


@njit(**KERNEL, inline="always")
def _lane_singular_values(w, lane):
    """Unsorted singular values of the orthogonalized columns of lane ``lane`` and the sign of their det."""
    a0, a1, a2 = w[0, lane], w[1, lane], w[2, lane]
    b0, b1, b2 = w[3, lane], w[4, lane], w[5, lane]
    c0, c1, c2 = w[6, lane], w[7, lane], w[8, lane]
    triple = a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)
    sa = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    sb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    sc = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    return sa, sb, sc, -1.0 if triple < 0.0 else 1.0


@njit(**KERNEL)
def _kernel3(worker, nworkers, j, lanes, s_out, det_out, conf_out, iso_out, sd_out):
    """Fill the outputs for worker ``worker``'s share of the (N, 3, 3) stack ``j`` (a contiguous run of
    blocks, of ``nworkers``: :func:`~gcdeform.kernels.jit.run_workers`): s_out (N, 3), the rest (N,).

    Blocks of ``lanes`` matrices are rotated together (independent lanes hide
    the latency of sqrt and division, and vectorize); a block sweeps until none
    of its lanes rotates.
    """
    n = j.shape[0]
    nblocks = (n + lanes - 1) // lanes
    w = np.empty((9, lanes))
    scale = np.empty(lanes)
    for block in range(worker * nblocks // nworkers, (worker + 1) * nblocks // nworkers):
        lo = block * lanes
        _load_block(j, lo, w, scale)
        for _ in range(MAX_SWEEPS):
            if _rotate_lanes(w, 0, 3) + _rotate_lanes(w, 0, 6) + _rotate_lanes(w, 3, 6) == 0:
                break
        for lane in range(min(lanes, n - lo)):
            i, m = lo + lane, scale[lane]
            if math.isnan(m):
                _nan_row(i, s_out, det_out, conf_out, iso_out, sd_out)
            else:  # J = 0 (m = 0) gives sigma = 0, det = 0, the metrics 0/0 and 1/0 as numpy makes them
                sa, sb, sc, sign = _lane_singular_values(w, lane)
                s1, s2, s3 = _sort3(sa, sb, sc)
                _write_metrics(i, m, s1, s2, s3, sign, s_out, det_out, conf_out, iso_out, sd_out)


@njit(**KERNEL, inline="always")
def _svd2(j, i, m):
    """sigma_1 >= sigma_2 >= 0 of J_i / m and the sign of det, by the closed form Q +- R."""
    r = 1.0 / m
    a, b, c, d = j[i, 0, 0] * r, j[i, 0, 1] * r, j[i, 1, 0] * r, j[i, 1, 1] * r
    e, f, g, h = 0.5 * (a + d), 0.5 * (a - d), 0.5 * (c + b), 0.5 * (c - b)
    q = math.sqrt(e * e + h * h)
    p = math.sqrt(f * f + g * g)
    return q + p, abs(q - p), -1.0 if q < p else 1.0


@njit(**KERNEL)
def _kernel2(worker, nworkers, j, s_out, det_out, conf_out, iso_out, sd_out):
    """Fill the outputs for worker ``worker``'s share of the (N, 2, 2) stack ``j``: s_out (N, 2), the rest (N,)."""
    n = j.shape[0]
    for i in range(worker * n // nworkers, (worker + 1) * n // nworkers):
        m = _max_abs(j, i, 2)
        if math.isnan(m):
            _nan_row(i, s_out, det_out, conf_out, iso_out, sd_out)
        elif m == 0.0:
            _write_metrics(i, 0.0, 0.0, 0.0, 0.0, 1.0, s_out, det_out, conf_out, iso_out, sd_out)
        else:
            s1, s2, sign = _svd2(j, i, m)
            _write_metrics(i, m, s1, 0.0, s2, sign, s_out, det_out, conf_out, iso_out, sd_out)


def singular_value_metrics(jac):
    """Signed singular values, det and distortion metrics of an (N, d, d) stack, d = 2 or 3.

    Returns ``(s, det, conformal, isometric, symmetric_dirichlet)``: s (N, d)
    with sigma_1 >= ... >= |sigma_d| and sigma_d < 0 where det < 0, the rest
    (N,); see :func:`gcdeform.metrics.distortion`. Rows with a non-finite
    entry are NaN.

    >>> import numpy as np
    >>> s, det, k, iso, sd = singular_value_metrics(np.diag([3.0, -2.0, 0.5])[None])
    >>> s.round(12).tolist(), det.round(12).tolist(), k.round(12).tolist()
    ([[3.0, 2.0, -0.5]], [-3.0], [6.0])
    """
    j = np.ascontiguousarray(jac, dtype=np.float64)
    n, d = j.shape[0], j.shape[1]
    if j.shape[1:] not in ((2, 2), (3, 3)):
        raise ValueError(f"expected (N, 2, 2) or (N, 3, 3) matrices, got {j.shape}")
    s = np.empty((n, d))
    det, conf, iso, sd = (np.empty(n) for _ in range(4))
    workers = max(1, min(-(-n // LANES), worker_count()))
    if d == 3:
        run_workers(_kernel3, workers, j, LANES, s, det, conf, iso, sd)
    else:
        run_workers(_kernel2, workers, j, s, det, conf, iso, sd)
    return s, det, conf, iso, sd
