"""A bind in memory: the coordinates of points with respect to a cage, with all that applying them needs.

:func:`bind` computes a :class:`Binding` from arrays, :func:`load` reads one
from a bind file; :meth:`Binding.save` writes one that ``gcdeform apply``
reads. A binding carries its cage, its quad scheme and its coordinate kind,
so no call after it needs them again.

>>> import numpy as np, gcdeform
>>> v, f = gcdeform.unit_cube(quads=True)          # a cube of six quads
>>> b = gcdeform.bind([[0.2, 0.5, 0.7], [0.5, 0.5, 0.5]], v, f)
>>> b.kind, b.scheme
('green', 'bilinear')
>>> bool(np.allclose(b.deform(2 * v + 1), 2 * b.points + 1))
True
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np

from ._typing import ArrayLike, NDArray, PathLike
from .errors import CageError, OptionError, PoseError

if TYPE_CHECKING:
    from numpy.typing import DTypeLike

    from .bindfile import Bind
    from .pipeline import Events, FitResult, ReportResult
    from .polygons import CageSplit


class Binding:
    """Coordinates of points bound to a cage, in memory.

    Made by :func:`bind` (arrays) or :func:`load` (a bind file); not built
    directly. Poses are the cage's vertices deformed, in its order: one
    (V, d) array or a (K, V, d) stack.

    Attributes
    ----------
    kind : str
        ``"green"`` (Green coordinates) or ``"mvc"`` (mean value coordinates).
    points : (N, d) ndarray
        The bound points.
    mesh_faces : (F, 3) ndarray or None
        The mesh's triangles, if it has any.
    cage_vertices : (V, d) ndarray
        The rest cage.
    cage_faces : (T, 3) or (E, 2) ndarray
        The cage's faces as bound: triangles (of the split, for a cage with polygons), or 2D edges.
    split : CageSplit or None
        How the cage's polygons were taken (:mod:`gcdeform.polygons`).
    phi : (N, V) ndarray
        The vertex coordinates.
    psi : (N, T) ndarray
        The face coordinates (four per bilinear quad after the triangles'; none for MVC).
    exterior, on_surface : (N,) bool ndarray
        Points outside the cage (continued through exit faces) and on it.
    exit_face : (N,) int ndarray
        Each exterior point's exit face, -1 inside.
    """

    def __init__(self, record: Bind):
        self._b = record

    def __repr__(self) -> str:
        polygons = "" if self.scheme == "none" else f", polygons taken as {self.scheme}"
        return (f"<Binding {self.kind}, {len(self.points)} points, a {self.dim}D cage of {len(self.cage_vertices)} "
                f"vertices{polygons}>")

    # ------------------------------------------------------------------ what it holds

    @property
    def kind(self) -> str:
        return self._b.kind

    @property
    def dim(self) -> int:
        return self._b.dim

    @property
    def points(self) -> NDArray:
        return np.ascontiguousarray(self._b.mesh_vertices[:, :self.dim])

    @property
    def mesh_faces(self) -> NDArray | None:
        return self._b.mesh_faces if len(self._b.mesh_faces) else None

    @property
    def cage_vertices(self) -> NDArray:
        return self._b.cage_vertices

    @property
    def cage_faces(self) -> NDArray:
        return self._b.cage_faces

    @property
    def split(self) -> CageSplit | None:
        return self._b.split

    @property
    def scheme(self) -> str:
        """How faces of more than three corners were taken: ``bilinear``, ``split4``, ``fan`` or ``none``."""
        return self.split.rule if self.split is not None else "none"

    @property
    def phi(self) -> NDArray:
        return self._b.phi

    @property
    def psi(self) -> NDArray:
        return self._b.psi

    def _where(self, key, default):
        value = self._b.extra.get(key)
        return np.full(len(self.points), default) if value is None else np.asarray(value)

    @property
    def exterior(self) -> NDArray:
        return self._where("exterior", False)

    @property
    def on_surface(self) -> NDArray:
        return self._where("on_surface", False)

    @property
    def exit_face(self) -> NDArray:
        return self._where("exit_face", -1)

    # ------------------------------------------------------------------ what it does

    def _poses(self, poses):
        """(K, V, d) float64 and whether one pose was given; the poses checked against the rest cage."""
        stack = np.asarray(poses, dtype=np.float64)
        single = stack.ndim == 2
        stack = stack[None] if single else stack
        if stack.ndim != 3 or stack.shape[1:] != self.cage_vertices.shape:
            raise PoseError(f"poses must be (V, d) or (K, V, d) with V, d = {self.cage_vertices.shape}, got "
                            f"{np.shape(poses)}")
        if not np.isfinite(stack).all():
            raise PoseError("poses hold NaN or inf")
        from .pipeline._inputs import RestCage, check_poses

        check_poses(RestCage.of_bind(self._b), stack)  # as apply checks a pose file's
        return stack, single

    def _plain(self):
        from .pipeline._inputs import use_plain

        return use_plain(len(self.points), self.cage_faces)

    def deform(self, poses: ArrayLike, *, dtype: DTypeLike = np.float64) -> NDArray:
        """The points' positions for each pose: ``sum phi_i v'_i + sum psi_j s_j n'_j``.

        Parameters
        ----------
        poses : (V, d) or (K, V, d) array_like
            A deformed cage, or a stack of them.
        dtype : dtype
            The result's dtype.

        Returns
        -------
        (N, d) or (K, N, d) ndarray

        Examples
        --------
        >>> import numpy as np, gcdeform
        >>> v, f = gcdeform.unit_cube()
        >>> b = gcdeform.bind([[0.3, 0.4, 0.5]], v, f)
        >>> b.deform(np.stack([v, 2 * v])).round(12).tolist()
        [[[0.3, 0.4, 0.5]], [[0.6, 0.8, 1.0]]]
        """
        from .deformation import deform

        if np.dtype(dtype) not in (np.float32, np.float64):
            raise OptionError(f"dtype must be float64 or float32, got {np.dtype(dtype)}")
        stack, single = self._poses(poses)
        out = deform(self.phi, self.psi, self.cage_vertices, self.cage_faces, stack, dtype=dtype,
                     split=self.split)
        return out[0] if single else out

    def jacobians(self, poses: ArrayLike) -> NDArray:
        """The Jacobian DF of the deformation at each point, for each pose.

        Parameters
        ----------
        poses : (V, d) or (K, V, d) array_like

        Returns
        -------
        (N, d, d) or (K, N, d, d) ndarray
            NaN at points on the cage, where DF is undefined.

        Examples
        --------
        >>> import numpy as np, gcdeform
        >>> v, f = gcdeform.unit_cube()
        >>> b = gcdeform.bind([[0.3, 0.4, 0.5]], v, f)
        >>> bool(np.allclose(b.jacobians(3 * v), 3 * np.eye(3)))
        True
        """
        from .coordinates import jacobians_kind

        stack, single = self._poses(poses)
        jac = jacobians_kind(self.kind, self.points, self.cage_vertices, self.cage_faces, stack,
                             exit_face=self._b.extra.get("exit_face"), on_surface=self._b.extra.get("on_surface"),
                             split=self.split, plain=self._plain())
        return jac[0] if single else jac

    def report(self, poses: ArrayLike, *, labels: Sequence[str] | None = None, max_distortion: float | None = None,
               no_inversions: bool = False, gates: Sequence[str] = ()) -> ReportResult:
        """The distortion of each pose, as :func:`gcdeform.report_files` reports it.

        Parameters
        ----------
        poses : (V, d) or (K, V, d) array_like
        labels : sequence of str, optional
            A name per pose (default ``pose 0``, ``pose 1``, ...).
        max_distortion : float, optional
            Gate: fails where a pose's maximum conformal distortion exceeds it.
        no_inversions : bool
            Gate: fails where a pose inverts any point (det DF <= 0).
        gates : sequence of str
            More gates, ``METRIC.STAT OP NUMBER`` (:mod:`gcdeform.analysis.gates`), e.g.
            ``"conformal.p95<=1.5"``.

        Returns
        -------
        ReportResult
            ``doc`` is the ``gcdeform.report/1`` document; ``ok`` is False when a gate failed.

        Examples
        --------
        >>> import numpy as np, gcdeform
        >>> v, f = gcdeform.unit_cube()
        >>> b = gcdeform.bind([[0.3, 0.4, 0.5], [0.6, 0.5, 0.4]], v, f)
        >>> r = b.report(np.stack([2 * v, v * [1, 1, 2]]), max_distortion=1.2)   # a similarity, a stretch
        >>> [round(c["metrics"]["conformal"]["max"], 3) for c in r.doc["cages"]]
        [1.0, 1.429]
        >>> r.ok, [str(f) for f in r.gate_failures]
        (False, ['pose 1: maximum conformal distortion 1.42883 exceeds 1.2'])
        """
        from .pipeline.report import report_document

        if isinstance(labels, str):
            raise OptionError("labels must be a sequence of str, one per pose (not one str)")
        stack, _ = self._poses(poses)
        names = [f"pose {k}" for k in range(len(stack))] if labels is None else [str(x) for x in labels]
        if len(names) != len(stack):
            raise OptionError(f"{len(names)} labels for {len(stack)} poses")
        return report_document(self._b, stack, names, max_distortion=max_distortion, no_inversions=no_inversions,
                               gates=gates, rows=max(1, len(self.points)), plain=self._plain())

    def fit(self, targets: ArrayLike | None = None, *, markers: tuple[ArrayLike, ArrayLike] | None = None,
            surface: tuple[ArrayLike, ArrayLike] | None = None, start: ArrayLike | None = None,
            regularize: float | Literal["auto"] = "auto", fixed: Sequence[int] | None = None,
            weights: ArrayLike | None = None, temporal: float = 0.0) -> FitResult:
        """The cage pose(s) that best produce targets: the inverse of :meth:`deform` (:mod:`gcdeform.fitting`).

        Parameters
        ----------
        targets : (N, d) or (K, N, d) array_like, optional
            Positions of the bound points: one target, or a sequence (each fit started from the last).
        markers : (where, positions), optional
            Instead: ``where`` (M,) point indices or (M, d) rest positions, and their (M, d) targets.
        surface : (vertices, triangles), optional
            Instead (or after ``markers``): a surface of any topology to fit the points onto.
        start : (V, d) array_like, optional
            The pose to start from (default: the best similarity; for a surface, the rest cage).
        regularize : float or "auto"
            lambda of the as-similar-as-possible prior; ``auto``: 0 where a pose reproduces the target.
        fixed : sequence of int, optional
            Cage vertices held at rest.
        weights : (N,) array_like, optional
            Per-point weights of the targets.
        temporal : float
            Smoothness between a sequence's frames.

        Returns
        -------
        FitResult
            ``poses`` (K, V, d) and per target a :class:`FitFrame`; ``outputs`` is empty.

        Examples
        --------
        >>> import numpy as np, gcdeform
        >>> v, f = gcdeform.unit_cube()
        >>> b = gcdeform.bind([[0.3, 0.4, 0.5], [0.6, 0.5, 0.4], [0.5, 0.7, 0.2], [0.2, 0.2, 0.8]], v, f)
        >>> pose = 2.0 * v + 1.0
        >>> r = b.fit(b.deform(pose))
        >>> bool(np.allclose(r.poses[0], pose, rtol=0, atol=1e-9)), r.frames[0].iterations <= 2
        (True, True)
        """
        from .fitting import Surface
        from .pipeline._run import Run
        from .pipeline.fit import check_options, fit_poses, parse_vertices

        given = [x is not None for x in (targets, markers, surface)]
        if not any(given) or (given[0] and any(given[1:])):
            raise OptionError("give targets, or markers, or a surface (optionally with markers)")
        if weights is not None and markers is not None and surface is None:
            raise OptionError("weights weigh a target's or a surface fit's points; markers have none")
        regularize, temporal = check_options(regularize, temporal)
        d = self.dim
        stack, labels, marker_data, surf = None, ["markers" if markers is not None else "surface"], None, None
        if targets is not None:
            stack = np.asarray(targets, dtype=np.float64)
            stack = stack[None] if stack.ndim == 2 else stack
            if stack.ndim != 3 or not len(stack) or stack.shape[1:] != (len(self.points), d) or \
                    not np.isfinite(stack).all():
                raise OptionError(f"targets must be finite (N, {d}) or (K, N, {d}) with N = {len(self.points)}, "
                                  f"got {np.shape(targets)}")
            labels = [f"target {k}" for k in range(len(stack))]
        if markers is not None:
            from .pipeline.fit import _marker_rows

            where, goal = (np.asarray(m) for m in markers)
            if where.ndim == 1 and not (np.issubdtype(where.dtype, np.integer) or
                                        (np.isfinite(where).all() and np.all(where == np.round(where)))):
                raise OptionError("markers' point indices must be integers")
            where = where.astype(np.int64) if where.ndim == 1 else where.astype(np.float64)
            goal = goal.astype(np.float64)
            if goal.ndim != 2 or goal.shape[1] != d or len(goal) != len(where) or not np.isfinite(goal).all():
                raise OptionError(f"markers are (where, targets) with targets (M, {d}) finite, one per marker")
            marker_data = (_marker_rows(self._b, where, "markers"), goal)
        if surface is not None:
            from .pipeline.fit import check_surface

            surf = Surface(*check_surface(surface, d))
        w = None if weights is None else np.asarray(weights, dtype=np.float64)
        if w is not None and (w.shape != (len(self.points),) or not np.isfinite(w).all() or (w < 0).any()
                              or w.sum() <= 0):
            raise OptionError(f"weights must be (N,) = ({len(self.points)},) finite numbers >= 0, not all 0")
        first = None if start is None else self._poses(start)[0][0]
        poses, frames = fit_poses(Run(None), self._b, stack, labels, markers=marker_data, surface=surf, start=first,
                                  regularize=regularize, fixed=parse_vertices(fixed, len(self.cage_vertices)),
                                  weights=w, temporal=temporal)
        from .pipeline.fit import FitResult

        return FitResult(outputs=[], frames=frames, poses=np.stack(poses))

    def save(self, path: PathLike, *, float32: bool | None = None, force: bool = True) -> str:
        """Write the binding as a bind file (``.npz`` or ``.zarr``), which :func:`load` and
        ``gcdeform apply`` read. The write is atomic.

        Parameters
        ----------
        path : path
            ``NAME.npz`` or ``NAME.zarr``.
        float32 : bool, optional
            Store the coordinates as float32 (True) or float64 (False); default: as they are.
        force : bool
            Replace an existing file (else refuse).

        Returns
        -------
        str
            The path written.

        Examples
        --------
        >>> import os, tempfile, numpy as np, gcdeform
        >>> v, f = gcdeform.unit_cube()
        >>> b = gcdeform.bind([[0.3, 0.4, 0.5]], v, f)
        >>> again = gcdeform.load(b.save(os.path.join(tempfile.mkdtemp(), "b.npz")))
        >>> bool(np.array_equal(again.phi, b.phi)), again.kind
        (True, 'green')
        """
        from .bindfile import BindWriter
        from .io.atomic import output_batch
        from .pipeline._outputs import check_bind_name, check_bind_output

        path = os.fspath(path)
        check_bind_name(path)
        check_bind_output(path, [], force)
        from .budget import coordinate_rows, memory_budget

        dtype = self.phi.dtype if float32 is None else np.dtype(np.float32 if float32 else np.float64)
        n, columns = len(self.points), (self.phi.shape[1], self.psi.shape[1])
        rows = coordinate_rows(memory_budget(None), columns, dtype.itemsize)  # chunks as bind_file makes them
        with output_batch(replace=force), BindWriter(path, n, columns, dtype, rows, force=force) as w:
            w.write_rows(0, np.asarray(self.phi, dtype), np.asarray(self.psi, dtype))
            w.finish(self._b)
        return path


def bind(points: ArrayLike, cage_vertices: ArrayLike, cage_faces: ArrayLike | Sequence[Sequence[int]] | None = None,
         *, mesh_faces: ArrayLike | None = None, kind: Literal["green", "mvc"] = "green",
         exit_faces: Sequence[int] | Literal["auto"] | None = None,
         quads: Literal["bilinear", "split4", "fan"] | None = None, fix_orientation: bool = False,
         dtype: DTypeLike = np.float64, events: Events | None = None,
         progress: Callable[[int, int], None] | None = None) -> Binding:
    """Bind points to a cage in memory: their coordinates, and all that applying them needs.

    The cage is checked as ``gcdeform bind`` checks it (closed, manifold,
    outward, no self-intersections); points outside it need exit faces.

    Parameters
    ----------
    points : (N, d) array_like
        The points to bind (a mesh's vertices), d = 3, or 2 for a 2D cage.
    cage_vertices : (V, d) array_like, or a list of (Vk, 2) loops
        The rest cage.
    cage_faces : (T, 3) or (T, 4) array_like of int, or a list of polygons, optional
        3D: the faces, counter-clockwise seen from outside; polygons of more than three
        corners are taken as ``quads`` says. 2D: the edges, or None for the loops.
    mesh_faces : (F, 3) array_like of int, optional
        The mesh's triangles, kept for :meth:`Binding.save` (the file ``apply`` writes meshes from).
    kind : {"green", "mvc"}
        Green coordinates, or mean value coordinates (3D).
    exit_faces : sequence of int or "auto", optional
        Faces (2D: edges) that points outside the cage leave through (see :func:`bind_file`).
    quads : {"bilinear", "split4", "fan"}, optional
        How faces of more than three corners are taken (default as in :func:`bind_file`).
    fix_orientation : bool
        Flip an inside-out cage instead of refusing it.
    dtype : dtype
        The coordinates' dtype (computed in float64).
    events : Events, optional
        Where the cage checks' warnings go.
    progress : callable, optional
        Called as ``progress(done, total)`` with the points done so far.

    Returns
    -------
    Binding

    Raises
    ------
    CageError
        For an unusable cage.
    PointsOutsideCageError
        For points outside the cage without exit faces.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> b = gcdeform.bind([[0.25, 0.5, 0.75]], v, f)
    >>> b.phi.shape, b.psi.shape
    ((1, 8), (1, 12))
    >>> square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    >>> gcdeform.bind([[0.3, 0.6]], square).deform(np.multiply(square, 2)).round(12).tolist()
    [[0.6, 1.2]]
    """
    from . import bindfile
    from .arrays import is_loop_list
    from .coordinates import bind_kind
    from .io import Mesh
    from .pipeline._inputs import RestCage, check_exit_faces, check_rest, default_quads, parse_kinds
    from .pipeline._run import Run
    from .plain import small

    kind = parse_kinds([kind])[0]
    if kind == "mvc" and exit_faces is not None:
        raise OptionError("exit faces apply to Green Coordinates only (mean value coordinates extend outside as "
                          "they are)")
    run = Run(events)
    rest = _rest_cage(cage_vertices, cage_faces, default_quads(quads, kind, exit_faces), is_loop_list, RestCage)
    if rest.dim == 2 and kind == "mvc":
        raise OptionError("mean value coordinates are implemented for 3D cages only", reason="mvc_2d")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != rest.dim:
        raise OptionError(f"points must be (N, {rest.dim}) for a {rest.dim}D cage, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise OptionError("points hold NaN or inf")
    triangles = np.zeros((0, 3), np.int64) if mesh_faces is None else np.asarray(mesh_faces)
    if triangles.ndim != 2 or triangles.shape[1] != 3 or not (np.issubdtype(triangles.dtype, np.integer) or
                                                              not triangles.size) or (triangles.size and (
            triangles.min() < 0 or triangles.max() >= len(pts))):
        raise OptionError(f"mesh_faces must be (F, 3) integer indices of the {len(pts)} points, got "
                          f"{triangles.dtype} {triangles.shape}")
    check_exit_faces(exit_faces, rest)
    check_rest(rest, run, fix_orientation)
    from .constants import PLAIN_MAX_PAIRS

    phi, psi, where = bind_kind(kind, pts, rest.vertices, rest.faces, exit_faces=exit_faces, dtype=dtype,
                                progress=progress, split=rest.split,
                                plain=small(len(pts) * len(rest.faces), PLAIN_MAX_PAIRS))
    mesh = Mesh(vertices=pts, faces=triangles.astype(np.int64))
    return Binding(bindfile.from_mesh(phi, psi, where, mesh, rest.vertices, rest.faces, kind=kind,
                                      cage_flipped=rest.flipped, cage_split=rest.split))


def _rest_cage(vertices, faces, quads, is_loop_list, rest_cage):
    """The cage as bind takes it (:class:`gcdeform.pipeline._inputs.RestCage`): 2D loops or edges, 3D
    triangles, or polygons split by ``quads`` (None: :func:`gcdeform.polygons.default_split`)."""
    from .green2d import as_polygon_cage

    if is_loop_list(vertices) or np.shape(vertices)[-1:] == (2,):
        return rest_cage(*as_polygon_cage(vertices, faces))
    from .arrays import as_cage
    from .polygons import check_split, default_split, split_cage

    v = np.asarray(vertices, dtype=np.float64)
    if faces is None:
        raise CageError("a 3D cage needs faces")
    if isinstance(faces, np.ndarray) and faces.ndim == 2 and faces.shape[1] == 3:
        return rest_cage(*as_cage(v, faces))
    from .errors import MeshIOError
    from .polygons import flatten_polygons

    try:  # integer indices of existing vertices, 3 corners or more each, or a CageError saying which
        flat, sizes = flatten_polygons(faces)
        split_cage(list(np.split(flat, np.cumsum(sizes)[:-1])), len(v), "fan")
    except MeshIOError as e:
        raise CageError(f"cage faces: {e}") from None
    polygons = np.split(flat, np.cumsum(sizes)[:-1])
    if all(len(p) == 3 for p in polygons):
        return rest_cage(*as_cage(v, flat.reshape(-1, 3)))
    split = split_cage(polygons, len(v), check_split(quads) if quads is not None else default_split(polygons))
    return rest_cage(v, split.faces, split=split)


def load(path: PathLike) -> Binding:
    """Read a bind file (``.npz`` or ``.zarr``) into memory, checked against its schema and checksums.

    Parameters
    ----------
    path : path
        A bind file that :func:`bind_file` or :meth:`Binding.save` wrote.

    Returns
    -------
    Binding

    Raises
    ------
    BindFileError
        For a file that is not a bind file, or is damaged.

    Examples
    --------
    >>> import gcdeform, tempfile, os
    >>> from gcdeform.data import example
    >>> out = os.path.join(tempfile.mkdtemp(), "arm.npz")
    >>> r = gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"), out)
    >>> b = gcdeform.load(out)
    >>> b.phi.shape, b.mesh_faces.shape
    ((2089, 58), (4156, 3))
    """
    from . import bindfile

    return Binding(bindfile.load(os.fspath(path)))
