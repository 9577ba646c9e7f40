r"""Analytic gradients of the 3D coordinates, the Jacobian of the deformation and its distortion.

.. math::

    DF(\eta) = \sum_i v'_i\, \nabla\phi_i(\eta)^T + \sum_j s_j n'_j\, \nabla\psi_j(\eta)^T

Gradients, per face with the notation of :mod:`gcdeform.green3d`
(e_k = x_k - eta, J_k = e_b x e_a, q_k = l_a l_b + e_a.e_b for edge k from
corner a = k+1 to b = k+2, m_k = N x d_k, w the face's vector term):

- grad psi_f = -w
- grad C_k = (e_a/l_a + e_b/l_b) / (4 pi q_k)
- grad omega = -(1/4pi) sum_k J_k (l_a + l_b) / (l_a l_b q_k)
  (the Biot-Savart field of the face's boundary)
- grad phi_{x_k} += ( -(N.J_k) grad omega + sum_m (m_m.J_k) grad C_m + w x d_k ) / 2A

(the last term is the derivative of J_k = x_b x x_a - eta x d_k with w fixed).
``tests/test_jacobian.py`` checks all of them against finite differences.

The gradients are computed chunk by chunk from the rest positions, never stored
for the whole mesh; each chunk's Jacobians for all poses come from one matrix
product with the deformed cages' ``[v'; s n']`` rows, like :func:`gcdeform.deform`.
"""

import numpy as np
from numba import njit, prange

from . import _jit  # noqa: F401  (threading layer)

from ._simdmath import atan2, log_inplace
from .deformation import deform_basis
from .green3d import LANES, CageGeometry

_INV4PI = 1.0 / (4.0 * np.pi)
_INV2PI = 1.0 / (2.0 * np.pi)


@njit(cache=True, parallel=True)
def _gradient_kernel(points, cv, edges, edge_vec, edge_len, faces, face_edges, face_sigma,
                     normals, area2, face_m, lanes, grad_out):
    """grad_out (V+T, N, 3): rows 0..V-1 grad phi_i, rows V.. grad psi_j, for ``points`` (N,3)."""
    n = points.shape[0]
    nv = cv.shape[0]
    ne = edges.shape[0]
    nt = faces.shape[0]
    nblocks = (n + lanes - 1) // lanes
    nworkers = min(nblocks, 64)
    for worker in prange(nworkers):
        px = np.empty(lanes)
        py = np.empty(lanes)
        pz = np.empty(lanes)
        ex = np.empty((nv, lanes))
        ey = np.empty((nv, lanes))
        ez = np.empty((nv, lanes))
        el = np.empty((nv, lanes))
        dot = np.empty((ne, lanes))
        cx = np.empty((ne, lanes))
        cy = np.empty((ne, lanes))
        cz = np.empty((ne, lanes))
        clog = np.empty((ne, lanes))
        gcx = np.empty((ne, lanes))  # grad C_e
        gcy = np.empty((ne, lanes))
        gcz = np.empty((ne, lanes))
        tom = np.empty((ne, lanes))  # (l_a + l_b) / (4 pi l_a l_b q_e)
        mant = np.empty(ne * lanes, dtype=np.int64)
        expo = np.empty(ne * lanes)
        gphi = np.empty((nv, 3, lanes))
        gpsi = np.empty((nt, 3, lanes))
        for blk in range(worker, nblocks, nworkers):
            p0 = blk * lanes
            for p in range(lanes):
                q = min(p0 + p, n - 1)
                px[p] = points[q, 0]
                py[p] = points[q, 1]
                pz[p] = points[q, 2]
            for i in range(nv):
                vx, vy, vz = cv[i, 0], cv[i, 1], cv[i, 2]
                for p in range(lanes):
                    dx = vx - px[p]
                    dy = vy - py[p]
                    dz = vz - pz[p]
                    ex[i, p] = dx
                    ey[i, p] = dy
                    ez[i, p] = dz
                    el[i, p] = np.sqrt(dx * dx + dy * dy + dz * dz)
                    gphi[i, 0, p] = 0.0
                    gphi[i, 1, p] = 0.0
                    gphi[i, 2, p] = 0.0
            for e in range(ne):
                a, b = edges[e, 0], edges[e, 1]
                dx, dy, dz = edge_vec[e, 0], edge_vec[e, 1], edge_vec[e, 2]
                dl = edge_len[e]
                for p in range(lanes):
                    ax, ay, az = ex[a, p], ey[a, p], ez[a, p]
                    bx, by, bz = ex[b, p], ey[b, p], ez[b, p]
                    la, lb = el[a, p], el[b, p]
                    dab = ax * bx + ay * by + az * bz
                    kx = dy * az - dz * ay
                    ky = dz * ax - dx * az
                    kz = dx * ay - dy * ax
                    k2 = kx * kx + ky * ky + kz * kz
                    lalb = la * lb
                    qq = lalb + dab if dab >= 0.0 else k2 / (lalb - dab)
                    qq = qq if qq > 0.0 else 1e-300  # on the edge: rows are meaningless anyway
                    r = la + lb + dl
                    dot[e, p] = dab
                    cx[e, p] = kx
                    cy[e, p] = ky
                    cz[e, p] = kz
                    clog[e, p] = r * r / (2.0 * qq)
                    s = _INV4PI / qq
                    gcx[e, p] = s * (ax / la + bx / lb)
                    gcy[e, p] = s * (ay / la + by / lb)
                    gcz[e, p] = s * (az / la + bz / lb)
                    tom[e, p] = s * (la + lb) / lalb
            log_inplace(clog.reshape(ne * lanes), mant, expo)
            for e in range(ne):
                s = _INV4PI / edge_len[e]
                for p in range(lanes):
                    clog[e, p] *= s
            for t in range(nt):
                i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
                e0, e1, e2 = face_edges[t, 0], face_edges[t, 1], face_edges[t, 2]
                s0, s1, s2 = face_sigma[t, 0], face_sigma[t, 1], face_sigma[t, 2]
                nx, ny, nz = normals[t, 0], normals[t, 1], normals[t, 2]
                m0x, m0y, m0z = face_m[t, 0, 0], face_m[t, 0, 1], face_m[t, 0, 2]
                m1x, m1y, m1z = face_m[t, 1, 0], face_m[t, 1, 1], face_m[t, 1, 2]
                m2x, m2y, m2z = face_m[t, 2, 0], face_m[t, 2, 1], face_m[t, 2, 2]
                # d_k = x_{k+1} - x_{k+2} = N-rotated m_k: m_k = N x d_k  =>  d_k = m_k x N
                d0x, d0y, d0z = m0y * nz - m0z * ny, m0z * nx - m0x * nz, m0x * ny - m0y * nx
                d1x, d1y, d1z = m1y * nz - m1z * ny, m1z * nx - m1x * nz, m1x * ny - m1y * nx
                d2x, d2y, d2z = m2y * nz - m2z * ny, m2z * nx - m2x * nz, m2x * ny - m2y * nx
                a2 = area2[t]
                inv2a = 1.0 / a2
                for p in range(lanes):
                    h = ex[i0, p] * nx + ey[i0, p] * ny + ez[i0, p] * nz
                    l0, l1, l2 = el[i0, p], el[i1, p], el[i2, p]
                    den = l0 * l1 * l2 + dot[e2, p] * l2 + dot[e1, p] * l1 + dot[e0, p] * l0
                    om = atan2(a2 * h, den) * _INV2PI
                    c0, c1, c2 = clog[e0, p], clog[e1, p], clog[e2, p]
                    j0x, j0y, j0z = s0 * cx[e0, p], s0 * cy[e0, p], s0 * cz[e0, p]
                    j1x, j1y, j1z = s1 * cx[e1, p], s1 * cy[e1, p], s1 * cz[e1, p]
                    j2x, j2y, j2z = s2 * cx[e2, p], s2 * cy[e2, p], s2 * cz[e2, p]
                    jn0 = j0x * nx + j0y * ny + j0z * nz
                    jn1 = j1x * nx + j1y * ny + j1z * nz
                    jn2 = j2x * nx + j2y * ny + j2z * nz
                    wx = -om * nx + c0 * m0x + c1 * m1x + c2 * m2x
                    wy = -om * ny + c0 * m0y + c1 * m1y + c2 * m2y
                    wz = -om * nz + c0 * m0z + c1 * m1z + c2 * m2z
                    # grad psi_t = -w
                    gpsi[t, 0, p] = -wx
                    gpsi[t, 1, p] = -wy
                    gpsi[t, 2, p] = -wz
                    t0, t1, t2 = tom[e0, p], tom[e1, p], tom[e2, p]
                    gox = -(t0 * j0x + t1 * j1x + t2 * j2x)
                    goy = -(t0 * j0y + t1 * j1y + t2 * j2y)
                    goz = -(t0 * j0z + t1 * j1z + t2 * j2z)
                    g0x, g0y, g0z = gcx[e0, p], gcy[e0, p], gcz[e0, p]
                    g1x, g1y, g1z = gcx[e1, p], gcy[e1, p], gcz[e1, p]
                    g2x, g2y, g2z = gcx[e2, p], gcy[e2, p], gcz[e2, p]
                    # corner k: (-(N.J_k) grad om + sum_m (m_m.J_k) grad C_m + w x d_k) / 2A
                    for k in range(3):
                        if k == 0:
                            jx, jy, jz, jn, i = j0x, j0y, j0z, jn0, i0
                            dx, dy, dz = d0x, d0y, d0z
                        elif k == 1:
                            jx, jy, jz, jn, i = j1x, j1y, j1z, jn1, i1
                            dx, dy, dz = d1x, d1y, d1z
                        else:
                            jx, jy, jz, jn, i = j2x, j2y, j2z, jn2, i2
                            dx, dy, dz = d2x, d2y, d2z
                        a0 = m0x * jx + m0y * jy + m0z * jz
                        a1 = m1x * jx + m1y * jy + m1z * jz
                        a2_ = m2x * jx + m2y * jy + m2z * jz
                        gphi[i, 0, p] += (-jn * gox + a0 * g0x + a1 * g1x + a2_ * g2x + (wy * dz - wz * dy)) * inv2a
                        gphi[i, 1, p] += (-jn * goy + a0 * g0y + a1 * g1y + a2_ * g2y + (wz * dx - wx * dz)) * inv2a
                        gphi[i, 2, p] += (-jn * goz + a0 * g0z + a1 * g1z + a2_ * g2z + (wx * dy - wy * dx)) * inv2a
            for p in range(lanes):
                q = p0 + p
                if q < n:
                    for i in range(nv):
                        grad_out[i, q, 0] = gphi[i, 0, p]
                        grad_out[i, q, 1] = gphi[i, 1, p]
                        grad_out[i, q, 2] = gphi[i, 2, p]
                    for t in range(nt):
                        grad_out[nv + t, q, 0] = gpsi[t, 0, p]
                        grad_out[nv + t, q, 1] = gpsi[t, 1, p]
                        grad_out[nv + t, q, 2] = gpsi[t, 2, p]


def green_gradients_3d(points, vertices, faces, *, cage=None):
    """Analytic gradients of the 3D Green Coordinates.

    points (N,3), cage (V,3)/(T,3) -> (dphi (N,V,3), dpsi (N,T,3)), with
    ``dphi[n, i] = grad phi_i(points[n])``. Memory is N x (V+T) x 3 doubles:
    for whole meshes use :func:`jacobians`, which works chunk by chunk.

    Example
    -------
    >>> import gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> dphi, dpsi = gcdeform.green_gradients_3d([[0.5, 0.5, 0.5]], v, f)
    >>> bool(abs(dphi.sum(axis=1)).max() < 1e-12)   # grad of sum phi = grad 1 = 0
    True
    """
    g = cage if cage is not None else CageGeometry(vertices, faces)
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    grad = _gradients(pts, g)
    nv = len(g.vertices)
    return np.ascontiguousarray(grad[:nv].transpose(1, 0, 2)), np.ascontiguousarray(grad[nv:].transpose(1, 0, 2))


def _gradients(pts, g):
    out = np.empty((len(g.vertices) + len(g.faces), len(pts), 3))
    if len(pts):
        _gradient_kernel(pts, g.vertices, g.edges, g.edge_vec, g.edge_len, g.faces, g.face_edges,
                         g.face_edge_sigma, g.normals, g.area2, g.face_m, LANES, out)
    return out


def _gradient_rows_2d(pts, g):
    from .green2d import green_coordinates_2d

    _, _, dphi, dpsi, _ = green_coordinates_2d(pts, g.vertices, g.edges, cage=g, gradients=True, on_cage="mask")
    return np.concatenate([dphi.transpose(1, 0, 2), dpsi.transpose(1, 0, 2)])


def jacobians(points, rest_vertices, faces, deformed_vertices, *, exit_face=None, on_surface=None,
              chunk_size=2048, progress=None):
    """Jacobians DF of the deformation at ``points`` for one or several deformed cages.

    3D: points (N,3), rest cage (V,3), faces (T,3), deformed (V,3) or (K,V,3);
    2D: the same with (N,2), (V,2), edges (E,2). Returns (N,d,d) or (K,N,d,d)
    with ``DF[..., r, c] = d F_r / d eta_c``. Gradients are computed
    ``chunk_size`` points at a time (bounded memory).

    ``exit_face`` (N,) (from :func:`gcdeform.coordinates.bind_points`, -1 inside)
    adds the gradients of the exit-face continuation for exterior points;
    rows where ``on_surface`` is set are NaN (the Jacobian is singular on the
    cage's edges; there is no one-sided value to report).

    Example
    -------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> J = gcdeform.jacobians([[0.5, 0.5, 0.5]], v, f, 2.0 * v)
    >>> bool(np.allclose(J, 2.0 * np.eye(3)))
    True
    """
    from .exterior import extension_gradients

    d = np.shape(rest_vertices)[-1]
    if d == 2:
        from .green2d import CageGeometry2D

        g = CageGeometry2D(rest_vertices, faces)
        cells, rows_of = g.edges, _gradient_rows_2d
    else:
        g = CageGeometry(rest_vertices, faces)
        cells, rows_of = g.faces, _gradients
    nv = len(g.vertices)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    single = new.ndim == 2
    stack = new[None] if single else new
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, d)
    basis = deform_basis(g.vertices, stack, cells)  # (K, V+T, d)
    k = len(stack)
    bt = np.ascontiguousarray(basis.transpose(0, 2, 1).reshape(k * d, -1))  # (K*d, V+T)
    out = np.empty((k, len(pts), d, d))
    for s in range(0, len(pts), chunk_size):
        e = min(len(pts), s + chunk_size)
        grad = rows_of(pts[s:e], g)  # (V+T, c, d)
        if exit_face is not None:
            ext = np.flatnonzero(exit_face[s:e] >= 0)
            if ext.size:
                r = exit_face[s:e][ext]
                da, dh = extension_gradients(g.vertices, cells, r)
                for c in range(cells.shape[1]):
                    np.add.at(grad, (cells[r, c], ext), da[:, c])
                np.add.at(grad, (nv + r, ext), dh)
        jj = bt @ grad.reshape(grad.shape[0], -1)  # (K*d, c*d): [k*d+r, p*d+c]
        out[:, s:e] = jj.reshape(k, d, e - s, d).transpose(0, 2, 1, 3)
        if progress is not None:
            progress(e, len(pts))
    if on_surface is not None:
        out[:, np.asarray(on_surface, bool)] = np.nan
    return out[0] if single else out


def signed_singular_values(jac):
    """Singular values sigma_1 >= sigma_2 >= |sigma_3| of (..., d, d) Jacobians,
    with the last one negative where det < 0 (the map folds space there)."""
    s = np.linalg.svd(jac, compute_uv=False)
    det = np.linalg.det(jac)
    s[..., -1] *= np.where(det < 0, -1.0, 1.0)
    return s


def distortion(jac):
    """Per-point distortion metrics of (..., d, d) Jacobians, as a dict of arrays.

    - ``conformal``: K = sigma_1 / |sigma_d| (1 for a similarity)
    - ``det``: det DF (<= 0: inverted)
    - ``isometric``: max(sigma_1, 1/|sigma_d|) (1 for a rigid motion)
    - ``symmetric_dirichlet``: sum(sigma^2 + sigma^-2) (2d for a rigid motion)
    """
    s = signed_singular_values(jac)
    a = np.abs(s)
    with np.errstate(divide="ignore", invalid="ignore"):
        return dict(
            singular_values=s,
            conformal=a[..., 0] / a[..., -1],
            det=np.linalg.det(jac),
            isometric=np.maximum(a[..., 0], 1.0 / a[..., -1]),
            symmetric_dirichlet=np.sum(a**2 + a**-2.0, axis=-1),
        )
