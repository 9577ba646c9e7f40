"""Binding points chunk after chunk: one strategy per kind of coordinates behind one :class:`Binder`.

A :class:`Binder` builds a cage's tables once and then computes ``(phi, psi,
where)`` for each chunk of points it is given. What it computes is a
strategy's business, one per kind:

- :class:`Green3D`: Green Coordinates of a triangle cage (the closed form);
- :class:`Green2D`: of a polygon cage;
- :class:`BilinearGreen`: of a cage of triangles and bilinear quads (the
  triangles' closed form plus the quads' quadrature);
- :class:`MeanValue`: mean value coordinates of a triangle cage.

Each strategy's ``compute(points, out, progress)`` returns phi, psi (into
``out`` when given) and where the points lie. Green strategies check the
winding number once (:func:`check_winding`) and continue exterior points
through exit faces (:func:`gcdeform.exterior.extend_rows`). The reused chunk
buffers are a :class:`Buffers` pool of their own.
"""

from __future__ import annotations

import numpy as np

from .arrays import is_loop_list
from .constants import SURFACE_TOL
from .errors import CageError, OptionError

KINDS = ("green", "mvc")


# ----------------------------------------------------------------------------- exit faces, winding


def exit_candidates(exit_faces, count):
    """None, or the exit faces as validated indices (``"auto"``: all ``count`` faces)."""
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


def check_bilinear_exit_faces(exit_faces, triangles, quads):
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


def check_winding(winding, on):
    """Refuse a cage that winds around points other than 0 or 1 times (``winding`` the rounded sum of phi,
    ``on`` the points on the cage, where it is not defined): a nested part oriented like its surround."""
    twice = np.flatnonzero(~on & (winding != 0) & (winding != 1))
    if twice.size:
        raise CageError(f"the cage winds {int(winding[twice[0]])} times around {twice.size} point(s) "
                        f"(e.g. index {twice[0]}): a nested part of the cage is oriented like the one around it "
                        "(inner shells must face inward, holes run clockwise)")


def locations(on, exterior, exit_face):
    """The ``where`` dict of a chunk: on the cage, outside it, and each exterior point's exit face (-1)."""
    return dict(on_surface=on, exterior=exterior, exit_face=exit_face)


# ----------------------------------------------------------------------------- strategies


class Strategy:
    """One kind of coordinates of one cage: its geometry ``g`` (kernel tables), the ``cells`` psi has a
    column for, ``columns`` (phi's, psi's) and ``compute``.

    ``vertices`` are what the kernels see (a split4 cage's centres included);
    ``n_real`` of them get a column of phi (the :class:`Binder` folds the rest).
    """

    kind = "green"

    def __init__(self, vertices, faces, *, exit_faces, dtype, plain, n_real):
        self.dtype, self.plain = np.dtype(dtype), plain
        self.g, self.cells = self.geometry(vertices, faces)
        self.exit_faces = exit_candidates(exit_faces, len(self.cells))
        self.n_real = n_real if n_real is not None else len(self.g.vertices)
        self.columns = (self.n_real, self.psi_columns())

    def geometry(self, vertices, faces):
        raise NotImplementedError

    def psi_columns(self):
        return len(self.cells)

    def compute(self, pts, out, progress):
        raise NotImplementedError

    def _extend(self, phi, psi, pts, exterior, exit_face):
        """Continue the exterior rows through their exit faces (:func:`gcdeform.exterior.extend_rows`)."""
        if exterior.any() and self.exit_faces is not None:
            from .exterior import extend_rows

            extend_rows(phi, psi, pts, exterior, exit_face, self.g, self.cells, self.exit_faces)

    def outside_error(self, points, rows):
        """The :class:`PointsOutsideCageError` naming ``rows`` of ``points``, with their distances."""
        from .distance import outside_points_error

        return outside_points_error(np.asarray(rows), self.g.to_unit(np.asarray(points, np.float64)), self.g,
                                    self.cells)


class _ClosedForm(Strategy):
    """Green Coordinates by their closed form (:class:`Green3D`, :class:`Green2D`): the kernel's integrals,
    the winding number they sum to, interior limits on the cage and exit faces outside."""

    def coordinates(self):
        raise NotImplementedError

    def surface_limit(self):
        raise NotImplementedError

    def compute(self, pts, out, progress):
        g, tol = self.g, SURFACE_TOL
        # the kernels work in the cage's unit frame and return psi in the caller's units; the exterior and
        # on-cage rows below are handled in the unit frame too (g.to_unit), then mapped back
        winding = np.empty(len(pts))  # sum phi, as the kernel sums it (no second pass over phi)
        phi, psi, on = self.coordinates()(pts, g.vertices, self.cells, cage=g, on_cage="mask", outside="allow",
                                          surface_tol=tol, dtype=self.dtype, progress=progress, out=out,
                                          winding=winding, plain=self.plain)
        winding = np.rint(winding)
        check_winding(winding, on)
        exterior = ~on & (winding == 0)
        exit_face = np.full(len(pts), -1, dtype=np.int64)
        self._extend(phi, psi, pts, exterior, exit_face)
        if on.any():
            rows = np.flatnonzero(on)
            sub_phi, sub_psi = self.surface_limit()(g.to_unit(pts[rows]), g, tol * g.unit_diagonal)
            phi[rows], psi[rows] = sub_phi, g.psi_to_real(sub_psi)
        return phi, psi, locations(on, exterior, exit_face)


class Green3D(_ClosedForm):
    """Green Coordinates of a closed triangle cage (:func:`gcdeform.green3d.green_coordinates_3d`)."""

    def geometry(self, vertices, faces):
        from .green3d import CageGeometry

        g = CageGeometry(vertices, faces)
        g.check_storage(self.dtype)
        return g, g.faces

    def coordinates(self):
        from .green3d import green_coordinates_3d

        return green_coordinates_3d

    def surface_limit(self):
        from .exterior import surface_limit

        return surface_limit


class Green2D(_ClosedForm):
    """Green Coordinates of a closed polygon cage (:func:`gcdeform.green2d.green_coordinates_2d`)."""

    def geometry(self, vertices, faces):
        from .green2d import CageGeometry2D

        g = CageGeometry2D(vertices, faces)
        g.check_storage(self.dtype)
        return g, g.edges

    def coordinates(self):
        from .green2d import green_coordinates_2d

        return green_coordinates_2d

    def surface_limit(self):
        from .exterior import surface_limit_2d

        return surface_limit_2d


class BilinearGreen(Strategy):
    """Green Coordinates of a cage of triangles and bilinear quads: the triangles' closed form plus the
    quads' quadrature (:mod:`gcdeform.kernels.bilinear`), summed into phi; psi the triangles' then the
    quads' four each. Exit faces are triangles only (their continuation is a flat face's)."""

    def __init__(self, vertices, faces, quads, split, *, exit_faces, dtype, plain, n_real):
        check_bilinear_exit_faces(exit_faces, len(faces), len(quads))
        self.quads, self.split = quads, split
        super().__init__(vertices, faces, exit_faces=exit_faces, dtype=dtype, plain=plain, n_real=n_real)

    def geometry(self, vertices, faces):
        from .green3d import CageGeometry
        from .kernels.bilinear import QuadGeometry

        self.qg = QuadGeometry(vertices, self.quads)
        cells = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        g = CageGeometry(vertices, cells, part=True) if len(cells) else self.qg
        g.check_storage(self.dtype)
        return g, cells

    def psi_columns(self):
        return len(self.cells) + 4 * len(self.quads)

    def compute(self, pts, out, progress):
        from .exterior import surface_limit
        from .green3d import green_coordinates_3d
        from .kernels.bilinear import bilinear_coordinates

        n, nv, nt = len(pts), self.columns[0], len(self.cells)
        vertices = self.g.vertices[:nv]
        phi = np.empty((n, nv), dtype=self.dtype) if out is None else out[0]
        psi = np.empty((n, self.columns[1]), dtype=self.dtype) if out is None else out[1]
        pq, sq, on_q = bilinear_coordinates(pts, vertices, self.quads, surface_tol=SURFACE_TOL, geometry=self.qg)
        on_t = np.zeros(n, dtype=bool)
        if nt:
            pt, st, on_t = green_coordinates_3d(pts, vertices, self.cells, cage=self.g, on_cage="mask",
                                                outside="allow", surface_tol=SURFACE_TOL, plain=self.plain)
            both = np.flatnonzero(on_t & on_q)
            if both.size:  # where a triangle meets a quad: the quads' direct values, the one jump added below
                pq[both], sq[both], _ = bilinear_coordinates(pts[both], vertices, self.quads, jump=False,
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
        check_winding(winding, on)
        exterior = ~on & (winding == 0)
        exit_face = np.full(n, -1, dtype=np.int64)
        self._extend(phi, psi, pts, exterior, exit_face)  # through triangles: their jump is the quads' too
        return phi, psi, locations(on, exterior, exit_face)

    def outside_error(self, points, rows):
        """Distances to the quads split around their centres (close to the patches)."""
        from .distance import outside_points_error
        from .green3d import CageGeometry

        s = self.split.centre_split
        v = self.g.vertices[:self.columns[0]]
        g = CageGeometry(v if s.centres is None else s.centres.points(v), s.faces)
        return outside_points_error(np.asarray(rows), g.to_unit(np.asarray(points, np.float64)), g, g.faces)


class MeanValue(Strategy):
    """Mean value coordinates of a closed triangle cage (:func:`gcdeform.mvc.mean_value_coordinates`):
    no face terms (psi has no columns), defined outside the cage too (no exit faces)."""

    kind = "mvc"

    def __init__(self, vertices, faces, *, exit_faces, dtype, plain, n_real):
        if exit_faces is not None:
            raise OptionError("exit faces apply to Green Coordinates only "
                              "(mean value coordinates extend outside as they are)")
        super().__init__(vertices, faces, exit_faces=None, dtype=dtype, plain=plain, n_real=n_real)

    def geometry(self, vertices, faces):
        from .mvc import MVCGeometry

        g = MVCGeometry(vertices, faces)
        return g, g.faces

    def psi_columns(self):
        return 0

    def compute(self, pts, out, progress):
        from .mvc import mean_value_coordinates

        phi = mean_value_coordinates(pts, self.g.vertices, self.g.faces, cage=self.g, dtype=self.dtype,
                                     progress=progress, out=None if out is None else out[0], plain=self.plain)
        n = len(phi)
        none = np.zeros(n, dtype=bool)
        psi = out[1] if out is not None else np.zeros((n, 0), dtype=self.dtype)
        return phi, psi, locations(none, none, np.full(n, -1, dtype=np.int64))


def strategy(kind, vertices, faces, *, exit_faces=None, dtype=np.float64, split=None, plain=False):
    """The :class:`Strategy` for ``kind`` coordinates of a cage (``split``: of its polygons,
    :mod:`gcdeform.polygons`; a split4 cage's kernels see the centres too)."""
    if kind not in KINDS:
        raise OptionError(f"unknown coordinates {kind!r}; choose from {', '.join(KINDS)}")
    centres = None if split is None else split.centres
    quads = split.quads if split is not None and split.quads is not None and len(split.quads) else None
    n_real = None if centres is None else centres.n_vertices
    if centres is not None:
        vertices = centres.points(vertices)
    dim = 2 if is_loop_list(vertices) else np.shape(vertices)[-1]
    options = dict(exit_faces=exit_faces, dtype=dtype, plain=plain, n_real=n_real)
    if kind == "mvc":
        if quads is not None:
            raise OptionError("bilinear quads have Green Coordinates only (kind='green')", reason="quads")
        if dim != 3:
            raise OptionError("mean value coordinates are implemented for 3D cages only")
        return MeanValue(vertices, faces, **options)
    if dim == 2:
        return Green2D(vertices, faces, **options)
    if quads is not None:
        return BilinearGreen(vertices, faces, quads, split, **options)
    return Green3D(vertices, faces, **options)


# ----------------------------------------------------------------------------- buffers and the binder


class Buffers:
    """Reused chunk buffers: ``sets`` sets of (phi, psi) arrays of ``rows`` rows (fresh memory is slow to
    touch), and for a split4 cage one scratch phi over the vertices and the centres, before folding."""

    def __init__(self, columns, dtype, scratch_columns=None):
        self.columns, self.dtype, self.scratch_columns = columns, np.dtype(dtype), scratch_columns
        self._sets, self._scratch = None, None

    def reserve(self, rows, points=None, *, sets=1):
        """Hold ``sets`` sets for chunks of ``rows`` points (no more than ``points`` if given); returns rows.
        Two sets let a chunk be written while the next one is computed."""
        rows = int(rows) if points is None else max(1, min(int(rows), int(points)))
        self._sets = [[np.empty((rows, c), dtype=self.dtype) for c in self.columns]
                      for _ in range(sets)] if rows else None
        self._scratch = None  # one set serves all: a chunk is folded before the next is computed
        if rows and self.scratch_columns is not None:
            self._scratch = np.empty((rows, self.scratch_columns), dtype=self.dtype)
        return rows

    @property
    def capacity(self):
        return 0 if self._sets is None else len(self._sets[0][0])

    @property
    def sets(self):
        return 0 if self._sets is None else len(self._sets)

    def take(self, n, slot):
        """Views of ``n`` rows of set ``slot``, or None without buffers."""
        if self._sets is None:
            return None
        if n > self.capacity:
            raise ValueError(f"{n} points in a chunk, but the buffers hold {self.capacity}")
        return [b[:n] for b in self._sets[slot]]

    def scratch(self, n):
        """``n`` rows of the split scratch phi (new memory when the pool holds fewer)."""
        if self._scratch is not None and len(self._scratch) >= n:
            return self._scratch[:n]
        return np.empty((n, self.scratch_columns), self.dtype)


class Binder:
    """The coordinates of points w.r.t. one cage, chunk after chunk: the cage's tables are built once.

    ``binder(points)`` -> ``(phi, psi, where)`` as :func:`gcdeform.coordinates.bind_kind`
    returns them, for ``kind`` ``"green"`` or ``"mvc"`` (the :func:`strategy`),
    except that points outside the cage without exit faces do not raise: they
    are marked in ``where["exterior"]`` with their raw integrals, so that a
    streaming caller can collect them over every chunk and name them all
    (:meth:`raise_outside`). With ``rows`` the results fill :class:`Buffers` of
    that many rows, reused by every call: they are views, valid until the next
    call. A ``split4`` cage's phi comes folded onto the real vertices.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> binder = Binder("green", v, f, rows=2)
    >>> phi, psi, where = binder(np.array([[0.5, 0.5, 0.5], [0.2, 0.3, 0.4]]))
    >>> bool(np.abs(phi.sum(axis=1) - 1).max() < 1e-14), where["exterior"].tolist()
    (True, [False, False])
    """

    def __init__(self, kind, vertices, faces, *, exit_faces=None, dtype=np.float64, rows=0, split=None, plain=False):
        self.kind, self.split = kind, split
        self.centres = None if split is None else split.centres
        self.plain = plain  # by gcdeform.plain (a small job)
        self.strategy = strategy(kind, vertices, faces, exit_faces=exit_faces, dtype=dtype, split=split, plain=plain)
        s = self.strategy
        self.dtype, self.cells, self.exit_faces, self.columns = s.dtype, s.cells, s.exit_faces, s.columns
        self.vertices = s.g.vertices[:s.n_real]  # the real ones: phi has a column for each
        self.buffers = Buffers(self.columns, self.dtype, None if self.centres is None else len(s.g.vertices))
        self.reserve(rows)

    def reserve(self, rows, points=None, *, sets=1):
        """:meth:`Buffers.reserve`."""
        return self.buffers.reserve(rows, points, sets=sets)

    @property
    def capacity(self):
        """Rows the reused buffers hold (0: none, every call returns new arrays)."""
        return self.buffers.capacity

    @property
    def sets(self):
        """How many sets of reused buffers there are (:meth:`reserve`)."""
        return self.buffers.sets

    def __call__(self, points, *, out=None, progress=None, slot=0):
        """``(phi, psi, where)`` of (n, d) points, into buffer set ``slot``; ``out=False``: new arrays even
        with buffers."""
        pts = np.ascontiguousarray(points, dtype=np.float64)
        n = len(pts)
        if out is None:
            out = self.buffers.take(n, slot)
        out = out or None
        if self.centres is None:
            return self.strategy.compute(pts, out, progress)
        split = None if out is None else [self.buffers.scratch(n), out[1]]
        phi, psi, where = self.strategy.compute(pts, split, progress)
        return self.centres.fold(phi, out=None if out is None else out[0]), psi, where

    def raise_outside(self, points, rows):
        """Raise the :class:`PointsOutsideCageError` for ``rows`` of ``points`` (all of them, every chunk's)
        when there are any and no exit faces extend the coordinates there."""
        if len(rows) and self.exit_faces is None and self.kind == "green":
            raise self.strategy.outside_error(points, rows)
