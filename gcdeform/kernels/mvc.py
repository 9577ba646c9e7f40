r"""3D mean value coordinates and their gradients, compiled: the kernels of :mod:`gcdeform.mvc` (which
writes out the closed form and its in-plane form).

**Layout** (as in :mod:`gcdeform.kernels.green3d`): points in blocks of ``LANES``, inner
loops over the lanes; theta, kappa and their gradients once per undirected edge
(shared by its two faces), l_k once per vertex; one worker per thread
(:func:`~gcdeform.kernels.jit.run_workers`) takes every worker-th block; the
in-plane form runs only for the (block, face) pairs where some lane needs it.

**Accuracy** (measured by the tests): phi to ~1e-14 of quadrature of the
definition, in and near face planes and edge lines too; gradients to ~1e-11 of
differences of phi there. Near the cage, grad phi = (grad w - phi grad W) / W
cancels O(1/dist^2) terms, so the gradients' relative error grows like
eps x diag / dist (~1e-7 at 1e-9 x diag); phi itself stays at rounding level.
"""

import numpy as np
from numba import njit

from ..constants import LANES
from ..constants import MVC_PLANE_TOL as PLANE_TOL
from .jit import KERNEL, run_workers, worker_count
from .simdmath import atan2

_GL_X, _GL_W = np.polynomial.legendre.leggauss(10)
_GL_X = np.ascontiguousarray(_GL_X)
_GL_W = np.ascontiguousarray(_GL_W)
_FD_STEP = 1e-5  # relative step of the central differences of S (see _gradient_kernel)
# NumPy error model: a division by zero gives inf / NaN in its own lane instead of raising.
# With numba's default (Python) model a ZeroDivisionError raised for one lane -- a point
# on a face's edge, where the in-plane differences got a zero step; its row is NaN anyway --
# abandoned its whole block inside a worker: the other lanes' rows were left
# unwritten (garbage from np.empty) or the call failed with a SystemError.


@njit(**KERNEL, inline="always")
def _theta_over_sin(theta, cn, lab):
    """theta / sin(theta), with sin(theta) = cn / lab (a series where theta is small)."""
    t2 = theta * theta
    series = 1.0 + t2 * (1.0 / 6.0 + t2 * (7.0 / 360.0))
    direct = theta * lab / (cn if cn > 0.0 else 1.0)
    return series if theta < 1e-3 else direct


@njit(**KERNEL, inline="always")
def _dkappa_factor(theta, cn, dot, lab):
    """(sin(theta) - theta cos(theta)) / sin(theta)^3 (series where theta is small)."""
    t2 = theta * theta
    series = 1.0 / 3.0 + t2 * (2.0 / 15.0 + t2 * (2.0 / 63.0 + t2 * (4.0 / 675.0 + t2 * (2.0 / 2079.0))))
    sn = cn / lab
    cs = dot / lab
    sn3 = sn * sn * sn
    sn3 = sn3 if sn3 > 1e-300 else 1e-300  # clamp the cube: 1e-300 ** 3 underflows to 0
    direct = (sn - theta * cs) / sn3
    return series if theta < 0.05 else direct


@njit(**KERNEL, inline="always")
def _atanc(z):
    """atan(z) / z."""
    zs = z if z != 0.0 else 1.0
    return 1.0 - z * z / 3.0 if abs(z) < 1e-8 else atan2(z, 1.0) / zs


@njit(**KERNEL, inline="always")
def _edge_b(t, ad, rho, hh):
    """B(t) of the in-plane edge integral (module docstring); hh = h^2."""
    den = ad * rho + t * t
    q = (rho + ad) * den
    z = t * hh / q if q > 0.0 else 0.0
    dens = den if den > 0.0 else 1.0
    return rho * t * _atanc(z) / dens + atan2(t, rho)


@njit(**KERNEL, inline="always")
def _plane_edge(delta, h, ta, tb, ln):
    """-sign(delta) |delta| int_ta^tb dt / ((delta^2 + t^2)(delta^2 + h^2 + t^2)): edge k's part of S."""
    hh = h * h
    ad = abs(delta)
    rho = np.sqrt(delta * delta + hh)
    # closed form, cancellation-free unless both ends lie far on one side
    r2 = rho * (rho + ad)
    de = (_edge_b(tb, ad, rho, hh) - _edge_b(ta, ad, rho, hh)) / r2 if r2 > 0.0 else 0.0
    # both ends beyond 2 rho on one side: Gauss-Legendre in u = 1/t
    atn, atb = abs(ta), abs(tb)
    tn = min(atn, atb)
    tf = max(atn, atb)
    if ta * tb > 0.0 and tn >= 2.0 * rho:
        du = ln / (tn * tf)
        um = 0.5 * (1.0 / tf + 1.0 / tn)
        acc = 0.0
        for g in range(_GL_X.size):
            u = um + 0.5 * _GL_X[g] * du
            u2 = u * u
            acc += _GL_W[g] * u2 / ((1.0 + delta * delta * u2) * (1.0 + rho * rho * u2))
        de = ad * acc * 0.5 * du
    return -de if delta > 0.0 else de


@njit(**KERNEL)
def _plane_sum(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, l0, l1, l2):
    """S = sigma / h^2 of a face whose plane passes near x, with x' outside the face.

    Per edge k: delta_k (signed distance from x' to the edge's line), a_k, b_k the
    positions tau_a < tau_b of its ends along the line, l_k = |d_k|; h the height.
    All are linear in x, so differences of S can perturb them exactly.
    """
    return (_plane_edge(d0, h, a0, b0, l0) + _plane_edge(d1, h, a1, b1, l1)
            + _plane_edge(d2, h, a2, b2, l2))


@njit(**KERNEL, inline="always")
def _plane_params(ax, ay, az, bx, by, bz, cx, cy, cz, nx, ny, nz, fd, fm, fl):
    """(h, delta_k, tau_a,k, tau_b,k) of :func:`_plane_sum` from e_0, e_1, e_2 = p_k - x."""
    h = ax * nx + ay * ny + az * nz
    # edge k from corner a = k+1 to b = k+2: delta = e_b.m / |d|, tau = -e.d / |d|
    i0, i1, i2 = 1.0 / fl[0], 1.0 / fl[1], 1.0 / fl[2]
    d0 = (cx * fm[0, 0] + cy * fm[0, 1] + cz * fm[0, 2]) * i0
    d1 = (ax * fm[1, 0] + ay * fm[1, 1] + az * fm[1, 2]) * i1
    d2 = (bx * fm[2, 0] + by * fm[2, 1] + bz * fm[2, 2]) * i2
    a0 = -(bx * fd[0, 0] + by * fd[0, 1] + bz * fd[0, 2]) * i0
    b0 = -(cx * fd[0, 0] + cy * fd[0, 1] + cz * fd[0, 2]) * i0
    a1 = -(cx * fd[1, 0] + cy * fd[1, 1] + cz * fd[1, 2]) * i1
    b1 = -(ax * fd[1, 0] + ay * fd[1, 1] + az * fd[1, 2]) * i1
    a2 = -(ax * fd[2, 0] + ay * fd[2, 1] + az * fd[2, 2]) * i2
    b2 = -(bx * fd[2, 0] + by * fd[2, 1] + bz * fd[2, 2]) * i2
    return h, d0, d1, d2, a0, a1, a2, b0, b1, b2


@njit(**KERNEL)
def _kernel(worker, nworkers, points, cv, edges, edge_vec, faces, face_edges, normals, area2, face_d, face_m, face_len,
            face_g, tol, lanes, phi_out):
    """Fill phi_out (N,V) with the mean value coordinates of worker ``worker``'s blocks of ``points`` (N,3)
    (every ``nworkers``-th, :func:`~gcdeform.kernels.jit.run_workers`), its scratch reused over them."""
    n = points.shape[0]
    nv = cv.shape[0]
    ne = edges.shape[0]
    nt = faces.shape[0]
    nblocks = (n + lanes - 1) // lanes
    px = np.empty(lanes)
    py = np.empty(lanes)
    pz = np.empty(lanes)
    ex = np.empty((nv, lanes))
    ey = np.empty((nv, lanes))
    ez = np.empty((nv, lanes))
    el = np.empty((nv, lanes))
    kap = np.empty((ne, lanes))
    w = np.empty((nv, lanes))
    hb = np.empty(lanes)
    s0b = np.empty(lanes)
    s1b = np.empty(lanes)
    s2b = np.empty(lanes)
    sig = np.empty(lanes)
    need = np.empty(lanes)
    wsum = np.empty(lanes)
    at_vertex = np.empty(lanes, dtype=np.int64)
    on_face = np.empty(lanes, dtype=np.int64)
    for blk in range(worker, nblocks, nworkers):
        p0 = blk * lanes
        for p in range(lanes):
            q = min(p0 + p, n - 1)  # pad the last block with its last point
            px[p] = points[q, 0]
            py[p] = points[q, 1]
            pz[p] = points[q, 2]
            at_vertex[p] = -1
            on_face[p] = -1
        for i in range(nv):
            vx, vy, vz = cv[i, 0], cv[i, 1], cv[i, 2]
            for p in range(lanes):
                dx = vx - px[p]
                dy = vy - py[p]
                dz = vz - pz[p]
                ex[i, p] = dx
                ey[i, p] = dy
                ez[i, p] = dz
                ll = np.sqrt(dx * dx + dy * dy + dz * dz)
                el[i, p] = ll
                at_vertex[p] = i if ll <= tol else at_vertex[p]
                w[i, p] = 0.0
        # per undirected edge (a, b): theta = atan2(|e_a x e_b|, e_a.e_b), kappa = theta / |e_a x e_b|
        for e in range(ne):
            a, b = edges[e, 0], edges[e, 1]
            dx, dy, dz = edge_vec[e, 0], edge_vec[e, 1], edge_vec[e, 2]
            for p in range(lanes):
                bx, by, bz = ex[b, p], ey[b, p], ez[b, p]
                kx = dy * bz - dz * by
                ky = dz * bx - dx * bz
                kz = dx * by - dy * bx
                cn = np.sqrt(kx * kx + ky * ky + kz * kz)
                dab = ex[a, p] * bx + ey[a, p] * by + ez[a, p] * bz
                th = atan2(cn, dab)
                lab = el[a, p] * el[b, p]
                labs = lab if lab > 0.0 else 1.0
                kap[e, p] = _theta_over_sin(th, cn, lab) / labs
        for t in range(nt):
            i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
            e0, e1, e2 = face_edges[t, 0], face_edges[t, 1], face_edges[t, 2]
            nx, ny, nz = normals[t, 0], normals[t, 1], normals[t, 2]
            m0x, m0y, m0z = face_m[t, 0, 0], face_m[t, 0, 1], face_m[t, 0, 2]
            m1x, m1y, m1z = face_m[t, 1, 0], face_m[t, 1, 1], face_m[t, 1, 2]
            m2x, m2y, m2z = face_m[t, 2, 0], face_m[t, 2, 1], face_m[t, 2, 2]
            t0, t1, t2 = tol * face_len[t, 0], tol * face_len[t, 1], tol * face_len[t, 2]
            anyneed = 0.0
            for p in range(lanes):
                h = ex[i0, p] * nx + ey[i0, p] * ny + ez[i0, p] * nz
                s0 = ex[i2, p] * m0x + ey[i2, p] * m0y + ez[i2, p] * m0z  # e_b of edge 0 is corner 2
                s1 = ex[i0, p] * m1x + ey[i0, p] * m1y + ez[i0, p] * m1z
                s2 = ex[i1, p] * m2x + ey[i1, p] * m2y + ez[i1, p] * m2z
                sg = kap[e0, p] * s0 + kap[e1, p] * s1 + kap[e2, p] * s2
                hs = h if h != 0.0 else 1e-300
                inside = s0 > 0.0 and s1 > 0.0 and s2 > 0.0
                lmin = min(el[i0, p], min(el[i1, p], el[i2, p]))
                nd = 1.0 if (abs(h) < PLANE_TOL * lmin and not inside) else 0.0
                onf = abs(h) <= tol and s0 >= -t0 and s1 >= -t1 and s2 >= -t2
                on_face[p] = t if onf else on_face[p]
                hb[p] = h
                s0b[p] = s0
                s1b[p] = s1
                s2b[p] = s2
                sig[p] = sg / hs
                need[p] = nd
                anyneed = max(anyneed, nd)
            if anyneed > 0.0:
                for p in range(lanes):
                    if need[p] > 0.0:
                        h, d0, d1, d2, a0, a1, a2, b0, b1, b2 = _plane_params(
                            ex[i0, p], ey[i0, p], ez[i0, p], ex[i1, p], ey[i1, p], ez[i1, p],
                            ex[i2, p], ey[i2, p], ez[i2, p], nx, ny, nz, face_d[t], face_m[t], face_len[t])
                        sig[p] = h * _plane_sum(h, d0, d1, d2, a0, a1, a2, b0, b1, b2,
                                                face_len[t, 0], face_len[t, 1], face_len[t, 2])
            g00, g01, g02 = face_g[t, 0, 0], face_g[t, 0, 1], face_g[t, 0, 2]
            g11, g12, g22 = face_g[t, 1, 1], face_g[t, 1, 2], face_g[t, 2, 2]
            inv = 0.5 / area2[t]  # 1 / (4A)
            for p in range(lanes):
                k0, k1, k2 = kap[e0, p], kap[e1, p], kap[e2, p]
                h = hb[p]
                sg = sig[p]
                w[i0, p] += (s0b[p] * sg + h * (k0 * g00 + k1 * g01 + k2 * g02)) * inv
                w[i1, p] += (s1b[p] * sg + h * (k0 * g01 + k1 * g11 + k2 * g12)) * inv
                w[i2, p] += (s2b[p] * sg + h * (k0 * g02 + k1 * g12 + k2 * g22)) * inv
        for p in range(lanes):
            wsum[p] = 0.0
        for i in range(nv):
            for p in range(lanes):
                wsum[p] += w[i, p]
        for p in range(lanes):
            q = p0 + p
            if q >= n:
                continue
            if at_vertex[p] >= 0:
                for i in range(nv):
                    phi_out[q, i] = 0.0
                phi_out[q, at_vertex[p]] = 1.0
            elif on_face[p] >= 0:
                t = on_face[p]
                for i in range(nv):
                    phi_out[q, i] = 0.0
                # 2D barycentrics s_k / sum s, s_k = e_b . m_k (b = corner k+2), clamped at 0
                bsum = 0.0
                for k in range(3):
                    b = faces[t, (k + 2) % 3]
                    sk = ex[b, p] * face_m[t, k, 0] + ey[b, p] * face_m[t, k, 1] + ez[b, p] * face_m[t, k, 2]
                    bsum += max(sk, 0.0)
                for k in range(3):
                    b = faces[t, (k + 2) % 3]
                    sk = ex[b, p] * face_m[t, k, 0] + ey[b, p] * face_m[t, k, 1] + ez[b, p] * face_m[t, k, 2]
                    phi_out[q, faces[t, k]] = max(sk, 0.0) / bsum
            else:
                inv_w = 1.0 / wsum[p]
                for i in range(nv):
                    phi_out[q, i] = w[i, p] * inv_w


def mvc_rows(pts, g, tol, phi_out):
    """Fill phi_out (n,V) with the mean value coordinates of unit-frame ``pts`` (n,3) for a
    :class:`~gcdeform.mvc.MVCGeometry` ``g``: the compiled :func:`gcdeform.plain.mvc.mvc_rows`."""
    run_workers(_kernel, _workers(len(pts)), pts, g.unit_vertices, g.edges, g.edge_vec, g.faces, g.face_edges,
                g.normals, g.area2, g.face_d, g.face_m, g.face_len, g.face_g, tol, LANES, phi_out)


def _workers(n):
    """Workers for ``n`` points: one per thread, at most one per block of LANES points."""
    return max(1, min(-(-n // LANES), worker_count()))


@njit(**KERNEL, inline="always")
def _plane_diff(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, l0, l1, l2, st, n_c, m0, m1, m2, e0, e1, e2):
    """dS/dx_c by a central difference of step st (n_c, m_k, e_k: component c of N, m_k, d_k)."""
    dh = st * n_c
    q0, q1, q2 = st * m0 / l0, st * m1 / l1, st * m2 / l2
    t0, t1, t2 = st * e0 / l0, st * e1 / l1, st * e2 / l2
    plus = _plane_sum(h - dh, d0 - q0, d1 - q1, d2 - q2, a0 + t0, a1 + t1, a2 + t2,
                      b0 + t0, b1 + t1, b2 + t2, l0, l1, l2)
    minus = _plane_sum(h + dh, d0 + q0, d1 + q1, d2 + q2, a0 - t0, a1 - t1, a2 - t2,
                       b0 - t0, b1 - t1, b2 - t2, l0, l1, l2)
    return (plus - minus) / (2.0 * st)


@njit(**KERNEL)
def _plane_sum_grad(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, nx, ny, nz, fd, fm, fl):
    """S of :func:`_plane_sum` and its gradient in x, by central differences.

    x + st e_c moves h by -st N_c, delta_k by -st m_k,c / |d_k| and both tau_k by
    +st d_k,c / |d_k|: the differences perturb these face-relative quantities
    exactly (perturbing x would add its rounding, ~eps |x|, which next to an
    edge is a large relative change of the geometry). The step is ``_FD_STEP``
    times the distance from x to the face (x' is outside it: the distance to its
    nearest edge), inside the region where S is analytic: truncation ~ 1e-10,
    rounding ~ eps / 1e-5. The gradient enters as h grad S next to the exact -S N.
    """
    l0, l1, l2 = fl[0], fl[1], fl[2]
    s = _plane_sum(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, l0, l1, l2)
    hh = h * h
    o0 = max(a0, max(-b0, 0.0))  # overhang of the foot point beyond the segment
    o1 = max(a1, max(-b1, 0.0))
    o2 = max(a2, max(-b2, 0.0))
    dist2 = min(hh + d0 * d0 + o0 * o0, min(hh + d1 * d1 + o1 * o1, hh + d2 * d2 + o2 * o2))
    st = _FD_STEP * np.sqrt(dist2)
    st = st if st > 0.0 else 1.0  # x on the face's boundary: on the cage, its row is NaN anyway
    gx = _plane_diff(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, l0, l1, l2, st, nx, fm[0, 0], fm[1, 0], fm[2, 0],
                     fd[0, 0], fd[1, 0], fd[2, 0])
    gy = _plane_diff(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, l0, l1, l2, st, ny, fm[0, 1], fm[1, 1], fm[2, 1],
                     fd[0, 1], fd[1, 1], fd[2, 1])
    gz = _plane_diff(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, l0, l1, l2, st, nz, fm[0, 2], fm[1, 2], fm[2, 2],
                     fd[0, 2], fd[1, 2], fd[2, 2])
    return s, gx, gy, gz


@njit(**KERNEL)
def _gradient_kernel(worker, nworkers, points, cv, edges, edge_vec, faces, face_edges, normals, area2, face_d, face_m,
                     face_len, face_g, tol, lanes, grad_out):
    """grad_out (V,N,3): grad phi_i at ``points`` (N,3); NaN rows for points on the cage.

    With w_k = (s_k Sigma + h K_k) / 4A, K_k = sum_j kappa_j G_jk (per face):

    - grad h = -N, grad s_k = -m_k,
    - grad kappa = q(theta) c x (e_a/l_a^2 - e_b/l_b^2) / (l_a l_b)^2 + kappa (e_a/l_a^2 + e_b/l_b^2)
      with q = (sin - theta cos) / sin^3 (per undirected edge),
    - grad Sigma = (grad sigma + Sigma N) / h, grad sigma = sum_j (s_j grad kappa_j - kappa_j m_j);
      in the in-plane regime Sigma = h S and grad Sigma = -S N + h grad S,
    - grad w_k = (-m_k Sigma + s_k grad Sigma - K_k N + h grad K_k) / 4A,
    - grad phi_i = (grad w_i - phi_i grad W) / W.
    """
    n = points.shape[0]
    nv = cv.shape[0]
    ne = edges.shape[0]
    nt = faces.shape[0]
    nblocks = (n + lanes - 1) // lanes
    px = np.empty(lanes)
    py = np.empty(lanes)
    pz = np.empty(lanes)
    ex = np.empty((nv, lanes))
    ey = np.empty((nv, lanes))
    ez = np.empty((nv, lanes))
    el = np.empty((nv, lanes))
    kap = np.empty((ne, lanes))
    gkx = np.empty((ne, lanes))
    gky = np.empty((ne, lanes))
    gkz = np.empty((ne, lanes))
    w = np.empty((nv, lanes))
    dw = np.empty((nv, 3, lanes))
    hb = np.empty(lanes)
    s0b = np.empty(lanes)
    s1b = np.empty(lanes)
    s2b = np.empty(lanes)
    sig = np.empty(lanes)
    dsx = np.empty(lanes)
    dsy = np.empty(lanes)
    dsz = np.empty(lanes)
    need = np.empty(lanes)
    wsum = np.empty(lanes)
    wgx = np.empty(lanes)
    wgy = np.empty(lanes)
    wgz = np.empty(lanes)
    special = np.empty(lanes)
    for blk in range(worker, nblocks, nworkers):
        p0 = blk * lanes
        for p in range(lanes):
            q = min(p0 + p, n - 1)
            px[p] = points[q, 0]
            py[p] = points[q, 1]
            pz[p] = points[q, 2]
            special[p] = 0.0
        for i in range(nv):
            vx, vy, vz = cv[i, 0], cv[i, 1], cv[i, 2]
            for p in range(lanes):
                dx = vx - px[p]
                dy = vy - py[p]
                dz = vz - pz[p]
                ex[i, p] = dx
                ey[i, p] = dy
                ez[i, p] = dz
                ll = np.sqrt(dx * dx + dy * dy + dz * dz)
                el[i, p] = ll
                special[p] = max(special[p], 1.0 if ll <= tol else 0.0)
                w[i, p] = 0.0
                dw[i, 0, p] = 0.0
                dw[i, 1, p] = 0.0
                dw[i, 2, p] = 0.0
        for e in range(ne):
            a, b = edges[e, 0], edges[e, 1]
            dx, dy, dz = edge_vec[e, 0], edge_vec[e, 1], edge_vec[e, 2]
            for p in range(lanes):
                ax, ay, az = ex[a, p], ey[a, p], ez[a, p]
                bx, by, bz = ex[b, p], ey[b, p], ez[b, p]
                kx = dy * bz - dz * by
                ky = dz * bx - dx * bz
                kz = dx * by - dy * bx
                cn = np.sqrt(kx * kx + ky * ky + kz * kz)
                dab = ax * bx + ay * by + az * bz
                th = atan2(cn, dab)
                la, lb = el[a, p], el[b, p]
                lab = la * lb
                labs = lab if lab > 0.0 else 1.0
                kk = _theta_over_sin(th, cn, labs) / labs
                qf = _dkappa_factor(th, cn, dab, labs) / (labs * labs)
                ia = 1.0 / (la * la if la > 0.0 else 1.0)
                ib = 1.0 / (lb * lb if lb > 0.0 else 1.0)
                vax, vay, vaz = ax * ia, ay * ia, az * ia
                vbx, vby, vbz = bx * ib, by * ib, bz * ib
                ux, uy, uz = vax - vbx, vay - vby, vaz - vbz
                kap[e, p] = kk
                gkx[e, p] = qf * (ky * uz - kz * uy) + kk * (vax + vbx)
                gky[e, p] = qf * (kz * ux - kx * uz) + kk * (vay + vby)
                gkz[e, p] = qf * (kx * uy - ky * ux) + kk * (vaz + vbz)
        for t in range(nt):
            i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
            e0, e1, e2 = face_edges[t, 0], face_edges[t, 1], face_edges[t, 2]
            nx, ny, nz = normals[t, 0], normals[t, 1], normals[t, 2]
            m0x, m0y, m0z = face_m[t, 0, 0], face_m[t, 0, 1], face_m[t, 0, 2]
            m1x, m1y, m1z = face_m[t, 1, 0], face_m[t, 1, 1], face_m[t, 1, 2]
            m2x, m2y, m2z = face_m[t, 2, 0], face_m[t, 2, 1], face_m[t, 2, 2]
            t0, t1, t2 = tol * face_len[t, 0], tol * face_len[t, 1], tol * face_len[t, 2]
            anyneed = 0.0
            for p in range(lanes):
                h = ex[i0, p] * nx + ey[i0, p] * ny + ez[i0, p] * nz
                s0 = ex[i2, p] * m0x + ey[i2, p] * m0y + ez[i2, p] * m0z
                s1 = ex[i0, p] * m1x + ey[i0, p] * m1y + ez[i0, p] * m1z
                s2 = ex[i1, p] * m2x + ey[i1, p] * m2y + ez[i1, p] * m2z
                k0, k1, k2 = kap[e0, p], kap[e1, p], kap[e2, p]
                sg = k0 * s0 + k1 * s1 + k2 * s2
                gsx = s0 * gkx[e0, p] + s1 * gkx[e1, p] + s2 * gkx[e2, p] - (k0 * m0x + k1 * m1x + k2 * m2x)
                gsy = s0 * gky[e0, p] + s1 * gky[e1, p] + s2 * gky[e2, p] - (k0 * m0y + k1 * m1y + k2 * m2y)
                gsz = s0 * gkz[e0, p] + s1 * gkz[e1, p] + s2 * gkz[e2, p] - (k0 * m0z + k1 * m1z + k2 * m2z)
                hs = h if h != 0.0 else 1e-300
                ih = 1.0 / hs
                sg = sg * ih
                inside = s0 > 0.0 and s1 > 0.0 and s2 > 0.0
                lmin = min(el[i0, p], min(el[i1, p], el[i2, p]))
                nd = 1.0 if (abs(h) < PLANE_TOL * lmin and not inside) else 0.0
                onf = abs(h) <= tol and s0 >= -t0 and s1 >= -t1 and s2 >= -t2
                special[p] = max(special[p], 1.0 if onf else 0.0)
                hb[p] = h
                s0b[p] = s0
                s1b[p] = s1
                s2b[p] = s2
                sig[p] = sg
                dsx[p] = (gsx + sg * nx) * ih
                dsy[p] = (gsy + sg * ny) * ih
                dsz[p] = (gsz + sg * nz) * ih
                need[p] = nd
                anyneed = max(anyneed, nd)
            if anyneed > 0.0:
                for p in range(lanes):
                    if need[p] > 0.0:
                        h, d0, d1, d2, a0, a1, a2, b0, b1, b2 = _plane_params(
                            ex[i0, p], ey[i0, p], ez[i0, p], ex[i1, p], ey[i1, p], ez[i1, p],
                            ex[i2, p], ey[i2, p], ez[i2, p], nx, ny, nz, face_d[t], face_m[t], face_len[t])
                        sv, gx, gy, gz = _plane_sum_grad(h, d0, d1, d2, a0, a1, a2, b0, b1, b2, nx, ny, nz,
                                                         face_d[t], face_m[t], face_len[t])
                        sig[p] = h * sv
                        dsx[p] = -sv * nx + h * gx
                        dsy[p] = -sv * ny + h * gy
                        dsz[p] = -sv * nz + h * gz
            g00, g01, g02 = face_g[t, 0, 0], face_g[t, 0, 1], face_g[t, 0, 2]
            g11, g12, g22 = face_g[t, 1, 1], face_g[t, 1, 2], face_g[t, 2, 2]
            inv = 0.5 / area2[t]
            for p in range(lanes):
                k0, k1, k2 = kap[e0, p], kap[e1, p], kap[e2, p]
                a0x, a0y, a0z = gkx[e0, p], gky[e0, p], gkz[e0, p]
                a1x, a1y, a1z = gkx[e1, p], gky[e1, p], gkz[e1, p]
                a2x, a2y, a2z = gkx[e2, p], gky[e2, p], gkz[e2, p]
                h = hb[p]
                sg = sig[p]
                gx, gy, gz = dsx[p], dsy[p], dsz[p]
                for k in range(3):
                    if k == 0:
                        i, sk, mx, my, mz = i0, s0b[p], m0x, m0y, m0z
                        ga, gb, gc = g00, g01, g02
                    elif k == 1:
                        i, sk, mx, my, mz = i1, s1b[p], m1x, m1y, m1z
                        ga, gb, gc = g01, g11, g12
                    else:
                        i, sk, mx, my, mz = i2, s2b[p], m2x, m2y, m2z
                        ga, gb, gc = g02, g12, g22
                    kg = k0 * ga + k1 * gb + k2 * gc
                    w[i, p] += (sk * sg + h * kg) * inv
                    dw[i, 0, p] += (-mx * sg + sk * gx - kg * nx + h * (ga * a0x + gb * a1x + gc * a2x)) * inv
                    dw[i, 1, p] += (-my * sg + sk * gy - kg * ny + h * (ga * a0y + gb * a1y + gc * a2y)) * inv
                    dw[i, 2, p] += (-mz * sg + sk * gz - kg * nz + h * (ga * a0z + gb * a1z + gc * a2z)) * inv
        for p in range(lanes):
            wsum[p] = 0.0
            wgx[p] = 0.0
            wgy[p] = 0.0
            wgz[p] = 0.0
        for i in range(nv):
            for p in range(lanes):
                wsum[p] += w[i, p]
                wgx[p] += dw[i, 0, p]
                wgy[p] += dw[i, 1, p]
                wgz[p] += dw[i, 2, p]
        for p in range(lanes):
            wsum[p] = np.nan if special[p] > 0.0 else 1.0 / wsum[p]  # NaN rows on the cage
        m = min(lanes, n - p0)
        for i in range(nv):  # lanes innermost: consecutive points are adjacent in grad_out
            for p in range(m):
                iw = wsum[p]
                ph = w[i, p] * iw
                grad_out[i, p0 + p, 0] = (dw[i, 0, p] - ph * wgx[p]) * iw
                grad_out[i, p0 + p, 1] = (dw[i, 1, p] - ph * wgy[p]) * iw
                grad_out[i, p0 + p, 2] = (dw[i, 2, p] - ph * wgz[p]) * iw


def gradient_rows(pts, g, tol):
    """(V, 3, n) unit-frame gradients at unit-frame points (grad phi in the caller's units is this / scale),
    NaN within ``tol`` of the cage: the compiled :func:`gcdeform.plain.mvc.gradient_rows`, analytic."""
    out = np.empty((len(g.vertices), len(pts), 3))
    if len(pts):
        run_workers(_gradient_kernel, _workers(len(pts)), pts, g.unit_vertices, g.edges, g.edge_vec, g.faces,
                    g.face_edges, g.normals, g.area2, g.face_d, g.face_m, g.face_len, g.face_g, tol, LANES, out)
    return out.transpose(0, 2, 1)
