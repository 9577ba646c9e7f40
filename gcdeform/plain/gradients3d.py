r"""Gradients of the 3D Green Coordinates in plain numpy: :mod:`gcdeform.kernels.gradients3d` without a compiler.

Differentiated from the spec's closed form, as :mod:`gcdeform.plain.green3d`
evaluates it (e_k = x_k - eta, so grad e_k = -I and grad l_k = -e_k / l_k):

- per edge (a, b), with R = l_a + l_b and R^2 - |d|^2 = 2q:
  :math:`\nabla C = \frac{e_a/l_a + e_b/l_b}{4\pi q}`;
- per face, the solid angle's gradient is the Biot-Savart field of its boundary:
  :math:`\nabla\omega = -\frac{1}{4\pi}\sum_k J_k \frac{l_a + l_b}{l_a l_b q_k}`;
- :math:`\nabla\psi = -w` (the spec's identity), and from
  :math:`\phi_{x_k} \mathrel{+}= w\cdot J_k / 2A` with
  :math:`w = -\omega N + \sum_m C_m\, N\times d_m` and
  :math:`J_k = x_b\times x_a - \eta\times d_k`:

.. math::

    \nabla\phi_{x_k} \mathrel{+}= \frac{1}{2A}\Big(-(N\cdot J_k)\,\nabla\omega
        + \sum_m \big((N\times d_m)\cdot J_k\big)\,\nabla C_m + w\times d_k\Big)

The kernel sums the same gradients in its barycentric form; the tests compare
the two, and both with finite differences.
"""

import numpy as np

from ..constants import INV4PI, PLAIN_CHUNK_PAIRS
from .green3d import _cross, _dot, _take, edge_stage, face_stage, vertex_stage, vertex_sums


def edge_gradients(e, l, edges, edge_vec):
    """grad C (3 planes (n,E)) and t = (l_a + l_b) / (4 pi l_a l_b q) (n,E) of every undirected edge,
    q = l_a l_b + e_a.e_b without cancellation (= |e_a x e_b|^2 / (l_a l_b - e_a.e_b) when obtuse)."""
    ea, eb = _take(e, edges[:, 0]), _take(e, edges[:, 1])
    la, lb = l[:, edges[:, 0]], l[:, edges[:, 1]]
    dab = _dot(ea, eb)
    k = _cross(tuple(edge_vec[None, :, i] for i in range(3)), ea)  # e_a x e_b = d x e_a, d exact
    lalb = la * lb
    q = np.where(dab >= 0.0, lalb + dab, _dot(k, k) / (lalb - dab))
    with np.errstate(divide="ignore", invalid="ignore"):
        grad = tuple((ea[i] / la + eb[i] / lb) * (INV4PI / q) for i in range(3))
        return grad, (la + lb) * (INV4PI / (lalb * q))


def rows_per_chunk(faces):
    """Points per call of :func:`gradient_rows` for a cage of ``faces`` faces: some 80 (n, T) planes are
    live at once, so half of ``PLAIN_CHUNK_PAIRS`` point-face pairs a chunk, as many bytes as :mod:`.green3d`'s."""
    return max(1, PLAIN_CHUNK_PAIRS // 2 // max(1, faces))


def gradient_rows(pts, g):
    """(V+T, 3, n) gradients of phi and psi at unit-frame ``pts`` (n,3) for a
    :class:`~gcdeform.green3d.CageGeometry` ``g``, in its unit frame: the rows of
    :func:`gcdeform.kernels.gradients3d.gradient_rows_3d`. Rows of points on the cage are not meaningful
    (the caller masks them)."""
    cv, f = g.unit_vertices, g.faces
    e, l = vertex_stage(pts, cv)
    c = edge_stage(e, l, g.edges, g.edge_vec, g.edge_len, 0.0)
    dc, t = edge_gradients(e, l, g.edges, g.edge_vec)
    omega, _, _, _, jk, ck = face_stage(e, l, c, f, g.face_edges, g.normals)
    nrm = tuple(g.normals[None, :, i] for i in range(3))
    d = cv[f[:, [1, 2, 0]]] - cv[f[:, [2, 0, 1]]]  # (T,3,3): d_k = x_{k+1} - x_{k+2}
    m = np.cross(g.normals[:, None, :], d)  # N x d_k
    dk = [tuple(d[None, :, k, i] for i in range(3)) for k in range(3)]
    mk = [tuple(m[None, :, k, i] for i in range(3)) for k in range(3)]
    edge = [g.face_edges[:, k] for k in range(3)]
    domega = tuple(-sum(jk[k][i] * t[:, edge[k]] for k in range(3)) for i in range(3))
    dck = [tuple(dc[i][:, edge[k]] for i in range(3)) for k in range(3)]
    w = tuple(-omega * nrm[i] + sum(ck[k] * mk[k][i] for k in range(3)) for i in range(3))
    rows = np.empty((len(cv) + len(f), 3, len(pts)))
    for i in range(3):
        rows[len(cv):, i] = -w[i].T
    corners = []  # per corner k: its 3 components (n,T)
    for k in range(3):
        nj = _dot(nrm, jk[k])
        mj = [_dot(mk[m_], jk[k]) for m_ in range(3)]
        wd = _cross(w, dk[k])
        corners.append([(-nj * domega[i] + sum(mj[m_] * dck[m_][i] for m_ in range(3)) + wd[i]) / g.area2[None, :]
                        for i in range(3)])
    for i in range(3):
        rows[:len(cv), i] = vertex_sums([corners[k][i] for k in range(3)], f, len(cv)).T
    return rows
