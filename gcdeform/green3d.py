r"""3D Green Coordinates of points in a triangle cage: the cage's tables and the one entry point.

.. math::

    \psi_j(\eta) = \frac{1}{4\pi}\int_{t_j} \frac{dA}{|x-\eta|}, \qquad
    \phi_i(\eta) = \sum_{t \ni v_i} \int_t \Gamma_i(x)\,
                   \frac{n_t\cdot(x-\eta)}{4\pi|x-\eta|^3}\, dA

:func:`green_coordinates_3d` evaluates the closed form of the spec
(``shared/spec/green-coordinates.md``) with the compiled kernel of
:mod:`gcdeform.kernels.green3d`, or, when asked (``plain``), in numpy with
:mod:`gcdeform.plain.green3d`; :class:`CageGeometry` holds what both read.
"""

import numpy as np

from .arrays import (
    UnitFrame,
    as_cage,
    as_points,
    coordinate_options,
    face_cross,
    in_chunks,
    on_cage_result,
    output_arrays,
    outside_mask,
    unique_edges,
)
from .constants import INV4PI, LANES, POINT_CHUNK, SURFACE_TOL
from .distance import outside_points_error
from .plain import row_function


class CageGeometry(UnitFrame):
    """The per-cage constants the kernels read, computed once per cage.

    ``edges``, ``face_edges``, ``face_edge_sigma``, ``normals``, ``area2`` and
    ``face_m`` hold the closed form as the spec writes it (J_k, N x d_k), for
    kernels that evaluate it; ``edge_scale``, ``face_consts``, ``corner_ptr``
    and ``corner_slots`` are the bind kernel's own tables. All arrays are
    float64 / int64, C-contiguous. ``vertices`` are the caller's; every length
    table is in the cage's unit frame (:class:`gcdeform.arrays.UnitFrame`), as
    are the points the kernels get.
    """

    def __init__(self, vertices, faces, *, part=False):
        # part: the triangles of a cage whose other faces are bilinear quads (any count of them)
        v, f = as_cage(vertices, faces, least=1 if part else 4)
        super().__init__(v)
        self.faces = f
        v = self.unit_vertices
        self.edges, self.face_edges, sign = unique_edges(f)
        # J_k = e_b x e_a = -sign_k * c_e, with c_e = e_lo x e_hi stored per edge.
        self.face_edge_sigma = np.ascontiguousarray(-sign)
        self.edge_vec = np.ascontiguousarray(v[self.edges[:, 0]] - v[self.edges[:, 1]])
        self.edge_len = np.linalg.norm(self.edge_vec, axis=1)
        self.edge_scale = INV4PI / self.edge_len
        cross = face_cross(v, f)
        area2 = np.linalg.norm(cross, axis=1)
        self.area2 = area2
        self.normals = np.ascontiguousarray(cross / area2[:, None])
        # m_k = N x d_k, d_k = x_{k+1} - x_{k+2}: the edge terms of w.
        d = v[f[:, [1, 2, 0]]] - v[f[:, [2, 0, 1]]]  # (T,3,3)
        self.face_m = np.ascontiguousarray(np.cross(self.normals[:, None, :], d))
        # grad lambda_k = (d_k x N) / 2A (lambda_k: barycentric coordinates) and the
        # Gram matrix d_k.d_m, in one row per face in the order _face_stage reads them
        grad = -self.face_m / area2[:, None, None]
        gram = np.einsum("tki,tmi->tkm", d, d)
        self.face_consts = np.ascontiguousarray(np.column_stack([
            self.normals, area2, 1.0 / area2, grad[:, 1], grad[:, 2],
            gram[:, 0, 0], gram[:, 0, 1], gram[:, 0, 2], gram[:, 1, 1], gram[:, 1, 2], gram[:, 2, 2],
        ]))
        # the corners (t, k) at each vertex (CSR), as offsets of their slots in _face_stage's rows
        order = np.argsort(f.ravel(), kind="stable")
        self.corner_slots = (4 * (order // 3) + order % 3) * LANES
        self.corner_ptr = np.searchsorted(f.ravel()[order], np.arange(len(v) + 1))



def green_coordinates_3d(points, vertices, faces, *, dtype=np.float64, surface_tol=SURFACE_TOL,
                         on_cage="raise", outside="raise", chunk_size=POINT_CHUNK, progress=None, cage=None,
                         out=None, winding=None, plain=None):
    """3D Green Coordinates of ``points`` w.r.t. a closed triangle cage.

    Parameters
    ----------
    points : (N,3) array_like
    vertices : (V,3) array_like, the cage vertices.
    faces : (T,3) int array_like, counter-clockwise seen from outside.
    dtype : float64 (default) or float32 -- storage of the result only; the
        computation is always float64. float32 is refused for cages whose
        diagonal is beyond 1e-30..1e30 (psi, which scales with the cage, would
        not fit).
    surface_tol : points closer than ``surface_tol * diag`` (cage bounding box
        diagonal) to the cage surface are on the cage.
    on_cage : ``"raise"`` -> :class:`PointsOnCageError` naming them;
        ``"mask"`` -> also return a boolean (N,) mask; their rows are zero.
    outside : points outside the cage (winding number ``sum phi`` ~ 0), where
        the coordinates reproduce nothing (both sums vanish):
        ``"raise"`` -> :class:`PointsOutsideCageError` naming them (farthest
        first); ``"allow"`` -> return their raw integrals; ``"mask"`` -> the
        raw integrals and a boolean (N,) mask, after the on-cage mask if that
        is asked for too. A point on the cage is never outside.
        (:func:`gcdeform.bind_points` extends them through exit faces.)
    chunk_size : points per kernel call (bounds the time between progress
        callbacks and Ctrl-C checks; memory is bounded regardless).
    progress : optional callable ``progress(done, total)``.
    cage : optional precomputed :class:`CageGeometry` for ``vertices, faces``.
    out : optional ``(phi, psi)`` C-contiguous arrays of shapes (N,V), (N,T) and
        ``dtype`` to fill (a streaming caller reuses them: fresh pages are slow
        to touch).
    winding : optional (N,) float64 array, filled with ``sum phi`` (the
        winding number) as the kernel sums it, in float64.
    plain : compute with :mod:`gcdeform.plain.green3d` (numpy, nothing
        compiled) instead of the compiled kernel: the same values to a few ulp.
        None: for at most :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face
        pairs (a caller that goes chunk by chunk passes the whole job's choice).

    Returns
    -------
    phi : (N,V) ndarray, psi : (N,T) ndarray [, on_cage : (N,) bool] [, outside : (N,) bool]

    Inside the cage ``phi.sum(1) == 1`` and ``phi @ V + psi @ n == points``.
    The kernel works in the cage's unit frame (:func:`gcdeform.arrays.normalize`):
    the results do not depend on the units of the input.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> phi, psi = gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f)
    >>> round(float(phi.sum()), 12)
    1.0
    >>> phi, psi, on, out = green_coordinates_3d([[0.5, 0.5, 0.5], [1.0, 0.5, 0.5], [2.0, 0.5, 0.5]],
    ...                                                v, f, on_cage="mask", outside="mask")
    >>> on.tolist(), out.tolist(), np.abs(phi.sum(1)).round(12).tolist()   # the on-cage row is zero
    ([False, True, False], [False, False, True], [1.0, 0.0, 0.0])
    """
    dtype = coordinate_options(dtype, on_cage, outside)
    g = cage if cage is not None else CageGeometry(vertices, faces)
    g.check_storage(dtype)
    pts = g.to_unit(as_points(points, 3))
    n = pts.shape[0]
    phi, psi = output_arrays(out, [(n, g.vertices.shape[0]), (n, g.faces.shape[0])], dtype)
    mask = np.zeros(n, dtype=np.bool_)
    winding = np.empty(n) if winding is None else winding
    tol = surface_tol * g.unit_diagonal

    green_rows, chunk_size = row_function("green3d", "green_rows", plain, n, len(g.faces), chunk_size)

    def work(s, e):
        green_rows(pts[s:e], g, tol, g.scale, phi[s:e], psi[s:e], mask[s:e], winding[s:e])

    in_chunks(n, chunk_size, work, progress)
    return on_cage_result([phi, psi], mask, on_cage, surface_tol, outside, outside_mask(winding, mask),
                          lambda rows: outside_points_error(rows, pts, g, g.faces))

