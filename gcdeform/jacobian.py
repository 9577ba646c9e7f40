r"""The Jacobian DF of the space deformation, from analytic gradients of the coordinates.

.. math::

    DF(\eta) = \sum_i v'_i\, \nabla\phi_i(\eta)^T + \sum_j s_j n'_j\, \nabla\psi_j(\eta)^T

The gradients are computed chunk by chunk from the rest positions, never stored
for the whole mesh; each chunk's Jacobians for all poses come from one matrix
product with the deformed cages' ``[v'; s n']`` rows, like :func:`gcdeform.deform`
(or, for a few 3D poses, are summed inside the gradient kernel,
:mod:`gcdeform.kernels.gradients3d`). In 2D the gradients come from
:func:`gcdeform.green2d.green_coordinates_2d`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ._typing import ArrayLike, NDArray
from .arrays import as_points
from .constants import DIRECT_POSES, JACOBIAN_CHUNK, PLAIN_MAX_PAIRS, POINT_CHUNK, SURFACE_TOL
from .deformation import deform_basis
from .plain import small

if TYPE_CHECKING:
    from .green3d import CageGeometry
    from .polygons import CageSplit


def _gradient_rows_2d(pts, g, plain=None):
    """(V+E, 2, N) unit-frame gradients of the 2D coordinates at unit-frame points (the layout of
    :func:`gradient_rows_3d`)."""
    from .green2d import unit_frame_coordinates_2d

    (_, _, dphi, dpsi), on, _ = unit_frame_coordinates_2d(pts, g, SURFACE_TOL * g.unit_diagonal, gradients=True,
                                                          real=False, plain=plain)
    dphi[on], dpsi[on] = 0.0, 0.0  # singular on the cage (as green_coordinates_2d's on_cage="mask" rows)
    return np.concatenate([dphi.transpose(1, 2, 0), dpsi.transpose(1, 2, 0)])


def green_gradients_3d(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike, *, cage: CageGeometry | None = None,
                       plain: bool | None = None) -> tuple[NDArray, NDArray]:
    """Analytic gradients of the 3D Green Coordinates, differentiated from their closed form.

    Memory is N x (V+T) x 3 doubles: for whole meshes use :func:`jacobians`,
    which works chunk by chunk.

    Parameters
    ----------
    points : (N, 3) array_like
        Points inside the cage.
    vertices : (V, 3) array_like
    faces : (T, 3) array_like of int
        The cage.
    cage : CageGeometry, optional
        The cage's geometry, if already built (:class:`gcdeform.green3d.CageGeometry`).
    plain : bool, optional
        By :mod:`gcdeform.plain.gradients3d` (numpy, nothing compiled); None: for at most
        :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face pairs.

    Returns
    -------
    dphi : (N, V, 3) ndarray
        ``dphi[n, i] = grad phi_i(points[n])``.
    dpsi : (N, T, 3) ndarray
        ``dpsi[n, j] = grad psi_j(points[n])``.

    Examples
    --------
    >>> import gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> dphi, dpsi = gcdeform.green_gradients_3d([[0.5, 0.5, 0.5]], v, f)
    >>> bool(abs(dphi.sum(axis=1)).max() < 1e-12)   # grad of sum phi = grad 1 = 0
    True
    """
    from .green3d import CageGeometry

    g = cage if cage is not None else CageGeometry(vertices, faces)
    pts = g.to_unit(as_points(np.reshape(points, (-1, 3)), 3))
    if plain or (plain is None and small(len(pts) * len(g.faces), PLAIN_MAX_PAIRS)):
        from .plain.gradients3d import gradient_rows, rows_per_chunk

        step = rows_per_chunk(len(g.faces))
        grad = np.concatenate([gradient_rows(pts[s:s + step], g) for s in range(0, len(pts), step)] or
                              [np.empty((len(g.vertices) + len(g.faces), 3, 0))], axis=2)
    else:
        from .kernels.gradients3d import gradient_rows_3d

        grad = gradient_rows_3d(pts, g)
    nv = len(g.vertices)
    # grad phi scales as 1 / length, grad psi is dimensionless: one pass each, with the transpose
    dphi = np.multiply(grad[:nv].transpose(2, 0, 1), 1.0 / g.scale, out=np.empty((len(pts), nv, 3)))
    return dphi, np.ascontiguousarray(grad[nv:].transpose(2, 0, 1))



def chunked_jacobians(gradient_rows, basis, n, *, chunk_size=JACOBIAN_CHUNK, progress=None):
    """Jacobians ``DF = sum_r b_r grad c_r^T`` of any deformation linear in its coordinates.

    ``gradient_rows(s, e)`` -> (R, d, e-s): the gradients of the R coordinate
    functions at points s..e-1; ``basis`` (K, R, d): the rows the coordinates
    multiply for each of K poses (``[v'; s n']`` for Green Coordinates, the
    deformed vertices for mean value coordinates). Returns (K, n, d, d), from one
    (K d x R) x (R x d c) matrix product per chunk of c points, so the gradients
    are never stored for all points.
    """
    from threadpoolctl import threadpool_limits

    k, _, d = basis.shape
    bt = np.ascontiguousarray(basis.transpose(0, 2, 1).reshape(k * d, -1))  # (K*d, R)
    out = np.empty((k, n, d, d))
    # The products are small next to the gradient kernels; a multi-threaded BLAS
    # would spin between them and take the cores the kernels' threads need.
    with threadpool_limits(limits=1, user_api="blas"):
        for s in range(0, n, chunk_size):
            e = min(n, s + chunk_size)
            grad = gradient_rows(s, e)
            jj = bt @ grad.reshape(grad.shape[0], -1)  # (K*d, d*c): [k*d+r, c*n+p]
            out[:, s:e] = jj.reshape(k, d, d, e - s).transpose(0, 3, 1, 2)
            if progress is not None:
                progress(e, n)
    return out


def jacobians(points: ArrayLike, rest_vertices: ArrayLike, faces: ArrayLike, deformed_vertices: ArrayLike, *,
              exit_face: ArrayLike | None = None, on_surface: ArrayLike | None = None, chunk_size: int | None = None,
              progress: Callable[[int, int], None] | None = None, split: CageSplit | None = None,
              plain: bool | None = None) -> NDArray:
    r"""Jacobians DF of the deformation at points, for one or several deformed cages.

    .. math:: DF(\eta) = \sum_i v'_i \nabla\phi_i(\eta)^T + \sum_j s_j n'_j \nabla\psi_j(\eta)^T

    Parameters
    ----------
    points : (N, d) array_like
        The points, d = 3 (or 2 for a 2D cage).
    rest_vertices : (V, d) array_like
        The rest cage.
    faces : (T, 3) or (E, 2) array_like of int
        Its triangles, or 2D edges.
    deformed_vertices : (V, d) or (K, V, d) array_like
        One deformed cage, or a stack.
    exit_face : (N,) array_like of int, optional
        Each point's exit face (:func:`bind_points`, -1 inside): adds the gradients of the
        exit-face continuation for exterior points.
    on_surface : (N,) array_like of bool, optional
        Points on the cage: their rows are NaN (the Jacobian is singular on the cage's
        edges; there is no one-sided value to report).
    chunk_size : int, optional
        Points per chunk (bounded memory; by default
        :data:`~gcdeform.constants.JACOBIAN_CHUNK`, or :data:`~gcdeform.constants.POINT_CHUNK`
        when the kernel sums the Jacobians itself and stores no gradient).
    progress : callable, optional
        ``progress(done, total)``.
    split : CageSplit, optional
        For a cage with polygons (:func:`split_cage`).
    plain : bool, optional
        The gradients in numpy (:mod:`gcdeform.plain`, nothing compiled); None: for at most
        :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face pairs.

    Returns
    -------
    (N, d, d) or (K, N, d, d) ndarray
        ``DF[..., r, c] = d F_r / d eta_c``.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> J = gcdeform.jacobians([[0.5, 0.5, 0.5]], v, f, 2.0 * v)
    >>> bool(np.allclose(J, 2.0 * np.eye(3)))
    True
    """
    from .green3d import CageGeometry

    g: Any  # the cage's geometry, 2D or 3D
    rows_of: Callable[..., Any]
    if split is not None and split.centres is not None:  # the split cage's map; its centres follow their corners
        rest_vertices = split.centres.points(np.asarray(rest_vertices, dtype=np.float64))
        deformed_vertices = split.centres.points(np.asarray(deformed_vertices, dtype=np.float64))
        split = None
    if split is not None and split.quads is not None and len(split.quads):
        return _bilinear_jacobians(points, rest_vertices, faces, deformed_vertices, split, exit_face, on_surface,
                                   chunk_size or JACOBIAN_CHUNK, progress)
    d = np.shape(rest_vertices)[-1]
    if d == 2:
        from .green2d import CageGeometry2D

        g = CageGeometry2D(rest_vertices, faces)
        cells, rows_of = g.edges, _gradient_rows_2d
    else:
        g = CageGeometry(rest_vertices, faces)
        cells = g.faces
    nv = len(g.vertices)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    single = new.ndim == 2
    stack = new[None] if single else new
    pts = g.to_unit(as_points(np.reshape(points, (-1, d)), d))
    # The gradients are taken in the cage's unit frame: grad phi there is scale x grad phi, grad psi the
    # same, so DF = sum_i (v'_i / scale) grad phi_i^T + sum_j s_j n'_j grad psi_j^T with unit-frame gradients.
    basis = deform_basis(g.vertices, stack, cells)  # (K, V+T, d)
    basis[:, :nv] /= g.scale
    if plain is None:
        plain = small(len(pts) * len(cells), PLAIN_MAX_PAIRS)
    if d == 2:
        rows_of = functools.partial(_gradient_rows_2d, plain=plain)
    elif plain:
        from .plain.gradients3d import gradient_rows, rows_per_chunk

        rows_of, chunk_size = gradient_rows, min(chunk_size or JACOBIAN_CHUNK, rows_per_chunk(len(cells)))
    else:
        from .kernels.gradients3d import GradientWorkspace, direct_jacobians, gradient_rows_3d

        rows_of = gradient_rows_3d
    if d == 3 and not plain and len(stack) <= DIRECT_POSES:
        # nothing per point but the Jacobians: chunks as large as the bind's (fewer fork/joins)
        out = direct_jacobians(pts, g, basis, GradientWorkspace(g, len(stack)), chunk_size or POINT_CHUNK,
                               progress)
    else:
        chunk_size = chunk_size or JACOBIAN_CHUNK
        if d == 3 and not plain:  # a workspace and an output buffer reused by every chunk
            work, buf = GradientWorkspace(g), np.empty(basis.shape[1] * min(chunk_size, len(pts)) * d)
            rows_of = functools.partial(gradient_rows_3d, out=buf, work=work)
        out = chunked_jacobians(lambda s, e: rows_of(pts[s:e], g), basis, len(pts),
                                chunk_size=chunk_size, progress=progress)
    _add_extension(out, basis, g, cells, nv, exit_face)
    if on_surface is not None:
        out[:, np.asarray(on_surface, bool)] = np.nan
    return out[0] if single else out


def _add_extension(out, basis, g, cells, nv, exit_face, phi_scale=1.0):
    """Add to ``out`` (K,N,d,d) the exit-face continuation's part for rows with ``exit_face`` >= 0:
    through face r, ``sum_k B[r_k] (grad a_k)^T + B[V+r] n_r^T`` (:mod:`gcdeform.exterior`), the
    gradients taken in ``g``'s unit frame; ``phi_scale`` divides the phi rows of ``basis`` (K,V+T..,d)
    when they are in the caller's units (unit-frame grad a_k is scale x the real one; n_r is one)."""
    from .exterior import extension_gradients

    if exit_face is None or not np.any(exit_face >= 0):
        return
    ext = np.flatnonzero(exit_face >= 0)
    r = exit_face[ext]
    da, dh = extension_gradients(g.unit_vertices, cells, r)  # (n,k,d), (n,d), unit frame
    out[:, ext] += np.einsum("xnkr,nkc->xnrc", basis[:, cells[r]], da / phi_scale) + np.einsum(
        "xnr,nc->xnrc", basis[:, nv + r], dh)


def _bilinear_jacobians(points, rest_vertices, faces, deformed_vertices, split, exit_face, on_surface, chunk_size,
                        progress):
    r"""DF for a cage of triangles and bilinear quads (``split.rule == "bilinear"``), in the caller's units:

    .. math::

        DF = \sum_i v'_i \nabla\phi_i^T + \sum_t s_t n'_t \nabla\psi_t^T
             + \sum_{q,k} \sigma_{q,k} N'_{q,k} \nabla\psi_{q,k}^T

    with the quads' gradients from :func:`gcdeform.kernels.bilinear.bilinear_gradients`
    and the triangles' from the closed form (:func:`gcdeform.kernels.gradients3d.gradient_rows_3d`,
    unit frame: its phi rows divided by the scale, its psi rows as they are).
    """
    from .green3d import CageGeometry
    from .kernels.bilinear import QuadGeometry, bilinear_gradients
    from .kernels.gradients3d import GradientWorkspace, gradient_rows_3d

    rest = np.asarray(rest_vertices, dtype=np.float64)
    tri = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    qg = QuadGeometry(rest, split.quads)
    g = CageGeometry(rest, tri, part=True) if len(tri) else None
    work = GradientWorkspace(g) if g is not None else None
    new = np.asarray(deformed_vertices, dtype=np.float64)
    single = new.ndim == 2
    stack = new[None] if single else new
    basis = deform_basis(rest, stack, tri, split)  # (K, V+T+4Q, 3)
    pts = as_points(np.reshape(points, (-1, 3)), 3)
    nv, nt = len(rest), len(tri)

    def rows_of(s, e):
        dphi, dpsi = bilinear_gradients(pts[s:e], rest, split.quads, geometry=qg)  # (n,V,3), (n,4Q,3)
        rows = np.empty((basis.shape[1], 3, e - s))
        rows[:nv] = dphi.transpose(1, 2, 0)
        rows[nv + nt:] = dpsi.transpose(1, 2, 0)
        if nt:
            t = gradient_rows_3d(g.to_unit(pts[s:e]), g, work=work)
            rows[:nv] += t[:nv] / g.scale
            rows[nv:nv + nt] = t[nv:]
        return rows

    out = chunked_jacobians(rows_of, basis, len(pts), chunk_size=chunk_size, progress=progress)
    if g is not None:  # exit faces are triangles: their continuation's part (basis in the caller's units)
        _add_extension(out, basis, g, tri, nv, exit_face, phi_scale=g.scale)
    if on_surface is not None:
        out[:, np.asarray(on_surface, bool)] = np.nan
    return out[0] if single else out
