r"""3D Green Coordinates in plain numpy: :mod:`gcdeform.kernels.green3d` without a compiler.

The spec's closed form (``shared/spec/green-coordinates.md``), one stage per
function, each an array expression over a chunk of points (n) and the cage's
vertices (V), undirected edges (E) or faces (T). With e_k = x_k - eta the
corners of a face seen from the point, l_k = |e_k|, N the unit normal, 2A the
doubled area and h = e_0.N:

.. math::

    \omega = \frac{1}{2\pi}\operatorname{atan2}\big(e_0\cdot(e_1\times e_2),\;
             l_0 l_1 l_2 + (e_0\cdot e_1) l_2 + (e_0\cdot e_2) l_1 + (e_1\cdot e_2) l_0\big)

    C_k = \frac{1}{4\pi|d_k|}\log\frac{(R + |d_k|)^2}{2q}, \quad R = l_a + l_b, \quad
    q = l_a l_b + e_a\cdot e_b \;\; (= |e_a\times e_b|^2 / (l_a l_b - e_a\cdot e_b) \text{ if } e_a\cdot e_b < 0)

    J_k = e_b\times e_a, \quad \psi = -\omega h - \sum_k C_k\, J_k\cdot N, \quad
    w = -\omega N + \sum_k C_k\, N\times d_k, \quad \phi_{x_k} \mathrel{+}= \frac{w\cdot J_k}{2A}

for edge k from corner a = k+1 to b = k+2, d_k = x_a - x_b. The kernel
evaluates the same integrals in another algebraic form (barycentric
coordinates and the edges' Gram matrix, no cross product per face); both are
free of cancellation, so they agree to a few ulp of the coordinates' size.
Points on the cage are flagged by the kernel's rules (within ``tol`` of a
vertex, of an edge between its ends, or of a face inside its edges).
"""

import numpy as np

from ..constants import INV2PI, INV4PI, PLAIN_CHUNK_PAIRS

# Vectors are tuples (x, y, z) of (n, X) arrays: every product below is elementwise on whole planes.


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _take(a, index):
    return tuple(c[:, index] for c in a)


def vertex_stage(pts, cv):
    """e = x_i - eta ((n,V) planes) and l (n,V) = |e|."""
    e = tuple(cv[None, :, i] - pts[:, i, None] for i in range(3))
    return e, np.sqrt(_dot(e, e))


def edge_stage(e, l, edges, edge_vec, edge_len, tol):
    """C (n,E) for every undirected edge (a, b) with d = x_a - x_b; NaN where the point is on the edge
    (within ``tol`` of the segment: e_a.e_b < 0 and |e_a x e_b| <= tol |d|)."""
    ea, eb = _take(e, edges[:, 0]), _take(e, edges[:, 1])
    la, lb = l[:, edges[:, 0]], l[:, edges[:, 1]]
    dab = _dot(ea, eb)
    k = _cross(tuple(edge_vec[None, :, i] for i in range(3)), ea)  # e_a x e_b = d x e_a, d exact
    k2 = _dot(k, k)
    acute = dab >= 0.0
    lalb = la * lb
    num = np.where(acute, 1.0, lalb - dab)  # 2q = 2 den / num, without cancellation
    den = np.where(acute, lalb + dab, k2)
    r = la + lb + edge_len
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(den > 0.0, np.log(r * r * num / (2.0 * den)) * (INV4PI / edge_len), 0.0)
    return np.where((dab < 0.0) & (k2 <= tol * tol * edge_len * edge_len), np.nan, c)


def face_stage(e, l, c, faces, face_edges, normals):
    """For every face: omega, h, the solid angle's denominator, psi (n,T), and per corner k the
    vectors J_k = e_{k+2} x e_{k+1} and the edge terms C_k."""
    ek = [_take(e, faces[:, k]) for k in range(3)]
    l0, l1, l2 = (l[:, faces[:, k]] for k in range(3))
    nrm = tuple(normals[None, :, i] for i in range(3))
    h = _dot(ek[0], nrm)
    den = l0 * l1 * l2 + _dot(ek[0], ek[1]) * l2 + _dot(ek[0], ek[2]) * l1 + _dot(ek[1], ek[2]) * l0
    omega = np.arctan2(_dot(ek[0], _cross(ek[1], ek[2])), den) * INV2PI
    jk = [_cross(ek[(k + 2) % 3], ek[(k + 1) % 3]) for k in range(3)]
    ck = [c[:, face_edges[:, k]] for k in range(3)]
    psi = -omega * h - sum(ck[k] * _dot(jk[k], nrm) for k in range(3))
    return omega, h, den, psi, jk, ck


def corner_stage(omega, jk, ck, faces, vertices, normals, area2):
    """phi's contribution of each face's corner k, (n,T) each: (w . J_k) / 2A with
    w = -omega N + sum_k C_k N x d_k."""
    d = vertices[faces[:, [1, 2, 0]]] - vertices[faces[:, [2, 0, 1]]]  # (T,3,3): d_k = x_{k+1} - x_{k+2}
    m = np.cross(normals[:, None, :], d)  # N x d_k, a constant of the cage
    w = tuple(-omega * normals[None, :, i] + sum(ck[k] * m[None, :, k, i] for k in range(3)) for i in range(3))
    return [_dot(w, jk[k]) / area2[None, :] for k in range(3)]


def vertex_sums(corner, faces, n_vertices):
    """phi (n,V): the corners' contributions (three (n,T) planes) summed at their vertices, each row in a
    fixed order (the corners sorted by vertex, then a per-row reduction), so that a point's row does not
    depend on the other points of its chunk: chunked and whole runs agree bit for bit."""
    c = np.concatenate(corner + [np.zeros((len(corner[0]), 1))], axis=1)  # (n, 3T + 1): corner k T + t
    order = np.argsort(faces.T.ravel(), kind="stable")
    counts = np.bincount(faces.ravel(), minlength=n_vertices)
    starts = np.minimum(np.cumsum(counts) - counts, 3 * len(faces))
    phi = np.add.reduceat(c[:, np.append(order, 3 * len(faces))], starts, axis=1)
    phi[:, counts == 0] = 0.0  # an unreferenced vertex (reduceat would give the next corner)
    return phi


def rows_per_chunk(faces):
    """Points per call of :func:`green_rows` for a cage of ``faces`` faces: some 40 (n, T) planes are
    live at once: ``PLAIN_CHUNK_PAIRS`` point-face pairs a chunk, in cache."""
    return max(1, PLAIN_CHUNK_PAIRS // max(1, faces))


def green_rows(pts, g, tol, psi_scale, phi_out, psi_out, on_cage, winding):
    """Fill phi_out (n,V), psi_out (n,T), on_cage (n,) and winding (n,) = sum phi, as the compiled
    ``_kernel`` of :mod:`gcdeform.kernels.green3d` does, for unit-frame ``pts`` (n,3) and a
    :class:`~gcdeform.green3d.CageGeometry` ``g`` (its unit-frame tables)."""
    cv, f = g.unit_vertices, g.faces
    e, l = vertex_stage(pts, cv)
    c = edge_stage(e, l, g.edges, g.edge_vec, g.edge_len, tol)
    omega, h, den, psi, jk, ck = face_stage(e, l, c, f, g.face_edges, g.normals)
    corner = corner_stage(omega, jk, ck, f, cv, g.normals, g.area2)
    phi = vertex_sums(corner, f, len(cv))
    on_face = (np.abs(h) <= tol) & (den < 0.0)
    on_cage[:] = ((l * l).min(axis=1) <= tol * tol) | np.isnan(c).any(axis=1) | on_face.any(axis=1)
    winding[:] = phi.sum(axis=1)
    phi_out[:] = phi
    psi_out[:] = np.where(on_face, np.nan, psi) * psi_scale
