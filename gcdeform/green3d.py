r"""The 3D Green Coordinates kernel.

For a closed, outward-oriented triangle cage and points eta, the coordinates are

.. math::

    \psi_j(\eta) = \frac{1}{4\pi}\int_{t_j} \frac{dA}{|x-\eta|}, \qquad
    \phi_i(\eta) = \sum_{t \ni v_i} \int_t \Gamma_i(x)\,
                   \frac{n_t\cdot(x-\eta)}{4\pi|x-\eta|^3}\, dA

with Gamma_i the hat function of vertex i. Inside the cage
``sum_i phi_i = 1`` and ``sum_i phi_i v_i + sum_j psi_j n_j = eta``; outside both
sums vanish.

Closed form (``shared/spec/green-coordinates.md``): per face with corners x_k,
e_k = x_k - eta, l_k = |e_k|, unit normal N, doubled area 2A, height h = e_0.N,

- omega = atan2(2A h, l0 l1 l2 + (e0.e1) l2 + (e0.e2) l1 + (e1.e2) l0) / 2pi
  (signed solid angle / 4pi; note e0.(e1 x e2) = 2A h exactly),
- per edge k (from corner a = k+1 to b = k+2), d_k = x_a - x_b, R = l_a + l_b:
  C_k = log((R+|d|)/(R-|d|)) / (4 pi |d|) and J_k = e_b x e_a,
- psi = -omega h - sum_k C_k (J_k.N), w = -omega N + sum_k C_k (N x d_k),
  phi_{x_k} += (w.J_k) / 2A, and grad psi = -w.

What makes it robust and fast:

- R - |d| cancels near the edge. Since R^2 - |d|^2 = 2 (l_a l_b + e_a.e_b) and
  (l_a l_b)^2 - (e_a.e_b)^2 = |e_a x e_b|^2, the log argument is
  (R+|d|)^2 / (2q) with q = l_a l_b + e_a.e_b when e_a.e_b >= 0 and
  q = |e_a x e_b|^2 / (l_a l_b - e_a.e_b) otherwise: no cancellation anywhere.
  The cross product is taken as d x e_a (d exact from the cage).
- Per point, l_k is computed once per cage vertex, and the log and cross product
  once per undirected edge (shared by its two faces), so a face costs one atan2
  and, on average, 1.5 logs.
- Points are processed in blocks of ``LANES`` (one AVX-512 register); every inner
  loop runs over the lanes with branch-free arithmetic (see ``_simdmath``), so
  LLVM vectorizes the whole kernel. Two threads share the blocks.
- A point within ``surface_tol`` of a vertex, an edge or the inside of a face is
  flagged (the integrals are singular there) and its row is left at zero.
"""

import numpy as np
from numba import njit, prange

from . import _jit  # noqa: F401  (threading layer)

from ._simdmath import atan2, log_inplace
from .cage import as_cage, bounding_diagonal, face_cross, unique_edges

LANES = 16  # points per block; a runtime value so that LLVM vectorizes, not unrolls
_INV4PI = 1.0 / (4.0 * np.pi)
_INV2PI = 1.0 / (2.0 * np.pi)


class PointsOnCageError(ValueError):
    """Some points lie on the cage surface, where the coordinates are singular.

    ``indices`` holds their row numbers in the input.
    """

    def __init__(self, indices, tol):
        self.indices = np.asarray(indices)
        shown = ", ".join(str(i) for i in self.indices[:5])
        more = ", ..." if self.indices.size > 5 else ""
        super().__init__(
            f"{self.indices.size} point(s) lie on the cage surface (within {tol:g} x cage "
            f"diagonal): indices {shown}{more}"
        )


class CageGeometry:
    """The per-cage constants the kernel reads, computed once per cage.

    All arrays are float64 / int64, C-contiguous.
    """

    def __init__(self, vertices, faces):
        v, f = as_cage(vertices, faces)
        self.vertices, self.faces = v, f
        self.edges, self.face_edges, sign = unique_edges(f)
        # J_k = e_b x e_a = -sign_k * c_e, with c_e = e_lo x e_hi stored per edge.
        self.face_edge_sigma = np.ascontiguousarray(-sign)
        self.edge_vec = np.ascontiguousarray(v[self.edges[:, 0]] - v[self.edges[:, 1]])
        self.edge_len = np.linalg.norm(self.edge_vec, axis=1)
        cross = face_cross(v, f)
        area2 = np.linalg.norm(cross, axis=1)
        self.area2 = area2
        self.normals = np.ascontiguousarray(cross / area2[:, None])
        # m_k = N x d_k, d_k = x_{k+1} - x_{k+2}: the edge terms of w.
        d = v[f[:, [1, 2, 0]]] - v[f[:, [2, 0, 1]]]  # (T,3,3)
        self.face_m = np.ascontiguousarray(np.cross(self.normals[:, None, :], d))
        self.diagonal = bounding_diagonal(v)


@njit(cache=True, parallel=True)
def _kernel(points, cv, edges, edge_vec, edge_len, faces, face_edges, face_sigma,
            normals, area2, face_m, tol, lanes, phi_out, psi_out, on_cage):
    """Fill phi_out (N,V), psi_out (N,T) and on_cage (N,) for ``points`` (N,3)."""
    n = points.shape[0]
    nv = cv.shape[0]
    ne = edges.shape[0]
    nt = faces.shape[0]
    nblocks = (n + lanes - 1) // lanes
    nworkers = min(nblocks, 64)
    tol2 = tol * tol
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
        mant = np.empty(ne * lanes, dtype=np.int64)
        expo = np.empty(ne * lanes)
        phi = np.empty((nv, lanes))
        psi = np.empty((nt, lanes))
        flag = np.empty(lanes)
        for blk in range(worker, nblocks, nworkers):
            p0 = blk * lanes
            for p in range(lanes):
                q = min(p0 + p, n - 1)  # pad the last block with its last point
                px[p] = points[q, 0]
                py[p] = points[q, 1]
                pz[p] = points[q, 2]
                flag[p] = 0.0
            # per cage vertex: e = x - eta, l = |e|
            for i in range(nv):
                vx, vy, vz = cv[i, 0], cv[i, 1], cv[i, 2]
                for p in range(lanes):
                    dx = vx - px[p]
                    dy = vy - py[p]
                    dz = vz - pz[p]
                    l2 = dx * dx + dy * dy + dz * dz
                    ex[i, p] = dx
                    ey[i, p] = dy
                    ez[i, p] = dz
                    el[i, p] = np.sqrt(l2)
                    flag[p] = max(flag[p], 1.0 if l2 <= tol2 else 0.0)
                    phi[i, p] = 0.0
            # per undirected edge (a, b): e_a.e_b, c = e_a x e_b = d x e_a, log argument
            for e in range(ne):
                a, b = edges[e, 0], edges[e, 1]
                dx, dy, dz = edge_vec[e, 0], edge_vec[e, 1], edge_vec[e, 2]
                dl = edge_len[e]
                etol2 = tol2 * dl * dl
                for p in range(lanes):
                    ax, ay, az = ex[a, p], ey[a, p], ez[a, p]
                    dab = ax * ex[b, p] + ay * ey[b, p] + az * ez[b, p]
                    kx = dy * az - dz * ay
                    ky = dz * ax - dx * az
                    kz = dx * ay - dy * ax
                    k2 = kx * kx + ky * ky + kz * kz
                    lalb = el[a, p] * el[b, p]
                    qq = lalb + dab if dab >= 0.0 else k2 / (lalb - dab)
                    r = el[a, p] + el[b, p] + dl
                    dot[e, p] = dab
                    cx[e, p] = kx
                    cy[e, p] = ky
                    cz[e, p] = kz
                    near = dab < 0.0 and k2 <= etol2
                    flag[p] = max(flag[p], 1.0 if near else 0.0)
                    # keep the log argument finite on flagged points (their rows are dropped)
                    clog[e, p] = r * r / (2.0 * qq) if qq > 0.0 else 1.0
            log_inplace(clog.reshape(ne * lanes), mant, expo)
            for e in range(ne):
                s = _INV4PI / edge_len[e]
                for p in range(lanes):
                    clog[e, p] *= s
            # per face: solid angle, psi, w and the three phi contributions
            for t in range(nt):
                i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
                e0, e1, e2 = face_edges[t, 0], face_edges[t, 1], face_edges[t, 2]
                s0, s1, s2 = face_sigma[t, 0], face_sigma[t, 1], face_sigma[t, 2]
                nx, ny, nz = normals[t, 0], normals[t, 1], normals[t, 2]
                m0x, m0y, m0z = face_m[t, 0, 0], face_m[t, 0, 1], face_m[t, 0, 2]
                m1x, m1y, m1z = face_m[t, 1, 0], face_m[t, 1, 1], face_m[t, 1, 2]
                m2x, m2y, m2z = face_m[t, 2, 0], face_m[t, 2, 1], face_m[t, 2, 2]
                a2 = area2[t]
                inv2a = 1.0 / a2
                for p in range(lanes):
                    h = ex[i0, p] * nx + ey[i0, p] * ny + ez[i0, p] * nz
                    l0, l1, l2 = el[i0, p], el[i1, p], el[i2, p]
                    den = l0 * l1 * l2 + dot[e2, p] * l2 + dot[e1, p] * l1 + dot[e0, p] * l0
                    om = atan2(a2 * h, den) * _INV2PI
                    near = abs(h) <= tol and den < 0.0
                    flag[p] = max(flag[p], 1.0 if near else 0.0)
                    c0, c1, c2 = clog[e0, p], clog[e1, p], clog[e2, p]
                    # J_k = sigma_k c_{e_k}
                    j0x, j0y, j0z = s0 * cx[e0, p], s0 * cy[e0, p], s0 * cz[e0, p]
                    j1x, j1y, j1z = s1 * cx[e1, p], s1 * cy[e1, p], s1 * cz[e1, p]
                    j2x, j2y, j2z = s2 * cx[e2, p], s2 * cy[e2, p], s2 * cz[e2, p]
                    jn0 = j0x * nx + j0y * ny + j0z * nz
                    jn1 = j1x * nx + j1y * ny + j1z * nz
                    jn2 = j2x * nx + j2y * ny + j2z * nz
                    psi[t, p] = -om * h - (c0 * jn0 + c1 * jn1 + c2 * jn2)
                    wx = -om * nx + c0 * m0x + c1 * m1x + c2 * m2x
                    wy = -om * ny + c0 * m0y + c1 * m1y + c2 * m2y
                    wz = -om * nz + c0 * m0z + c1 * m1z + c2 * m2z
                    phi[i0, p] += (wx * j0x + wy * j0y + wz * j0z) * inv2a
                    phi[i1, p] += (wx * j1x + wy * j1y + wz * j1z) * inv2a
                    phi[i2, p] += (wx * j2x + wy * j2y + wz * j2z) * inv2a
            for p in range(lanes):
                q = p0 + p
                if q < n:
                    on_cage[q] = flag[p] > 0.0
                    for i in range(nv):
                        phi_out[q, i] = phi[i, p]
                    for t in range(nt):
                        psi_out[q, t] = psi[t, p]


def green_coordinates_3d(points, vertices, faces, *, dtype=np.float64, surface_tol=1e-12,
                         on_cage="raise", chunk_size=16384, progress=None, cage=None):
    """3D Green Coordinates of ``points`` w.r.t. a closed triangle cage.

    Parameters
    ----------
    points : (N,3) array_like
    vertices : (V,3) array_like, the cage vertices.
    faces : (T,3) int array_like, counter-clockwise seen from outside.
    dtype : float64 (default) or float32 -- storage of the result only; the
        computation is always float64.
    surface_tol : points closer than ``surface_tol * diag`` (cage bounding box
        diagonal) to the cage surface are on the cage.
    on_cage : ``"raise"`` -> :class:`PointsOnCageError` naming them;
        ``"mask"`` -> also return a boolean (N,) mask; their rows are zero.
    chunk_size : points per kernel call (bounds the time between progress
        callbacks and Ctrl-C checks; memory is bounded regardless).
    progress : optional callable ``progress(done, total)``.
    cage : optional precomputed :class:`CageGeometry` for ``vertices, faces``.

    Returns
    -------
    phi : (N,V) ndarray, psi : (N,T) ndarray [, on_cage : (N,) bool]

    Inside the cage ``phi.sum(1) == 1`` and ``phi @ V + psi @ n == points``.

    Example
    -------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> phi, psi = gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f)
    >>> round(float(phi.sum()), 12)
    1.0
    """
    if on_cage not in ("raise", "mask"):
        raise ValueError(f"on_cage must be 'raise' or 'mask', got {on_cage!r}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float64, np.float32):
        raise ValueError(f"dtype must be float64 or float32, got {dtype}")
    g = cage if cage is not None else CageGeometry(vertices, faces)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points contain NaN or inf")
    n = pts.shape[0]
    phi = np.empty((n, g.vertices.shape[0]), dtype=dtype)
    psi = np.empty((n, g.faces.shape[0]), dtype=dtype)
    mask = np.zeros(n, dtype=np.bool_)
    tol = surface_tol * g.diagonal
    for s in range(0, n, chunk_size):
        e = min(n, s + chunk_size)
        _kernel(pts[s:e], g.vertices, g.edges, g.edge_vec, g.edge_len, g.faces, g.face_edges,
                g.face_edge_sigma, g.normals, g.area2, g.face_m, tol, LANES, phi[s:e], psi[s:e], mask[s:e])
        if progress is not None:
            progress(e, n)
    phi[mask] = 0.0
    psi[mask] = 0.0
    if on_cage == "mask":
        return phi, psi, mask
    if mask.any():
        raise PointsOnCageError(np.flatnonzero(mask), surface_tol)
    return phi, psi
