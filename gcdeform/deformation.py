r"""Applying coordinates to deformed cages.

.. math::

    F(\eta; P') = \sum_i \phi_i(\eta)\, v'_i + \sum_j \psi_j(\eta)\, s_j\, n'_j

with n'_j the unit normal of deformed face j and s_j the scale factor that makes
F reproduce similarities exactly (Lipman et al. 2008):

- 3D: ``s_j = sqrt(|u'|^2 |v|^2 - 2 (u'.v')(u.v) + |v'|^2 |u|^2) / (sqrt(8) area(t_j))``
  for rest edges u, v and deformed edges u', v' of face j.
- 2D: ``s_j = |e'_j| / |e_j|``.
"""

import numpy as np

from .cage import face_normals, vector_norm


def _face_scaled(u, v):
    """Edges u, v (..., T, 3) of each face and their largest component m (..., T, 1), with u / m and v / m.

    The scale factor is homogeneous (degree 1 in the deformed edges, -1 in the
    rest ones), so it is computed from edges of size ~1: the squares of
    squares of lengths it needs over- and underflow beyond ~1e77 and ~1e-77.
    """
    m = np.maximum(np.abs(u).max(axis=-1), np.abs(v).max(axis=-1))[..., None]
    safe = np.where(m > 0, m, 1.0)
    return m, u / safe, v / safe


def scale_factors(rest_vertices, deformed_vertices, faces):
    """Green Coordinates scale factors s_j of each face (3D) or edge (2D).

    Parameters
    ----------
    rest_vertices : (V,d) rest cage, d = 2 or 3.
    deformed_vertices : (V,d) or (K,V,d) deformed cage(s).
    faces : (T,3) triangles (3D) or (E,2) edges (2D).

    Returns
    -------
    s : (T,) or (K,T). ``s == 1`` where a face is unchanged; a uniform scale by
    c gives ``s == c``.

    Example
    -------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> bool(np.allclose(gcdeform.scale_factors(v, 2.0 * v, f), 2.0))
    True
    """
    rest = np.asarray(rest_vertices, dtype=np.float64)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    f = np.asarray(faces)
    if f.shape[1] == 2:
        e = rest[f[:, 1]] - rest[f[:, 0]]
        e2 = new[..., f[:, 1], :] - new[..., f[:, 0], :]
        return vector_norm(e2) / vector_norm(e)
    m, u, v = _face_scaled(rest[f[:, 1]] - rest[f[:, 0]], rest[f[:, 2]] - rest[f[:, 0]])
    m2, u2, v2 = _face_scaled(new[..., f[:, 1], :] - new[..., f[:, 0], :], new[..., f[:, 2], :] - new[..., f[:, 0], :])

    def dot(a, b):
        return np.einsum("...i,...i->...", a, b)

    area = 0.5 * np.linalg.norm(np.cross(u, v), axis=-1)
    num = dot(u2, u2) * dot(v, v) - 2.0 * dot(u2, v2) * dot(u, v) + dot(v2, v2) * dot(u, u)
    return (m2[..., 0] / m[..., 0]) * np.sqrt(np.maximum(num, 0.0)) / (np.sqrt(8.0) * area)


def edge_normals_2d(vertices, edges):
    """Outward unit normals (e_y, -e_x)/|e| of 2D cage edges, (..., E, 2)."""
    v = np.asarray(vertices, dtype=np.float64)
    e = v[..., edges[:, 1], :] - v[..., edges[:, 0], :]
    n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
    return n / np.hypot(e[..., 1], e[..., 0])[..., None]  # no overflow of the squares


def deform_basis(rest_vertices, deformed_vertices, faces):
    """The rows the coordinates multiply: ``[v'_i ; s_j n'_j]``, (..., V+T, d)."""
    rest = np.asarray(rest_vertices, dtype=np.float64)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    f = np.asarray(faces)
    if new.shape[-2:] != rest.shape:
        raise ValueError(f"deformed cage has shape {new.shape[-2:]}, rest cage {rest.shape}")
    normals = edge_normals_2d(new, f) if f.shape[1] == 2 else face_normals(new, f)
    s = scale_factors(rest, new, f)
    return np.concatenate([new, s[..., None] * normals], axis=-2)


def deform(phi, psi, rest_vertices, deformed_vertices, faces, *, out_dtype=np.float64):
    """Deformed positions ``F(eta; P') = phi @ V' + psi @ (s n')``.

    Parameters
    ----------
    phi : (N,V), psi : (N,T) coordinates (float64 or float32); psi may be (N,0)
        for vertex-only coordinates such as mean value coordinates.
    rest_vertices : (V,d) the cage the coordinates were computed for.
    deformed_vertices : (V,d) one deformed cage, or (K,V,d) a stack of them.
    faces : (T,3) cage triangles (3D) or (E,2) cage edges (2D).
    out_dtype : dtype of the result (the product is always float64).

    Returns
    -------
    (N,d) for one cage, (K,N,d) for a stack. All K poses are applied with one
    matrix product, so the coordinates are read once whatever K is.

    Example
    -------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> x = np.array([[0.3, 0.4, 0.5]])
    >>> phi, psi = gcdeform.green_coordinates(x, v, f)
    >>> bool(np.allclose(gcdeform.deform(phi, psi, v, 2 * v + 1, f), 2 * x + 1))
    True
    """
    new = np.asarray(deformed_vertices, dtype=np.float64)
    single = new.ndim == 2
    stack = new[None] if single else new
    nv = phi.shape[1]
    # psi may have no columns: vertex-only coordinates (mean value) use the same product
    if psi.shape[0] != phi.shape[0] or nv != stack.shape[1] or psi.shape[1] not in (0, len(faces)):
        raise ValueError(
            f"coordinates phi {phi.shape}, psi {psi.shape} do not match a cage of "
            f"{stack.shape[1]} vertices and {len(faces)} faces"
        )
    k, _, d = stack.shape
    basis = deform_basis(rest_vertices, stack, faces)  # (K, V+T, d)
    # One (N, V+T) x (V+T, K*d) product for all poses.
    b = np.ascontiguousarray(basis.transpose(1, 0, 2).reshape(-1, k * d))
    out = np.empty((phi.shape[0], k * d), dtype=np.float64)
    rows = max(1, (8 << 20) // (8 * (phi.shape[1] + psi.shape[1])))  # ~8 MB of coordinates a step
    for s in range(0, phi.shape[0], rows):
        e = min(phi.shape[0], s + rows)
        np.matmul(np.asarray(phi[s:e], dtype=np.float64), b[:nv], out=out[s:e])
        if psi.shape[1]:
            out[s:e] += np.asarray(psi[s:e], dtype=np.float64) @ b[nv:]
    res = out.reshape(-1, k, d).transpose(1, 0, 2).astype(out_dtype, copy=False)
    return res[0] if single else np.ascontiguousarray(res)
