r"""2D Green Coordinates of points in polygon cages: the closed form, its gradients and the Jacobian.

A 2D cage is a set of closed polygons: the outer boundary counter-clockwise,
holes clockwise, edge j running from ``edges[j, 0]`` to ``edges[j, 1]`` with
outward normal ``n_j = (e_y, -e_x)/|e|``. For points eta,

.. math::

    \psi_j(\eta) = -\frac{1}{2\pi}\int_{e_j} \log|x-\eta|\, ds, \qquad
    \phi_i(\eta) = \sum_{e \ni v_i} \int_e \Gamma_i(x)\,
                   \frac{n_e\cdot(x-\eta)}{2\pi|x-\eta|^2}\, ds .

Inside the cage ``sum_i phi_i = 1`` and ``sum_i phi_i v_i + sum_j psi_j n_j = eta``;
outside both sums vanish. (2D Green Coordinates equal Cauchy complex coordinates.)

Closed form, per edge from x_0 to x_1, with a = x_1 - x_0, L = |a|, r_k = x_k - eta,
l_k = |r_k|, c = r_0 x a (= L times the signed distance of eta to the edge line,
> 0 on the inner side), integrating along the edge:

- theta  = atan2(c, r_0.r_1)            (the angle the edge subtends; sum = 2 pi inside)
- Lambda = log(l_1 / l_0)
- phi_{x_1} += (c Lambda - (r_0.a) theta) / (2 pi L^2)
- phi_{x_0} += ((r_1.a) theta - c Lambda) / (2 pi L^2)
- psi = -(B - 2 L^2 + 2 c theta) / (4 pi L), where
  B = (r_1.a) log l_1^2 - (r_0.a) log l_0^2, written as
  ``2 (r_1.a) Lambda + L^2 log l_0^2`` if l_0 >= l_1, else ``2 (r_0.a) Lambda + L^2 log l_1^2``.

This is the paper's closed form (with its SRT = sqrt(4SQ - R^2) = 2|c|, and the
inward normal in BA) rearranged so that nothing cancels:

- theta is an atan2 of a cross and a dot product (no atan of a ratio, no 0/0 on
  the edge line, and the correct +-pi jump across the edge);
- c = r_k x a is taken with the shorter r_k: next to a vertex x_k - eta is exact
  (Sterbenz), so c keeps its relative precision there (with r_0 x a throughout,
  sum phi is off by ~3e-9 at 1e-9 x diag from a vertex; this way ~5e-16);
- every squared length is a sum of squares of r_k = x_k - eta (never S + R + Q);
- Lambda is not a difference of two logs: with delta = l_1^2 - l_0^2 = a.(r_0 + r_1)
  (no cancellation) and m = min(l_0^2, l_1^2), Lambda = +-log1p(|delta|/m)/2, the
  argument of the log is >= 1. This keeps full relative precision far from the
  edge, where the phi and psi terms cancel against each other;
- B uses the log of the farther endpoint, so the log singularity of the nearer
  one only appears as (r_k.a) Lambda -> 0 (x log x) at that vertex.

Gradients with respect to eta (derived from the same integrals; the
``perp(r_k)/l_k^2`` vertex terms of phi cancel between the two edges of a vertex of
a closed cage, so they are left out exactly): with u = a/L and n the outward normal,

- grad psi_j = (u Lambda + n theta) / 2pi,
- g_j = (u theta - n Lambda) / (2 pi L): grad phi_{x_1} += g_j, grad phi_{x_0} -= g_j.

So DF = sum_j (L'_j/L_j)/(2pi) [theta_j (u'u^T + n'n^T) + Lambda_j (n'u^T - u'n^T)],
a sum of scaled rotations: the deformation is exactly conformal, whatever the
deformed cage.

The compiled kernel (:mod:`gcdeform.kernels.green2d`) takes, per point, one log
per cage vertex and one atan2 and one log per edge, in blocks of ``LANES``
points with branch-free per-lane loops; small jobs take the same formulas in
numpy (:mod:`gcdeform.plain.green2d`).
A point within ``surface_tol`` of a vertex or an edge is flagged and its row left
at zero.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._typing import ArrayLike, NDArray
from .arrays import (
    CageError,
    PointsOnCageError,
    UnitFrame,
    as_cells,
    as_points,
    bounding_diagonal,
    coordinate_options,
    in_chunks,
    is_loop_list,
    normalize,
    on_cage_result,
    output_arrays,
    outside_mask,
)
from .constants import DEGENERATE_TOL, INV2PI, POINT_CHUNK, SURFACE_TOL
from .deformation import deform_basis
from .distance import outside_points_error
from .plain import row_function


def polygon_edges(loops: ArrayLike | Sequence[ArrayLike]) -> tuple[NDArray, NDArray]:
    """Cage vertices and edges of one polygon or a list of polygon loops.

    Parameters
    ----------
    loops : (V,2) array_like, one closed polygon (counter-clockwise), or a list of
        (Vk,2) loops: the outer boundary counter-clockwise, holes clockwise. Do not
        repeat the first vertex at the end.

    Returns
    -------
    vertices : (V,2) float64, the loops concatenated in order.
    edges : (E,2) int64, within each loop vertex k -> vertex k+1, the last back to
        the first.

    Examples
    --------
    >>> import gcdeform
    >>> v, e = gcdeform.polygon_edges([[[0, 0], [4, 0], [4, 4], [0, 4]],
    ...                                [[1, 1], [1, 2], [2, 2], [2, 1]]])
    >>> e.tolist()
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4]]
    """
    vs, es, start = [], [], 0
    loop_list: Sequence = loops if is_loop_list(loops) else [loops]  # type: ignore[assignment]
    for k, loop in enumerate(loop_list):
        v = np.asarray(loop, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
            raise CageError(f"polygon loop {k} must have shape (V>=3, 2), got {v.shape}")
        m = v.shape[0]
        idx = np.arange(start, start + m, dtype=np.int64)
        vs.append(v)
        es.append(np.stack([idx, np.roll(idx, -1)], axis=1))
        start += m
    return np.ascontiguousarray(np.vstack(vs)), np.ascontiguousarray(np.vstack(es))


def signed_area_2d(vertices, edges):
    """Signed area enclosed by closed polygon loops (> 0 for the convention: outer CCW, holes CW)."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b = v[edges[:, 0]], v[edges[:, 1]]
    return float(0.5 * np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))


def as_polygon_cage(vertices, edges=None):
    """Validate and convert a 2D cage.

    ``vertices`` is a (V,2) array (with ``edges`` (E,2), or ``None`` for one
    polygon loop) or a list of (Vk,2) loops (then ``edges`` must be ``None``).
    Returns ``(vertices (V,2) float64, edges (E,2) int64)``, C-contiguous.
    Raises :class:`CageError` on wrong shapes, out-of-range indices, non-finite
    coordinates, zero-length edges, open boundaries (a vertex that does not end as
    many edges as it starts) and a wrong orientation (signed area <= 0).
    """
    if is_loop_list(vertices) or edges is None:
        if edges is not None:
            raise CageError("give either a list of polygon loops or vertices and edges, not both")
        v, e = polygon_edges(vertices)
    else:
        v, e = as_cells(vertices, edges, 2, 3, "edge")
    if not np.all(np.isfinite(v)):
        raise CageError("cage vertices contain NaN or inf")
    _, _, unit = normalize(v)  # lengths and areas in the unit frame: no over- or underflow
    diag = bounding_diagonal(unit)
    length = np.linalg.norm(unit[e[:, 1]] - unit[e[:, 0]], axis=1)
    bad = np.flatnonzero(length <= DEGENERATE_TOL * diag)
    if bad.size:
        raise CageError(f"{bad.size} zero-length cage edge(s), e.g. edge {bad[0]} "
                        f"(a loop must not repeat its first vertex at the end)")
    nv = v.shape[0]
    unbalanced = np.flatnonzero(np.bincount(e[:, 0], minlength=nv) != np.bincount(e[:, 1], minlength=nv))
    if unbalanced.size:
        raise CageError(f"the cage boundary is not closed: vertex {unbalanced[0]} starts and ends "
                        f"different numbers of edges")
    area = signed_area_2d(unit, e)
    if not area > DEGENERATE_TOL * diag * diag:
        raise CageError(f"the cage has signed area {area / diag ** 2:.3g} x diagonal^2 <= 0: "
                        f"the outer boundary must be "
                        f"counter-clockwise and holes clockwise")
    return v, e


class CageGeometry2D(UnitFrame):
    """The per-cage constants the 2D kernel reads, computed once per cage (float64/int64, C-contiguous).

    ``vertices`` are the caller's; ``edge_vec`` and ``edge_len`` are in the
    cage's unit frame (:class:`gcdeform.arrays.UnitFrame`), as are the points the
    kernel gets. ``psi_shift`` (E,) = ``-log(scale) |e_j| / 2pi`` (``|e_j|`` in the
    caller's units) turns unit-frame psi into the caller's: ``psi = scale psi^unit
    + psi_shift`` (the log kernel is not homogeneous).
    """

    def __init__(self, vertices, edges=None):
        v, e = as_polygon_cage(vertices, edges)
        super().__init__(v)
        self.edges = e
        u = self.unit_vertices
        self.edge_vec = np.ascontiguousarray(u[e[:, 1]] - u[e[:, 0]])
        self.edge_len = np.linalg.norm(self.edge_vec, axis=1)
        self.psi_shift = np.ascontiguousarray(-np.log(self.scale) * INV2PI * (self.scale * self.edge_len))


def green_coordinates_2d(points, vertices, edges=None, *, dtype=np.float64, surface_tol=SURFACE_TOL,
                         on_cage="raise", outside="raise", chunk_size=POINT_CHUNK, progress=None, gradients=False,
                         cage=None, out=None, winding=None, plain=None):
    """2D Green Coordinates of ``points`` w.r.t. a closed polygon cage.

    Parameters
    ----------
    points : (N,2) array_like
    vertices : (V,2) array_like with ``edges``, or without ``edges`` one polygon
        (counter-clockwise, edge j from vertex j to j+1, the last closing the
        loop); or a list of (Vk,2) loops, outer boundary counter-clockwise, holes
        clockwise (see :func:`polygon_edges` for the resulting vertex and edge order).
    edges : optional (E,2) int array_like, edge j from ``edges[j,0]`` to ``edges[j,1]``.
    dtype : float64 (default) or float32 -- storage of the result only; the
        computation is always float64. float32 is refused for cages whose
        diagonal is beyond 1e-30..1e30 (psi, which scales with the cage, would
        not fit).
    surface_tol : points closer than ``surface_tol * diag`` (cage bounding box
        diagonal) to the cage are on the cage.
    on_cage : ``"raise"`` -> :class:`PointsOnCageError` naming them;
        ``"mask"`` -> also return a boolean (N,) mask; their rows are zero.
    outside : points outside the cage (winding number ``sum phi`` ~ 0), where
        the coordinates reproduce nothing: ``"raise"`` ->
        :class:`PointsOutsideCageError` naming them (farthest first);
        ``"allow"`` -> return their raw integrals; ``"mask"`` -> the raw
        integrals and a boolean (N,) mask, after the on-cage mask if that is
        asked for too. A point on the cage is never outside.
    chunk_size : points per kernel call (bounds the time between progress
        callbacks and Ctrl-C checks; memory is bounded regardless).
    progress : optional callable ``progress(done, total)``.
    gradients : also return the gradients w.r.t. the point, dphi (N,V,2) and
        dpsi (N,E,2) (for :func:`jacobian_2d`).
    cage : optional precomputed :class:`CageGeometry2D` for ``vertices, edges``.
    out : optional ``(phi, psi)`` C-contiguous arrays (N,V), (N,E) of ``dtype`` to fill.
    winding : optional (N,) float64 array, filled with ``sum phi`` as the kernel sums it.

    Returns
    -------
    phi : (N,V), psi : (N,E) [, dphi : (N,V,2), dpsi : (N,E,2)] [, on_cage : (N,) bool] [, outside : (N,) bool]

    Inside the cage ``phi.sum(1) == 1`` and ``phi @ V + psi @ n == points``.
    The kernel works in the cage's unit frame (:func:`gcdeform.arrays.normalize`):
    the results do not depend on the units of the input.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    >>> phi, psi = gcdeform.green2d.green_coordinates_2d([[0.3, 0.6]], square)
    >>> round(float(phi.sum()), 12), phi.shape, psi.shape
    (1.0, (1, 4), (1, 4))
    >>> phi, psi, out = gcdeform.green2d.green_coordinates_2d([[0.3, 0.6], [1.5, 0.5]], square, outside="mask")
    >>> out.tolist(), np.abs(phi.sum(1)).round(12).tolist()
    ([False, True], [1.0, 0.0])
    """
    dtype = coordinate_options(dtype, on_cage, outside)
    g = cage if cage is not None else CageGeometry2D(vertices, edges)
    g.check_storage(dtype)
    pts = g.to_unit(as_points(points, 2))
    arrays, mask, winding = unit_frame_coordinates_2d(pts, g, surface_tol * g.unit_diagonal, dtype=dtype,
                                                      gradients=gradients, chunk_size=chunk_size, progress=progress,
                                                      out=out, winding=winding, plain=plain)
    return on_cage_result(arrays, mask, on_cage, surface_tol, outside, outside_mask(winding, mask),
                          lambda rows: outside_points_error(rows, pts, g, g.edges))


def unit_frame_coordinates_2d(pts, g, tol, *, dtype=np.float64, gradients=False, chunk_size=POINT_CHUNK,
                              progress=None, real=True, out=None, winding=None, plain=None):
    """The 2D kernel over points ``pts`` (N,2) already in the unit frame of ``g``, within ``tol`` (unit frame).

    Returns ``([phi, psi] (+ [dphi, dpsi] if gradients), on_cage (N,), winding (N,))``;
    psi and dphi in the caller's units (``real``) or in the unit frame; ``out``: optional
    ``(phi, psi)`` arrays to fill, ``winding`` an optional (N,) float64 one. ``plain``: by
    :mod:`gcdeform.plain.green2d` (numpy, nothing compiled); None: for at most
    :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-edge pairs (a caller that goes chunk by chunk
    passes the whole job's choice).
    """
    n, nv, ne = pts.shape[0], g.unit_vertices.shape[0], g.edges.shape[0]
    phi, psi = output_arrays(out, [(n, nv), (n, ne)], dtype)
    ng = n if gradients else 0
    dphi = np.empty((ng, nv, 2), dtype=dtype)
    dpsi = np.empty((ng, ne, 2), dtype=dtype)
    mask = np.zeros(n, dtype=np.bool_)
    winding = np.empty(n) if winding is None else winding
    psi_scale, psi_shift, grad_scale = (g.scale, g.psi_shift, 1.0 / g.scale) if real else (1.0, np.zeros(ne), 1.0)

    green_rows_2d, chunk_size = row_function("green2d", "green_rows_2d", plain, n, ne, chunk_size)

    def work(s, e):
        green_rows_2d(pts[s:e], g, tol, psi_scale, psi_shift, grad_scale, gradients, phi[s:e], psi[s:e], dphi[s:e],
                      dpsi[s:e], mask[s:e], winding[s:e])

    in_chunks(n, chunk_size, work, progress)
    return ([phi, psi, dphi, dpsi] if gradients else [phi, psi]), mask, winding


def jacobian_2d(dphi, dpsi, rest_vertices, edges, deformed_vertices):
    """Jacobian of the 2D deformation, ``DF = sum_i v'_i grad(phi_i)^T + sum_j s_j n'_j grad(psi_j)^T``.

    Parameters
    ----------
    dphi : (N,V,2), dpsi : (N,E,2) from ``green_coordinates_2d(..., gradients=True)``.
    rest_vertices : (V,2) the cage the coordinates were computed for.
    edges : (E,2) the cage edges (see :func:`polygon_edges`).
    deformed_vertices : (V,2) one deformed cage, or (K,V,2) a stack.

    Returns
    -------
    (N,2,2), or (K,N,2,2) for a stack: ``J[n, a, b] = d F_a / d eta_b``. In 2D
    this is a scaled rotation ``[[p, -q], [q, p]]`` (the map is conformal), with
    ``det J = p^2 + q^2``.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, e = gcdeform.polygon_edges([[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> phi, psi, dphi, dpsi = gcdeform.green2d.green_coordinates_2d([[0.3, 0.6]], v, e, gradients=True)
    >>> bool(np.allclose(gcdeform.green2d.jacobian_2d(dphi, dpsi, v, e, 2 * v), 2 * np.eye(2)))
    True
    """
    e = np.asarray(edges)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    nv = new.shape[-2]
    if dphi.ndim != 3 or dphi.shape[1:] != (nv, 2) or dpsi.shape != (dphi.shape[0], len(e), 2):
        raise ValueError(f"gradients dphi {dphi.shape}, dpsi {dpsi.shape} do not match a cage of "
                         f"{nv} vertices and {len(e)} edges")
    single = new.ndim == 2
    basis = deform_basis(rest_vertices, new[None] if single else new, e)  # (K, V+E, 2)
    dphi = np.asarray(dphi, dtype=np.float64)
    dpsi = np.asarray(dpsi, dtype=np.float64)
    jac = np.empty((basis.shape[0], dphi.shape[0], 2, 2))
    for k, b in enumerate(basis):
        # sum over vertices / edges: (N, V, 2_b) x (V, 2_a) -> (N, 2_b, 2_a)
        t = np.tensordot(dphi, b[:nv], axes=([1], [0])) + np.tensordot(dpsi, b[nv:], axes=([1], [0]))
        jac[k] = t.transpose(0, 2, 1)
    return jac[0] if single else jac


__all__ = [
    "CageGeometry2D", "PointsOnCageError", "as_polygon_cage", "green_coordinates_2d",
    "jacobian_2d", "polygon_edges", "signed_area_2d",
]
