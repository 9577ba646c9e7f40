"""The public entry point for computing coordinates, whatever the dimension."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np

from ._typing import ArrayLike, NDArray
from .cage import is_loop_list
from .constants import SURFACE_TOL
from .errors import CageError, OptionError

if TYPE_CHECKING:
    from numpy.typing import DTypeLike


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
    (:func:`gcdeform.cage.normalize`); phi is the same at any scale and psi
    scales with the cage (3D; 2D psi also has a log term, see
    :class:`gcdeform.cage.UnitFrame`).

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


def _exit_candidates(exit_faces, count):
    """None, or the exit faces as validated indices ("auto": all ``count`` faces)."""
    if exit_faces is None:
        return None
    if isinstance(exit_faces, str):
        if exit_faces != "auto":
            raise OptionError(f"exit faces must be face indices or 'auto', got {exit_faces!r}")
        return np.arange(count)
    cand = np.asarray(exit_faces, dtype=np.int64).ravel()
    if cand.size == 0 or cand.min() < 0 or cand.max() >= count:
        raise OptionError(f"exit faces must be cage face indices in [0, {count}), got {cand.tolist()}")
    return cand


def _bilinear_exit_faces(exit_faces, triangles, quads):
    """Refuse exit faces that a cage of ``triangles`` and then ``quads`` bilinear quads (bind's numbering)
    cannot continue through: the continuation is the affine one of a flat face, so quads are refused."""
    if exit_faces is None:
        return
    if isinstance(exit_faces, str):
        if exit_faces == "auto" and not triangles:
            raise OptionError("exit faces continue the coordinates through triangles, and every face of this cage "
                              "is a bilinear quad: bind it with quads='split4' to extend them outside",
                              reason="bilinear_exit")
        return
    cand = np.asarray(exit_faces, dtype=np.int64).ravel()
    named = cand[(cand >= triangles) & (cand < triangles + quads)]
    if named.size:
        raise OptionError(f"exit face(s) {', '.join(map(str, named.tolist()))} are bilinear quads (bind numbers the "
                          f"triangles 0..{triangles - 1}, then the quads): the coordinates continue outside through "
                          "flat triangles only; name triangles, or bind with quads='split4'", reason="bilinear_exit")


def bind_points(points, vertices, faces, *, exit_faces=None, dtype=np.float64, progress=None, split=None,
                plain=False):
    """Coordinates of arbitrary points: inside, on the cage surface, or outside through exit faces.

    3D: points (N,3), cage (V,3) / faces (T,3); 2D: points (N,2), cage (V,2) /
    edges (E,2) (exit *edges* then).

    - inside: plain Green Coordinates;
    - on the surface (within 1e-12 x cage diagonal): the limit from the interior side;
    - outside: continued through an exit face (:mod:`gcdeform.exterior`), with
      ``exit_faces`` a list of face indices or ``"auto"`` (every face); without
      exit faces a :class:`PointsOutsideCageError` names them.

    Returns ``(phi, psi, info)`` with ``info`` a dict of (N,) arrays:
    ``on_surface`` (bool), ``exterior`` (bool), ``exit_face`` (int, -1 inside).
    Inside/outside is the winding number, which the coordinates give for free:
    ``sum phi`` is 1 inside and 0 outside. For points that come in chunks, use
    a :class:`Binder`.

    A cage with quads or other polygons: ``split`` from
    :func:`gcdeform.polygons.split_cage` and ``faces = split.faces``. With
    ``split4`` phi has a column per real vertex (the centres' folded in) and psi
    one per split triangle; with ``bilinear`` psi has one per triangle and four
    per quad after them. :func:`gcdeform.deform` takes the same ``split``.
    ``plain``: a triangle cage's coordinates by :mod:`gcdeform.plain` (numpy,
    nothing compiled; the same to a few ulp).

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
    binder = Binder("green", vertices, faces, exit_faces=exit_faces, dtype=dtype, split=split, plain=plain)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    phi, psi, where = binder(pts, out=False, progress=progress)
    binder.raise_outside(pts, np.flatnonzero(where["exterior"]))
    return phi, psi, where


KINDS = ("green", "mvc")


class Binder:
    """The coordinates of points w.r.t. one cage, chunk after chunk: the cage's tables are built once.

    ``binder(points)`` -> ``(phi, psi, where)`` as :func:`bind_kind` returns
    them, for ``kind`` ``"green"`` (:func:`bind_points`) or ``"mvc"``, except
    that points outside the cage without exit faces do not raise: they are
    marked in ``where["exterior"]`` with their raw integrals, so that a
    streaming caller can collect them over every chunk and name them all
    (:meth:`raise_outside`). With ``rows`` the results fill buffers of that
    many rows, reused by every call (fresh memory is slow to touch): they are
    views, valid until the next call. With ``split`` (a cage with polygons,
    :mod:`gcdeform.polygons`): for ``split4`` the kernels see the vertices and
    the centres, and phi comes folded onto the real vertices; for ``bilinear``
    the triangles go to the closed form and the quads to
    :mod:`gcdeform.kernels.bilinear`, their parts of phi summed.

    Example
    -------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> binder = gcdeform.coordinates.Binder("green", v, f, rows=2)
    >>> phi, psi, where = binder(np.array([[0.5, 0.5, 0.5], [0.2, 0.3, 0.4]]))
    >>> np.abs(phi.sum(axis=1) - 1).max() < 1e-14, where["exterior"].tolist()
    (np.True_, [False, False])
    """

    def __init__(self, kind, vertices, faces, *, exit_faces=None, dtype=np.float64, rows=0, split=None, plain=False):
        if kind not in KINDS:
            raise OptionError(f"unknown coordinates {kind!r}; choose from {', '.join(KINDS)}")
        centres = None if split is None else split.centres
        self.kind, self.dtype, self.split, self.centres = kind, np.dtype(dtype), split, centres
        self.plain = plain  # 3D triangles' Green or mean value coordinates by gcdeform.plain (a small job)
        self.quads = split.quads if split is not None and split.quads is not None and len(split.quads) else None
        if self.quads is not None:
            if kind != "green":
                raise OptionError("bilinear quads have Green Coordinates only (kind='green')", reason="quads")
            _bilinear_exit_faces(exit_faces, len(faces), len(self.quads))
        if centres is not None:  # a split cage: the kernels see the vertices and the polygons' centres
            vertices = centres.points(vertices)
        d = np.shape(vertices)[-1] if not is_loop_list(vertices) else 2
        if kind == "mvc":
            if exit_faces is not None:
                raise OptionError("exit faces apply to Green Coordinates only "
                                  "(mean value coordinates extend outside as they are)")
            if d != 3:
                raise OptionError("mean value coordinates are implemented for 3D cages only")
            from .mvc import MVCGeometry

            self.g = MVCGeometry(vertices, faces)
            self.cells = self.g.faces
        elif d == 2:
            from .green2d import CageGeometry2D

            self.g = CageGeometry2D(vertices, faces)
            self.cells = self.g.edges
        elif self.quads is not None:
            from .green3d import CageGeometry
            from .kernels.bilinear import QuadGeometry

            self.qg = QuadGeometry(vertices, self.quads)
            self.cells = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
            self.g = CageGeometry(vertices, self.cells, part=True) if len(self.cells) else self.qg
        else:
            from .green3d import CageGeometry

            self.g = CageGeometry(vertices, faces)
            self.cells = self.g.faces
        self.exit_faces = _exit_candidates(exit_faces, len(self.cells))
        nv = len(self.g.vertices) if centres is None else centres.n_vertices
        self.vertices = self.g.vertices[:nv]  # the real ones: phi has a column for each
        quad_columns = 0 if self.quads is None else 4 * len(self.quads)
        self.columns = (nv, 0 if kind == "mvc" else len(self.cells) + quad_columns)
        if kind == "green":
            self.g.check_storage(self.dtype)
        self._buffers = None
        self.reserve(rows)

    def reserve(self, rows, points=None, *, sets=1):
        """Hold ``sets`` sets of reused buffers for chunks of ``rows`` points (no more than ``points`` if
        given); returns rows. Two sets let a chunk be written while the next one is computed."""
        rows = int(rows) if points is None else max(1, min(int(rows), int(points)))
        self._buffers = [[np.empty((rows, c), dtype=self.dtype) for c in self.columns]
                         for _ in range(sets)] if rows else None
        self._split_phi = None  # phi over the vertices and centres, before folding (scratch: one set serves all)
        if rows and self.centres is not None:
            self._split_phi = np.empty((rows, len(self.g.vertices)), dtype=self.dtype)
        return rows

    @property
    def capacity(self):
        """Rows the reused buffers hold (0: none, every call returns new arrays)."""
        return 0 if self._buffers is None else len(self._buffers[0][0])

    @property
    def sets(self):
        """How many sets of reused buffers there are (:meth:`reserve`)."""
        return 0 if self._buffers is None else len(self._buffers)

    def __call__(self, points, *, out=None, progress=None, slot=0):
        """``(phi, psi, where)`` of (n, d) points, into buffer set ``slot``; ``out=False``: new arrays even
        with buffers."""
        pts = np.ascontiguousarray(points, dtype=np.float64)
        n = len(pts)
        if out is None and self._buffers is not None:
            if n > self.capacity:
                raise ValueError(f"{n} points in a chunk, but the buffers hold {self.capacity}")
            out = [b[:n] for b in self._buffers[slot]]
        out = out or None
        compute = self._mvc if self.kind == "mvc" else (self._bilinear if self.quads is not None else self._green)
        if self.centres is None:
            return compute(pts, out, progress)
        split = None
        if out is not None:
            fits = self._split_phi is not None and len(self._split_phi) >= n
            split = [self._split_phi[:n] if fits else np.empty((n, len(self.g.vertices)), self.dtype), out[1]]
        phi, psi, where = compute(pts, split, progress)
        return self.centres.fold(phi, out=None if out is None else out[0]), psi, where

    def _mvc(self, pts, out, progress):
        from .mvc import mean_value_coordinates

        phi = mean_value_coordinates(pts, self.g.vertices, self.g.faces, cage=self.g, dtype=self.dtype,
                                     progress=progress, out=None if out is None else out[0], plain=self.plain)
        n = len(phi)
        none = np.zeros(n, dtype=bool)
        psi = out[1] if out is not None else np.zeros((n, 0), dtype=self.dtype)
        return phi, psi, dict(on_surface=none, exterior=none, exit_face=np.full(n, -1, dtype=np.int64))

    def _green(self, pts, out, progress):
        from .exterior import surface_limit, surface_limit_2d

        g, cells, tol = self.g, self.cells, SURFACE_TOL
        if g.vertices.shape[1] == 2:
            from .green2d import green_coordinates_2d as coordinates

            limit = surface_limit_2d
        else:
            from .green3d import green_coordinates_3d as coordinates

            limit = surface_limit
        # the kernels work in the cage's unit frame and return psi in the caller's units; the exterior and
        # on-cage rows below are handled in the unit frame too (g.to_unit), then mapped back
        winding = np.empty(len(pts))  # sum phi, as the kernel sums it (no second pass over phi)
        plain = dict(plain=self.plain)
        phi, psi, on = coordinates(pts, g.vertices, cells, cage=g, on_cage="mask", outside="allow", surface_tol=tol,
                                   dtype=self.dtype, progress=progress, out=out, winding=winding, **plain)
        winding = np.rint(winding)
        twice = np.flatnonzero(~on & (winding != 0) & (winding != 1))
        if twice.size:
            raise CageError(f"the cage winds {int(winding[twice[0]])} times around {twice.size} point(s) "
                            f"(e.g. index {twice[0]}): a nested part of the cage is oriented like the one around it "
                            "(inner shells must face inward, holes run clockwise)")
        exterior = ~on & (winding == 0)
        exit_face = np.full(len(pts), -1, dtype=np.int64)
        if exterior.any() and self.exit_faces is not None:
            self._extend(phi, psi, pts, exterior, exit_face)
        if on.any():
            rows = np.flatnonzero(on)
            sub_phi, sub_psi = limit(g.to_unit(pts[rows]), g, tol * g.unit_diagonal)
            phi[rows], psi[rows] = sub_phi, g.psi_to_real(sub_psi)
        return phi, psi, dict(on_surface=on, exterior=exterior, exit_face=exit_face)

    def _bilinear(self, pts, out, progress):
        """Green Coordinates of a cage of triangles and bilinear quads: the triangles' closed form plus the
        quads' quadrature (:mod:`gcdeform.kernels.bilinear`), summed into phi; psi the triangles' then the
        quads' four each."""
        from .exterior import surface_limit
        from .green3d import green_coordinates_3d
        from .kernels.bilinear import bilinear_coordinates

        n, nv, nt = len(pts), self.columns[0], len(self.cells)
        phi = np.empty((n, nv), dtype=self.dtype) if out is None else out[0]
        psi = np.empty((n, self.columns[1]), dtype=self.dtype) if out is None else out[1]
        pq, sq, on_q = bilinear_coordinates(pts, self.vertices, self.quads, surface_tol=SURFACE_TOL, geometry=self.qg)
        on_t = np.zeros(n, dtype=bool)
        if nt:
            pt, st, on_t = green_coordinates_3d(pts, self.vertices, self.cells, cage=self.g, on_cage="mask",
                                                outside="allow", surface_tol=SURFACE_TOL, plain=self.plain)
            both = np.flatnonzero(on_t & on_q)
            if both.size:  # where a triangle meets a quad: the quads' direct values, the one jump added below
                pq[both], sq[both], _ = bilinear_coordinates(pts[both], self.vertices, self.quads, jump=False,
                                                             surface_tol=SURFACE_TOL, geometry=self.qg)
            pq += pt
            psi[:, :nt] = st
        rows = np.flatnonzero(on_t)
        if rows.size:  # on a triangle: its inside limit; the quads (direct values) take their solid angle
            g = self.g  # (the triangles' rows of pq are zero there: pq holds the quads' part alone)
            lim_phi, lim_psi = surface_limit(g.to_unit(pts[rows]), g, SURFACE_TOL * g.unit_diagonal,
                                             other=pq[rows].sum(axis=1))
            pq[rows] += lim_phi
            psi[rows, :nt] = g.psi_to_real(lim_psi)
        phi[:] = pq
        psi[:, nt:] = sq
        winding = np.rint(pq.sum(axis=1))
        on = on_t | on_q
        twice = np.flatnonzero(~on & (winding != 0) & (winding != 1))
        if twice.size:
            raise CageError(f"the cage winds {int(winding[twice[0]])} times around {twice.size} point(s) "
                            f"(e.g. index {twice[0]}): a nested part of the cage is oriented like the one around it")
        exterior = ~on & (winding == 0)
        exit_face = np.full(n, -1, dtype=np.int64)
        if exterior.any() and self.exit_faces is not None:  # through triangles: their jump is the quads' too
            self._extend(phi, psi, pts, exterior, exit_face)
        return phi, psi, dict(on_surface=on, exterior=exterior, exit_face=exit_face)

    def _extend(self, phi, psi, pts, exterior, exit_face):
        """Continue the coordinates of the ``exterior`` rows through their exit faces (assigned into
        ``exit_face``), in the cage's unit frame (:mod:`gcdeform.exterior`); psi's first columns are the
        triangles' (a bilinear cage's quads' follow)."""
        from .exterior import assign_exit_faces, extend_through_exit_faces

        g, cells = self.g, self.cells
        rows = np.flatnonzero(exterior)
        unit = g.to_unit(pts[rows])
        exit_face[rows] = assign_exit_faces(unit, g.unit_vertices, cells, self.exit_faces)
        sub_phi, sub_psi = phi[rows].astype(np.float64), psi[rows, :len(cells)].astype(np.float64)
        extend_through_exit_faces(sub_phi, sub_psi, unit, g.unit_vertices, cells, exit_face[rows], g.scale)
        phi[rows], psi[rows, :len(cells)] = sub_phi, sub_psi

    def raise_outside(self, points, rows):
        """Raise the :class:`PointsOutsideCageError` for ``rows`` of ``points`` (all of them, every chunk's)
        when there are any and no exit faces extend the coordinates there."""
        from .distance import outside_points_error

        if len(rows) and self.exit_faces is None and self.kind == "green":
            g, cells = self.g, self.cells
            if self.quads is not None:  # distances to the quads split around their centres (close to them)
                from .green3d import CageGeometry

                s = self.split.centre_split
                g = CageGeometry(self.vertices if s.centres is None else s.centres.points(self.vertices), s.faces)
                cells = g.faces
            raise outside_points_error(np.asarray(rows), g.to_unit(np.asarray(points, np.float64)), g, cells)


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
