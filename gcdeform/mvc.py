r"""3D mean value coordinates (Ju, Schaefer, Warren 2005), the baseline Green Coordinates are compared with.

For a closed triangle cage and a point x, project the cage onto the unit sphere
around x; the weight of vertex i is the integral of the projected hat function
over the sphere, each point of the surface seen at distance r(u) along u,

.. math::

    w_i(x) = \int_{S^2} \sum_t \pm\,\Gamma^t_i(x + r_t(u)\,u)\,\frac{du}{r_t(u)},
    \qquad \phi_i = w_i / \textstyle\sum_j w_j

(sign + where the face is seen from its inner side). Then ``sum_i phi_i = 1`` and
``sum_i phi_i v_i = x`` everywhere off the cage, inside and outside, so a cage
deformed by any affine map moves every point by that map -- exactly what Green
Coordinates avoid, which is why MVC stretch a shape where GC keep it conformal.

**Closed form, per face** (corners p_k, k = 0, 1, 2; edge k from corner a = k+1 to
b = k+2, d_k = p_a - p_b; e_k = p_k - x, l_k = |e_k|; unit normal N, doubled
area 2A, height h = e_0.N; m_k = N x d_k; G_jk = d_j.d_k):

- c_k = e_a x e_b = d_k x e_b (from the exact edge vector: no cancellation),
  theta_k = atan2(|c_k|, e_a.e_b) -- the arc of edge k on the sphere,
  kappa_k = theta_k / |c_k| (a series for small theta_k, so no 0/0),
- s_k = e_b.m_k (twice the signed area of (x', p_a, p_b), x' the projection of x
  on the face's plane), so that c_k = s_k N - h m_k,
- the face's mean vector is m = 1/2 sum_k kappa_k c_k (the integral of u over the
  spherical triangle), and decomposing it on the e_k gives
  ``w_k = (s_k Sigma + h sum_j kappa_j G_jk) / (4A)`` with Sigma = sigma / h,
  sigma = sum_j kappa_j s_j = 2 m.N.

This is the paper's formula (``tests/test_mvc.py`` checks it against quadrature
of the definition) written with vectors instead of the spherical angles and
dihedral cosines of its pseudocode, so no acos, no asin near 1 and no
sqrt(1 - c^2) appear. (The paper's half-chord form theta = 2 asin(|u_a - u_b|/2)
is accurate for small arcs but loses ~sqrt(eps) where theta -> pi, i.e. next to
an edge: 8e-10 absolute at 1e-8 from it, against one ulp for the atan2.) Every
quantity is computed from differences of exact cage data except one:

**Near a face's plane, outside the face**, sigma is O(h^2) but is a sum of O(1)
terms, so Sigma = sigma / h carries an error ~ eps / h (for x at 1e-9 of the
plane: relative errors ~1e-7 in phi and O(1) in its gradient, with the
paper's formula too). There, when ``|h| < 1e-2 min_k l_k`` and x' is outside the
face, Sigma = h S with

.. math::

    S = \frac{\sigma}{h^2} = 2\int_t \frac{dA}{(h^2+\rho^2)^2}
      = -\sum_k \delta_k \int_{\tau_a}^{\tau_b}
        \frac{dt}{(\delta_k^2 + t^2)(\delta_k^2 + h^2 + t^2)}

(divergence theorem in the plane; delta_k = s_k / |d_k| the signed distance from
x' to the line of edge k, tau the endpoints' positions along it). The edge
integrals are taken in a cancellation-free closed form
``[B(tau_b) - B(tau_a)] / (rho (rho + |delta|))``, rho^2 = delta^2 + h^2,
``B(t) = rho t atanc(z) / (|delta| rho + t^2) + atan2(t, rho)``,
``z = t h^2 / ((rho + |delta|)(|delta| rho + t^2))``, and, when both endpoints lie
on one side beyond 2 rho, by 10-point Gauss-Legendre in u = 1/t (the integrand
is then analytic well beyond the interval). S is smooth across the plane, so a
point exactly in the plane of a face and outside it gets that face's exact
limit: no contribution.

**On the cage** (within ``surface_tol`` x the bounding-box diagonal): a point at a
vertex gets phi = delta; a point on a face (|h| within the tolerance, x' inside
or on its boundary) gets the face's 2D barycentric coordinates, which on an edge
are the edge's linear interpolation -- the continuous limits of MVC.

:func:`mean_value_coordinates` and :func:`mvc_jacobians` run the compiled kernels of
:mod:`gcdeform.kernels.mvc` or, for small jobs, :mod:`gcdeform.plain.mvc`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from ._typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from numpy.typing import DTypeLike

import numpy as np

from .arrays import (
    UnitFrame,
    as_cage,
    as_points,
    coordinate_options,
    face_cross,
    in_chunks,
    output_arrays,
    unique_edges,
)
from .constants import PLAIN_MAX_PAIRS, POINT_CHUNK, SURFACE_TOL
from .plain import row_function, small


class MVCGeometry(UnitFrame):
    """Per-cage constants of the mean value coordinates kernels (float64 / int64, C-contiguous).

    ``vertices`` are the caller's; the tables are in the cage's unit frame
    (:class:`gcdeform.arrays.UnitFrame`), as are the points the kernels get.
    """

    def __init__(self, vertices, faces):
        v, f = as_cage(vertices, faces)
        super().__init__(v)
        self.faces = f
        v = self.unit_vertices
        self.edges, self.face_edges, _ = unique_edges(f)
        # d_e = v_lo - v_hi: c_e = e_lo x e_hi = d_e x e_hi
        self.edge_vec = np.ascontiguousarray(v[self.edges[:, 0]] - v[self.edges[:, 1]])
        cross = face_cross(v, f)
        self.area2 = np.linalg.norm(cross, axis=1)
        self.normals = np.ascontiguousarray(cross / self.area2[:, None])
        d = v[f[:, [1, 2, 0]]] - v[f[:, [2, 0, 1]]]  # (T,3,3): d_k = p_{k+1} - p_{k+2}
        self.face_d = np.ascontiguousarray(d)
        self.face_m = np.ascontiguousarray(np.cross(self.normals[:, None, :], d))
        self.face_len = np.ascontiguousarray(np.linalg.norm(d, axis=2))
        self.face_g = np.ascontiguousarray(np.einsum("tjc,tkc->tjk", d, d))


def mean_value_coordinates(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike, *,
                           dtype: DTypeLike = np.float64, surface_tol: float = SURFACE_TOL,
                           chunk_size: int = POINT_CHUNK, progress: Callable[[int, int], None] | None = None,
                           cage: MVCGeometry | None = None, out: object = None, plain: bool | None = None) -> NDArray:
    """3D mean value coordinates of ``points`` w.r.t. a closed triangle cage.

    Parameters
    ----------
    points : (N,3) array_like, anywhere: inside, outside or on the cage.
    vertices : (V,3) array_like, the cage vertices.
    faces : (T,3) int array_like, a closed cage, counter-clockwise seen from outside.
    dtype : float64 (default) or float32 -- storage only; the computation is float64.
    surface_tol : points within ``surface_tol * diag`` (bounding-box diagonal) of a
        vertex get phi = delta, of a face its barycentric coordinates.
    chunk_size : points per kernel call (bounds the time between progress callbacks).
    progress : optional callable ``progress(done, total)``.
    cage : optional precomputed :class:`MVCGeometry` for ``vertices, faces``.
    out : optional (N,V) C-contiguous array of ``dtype`` to fill (reused by streaming callers).
    plain : by :mod:`gcdeform.plain.mvc` (numpy, nothing compiled); None: for at most
        :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face pairs.

    Returns
    -------
    phi : (N,V) ndarray with ``phi.sum(1) == 1`` and ``phi @ vertices == points``
    (inside and outside the cage), ``phi > 0`` inside a convex cage.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> x = np.array([[0.25, 0.5, 0.75]])
    >>> phi = gcdeform.mean_value_coordinates(x, v, f)
    >>> a = np.array([[1.0, 0.5, 0.0], [0.0, 2.0, 0.0], [0.3, 0.0, 1.0]])
    >>> bool(np.allclose(phi @ (v @ a.T + 1.0), x @ a.T + 1.0))   # any affine map is reproduced
    True
    """
    dtype = coordinate_options(dtype, "raise")
    g = cage if cage is not None else MVCGeometry(vertices, faces)
    pts = g.to_unit(as_points(np.atleast_2d(points), 3))  # phi is similarity invariant
    n = pts.shape[0]
    (phi,) = output_arrays(None if out is None else (out,), [(n, g.vertices.shape[0])], dtype)
    tol = surface_tol * g.unit_diagonal

    mvc_rows, chunk_size = row_function("mvc", "mvc_rows", plain, n, len(g.faces), chunk_size)

    def work(s, e):
        mvc_rows(pts[s:e], g, tol, phi[s:e])

    in_chunks(n, chunk_size, work, progress)
    return phi


def _gradient_rows(plain):
    """The (V, 3, n) unit-frame gradient rows ``rows(pts, g, tol)``: numpy's central differences or the
    kernel's analytic gradients."""
    if plain:
        from .plain.mvc import gradient_rows
    else:
        from .kernels.mvc import gradient_rows
    return gradient_rows


def mvc_gradients(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike, *, surface_tol: float = SURFACE_TOL,
                  cage: MVCGeometry | None = None, plain: bool | None = None) -> NDArray:
    """Gradients of the mean value coordinates.

    The kernel's are the closed form (:func:`gcdeform.kernels.mvc._gradient_kernel`), except for the
    in-plane term h grad S (module docstring), a small correction taken by central differences.
    Points within ``surface_tol * diag`` of the cage get NaN rows: the gradient is
    singular there. Memory is N x V x 3 doubles: for whole meshes use
    :func:`mvc_jacobians`, which works chunk by chunk. ``plain``: central
    differences of :mod:`gcdeform.plain.mvc` (nothing compiled, ~1e-10 of the
    gradients' size); None: for at most :data:`~gcdeform.constants.PLAIN_MAX_PAIRS`
    point-face pairs.

    Parameters
    ----------
    points : (N, 3) array_like
    vertices : (V, 3) array_like
    faces : (T, 3) array_like of int
        The cage.
    surface_tol : float
        Relative to the cage's diagonal: nearer the cage, a row is NaN.
    cage : MVCGeometry, optional
        The cage's tables, if already built.
    plain : bool, optional
        Central differences in numpy (see above).

    Returns
    -------
    (N, V, 3) ndarray
        ``dphi[n, i] = grad phi_i(points[n])``.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> dphi = gcdeform.mvc_gradients([[0.3, 0.5, 0.6]], v, f)
    >>> bool(np.allclose(np.einsum("pvc,vr->prc", dphi, v), np.eye(3)))   # grad of sum phi_i v_i = I
    True
    """
    g = cage if cage is not None else MVCGeometry(vertices, faces)
    pts = g.to_unit(as_points(np.atleast_2d(points), 3))
    if plain is None:
        plain = small(len(pts) * len(g.faces), PLAIN_MAX_PAIRS)
    grad = _gradient_rows(plain)(pts, g, surface_tol * g.unit_diagonal)  # (V, 3, N)
    out = np.empty((grad.shape[2], grad.shape[0], 3))
    return np.multiply(grad.transpose(2, 0, 1), 1.0 / g.scale, out=out)  # grad phi scales as 1 / length


def mvc_jacobians(points: ArrayLike, rest_vertices: ArrayLike, faces: ArrayLike, deformed_vertices: ArrayLike, *,
                  surface_tol: float = SURFACE_TOL, chunk_size: int = 2048,
                  progress: Callable[[int, int], None] | None = None, plain: bool | None = None) -> NDArray:
    """Jacobians DF of the MVC deformation ``F(x) = sum_i phi_i(x) v'_i`` at ``points``.

    Computed ``chunk_size`` points at a time. Feed them to :func:`gcdeform.metrics.distortion`.
    Points within ``surface_tol * diag`` of the cage get NaN Jacobians (as in
    :func:`mvc_gradients`); every other row depends on its own point only.
    ``plain`` as in :func:`mvc_gradients` (a caller that goes chunk by chunk
    passes the whole job's choice).

    Parameters
    ----------
    points : (N, 3) array_like
    rest_vertices : (V, 3) array_like
    faces : (T, 3) array_like of int
        The rest cage.
    deformed_vertices : (V, 3) or (K, V, 3) array_like
        A pose, or a stack.
    surface_tol : float
        As in :func:`mvc_gradients`.
    chunk_size : int
        Points per chunk.
    progress : callable, optional
        ``progress(done, total)``.
    plain : bool, optional
        As in :func:`mvc_gradients`.

    Returns
    -------
    (N, 3, 3) or (K, N, 3, 3) ndarray
        ``DF[..., r, c] = d F_r / d x_c``.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> a = np.diag([2.0, 1.0, 1.0])                       # a stretch along x
    >>> J = gcdeform.mvc_jacobians([[0.4, 0.5, 0.5]], v, f, v @ a.T)
    >>> bool(np.allclose(J, a))                            # MVC reproduce it exactly
    True
    """
    g = MVCGeometry(rest_vertices, faces)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    single = new.ndim == 2
    stack = new[None] if single else new
    if stack.ndim != 3 or stack.shape[1:] != g.vertices.shape:
        raise ValueError(f"deformed cage has shape {new.shape}, rest cage {g.vertices.shape}")
    pts = g.to_unit(as_points(np.atleast_2d(points), 3))
    tol = surface_tol * g.unit_diagonal
    from .jacobian import chunked_jacobians

    if plain is None:
        plain = small(len(pts) * len(g.faces), PLAIN_MAX_PAIRS)
    if plain:  # numpy's planes of a chunk stay in cache
        from .plain.mvc import rows_per_chunk

        chunk_size = min(chunk_size, rows_per_chunk(len(g.faces)))
    rows = _gradient_rows(plain)
    # DF = sum_i v'_i grad phi_i^T = sum_i (v'_i / scale) (unit-frame grad phi_i)^T
    out = chunked_jacobians(lambda s, e: rows(pts[s:e], g, tol), stack / g.scale, len(pts), chunk_size=chunk_size,
                            progress=progress)
    return out[0] if single else out
