r"""The 2D Green Coordinates kernel and its analytic gradients (the front, :mod:`gcdeform.green2d`, writes
out the closed form and chooses between this kernel and :mod:`gcdeform.plain.green2d`).
"""

import numpy as np
from numba import njit

from ..constants import INV2PI, INV4PI, LANES
from .jit import KERNEL, run_workers, worker_count
from .simdmath import atan2, log_inplace

_TINY = 2.2250738585072014e-308  # smallest normal float64: log_inplace needs normal input


@njit(**KERNEL)  # numpy's error model: a division by zero must not raise in a worker
def _kernel(worker, nworkers, points, cv, edges, edge_vec, edge_len, tol, psi_scale, psi_shift, grad_scale, lanes,
            want_grad, phi_out, psi_out, dphi_out, dpsi_out, on_cage, winding):
    """Fill phi_out (N,V), psi_out (N,E), on_cage (N,), winding (N,) = sum phi and, if want_grad,
    dphi_out (N,V,2), dpsi_out (N,E,2).

    Points, cage and ``tol`` are in the cage's unit frame; the outputs are
    stored as psi_scale psi + psi_shift and grad_scale grad phi (the caller's
    units at no extra pass over them).
    """
    n = points.shape[0]
    nv = cv.shape[0]
    ne = edges.shape[0]
    nblocks = (n + lanes - 1) // lanes
    tol2 = tol * tol
    ng_v = nv if want_grad else 0
    ng_e = ne if want_grad else 0
    px = np.empty(lanes)
    py = np.empty(lanes)
    rx = np.empty((nv, lanes))
    ry = np.empty((nv, lanes))
    r2 = np.empty((nv, lanes))
    lg = np.empty((nv, lanes))  # log l^2
    cc = np.empty((ne, lanes))  # c = r0 x a
    th = np.empty((ne, lanes))  # theta
    xs = np.empty((ne, lanes))  # +-|delta|/m, then Lambda
    lu = np.empty((ne, lanes))  # 1 + |delta|/m, then its log
    mant = np.empty(max(nv, ne) * lanes, dtype=np.int64)
    expo = np.empty(max(nv, ne) * lanes)
    phi = np.empty((nv, lanes))
    psi = np.empty((ne, lanes))
    gpx = np.empty((ng_v, lanes))
    gpy = np.empty((ng_v, lanes))
    gsx = np.empty((ng_e, lanes))
    gsy = np.empty((ng_e, lanes))
    flag = np.empty(lanes)
    for blk in range(worker, nblocks, nworkers):
        p0 = blk * lanes
        for p in range(lanes):
            q = min(p0 + p, n - 1)  # pad the last block with its last point
            px[p] = points[q, 0]
            py[p] = points[q, 1]
            flag[p] = 0.0
        # per cage vertex: r = x - eta, l^2, log l^2
        for i in range(nv):
            vx, vy = cv[i, 0], cv[i, 1]
            for p in range(lanes):
                dx = vx - px[p]
                dy = vy - py[p]
                l2 = dx * dx + dy * dy
                rx[i, p] = dx
                ry[i, p] = dy
                r2[i, p] = l2
                near = l2 <= tol2
                flag[p] = max(flag[p], 1.0 if near else 0.0)
                # keep the log argument finite and normal (flagged rows are dropped)
                lg[i, p] = 1.0 if near else max(l2, _TINY)
                phi[i, p] = 0.0
        log_inplace(lg.reshape(nv * lanes), mant, expo)
        # per edge, pass 1: theta, and the log1p argument of Lambda
        for e in range(ne):
            s, t = edges[e, 0], edges[e, 1]
            ax, ay = edge_vec[e, 0], edge_vec[e, 1]
            dl = edge_len[e]
            etol2 = tol2 * dl * dl
            for p in range(lanes):
                x0, y0, x1, y1 = rx[s, p], ry[s, p], rx[t, p], ry[t, p]
                # c = r0 x a = r1 x a: take the shorter r (exact near its vertex)
                near0 = r2[s, p] <= r2[t, p]
                c = (x0 if near0 else x1) * ay - (y0 if near0 else y1) * ax
                cc[e, p] = c
                d01 = x0 * x1 + y0 * y1
                th[e, p] = atan2(c, d01)
                near = d01 < 0.0 and c * c <= etol2
                flag[p] = max(flag[p], 1.0 if near else 0.0)
                delta = ax * (x0 + x1) + ay * (y0 + y1)  # l1^2 - l0^2
                m = min(r2[s, p], r2[t, p])
                x = delta / m if m > tol2 else 0.0
                xs[e, p] = x
                lu[e, p] = 1.0 + abs(x)
        log_inplace(lu.reshape(ne * lanes), mant, expo)
        # per edge, pass 2: Lambda, phi and psi
        for e in range(ne):
            s, t = edges[e, 0], edges[e, 1]
            ax, ay = edge_vec[e, 0], edge_vec[e, 1]
            dl = edge_len[e]
            ll = dl * dl
            kphi = INV2PI / ll
            kpsi = -INV4PI / dl
            for p in range(lanes):
                x0, y0, x1, y1 = rx[s, p], ry[s, p], rx[t, p], ry[t, p]
                c = cc[e, p]
                r0a = x0 * ax + y0 * ay
                r1a = x1 * ax + y1 * ay
                x = xs[e, p]
                ax_ = abs(x)
                u1 = (1.0 + ax_) - 1.0  # exact
                lp = ax_ if u1 == 0.0 else lu[e, p] * (ax_ / u1)  # log1p(|x|)
                lam = 0.5 * lp if x >= 0.0 else -0.5 * lp
                xs[e, p] = lam
                theta = th[e, p]
                clam = c * lam
                phi[t, p] += (clam - r0a * theta) * kphi
                phi[s, p] += (r1a * theta - clam) * kphi
                far0 = r2[s, p] >= r2[t, p]
                b = 2.0 * r1a * lam + ll * lg[s, p] if far0 else 2.0 * r0a * lam + ll * lg[t, p]
                psi[e, p] = (b - 2.0 * ll + 2.0 * c * theta) * kpsi
        if want_grad:
            for i in range(nv):
                for p in range(lanes):
                    gpx[i, p] = 0.0
                    gpy[i, p] = 0.0
            for e in range(ne):
                s, t = edges[e, 0], edges[e, 1]
                dl = edge_len[e]
                ux, uy = edge_vec[e, 0] / dl, edge_vec[e, 1] / dl
                nx, ny = uy, -ux
                kg = INV2PI / dl
                for p in range(lanes):
                    lam = xs[e, p]
                    theta = th[e, p]
                    gsx[e, p] = (ux * lam + nx * theta) * INV2PI
                    gsy[e, p] = (uy * lam + ny * theta) * INV2PI
                    gx = (ux * theta - nx * lam) * kg
                    gy = (uy * theta - ny * lam) * kg
                    gpx[t, p] += gx
                    gpy[t, p] += gy
                    gpx[s, p] -= gx
                    gpy[s, p] -= gy
        for p in range(lanes):
            q = p0 + p
            if q < n:
                on_cage[q] = flag[p] > 0.0
                tot = 0.0
                for i in range(nv):
                    phi_out[q, i] = phi[i, p]
                    tot += phi[i, p]
                winding[q] = tot
                for e in range(ne):
                    psi_out[q, e] = psi[e, p] * psi_scale + psi_shift[e]
                if want_grad:
                    for i in range(nv):
                        dphi_out[q, i, 0] = gpx[i, p] * grad_scale
                        dphi_out[q, i, 1] = gpy[i, p] * grad_scale
                    for e in range(ne):
                        dpsi_out[q, e, 0] = gsx[e, p]
                        dpsi_out[q, e, 1] = gsy[e, p]


def green_rows_2d(pts, g, tol, psi_scale, psi_shift, grad_scale, gradients, phi, psi, dphi, dpsi, on_cage, winding):
    """The 2D kernel over unit-frame ``pts`` (n,2) for a :class:`~gcdeform.green2d.CageGeometry2D` ``g``, on
    all of numba's threads: the compiled :func:`gcdeform.plain.green2d.green_rows_2d`."""
    run_workers(_kernel, max(1, min(-(-len(pts) // LANES), worker_count())), pts, g.unit_vertices, g.edges,
                g.edge_vec, g.edge_len, tol, psi_scale, psi_shift, grad_scale, LANES, bool(gradients), phi, psi, dphi,
                dpsi, on_cage, winding)
