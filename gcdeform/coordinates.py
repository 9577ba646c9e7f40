"""The public entry point for computing coordinates, whatever the dimension."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np

from ._typing import ArrayLike, NDArray
from .arrays import is_loop_list
from .constants import SURFACE_TOL
from .errors import CageError, OptionError

if TYPE_CHECKING:
    from numpy.typing import DTypeLike

    from .polygons import CageSplit


def green_coordinates(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike | None = None, *,
                      on_cage: Literal["raise", "zero"] = "raise", outside: Literal["raise", "allow"] = "raise",
                      dtype: DTypeLike = np.float64, surface_tol: float = SURFACE_TOL,
                      progress: Callable[[int, int], None] | None = None) -> tuple[NDArray, NDArray]:
    r"""Green Coordinates (phi, psi) of points with respect to a cage, in 2D or 3D.

    .. math:: \phi_i(\eta) = \int_{\xi \in N(v_i)} \Gamma_i(\xi)\,
              \frac{\partial G}{\partial n}(\xi, \eta)\, d\sigma, \qquad
              \psi_j(\eta) = -\int_{\xi \in t_j} G(\xi, \eta)\, d\sigma,

    G the fundamental solution of the Laplacian and :math:`\Gamma_i` the hat
    function of vertex i (Lipman et al. 2008, eq. 5), evaluated in closed form.

    Parameters
    ----------
    points : (N, d) array_like
        The points, inside the cage.
    vertices : (V, d) array_like, or a list of (Vk, 2) loops
        The cage: 3D vertices, or a 2D polygon counter-clockwise (several loops: the outer
        counter-clockwise, holes clockwise).
    faces : (T, 3) or (E, 2) array_like of int, optional
        3D: the triangles, counter-clockwise seen from outside (required). 2D: the edges, or
        None to take them from the loops (:func:`gcdeform.green2d.polygon_edges`).
    on_cage : {"raise", "zero"}
        Points on the cage (within ``surface_tol`` of the diagonal), where the integrals are
        singular: raise :class:`~gcdeform.errors.PointsOnCageError`, or give them zero rows.
    outside : {"raise", "allow"}
        Points outside the cage, where the coordinates reproduce nothing (both sums vanish, so
        a point deformed by them goes to the origin): raise
        :class:`~gcdeform.errors.PointsOutsideCageError` with their indices, or return the raw
        integrals. To extend the coordinates outside, use :func:`bind_points` with exit faces.
    dtype : dtype
        The result's dtype (computed in float64).
    surface_tol : float
        How near the cage a point is on it, relative to the cage's diagonal.
    progress : callable, optional
        Called as ``progress(done, total)`` with the points done so far.

    Returns
    -------
    phi : (N, V) ndarray
        The vertex coordinates; ``phi.sum(axis=1)`` is the winding number (1 inside).
    psi : (N, T) ndarray
        The face (2D: edge) coordinates.

    See Also
    --------
    bind_points : the same with where each point lies, and exit faces for points outside.
    bind : a :class:`Binding` that carries the cage and deforms, for any kind and quad scheme.

    Notes
    -----
    Nothing depends on the units: the kernels work in the cage's unit frame
    (:func:`gcdeform.arrays.normalize`); phi is the same at any scale and psi
    scales with the cage (3D; 2D psi also has a log term, see
    :class:`gcdeform.arrays.UnitFrame`).

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> phi, psi = gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f)
    >>> phi.shape, psi.shape
    ((1, 8), (1, 12))
    >>> phi, psi = gcdeform.green_coordinates([[0.3, 0.6]], [[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> phi.shape, psi.shape
    ((1, 4), (1, 4))
    >>> try:                                         # outside: an error names the points
    ...     gcdeform.green_coordinates([[0.5, 0.5, 0.5], [2, .5, .5]], v, f)
    ... except gcdeform.PointsOutsideCageError as e:
    ...     print(e.indices.tolist(), e.distances.tolist())
    [1] [1.0]
    >>> x = [[0.5, 0.5, 0.5], [0.5, 0.5, 1.0], [2.0, 0.5, 0.5]]   # inside, on the cage, outside
    >>> phi, psi = gcdeform.green_coordinates(x, v, f, on_cage="zero", outside="allow")
    >>> np.abs(phi.sum(axis=1)).round(12).tolist()   # the winding number; the on-cage row is zeroed
    [1.0, 0.0, 0.0]
    >>> y = gcdeform.deform(phi[2:], psi[2:], v, f, v)   # the rest cage sends the outside point to the origin
    >>> bool(np.abs(y).max() < 1e-12)
    True
    """
    if on_cage not in ("raise", "zero"):
        raise OptionError(f"on_cage must be 'raise' or 'zero', got {on_cage!r} (for masks, use bind_points or "
                          "gcdeform.green3d.green_coordinates_3d)")
    if outside not in ("raise", "allow"):
        raise OptionError(f"outside must be 'raise' or 'allow', got {outside!r} (for masks, use bind_points or "
                          "gcdeform.green3d.green_coordinates_3d)")
    out = green_coordinates_any(points, vertices, faces, on_cage="raise" if on_cage == "raise" else "mask",
                                outside=outside, dtype=dtype, surface_tol=surface_tol, progress=progress)
    return out[0], out[1]


def green_coordinates_any(points, vertices, faces=None, **options):
    """:func:`gcdeform.green3d.green_coordinates_3d` or :func:`gcdeform.green2d.green_coordinates_2d` by the
    cage's dimension, with their options and returns (masks and gradients as asked)."""
    if is_loop_list(vertices):
        dim = 2
    else:
        dim = np.shape(vertices)[-1] if np.ndim(vertices) == 2 else None
    if dim == 2:
        from .green2d import green_coordinates_2d

        return green_coordinates_2d(points, vertices, faces, **options)
    if dim == 3:
        from .green3d import green_coordinates_3d

        if faces is None:
            raise OptionError("a 3D cage needs faces")
        return green_coordinates_3d(points, vertices, faces, **options)
    raise CageError(f"cage vertices must have shape (V, 3) or (V, 2), got {np.shape(vertices)}")


def bind_points(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike, *,
                exit_faces: Sequence[int] | Literal["auto"] | None = None, dtype: DTypeLike = np.float64,
                progress: Callable[[int, int], None] | None = None, split: CageSplit | None = None,
                plain: bool = False) -> tuple[NDArray, NDArray, dict[str, NDArray]]:
    """Coordinates of arbitrary points: inside, on the cage surface, or outside through exit faces.

    - inside: Green Coordinates;
    - on the surface (within 1e-12 x the cage's diagonal): the limit from the interior side;
    - outside: continued through an exit face (:mod:`gcdeform.exterior`); without exit
      faces a :class:`~gcdeform.errors.PointsOutsideCageError` names them.

    Inside or outside is the winding number, which the coordinates give for
    free: ``sum phi`` is 1 inside and 0 outside.

    Parameters
    ----------
    points : (N, d) array_like
        d = 3, or 2 for a 2D cage.
    vertices : (V, d) array_like
        The cage's vertices.
    faces : (T, 3) or (E, 2) array_like of int
        Its triangles (``split.faces`` for a cage with polygons), or 2D edges.
    exit_faces : sequence of int or "auto", optional
        The faces (2D: edges) points outside leave through; ``"auto"``: every face.
    dtype : dtype
        The coordinates' dtype (computed in float64).
    progress : callable, optional
        ``progress(done, total)``.
    split : CageSplit, optional
        For a cage with polygons (:func:`gcdeform.polygons.split_cage`). With ``split4`` phi
        has a column per real vertex (the centres' folded in) and psi one per split
        triangle; with ``bilinear`` psi has one per triangle and four per quad after them.
        :func:`gcdeform.deform` takes the same ``split``; a :class:`gcdeform.Binding`
        carries it for you.
    plain : bool
        A triangle cage's coordinates by :mod:`gcdeform.plain` (numpy, nothing compiled; the
        same to a few ulp).

    Returns
    -------
    phi : (N, V) ndarray
    psi : (N, T) ndarray
    where : dict of (N,) ndarrays
        ``on_surface`` (bool), ``exterior`` (bool), ``exit_face`` (int, -1 inside).

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, quads = gcdeform.unit_cube(quads=True)
    >>> s = gcdeform.split_cage(quads, 8)
    >>> x = np.array([[0.2, 0.5, 0.7]])
    >>> phi, psi, _ = bind_points(x, v, s.faces, split=s)
    >>> phi.shape, psi.shape
    ((1, 8), (1, 24))
    >>> bool(np.allclose(gcdeform.deform(phi, psi, v, s.faces, 2 * v, split=s), 2 * x))
    True
    """
    from .binders import Binder

    binder = Binder("green", vertices, faces, exit_faces=exit_faces, dtype=dtype, split=split, plain=plain)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    phi, psi, where = binder(pts, out=False, progress=progress)
    binder.raise_outside(pts, np.flatnonzero(where["exterior"]))
    return phi, psi, where


def bind_kind(kind, points, vertices, faces, *, exit_faces=None, dtype=np.float64, progress=None, split=None,
              plain=False):
    """:func:`bind_points` for ``kind="green"``; mean value coordinates for ``"mvc"``.

    Mean value coordinates have no face terms (psi has no columns) and are
    defined outside the cage too, so they need no exit faces. ``plain``: a
    triangle cage's coordinates by :mod:`gcdeform.plain`.
    """
    if kind == "green":
        return bind_points(points, vertices, faces, exit_faces=exit_faces, dtype=dtype, progress=progress,
                           split=split, plain=plain)
    from .binders import Binder

    return Binder(kind, vertices, faces, exit_faces=exit_faces, dtype=dtype, split=split, plain=plain)(
        points, out=False, progress=progress)


def jacobians_kind(kind, points, vertices, faces, deformed, *, exit_face=None, on_surface=None, progress=None,
                   split=None, plain=None):
    """The Jacobians of the deformation by ``kind`` coordinates (see :func:`bind_kind`); ``split`` of a
    cage with polygons (:mod:`gcdeform.polygons`): split4 gives the rest cage and the poses their centres,
    bilinear adds the quads' terms; ``plain``: the gradients in numpy
    (:func:`gcdeform.jacobian.jacobians`, :func:`gcdeform.mvc.mvc_jacobians`)."""
    if split is not None and split.centres is not None:  # the split cage's map; its centres follow their corners
        vertices, deformed = split.centres.points(vertices), split.centres.points(deformed)
        split = None
    if kind == "mvc":
        from .mvc import mvc_jacobians

        out = mvc_jacobians(points, vertices, faces, deformed, progress=progress, plain=plain)
        if on_surface is not None:
            out[..., np.asarray(on_surface, bool), :, :] = np.nan
        return out
    from .jacobian import jacobians

    return jacobians(points, vertices, faces, deformed, exit_face=exit_face, on_surface=on_surface,
                     progress=progress, split=split, plain=plain)
