"""The pipeline API: files in, files out, a result object back. The CLI only wraps these.

Each function takes the options of the command of the same name and returns a
result whose ``as_dict()`` is the command's JSON document. Nothing is printed:
warnings and progress go to an :class:`Events` object (the default says
nothing); warnings are also listed in the result. Every bad input raises a
:class:`~gcdeform.errors.GcdeformError`; outputs are written atomically.

>>> import gcdeform, tempfile, os
>>> d = tempfile.mkdtemp()
>>> b = gcdeform.bind_file("fixtures/arm/arm.obj", "fixtures/arm/arm_cage.obj", os.path.join(d, "arm.npz"))
>>> b.points, b.cage_faces
(2089, 112)
>>> a = gcdeform.apply_files(b.output, ["fixtures/arm/arm_cage_pose1.obj"], os.path.join(d, "posed.ply"))
>>> [os.path.basename(p) for p in a.outputs]
['posed.ply']
>>> r = gcdeform.report_files(b.output, ["fixtures/arm/arm_cage_pose1.obj"], max_distortion=1.2)
>>> [(f.gate, f.threshold) for f in r.gate_failures]
[('max_distortion', 1.2)]
"""

from __future__ import annotations

import contextlib
import functools
import os
from dataclasses import dataclass, field

import numpy as np

from .constants import PLANAR_TOL
from .errors import BindFileError, CageError, MeshIOError, OptionError, PointsOutsideCageError, PoseError

# ----------------------------------------------------------------------------- events


class Events:
    """What a pipeline call tells its caller while it runs. Override what you want shown.

    ``warning(message)`` gets each warning once; ``progress(total, desc, unit)``
    returns a callable ``update(done)`` for work of ``total`` units, and
    ``done(desc)`` closes it; ``notice(message)`` is news that is not a warning
    (e.g. a first run compiling the kernels). The default shows nothing.
    """

    def warning(self, message):
        pass

    def notice(self, message):
        pass

    def progress(self, total, desc, unit):
        return lambda done: None

    def done(self, desc):
        pass


class _Run:
    """One pipeline call's events: warnings forwarded once each and kept for the result."""

    def __init__(self, events):
        self.events = events if events is not None else Events()
        self.warnings = []
        self._said = set()  # what each warning says, without the file it names
        self._told_compiling = False
        from .kernels.notice import on_next_compile

        on_next_compile(self, "_compiling")  # the call's first kernel compile says so (a cold cache)

    def warn(self, messages):
        for m in [messages] if isinstance(messages, str) else (messages or ()):
            key = m.split(": ", 1)[-1]  # what a format drops is said once, not once per output
            if key not in self._said:
                self._said.add(key)
                self.warnings.append(m)
                self.events.warning(m)

    def kernels(self, *modules, scheduler=None):
        """For a job on a cluster (``scheduler``): say that kernels compile when one of ``modules`` (what its
        workers run) has no cached version yet. Compiles in this process say so themselves as they start
        (armed in ``__init__``), so a job that compiles nothing (:mod:`gcdeform.plain`) imports no numba."""
        from .distributed import scheduler_address

        if scheduler_address(scheduler) is None:
            return
        from .kernels.jit import is_cold

        self._cache_note()
        if not self._told_compiling and is_cold(*modules):
            self._compiling()

    def _cache_note(self):
        from .kernels.jit import cache_note

        note = cache_note()  # an unusual cache place (a read-only install), said once per process
        if note:
            self.events.notice(note)

    def _compiling(self):
        from .kernels.jit import CACHING

        self._cache_note()
        if not self._told_compiling:
            self._told_compiling = True
            if CACHING:  # else the note said that they compile on every run
                self.events.notice("compiling kernels (first run only; later runs load them from the cache)")

    def open_progress(self, desc, unit="test"):
        """Like :meth:`progress`, for work whose total only the first ``update(done, total)`` tells."""
        state = {}

        def update(done, total):
            if "bar" not in state:
                state["bar"], state["close"] = self.progress(total, desc, unit)
            state["bar"](done)

        return update, lambda: state.get("close", lambda: None)()

    def progress(self, total, desc, unit="pt"):
        """``(update(done, total=None), close())`` for ``total`` units of work (a front end shows a bar only
        for work that lasts: :data:`~gcdeform.constants.PROGRESS_DELAY`)."""
        update = self.events.progress(total, desc, unit)
        return (lambda done, _total=None: update(done)), (lambda: self.events.done(desc))


# ----------------------------------------------------------------------------- outputs


def _outputs_together(fn):
    """Run a pipeline call as one commit step: its outputs are renamed into place together when it
    returns, or none is (:func:`gcdeform.io.atomic.output_batch`; ``force=False`` creates names only)."""

    scoped = _notice_scoped(fn)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        from .io.atomic import output_batch

        with output_batch(replace=kwargs.get("force", True)):
            return scoped(*args, **kwargs)

    return call


def _notice_scoped(fn):
    """A pipeline call that says nothing more once it has returned (see ``_Run._compiling``)."""

    @functools.wraps(fn)
    def call(*args, **kwargs):
        from .kernels.notice import disarm

        try:
            return fn(*args, **kwargs)
        finally:
            disarm()

    return call


def _check_folder(path, folder):
    """Refuse an output whose folder is missing or where this process cannot create a file (tried, so that
    a read-only file system or a folder of another user is found before any work, not after it)."""
    import tempfile

    shown = os.path.dirname(os.fspath(path).rstrip("/")) or "."
    if not os.path.isdir(folder):
        raise MeshIOError(f"{path}: output folder {shown} does not exist", reason="no_folder")
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as e:
        raise MeshIOError(f"{path}: output folder {shown} is not writable ({e.strerror or e})",
                          reason="not_writable") from None


def _early_folder_check(output):
    """The folder of an output name or pattern, tried first thing when it holds no placeholder (the names of
    a pattern come from the poses, read later): a job never works for nothing into a folder it cannot write."""
    if output is None or "://" in os.fspath(output):
        return
    out = os.path.abspath(os.fspath(output).rstrip("/"))
    folder = os.path.dirname(out)
    special = os.path.exists(out) and not os.path.isfile(out) and not os.path.isdir(out)
    if "{" not in folder and not special:
        _check_folder(output, folder)


def _check_output(path, inputs, force):
    """Refuse an output that would overwrite an input, lands in a missing or unwritable folder or
    (force=False) exists."""
    out = os.path.abspath(path)
    for p in inputs:
        if os.path.exists(p) and os.path.exists(out) and os.path.samefile(p, out):
            raise MeshIOError(f"{path}: output would overwrite the input {p}", reason="clobbers_input")
    if os.path.exists(out) and not os.path.isfile(out) and not os.path.isdir(out):
        return  # a device or a pipe (/dev/null, /dev/stdout): written directly, its folder never touched
    _check_folder(path, os.path.dirname(out))
    if os.path.isdir(out):
        raise MeshIOError(f"{path}: is a directory")
    if not force and os.path.exists(out):
        raise MeshIOError(f"{path}: exists, and replacing outputs was not allowed", reason="exists")


def _check_outputs(paths, inputs, force):
    """:func:`_check_output` for each path, and no two outputs the same file."""
    real = [os.path.realpath(p) for p in paths]
    for p, r in zip(paths, real, strict=True):
        if real.count(r) > 1:
            raise OptionError(f"{p}: named for two different outputs")
        _check_output(p, inputs, force)


def _require_extension(path, ext, what):
    if path and not str(path).lower().endswith(ext):
        raise OptionError(f"{path}: {what} is written as {ext}; name it *{ext}")


def output_names(pattern, stems, many):
    """Output paths from a pattern with ``{stem}`` and/or ``{index}``; several outputs need one.

    >>> output_names("out/{stem}_{index:02d}.ply", ["a", "b"], True)
    ['out/a_00.ply', 'out/b_01.ply']
    """
    pattern = os.fspath(pattern)
    if "{" not in pattern:
        if many:
            raise OptionError(f"{pattern}: several cages need an output pattern with {{stem}} or {{index}}, "
                              "e.g. 'out/{stem}.ply' or 'frames/f{index:04d}.ply'")
        return [pattern]
    try:
        names = [pattern.format(stem=s, index=i) for i, s in enumerate(stems)]
    except (KeyError, IndexError, ValueError) as e:
        raise OptionError(f"{pattern}: bad output pattern ({e}); use {{stem}} and/or {{index}}") from None
    if len(set(names)) != len(names):
        raise OptionError(f"{pattern}: gives the same file name to several cages; add {{index}}")
    return names


def _stores_normals(path):
    """Recompute vertex normals for the formats that store them (OBJ, PLY, glTF)."""
    return os.path.splitext(path)[1].lower() in (".obj", ".ply", ".glb", ".gltf")


# ----------------------------------------------------------------------------- inputs


@dataclass
class _Rest:
    """The rest cage as bind, apply and report use it.

    vertices : (V,d) the cage's vertices
    faces    : (T,3) triangles (over the vertices and, for a ``split4`` cage, the
               polygons' centres V, V+1, ...) or (E,2) edges in 2D
    flipped  : the faces were flipped (an inside-out cage, ``fix_orientation``); a bilinear cage's split
               is then that of the file's polygons reversed (a patch turns with the order of its corners)
    split    : how polygons became the triangles (:class:`gcdeform.polygons.CageSplit`), or None
    """

    vertices: np.ndarray
    faces: np.ndarray
    flipped: bool = False
    split: object = None

    @property
    def centres(self):
        return None if self.split is None else self.split.centres

    def points(self, vertices=None):
        """The rest cage's (or a pose's, (..., V, d)) vertices, then the centres of a split cage."""
        v = self.vertices if vertices is None else vertices
        return v if self.centres is None else self.centres.points(v)

    @property
    def bilinear(self):
        return self.split is not None and self.split.quads is not None and len(self.split.quads) > 0

    def file_faces(self, message):
        """A message about the triangles of :meth:`surface` (``face N``), with the cage file's faces instead
        for a bilinear cage (its triangles there are not those bind numbers)."""
        if not self.bilinear:
            return message
        import re

        owner = self.split.centre_split.face_polygon
        return re.sub(r"\bface (\d+)", lambda m: f"face {int(owner[int(m.group(1))])} of the file", message)

    def surface(self, vertices=None):
        """(points, triangles) that the checks see: the cage as split, or for bilinear quads their split
        around the centres (the same topology; each quad's patch passes through its corners and centre)."""
        if not self.bilinear:
            return self.points(vertices), self.faces
        s = self.split.centre_split
        v = self.vertices if vertices is None else vertices
        faces = s.faces[:, ::-1] if self.flipped and not self.bilinear else s.faces  # bilinear: turned already
        return (v if s.centres is None else s.centres.points(v)), faces

    @classmethod
    def of_bind(cls, b):
        return cls(b.cage_vertices, b.cage_faces, bool(b.extra.get("cage_flipped", False)), b.split)


def _load_cage(path, run, quads=None):
    """A cage file -> :class:`_Rest` (not yet checked); 2-D for polygon cages. ``quads``: how faces of
    more than three corners are split (:data:`gcdeform.polygons.SPLITS`; default
    :func:`gcdeform.polygons.default_split`: ``bilinear`` for triangles and quads)."""
    from .io import is_polygon_cage_file, read_cage, read_polygon_cage

    if is_polygon_cage_file(path):
        return _Rest(*read_polygon_cage(path))
    try:
        vertices, faces, info = read_cage(path, split=quads or "auto")
    except (CageError, OptionError) as e:  # a face the split cannot take: the file is the input at fault
        raise type(e)(f"{path}: {e}", reason=e.reason) from None
    run.warn(info.warnings)  # each names the file already
    return _Rest(vertices, faces, split=info.split)


def _check_exit_faces(exit_faces, rest):
    """Refuse exit faces that name no face of ``rest`` as bind numbers them (its triangles; a bilinear cage's
    quads named are refused as such): the Binder's own checks, run before the cage checks' kernels."""
    if exit_faces is None:
        return
    from .coordinates import _bilinear_exit_faces, _exit_candidates

    if rest.bilinear:
        _bilinear_exit_faces(exit_faces, len(rest.faces), len(rest.split.quads))
    _exit_candidates(exit_faces, len(rest.faces))


def _checked_cage(path, run, fix_orientation, quads=None, exit_faces=None):
    """Read a cage, refuse what Green Coordinates can't use, warn about the rest: a :class:`_Rest`.
    ``exit_faces`` are checked against it first, before any check that compiles a kernel."""
    rest = _load_cage(path, run, quads)
    _check_exit_faces(exit_faces, rest)
    dim = rest.vertices.shape[1]
    run.kernels(*_check_kernels(dim))
    findings = _run_checks(rest, run)
    if fix_orientation and any(x.code == "inverted" for x in findings):
        if rest.bilinear:  # the patches turn with their corners' order: split the reversed polygons
            from .polygons import split_cage

            rest.split = split_cage([p[::-1] for p in rest.split.polygons], len(rest.vertices), rest.split.rule)
            rest.faces, rest.flipped = rest.split.faces, True
        else:
            rest.faces, rest.flipped = rest.faces[:, ::-1].copy(), True
        run.warn(f"{path}: cage was inside out; its {'edges' if dim == 2 else 'faces'} were flipped")
        findings = [x for x in findings if x.code != "inverted"]
    for x in findings:
        if x.level == "error":
            err = CageError(f"{path}: {x.message}", reason=x.code)
            err.path = path
            raise err
        if x.level == "warning":
            run.warn(f"{path}: {x.message}")
    return rest


def _plain(points, faces, scheduler=None):
    """Whether a job's Green Coordinates are computed by :mod:`gcdeform.plain` (numpy, nothing compiled): at
    most :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face pairs, and not on a cluster."""
    from .constants import PLAIN_MAX_PAIRS
    from .distributed import scheduler_address
    from .plain import small

    return small(points * len(faces), PLAIN_MAX_PAIRS) and scheduler_address(scheduler) is None


def _default_quads(quads, kind, exit_faces):
    """The split a bind uses: ``quads`` if given; else ``split4`` for mean value coordinates (no bilinear
    form) and with exit faces (which continue through flat faces; their numbers are split4's, as ``info
    --faces`` lists them); else None, the cage's :func:`gcdeform.polygons.default_split` (bilinear quads)."""
    if quads is not None:
        return quads
    return "split4" if kind != "green" or exit_faces is not None else None


def _warn_split_exit_faces(cage, rest, exit_faces, run):
    """Exit faces named by number on a split4 cage: say which numbering they are in (it changed with split4)."""
    if rest.centres is not None and exit_faces is not None and not isinstance(exit_faces, str):
        run.warn(f"{cage}: --exit-faces numbers index the {len(rest.faces)} triangles of the split4 split (gcdeform "
                 f"info {cage} --faces lists them; --quads fan numbers the faces as before split4 was the default)")


def _run_checks(rest, run):
    """The cage checks of :mod:`gcdeform.analysis.check` on a :class:`_Rest` (as split), with progress over
    the self-intersection test."""
    from .analysis.check import check_cage, check_polygon_cage

    if rest.vertices.shape[1] == 2:
        return check_polygon_cage(rest.vertices, rest.faces)
    update, close = run.open_progress("self-intersections")
    points, faces = rest.surface()
    try:
        findings = check_cage(points, faces, progress=update,
                              cage_vertices=len(rest.vertices) if len(points) > len(rest.vertices) else None)
    finally:
        close()
    for x in findings:
        x.message = rest.file_faces(x.message)
    if rest.bilinear:
        from .analysis.check import Finding
        from .kernels.bilinear import folded_quads

        bad = folded_quads(rest.vertices, rest.split.quads)
        if len(bad):
            q = rest.split.quad_polygon[bad]
            findings.append(Finding("error", "folded_quad",
                                    f"{len(bad)} quad(s) fold over as bilinear patches (corner normals against "
                                    f"their mean), e.g. face {int(q[0])}: make them flatter or use --quads split4",
                                    len(bad)))
    return findings


def _read_mesh(path, merge, run):
    from .io import read_mesh

    m = read_mesh(path, merge=merge)
    run.warn(m.warnings)
    return m


def _planar(points, dim, path):
    """The first ``dim`` coordinates of mesh vertices; a 3D mesh bound to a 2D cage must be planar."""
    if dim == 3:
        if points.shape[1] != 3:
            raise MeshIOError(f"{path}: a 3D cage needs 3D mesh vertices, got {points.shape[1]} columns")
        return points
    if points.shape[1] == 3:
        spread = float(np.ptp(points[:, 2])) if len(points) else 0.0
        if spread > PLANAR_TOL * float(np.abs(points).max()):
            raise MeshIOError(f"{path}: a 2D cage needs a planar mesh (constant z), but z varies by {spread:.3g}")
    return np.ascontiguousarray(points[:, :2])


def _mesh_points(points, cage_vertices, path):
    """The mesh's vertices as a cage of ``cage_vertices`` binds them (:func:`_planar`), each within
    :data:`gcdeform.cage.FAR` cage sizes of the cage: farther, the kernels' unit-frame arithmetic
    would overflow (the library's own check does not know the file)."""
    from .cage import FAR, unit_frame

    pts = _planar(points, cage_vertices.shape[1], path)
    center, scale = unit_frame(cage_vertices)
    with np.errstate(over="ignore", invalid="ignore"):
        far = ~(np.abs((pts - center) / scale) <= FAR).all(axis=1)
    if far.any():
        more = f" (and {int(far.sum()) - 1} more)" if far.sum() > 1 else ""
        raise MeshIOError(f"{path}: vertex {int(np.flatnonzero(far)[0])}{more} lies more than {FAR:.0e} cage sizes "
                          "from the cage: too far to bind in float64")
    return pts


def _with_z(positions, rest):
    """Deformed (..., N, 2) positions of a planar mesh get its constant z back."""
    if positions.shape[-1] == rest.shape[1]:
        return positions
    z = np.broadcast_to(rest[:, 2:3], positions.shape[:-1] + (1,))
    return np.concatenate([positions, z], axis=-1)


def _read_poses(paths, rest):
    """Deformed cages from files -> ((K,V,d) stack, [stem per pose], [label per pose]).

    Each file's faces are matched against the rest cage (a :class:`_Rest`;
    :mod:`gcdeform.poses`): its triangles, or for a ``split4`` cage its polygons.
    A label is the file as given, with ``[k]`` appended for the poses of a
    (K,V,d) ``.npy`` stack.
    """
    from .io import is_polygon_cage_file, read_cage, read_cage_stack, read_polygon_cage
    from .poses import collapsed_cells, match_pose_faces, match_pose_polygons

    cage_vertices, cage_faces, flipped = rest.vertices, rest.faces, rest.flipped

    stacks, stems, labels = [], [], []
    for p in paths:
        p = os.fspath(p)
        faces = None
        if p.lower().endswith(".npy"):
            stack, _ = read_cage_stack(p)
        elif is_polygon_cage_file(p):
            v, faces = read_polygon_cage(p)
            stack = v[None]
        else:
            v, tri, info = read_cage(p)
            stack, faces = v[None], (info.polygons if info.polygons is not None else tri)
        if stack.shape[1:] != cage_vertices.shape:
            raise PoseError(f"{p}: cage has {stack.shape[1]} vertices of dimension {stack.shape[2]}, the rest cage "
                            f"{cage_vertices.shape[0]} of dimension {cage_vertices.shape[1]}")
        if faces is not None:
            try:
                if rest.split is not None and rest.split.rule != "fan":  # the file's polygons
                    if flipped and rest.bilinear:  # the split's are the file's reversed: reverse the pose's alike
                        faces = [np.asarray(q)[::-1] for q in faces]
                    match_pose_polygons(rest.split.polygons, faces)
                else:
                    if flipped:  # the rest cage was flipped at bind time: flip the pose alike
                        faces = [np.asarray(q)[::-1] for q in faces]
                    match_pose_faces(cage_faces, faces)
            except PoseError as e:
                raise PoseError(f"{p}: cage topology differs from the rest cage: {e}") from None
        bad = collapsed_cells(*rest.surface(stack)) if rest.bilinear else collapsed_cells(rest.points(stack),
                                                                                            cage_faces)
        if len(bad):
            k, j = bad[0]
            what = "face" if cage_faces.shape[1] == 3 else "edge"
            where = f" (cage {k} of the stack)" if len(stack) > 1 else ""
            raise PoseError(rest.file_faces(f"{p}: deformed cage has {len(bad)} collapsed {what}(s), e.g. {what} {j}"
                                            f"{where}; a {what} needs a normal"))
        if rest.bilinear:
            from .kernels.bilinear import folded_quads

            for k, pose in enumerate(stack):
                folds = folded_quads(pose, rest.split.quads)
                if len(folds):
                    raise PoseError(f"{p}: deformed cage folds {len(folds)} bilinear quad(s) over (a corner normal "
                                    f"against their mean), e.g. face {int(rest.split.quad_polygon[folds[0]])} of the "
                                    f"file" + (f" (cage {k} of the stack)" if len(stack) > 1 else ""))
        stacks.append(stack)
        stem = os.path.splitext(os.path.basename(p))[0]
        stems += [stem] * len(stack)
        labels += [p] if len(stack) == 1 else [f"{p}[{k}]" for k in range(len(stack))]
    return np.concatenate(stacks), stems, labels


def _parse_kinds(kinds):
    from .coordinates import KINDS

    chosen = [k.strip() for k in (kinds.split(",") if isinstance(kinds, str) else kinds) if k.strip()]
    bad = [k for k in chosen if k not in KINDS]
    if bad or not chosen:
        raise OptionError(f"unknown coordinate kind(s) {', '.join(bad) or '(none)'}; choose from {', '.join(KINDS)}",
                          reason="kinds")
    return chosen


def _kernel_module(kind, dim, gradients=False):
    """The kernel (``module.function``) that computes ``kind`` coordinates, or their gradients, for a ``dim``-D cage."""
    if kind == "mvc":
        return "mvc._gradient_kernel" if gradients else "mvc._kernel"
    return "green2d._kernel" if dim == 2 else ("gradients3d._gradient_kernel" if gradients else "green3d._kernel")


def _check_kernels(dim):
    """The kernels the cage checks run: winding numbers, and the self-intersection test in 3D."""
    return ("green2d._kernel",) if dim == 2 else ("green3d._kernel", "intersect")


def _cage_dim(path):
    """2 for a polygon (2D) cage file, else 3, from the file's kind alone."""
    from .io import is_polygon_cage_file

    return 2 if is_polygon_cage_file(path) else 3


def _kinds_for_dim(kinds, dim):
    """Refuse, before any work, a kind that the cage's dimension does not have."""
    if dim == 2 and "mvc" in kinds:
        raise OptionError("mean value coordinates are implemented for 3D cages only; a 2D cage takes "
                          "Green Coordinates only", reason="mvc_2d")


# ----------------------------------------------------------------------------- bind


@dataclass
class BindResult:
    """What :func:`bind_file` wrote."""

    output: str
    kind: str
    dim: int
    points: int
    cage_vertices: int
    cage_faces: int
    exterior: int
    on_surface: int
    cage_flipped: bool
    dtype: str
    split: str = "none"  # how faces of more than 3 corners were taken: split4, fan, bilinear, or none
    cage_polygons: int = 0  # the cage file's faces
    quads: int = 0  # of them, bilinear quads
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return dict(schema="gcdeform.bind/1", **{k: v for k, v in self.__dict__.items()})


def _bind_name(path):
    """A bind file is an .npz, or a Zarr store (a folder or fsspec URL ending in .zarr)."""
    from .io.bindfile import is_store

    if not (is_store(path) or str(path).lower().endswith(".npz")):
        raise OptionError(f"{path}: a bind file is written as .npz, or as a Zarr store named *.zarr")


def _check_bind_output(path, inputs, force):
    """:func:`_check_output` for an .npz; for a local .zarr store its folder, and what it would replace."""
    from .io.bindfile import is_store

    if not is_store(path):
        return _check_output(path, inputs, force)
    if "://" in path:
        return None  # a URL: the store writer says what is wrong with it
    out = os.path.abspath(path.rstrip("/"))
    _check_folder(path, os.path.dirname(out))
    if os.path.lexists(out):
        if not force:
            raise MeshIOError(f"{path}: exists, and replacing outputs was not allowed", reason="exists")
        if not os.path.isfile(os.path.join(out, "zarr.json")):
            raise MeshIOError(f"{path}: exists and is not a Zarr store; it is not replaced", reason="not_a_store")
    return None


@_outputs_together
def bind_file(mesh, cage, output, *, coords="green", exit_faces=None, float32=False, fix_orientation=False,
              merge=False, quads=None, force=True, memory=None, scheduler=None, events=None):
    """Bind every vertex of the mesh file ``mesh`` to the cage file ``cage``; write the bind file ``output``.

    output          : ``NAME.npz``, or ``NAME.zarr`` (a folder, or an fsspec URL such as
                      ``s3://bucket/NAME.zarr``): a Zarr v3 store chunked by rows
    coords          : ``"green"`` (Green Coordinates) or ``"mvc"`` (mean value coordinates, 3D)
    exit_faces      : None, a list of cage face indices (edges in 2D), or ``"auto"``:
                      the faces that points outside the cage leave through (for a cage
                      with polygons, triangles of the split, as ``info_file(..., faces=True)`` lists them)
    float32         : store the coordinates as float32 (computed in float64)
    fix_orientation : flip an inside-out cage instead of refusing it
    merge           : keep the file's positions where UV seams would split them
    quads           : how cage faces of more than three corners become triangles:
                      ``"split4"`` (default; around each face's centre, no corner preferred)
                      or ``"fan"`` (from each face's first corner); see :mod:`gcdeform.polygons`
    force           : replace an existing output (else refuse)
    memory          : the memory budget (bytes or e.g. ``"2GB"``; default ``GCDEFORM_MEMORY`` or 1 GB)
    scheduler       : run the chunks on a Dask cluster (:mod:`gcdeform.distributed`): an address,
                      ``"local:N"``, or a ``distributed.Client``; default ``DASK_SCHEDULER_ADDRESS``.
                      Writes a ``.zarr`` store only (its chunks are written by the workers)

    The coordinates are computed and written a chunk of points at a time: the
    file never has to fit in memory. Returns a :class:`BindResult`. Raises
    :class:`~gcdeform.errors.CageError` for an unusable cage,
    :class:`~gcdeform.errors.PointsOutsideCageError` for points outside
    without exit faces, :class:`~gcdeform.errors.MeshIOError` for unreadable
    files; a failed bind leaves no output.
    """
    from .budget import coordinate_rows, memory_budget
    from .coordinates import Binder
    from .distributed import bind_to_store, scheduler_address
    from .io import bindfile
    from .streaming import Locations, WriteBehind, bind_chunks

    run = _Run(events)
    kind = _parse_kinds([coords])[0]
    mesh, cage, output = os.fspath(mesh), os.fspath(cage), os.fspath(output)
    budget = memory_budget(memory)
    _bind_name(output)
    address = scheduler_address(scheduler)
    if address is not None and not bindfile.is_store(output):
        raise OptionError(f"{output}: a bind on a Dask cluster writes a Zarr store (NAME.zarr, a shared path or URL "
                          "every worker reaches); an .npz is written by one process", reason="scheduler_npz")
    _check_bind_output(output, [mesh, cage], force)
    _kinds_for_dim([kind], _cage_dim(cage))
    m = _read_mesh(mesh, merge, run)
    rest = _checked_cage(cage, run, fix_orientation, _default_quads(quads, kind, exit_faces),
                         exit_faces if kind == "green" else None)
    cv, cf, flipped = rest.vertices, rest.faces, rest.flipped
    _warn_split_exit_faces(cage, rest, exit_faces, run)
    pts = _mesh_points(m.vertices, cv, mesh)
    run.kernels(_kernel_module(kind, cv.shape[1]), scheduler=scheduler)
    binder = Binder(kind, cv, cf, exit_faces=exit_faces, dtype=np.float32 if float32 else np.float64,
                    split=rest.split, plain=_plain(len(pts), cf, scheduler))
    where = Locations(len(pts))
    update, close = run.progress(len(pts), "bind")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = _cluster(ctx, scheduler, budget)
            sets = 1 if client is not None else 2  # here: one chunk is written while the next is computed
            rows = coordinate_rows(task_budget, binder.columns, binder.dtype.itemsize, sets=sets)
            if client is None:  # the chunks' buffers, here (workers have their own)
                rows = binder.reserve(rows, len(pts), sets=sets)
            w = ctx.enter_context(bindfile.BindWriter(output, len(pts), binder.columns, binder.dtype, rows,
                                                      force=force))
            if client is not None:
                bind_to_store(client, binder, pts, w.target, rows, where, progress=update)
            else:
                failing = False  # points outside, no exit faces: the rest is computed to name them all, not written
                with WriteBehind() as behind:
                    for s, e, phi, psi in bind_chunks(binder, pts, rows, where, progress=update):
                        failing = failing or (binder.exit_faces is None and bool(where["exterior"][s:e].any()))
                        if not failing:
                            behind(w.write_rows, s, phi, psi)
            w.finish(bindfile.from_mesh(None, None, where.arrays, m, cv, cf, kind=kind, cage_flipped=flipped,
                                        mesh_source=mesh, cage_source=cage, cage_split=rest.split))
    except PointsOutsideCageError as e:
        raise e.about(mesh) from None
    finally:
        close()
    return BindResult(output=output, kind=kind, dim=int(cv.shape[1]), points=int(len(pts)),
                      cage_vertices=int(len(cv)), cage_faces=int(len(cf)), exterior=int(where["exterior"].sum()),
                      on_surface=int(where["on_surface"].sum()), cage_flipped=bool(flipped),
                      dtype=str(binder.dtype), split=rest.split.rule if rest.split is not None else "none",
                      cage_polygons=len(rest.split.polygons) if rest.split is not None else int(len(cf)),
                      quads=int(len(rest.split.quads)) if rest.bilinear else 0,
                      warnings=run.warnings)


# ----------------------------------------------------------------------------- apply


@dataclass
class ApplyResult:
    """What :func:`apply_files` wrote: one output per pose, in order."""

    outputs: list
    poses: list
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return dict(schema="gcdeform.apply/1", outputs=self.outputs, poses=self.poses)


def _output_faces(b):
    """The faces to write for a bind: its polygons when the mesh had any, else its triangles (None: a point set)."""
    sizes = b.extra.get("mesh_polygon_sizes")
    if sizes is not None:
        return np.split(b.extra["mesh_polygon_corners"], np.cumsum(sizes)[:-1])
    return b.mesh_faces if len(b.mesh_faces) else None


def _pose_plan(cages, output, rest, frames, inputs, force):
    """The poses of apply/deform: (K,V,d) stack, labels and output names (checked) from the cage files
    (matched against ``rest``, a :class:`_Rest`)."""
    from .poses import interpolate_frames

    cages = [os.fspath(c) for c in cages]
    if not cages:
        raise OptionError("no deformed cages given")
    output = os.fspath(output)
    stack, stems, labels = _read_poses(cages, rest)
    if frames is not None:
        if int(frames) < 2:
            raise OptionError(f"frames must be at least 2, got {frames}")
        if len(stack) < 2:
            raise OptionError("frames need at least two cages to interpolate between")
        if "{stem}" in output and "{index" not in output:
            raise OptionError(f"{output}: frames need {{index}} in the output pattern")
        stack = interpolate_frames(stack, int(frames))
        stems = [f"frame{i}" for i in range(len(stack))]
        labels = [f"frame {i}" for i in range(len(stack))]
    if is_animation(output, len(stack), frames):
        names = [output]  # one .glb: every frame a morph target (see apply_files)
    else:
        names = output_names(output, stems, len(stack) > 1 or frames is not None)
    _check_outputs(names, [*inputs, *cages], force)
    _writable_formats(names)  # before any work: a deform would otherwise fail after its first pose group
    return stack, labels, names


def _check_fps(fps):
    if not (np.isfinite(fps) and fps > 0):
        raise OptionError(f"fps must be a positive number, got {fps}")
    return float(fps)


def is_animation(output, poses, frames):
    """Several poses (or --frames) into one .glb name without a pattern: a single animated file."""
    output = os.fspath(output)
    return output.lower().endswith(".glb") and "{" not in output and (poses > 1 or frames is not None)


def _frame_normals(run, b, frames, stack, normals, rows):
    """World normals (K,N,3) of every frame: the bind's per-vertex normals moved by the map (``"jacobian"``),
    else recomputed from each frame's positions; None for a point set without normals."""
    from .io._common import vertex_normals

    if normals == "keep" and "mesh_normals" in b.extra:
        return np.broadcast_to(b.extra["mesh_normals"], frames.shape)
    if normals == "jacobian" and "mesh_normals" in b.extra:
        moved, _, at = _moved_normals(b, stack, rows, run)
        for k in range(len(frames)):
            _fill_undefined_normals(run, b, moved[k], at, frames[k])
        return moved
    if not len(b.mesh_faces):
        return None
    return np.stack([vertex_normals(f, b.mesh_faces) for f in frames])


def _write_animation(run, name, b, frames, fps, stack=None, normals="auto", rows=65536):
    """All poses (K,N,d) in one .glb: the rest mesh (the bound scene, or the mesh as one) with a morph
    target per frame (positions and normals) and a weights animation at ``fps``
    (:func:`gcdeform.io.gltf.write_animation`)."""
    from .io import write_mesh
    from .io.atomic import output_batch, scratch_folder
    from .io.gltf import write_animation

    if "mesh_gltf" in b.extra:
        glb = b.extra["mesh_gltf"].tobytes()
    else:
        if "mesh_corner_vt" in b.extra and "mesh_uv" not in b.extra:
            run.warn(f"{name}: glTF stores one UV per vertex; the per-corner UVs (UV seams) are dropped")
        with scratch_folder(name) as scratch:  # the rest mesh as a .glb, to read back
            tmp = os.path.join(scratch, "rest.glb")
            with output_batch(own=True):
                notes = write_mesh(tmp, _with_z(b.mesh_vertices[None], b.mesh_vertices)[0], faces=_output_faces(b),
                                   uv=b.extra.get("mesh_uv"), colors=b.extra.get("mesh_colors"), normals=True)
            run.warn([n.replace(tmp, name) for n in notes])
            with open(tmp, "rb") as fh:
                glb = fh.read()
    frames = np.asarray(_with_z(frames, b.mesh_vertices))
    frame_normals = None if normals == "drop" else _frame_normals(run, b, frames, stack, normals, rows)
    run.warn(write_animation(name, glb, frames, fps, normals=frame_normals))


def _writable_formats(names):
    from .io import WRITE_FORMATS

    for name in names:
        ext = os.path.splitext(name)[1].lower()
        if ext not in WRITE_FORMATS:
            raise MeshIOError(f"{name}: cannot write '{ext or '(no extension)'}' files; use one of "
                              f"{' '.join(WRITE_FORMATS)}")


def _pose_groups(budget, k, n, d, normals=0):
    """(start, stop) of the pose groups: each group's positions ((n, d) float64 per pose, twice) and
    ``normals`` moved normals ((3,) float64 per pose, twice) in half the budget."""
    from .budget import pose_group, ranges

    return ranges(k, pose_group(budget, 2 * (n * d + 3 * normals) * 8))


def _normal_count(b, normals):
    """How many normals a pose moves (at most one per corner or vertex), for the pose groups' sizes."""
    if normals != "jacobian":
        return 0
    return len(b.extra["mesh_corner_vn"]) if "mesh_corner_vn" in b.extra else len(b.mesh_vertices)


def _jacobian_rows(budget, poses):
    """Points per chunk of the normals' Jacobians: (K, c, 3, 3) float64 and the kernels' scratch."""
    from .budget import chunk_rows

    return chunk_rows(budget, 4 * 9 * 8 * poses)


NORMALS = ("jacobian", "recompute", "keep", "drop")


def _has_normals(b):
    return "mesh_corner_vn" in b.extra or "mesh_normals" in b.extra


def _normals_mode(normals, b):
    """The normals option checked against what the bind holds: None means the default (see :func:`apply_files`)."""
    if normals is None:
        return "jacobian" if _has_normals(b) else "auto"
    if normals not in NORMALS:
        raise OptionError(f"unknown normals mode {normals!r}; choose from {', '.join(NORMALS)}")
    if normals in ("jacobian", "keep") and not _has_normals(b):
        raise OptionError(f"normals {normals!r}: the bound mesh has no normals to "
                          f"{'move' if normals == 'jacobian' else normals}; use recompute or drop", reason="normals")
    return normals


def _corners(b, vn=None):
    """The bind's per-corner data as a :class:`gcdeform.io.Corners` (normals ``vn`` with their corner
    indices if given as ``(vn, corner_vn)``), or None."""
    from .io import Corners

    e = b.extra
    c = Corners()
    if "mesh_corner_vt" in e:
        c.vt_text, c.corner_vt = e["mesh_vt_text"].tobytes().decode("utf-8"), e["mesh_corner_vt"]
    if vn is not None:
        c.vn, c.corner_vn = vn
    return c or None


def _bind_jacobians(b, at, poses):
    """DF at the bound points ``at`` (a slice or indices) for ``poses`` ((V,d) or (K,V,d)), with each point's
    exit face and on-cage flag from the bind (:func:`gcdeform.coordinates.jacobians_kind`)."""
    from .coordinates import jacobians_kind

    e = b.extra
    pts = b.mesh_vertices[at, :b.dim]
    # the whole bind's choice of path, not this chunk's (gcdeform.plain)
    plain = _plain(len(b.mesh_vertices), b.cage_faces)
    return jacobians_kind(b.kind, np.ascontiguousarray(pts), b.cage_vertices, b.cage_faces, poses,
                          exit_face=e["exit_face"][at] if "exit_face" in e else None,
                          on_surface=e["on_surface"][at] if "on_surface" in e else None, split=b.split,
                          plain=plain)


def _moved_normals(b, stack, rows, run):
    """Per pose, the bind's normals moved by the deformation: ``((K,P,3) normals, (C,) corner indices)``.

    A normal n at mesh vertex x becomes ``cof(J) n`` normalised, J = DF(x)
    (:mod:`gcdeform.normals`). An OBJ ``vn`` shared by corners at several
    positions becomes one normal per (position, vn) pair, since J differs
    between them; corners that shared one at the same position still do.
    Also returns each pair's vertex. Where J is undefined (points on the
    cage) the normals are NaN (:func:`_fill_undefined_normals`).
    """
    from .budget import ranges
    from .normals import transform_normals

    e = b.extra
    if "mesh_normals" in e:  # one per vertex
        at, vn, corner_pair = np.arange(len(b.mesh_vertices)), e["mesh_normals"], None
    else:
        corner_v = e["mesh_polygon_corners"] if "mesh_polygon_sizes" in e else b.mesh_faces.reshape(-1)
        cvn = e["mesh_corner_vn"]
        if len(e["mesh_vn"]) == len(b.mesh_vertices) and np.array_equal(cvn, corner_v):  # v//v: one per vertex
            at, vn, corner_pair = np.arange(len(b.mesh_vertices)), e["mesh_vn"], cvn
        else:
            pairs, corner_pair = np.unique(np.column_stack((corner_v, cvn)), axis=0, return_inverse=True)
            at, vn, corner_pair = pairs[:, 0], e["mesh_vn"][pairs[:, 1]], corner_pair.reshape(-1)
    out = np.empty((len(stack), len(at), 3))
    for s, t in ranges(len(at), rows):  # pairs are sorted by vertex: a chunk is a run of vertices
        v, pair_of = np.unique(at[s:t], return_inverse=True)  # each vertex's J once, for all its pairs
        out[:, s:t] = transform_normals(_bind_jacobians(b, v, stack)[:, pair_of.reshape(-1)], vn[s:t])
    out[:, ~np.any(vn != 0, axis=1)] = 0.0  # no normal given (3DGS files write zeros): none written
    return out, corner_pair, at


#: the vertex properties of a 3D Gaussian splat PLY (besides x y z, opacity and colour, which stay)
SPLAT_SCALES, SPLAT_ROTATION = ("scale_0", "scale_1", "scale_2"), ("rot_0", "rot_1", "rot_2", "rot_3")


def _splat_rest(names):
    """The f_rest_* property names of a splat record, in order, or None when it is not a 3DGS splat."""
    if not set(SPLAT_SCALES + SPLAT_ROTATION) <= set(names):
        return None
    rest = sorted((n for n in names if n.startswith("f_rest_") and n[7:].isdigit()), key=lambda n: int(n[7:]))
    return rest if [int(n[7:]) for n in rest] == list(range(len(rest))) else None


def _moved_splats(run, b, record, pose, rows):
    """A splat PLY's vertex record with each Gaussian mapped by the pose (:mod:`gcdeform.splats`):
    covariance ``J S J^T`` refactored into log scales and a rotation, the view-dependent SH rotated
    by J's polar rotation; centres are set by the caller, opacity and DC colour stay.
    Points where J is undefined (on the cage) keep their Gaussian, noted."""
    from .budget import ranges
    from .splats import deform_gaussians, polar_rotation, rotate_sh, sh_degree

    out = record.copy()
    rest = _splat_rest(record.dtype.names)
    if rest and (len(rest) % 3 or (len(rest) // 3 + 1) != (sh_degree(len(rest) // 3) + 1) ** 2):
        run.warn(f"{b.path or b.mesh_source}: {len(rest)} f_rest values are not an SH degree 1-3 in three "
                 "channels; the view-dependent colour is not rotated")
        rest = []
    kept = 0
    for s, t in ranges(len(record), rows):
        jac = _bind_jacobians(b, slice(s, t), pose)
        ok = np.isfinite(jac).all(axis=(1, 2))
        kept += int(np.count_nonzero(~ok))
        rows_ok = np.arange(s, t)[ok]
        jac = jac[ok]
        scales = np.column_stack([record[n][rows_ok] for n in SPLAT_SCALES]).astype(np.float64)
        quats = np.column_stack([record[n][rows_ok] for n in SPLAT_ROTATION]).astype(np.float64)
        scales, quats = deform_gaussians(jac, scales, quats)
        for j, n in enumerate(SPLAT_SCALES):
            out[n][rows_ok] = scales[:, j]
        for j, n in enumerate(SPLAT_ROTATION):
            out[n][rows_ok] = quats[:, j]
        if rest:
            coeffs = rotate_sh(np.column_stack([record[n][rows_ok] for n in rest]), polar_rotation(jac))
            for j, n in enumerate(rest):
                out[n][rows_ok] = coeffs[:, j]
    if kept:
        run.warn(f"{b.path or b.mesh_source}: {kept} splats lie on the cage, where the map's Jacobian is "
                 "undefined; their shapes and colours are kept as they were")
    return out


def _fill_undefined_normals(run, b, normals, at, pos):
    """Normals left NaN by :func:`_moved_normals` (J undefined: points on the cage) from the deformed mesh."""
    from .io._common import vertex_normals

    bad = ~np.isfinite(normals).all(axis=1)
    if bad.any():
        normals[bad] = vertex_normals(pos, b.mesh_faces)[at[bad]]
        run.warn(f"{b.path or b.mesh_source}: {int(np.unique(at[bad]).size)} vertices lie on the cage, where the "
                 "map's Jacobian is undefined; their normals are recomputed from the deformed mesh")
    return normals


def _write_poses(run, names, positions, b, float32, stack=None, normals="auto", rows=65536):
    """Write each pose's deformed mesh (positions (K,N,d)), with the bind's faces, UVs, colours, normals
    and other PLY vertex properties, splats mapped (``normals`` from :func:`_normals_mode`; ``stack``
    the group's poses (K,V,d), for the Jacobians)."""
    from .io import bindfile, write_mesh

    faces, extra = _output_faces(b), b.extra
    per_vertex = "mesh_normals" in extra
    stores = ((".obj", ".ply") + ((".glb",) if "mesh_gltf" in extra else ())) if per_vertex else (".obj",)
    wanted = normals == "jacobian" and any(os.path.splitext(x)[1].lower() in stores for x in names)
    moved = _moved_normals(b, stack, rows, run) if wanted else None  # no Jacobians when no output takes them
    record, faces_rec = bindfile.vertex_record(b), bindfile.face_record(b)
    splat = record is not None and _splat_rest(record.dtype.names) is not None
    if splat and b.dim != 3:
        raise OptionError("3D Gaussian splats need a 3D cage", reason="splats_2d")
    lines = None
    if "mesh_obj_lines" in extra:
        lines = (extra["mesh_obj_lines"].tobytes().decode("utf-8").split("\n")[:-1], extra["mesh_obj_lines_before"])
    for k, (name, pos) in enumerate(zip(names, _with_z(positions, b.mesh_vertices), strict=True)):
        vectors = None  # the normals to write: per vertex, or (vn, corner_vn) per corner
        if normals == "keep" or (normals == "jacobian" and os.path.splitext(name)[1].lower() not in stores):
            vectors = extra["mesh_normals"] if per_vertex else (extra["mesh_vn"], extra["mesh_corner_vn"])
            # a format that cannot store them drops them, noted
        elif normals == "jacobian":
            filled = _fill_undefined_normals(run, b, moved[0][k], moved[2], pos)
            vectors = filled if per_vertex else (filled, moved[1])
        recompute = normals == "recompute" or (normals == "auto" and _stores_normals(name)) or (
            normals == "jacobian" and name.lower().endswith((".glb", ".gltf")))  # trimesh's writer: recomputed
        if "mesh_gltf" in extra and name.lower().endswith(".glb"):
            _write_scene(run, name, b, pos, stack[k], vectors if per_vertex and normals != "drop" else None, rows)
            continue
        if "mesh_gltf" in extra and name.lower().endswith(".gltf"):
            run.warn(f"{name}: the scene is written as one mesh (nodes, materials and animations dropped); "
                     "write a .glb to keep the scene")
        rec = record
        if splat and name.lower().endswith(".ply"):
            rec = _moved_splats(run, b, record, stack[k], rows)
        elif splat:
            run.warn(f"{name}: only a PLY holds 3D Gaussian splats; the centres alone are written")
        run.warn(write_mesh(name, pos, faces=faces, uv=extra.get("mesh_uv"), colors=extra.get("mesh_colors"),
                            float32=float32, normals=recompute, corners=_corners(b, None if per_vertex else vectors),
                            point_normals=vectors if per_vertex and not name.lower().endswith((".glb", ".gltf"))
                            else None, obj_lines=lines, vertex_record=rec, face_record=faces_rec))


def _write_scene(run, name, b, pos, pose, normals, rows):
    """One pose of a bound glTF scene, written into a copy of it (:func:`gcdeform.io.gltf.write_scene`);
    its tangents, if any, moved by the Jacobians (computed chunk by chunk)."""
    from .budget import ranges
    from .io.gltf import has_tangents, write_scene

    glb = b.extra["mesh_gltf"].tobytes()
    jac = None
    if has_tangents(glb):
        jac = np.empty((len(b.mesh_vertices), 3, 3))
        for s, t in ranges(len(b.mesh_vertices), rows):
            jac[s:t] = _bind_jacobians(b, slice(s, t), pose)
    if normals is None:  # a scene's NORMAL accessors are never left stale: recomputed (also for "drop")
        from .io._common import vertex_normals

        normals = vertex_normals(pos, b.mesh_faces)
    try:
        run.warn(write_scene(name, glb, pos, normals, jac))
    except OSError as exc:
        raise MeshIOError(f"{name}: cannot write ({exc.strerror or exc})") from exc


def _load_bind(run, coords):
    """The bind file ``coords``, read lazily; a notice when its rows have no chunk checksums."""
    from .io import bindfile

    b = bindfile.load(coords, lazy=True)
    if not b.chunk_checksums:
        run.events.notice(f"{coords}: written before gcdeform checksummed every part of a bind file (an .npz's "
                          "coordinates are checked by the zip's CRC-32 once all are read); bind again for full checks")
    return b


def _stored_chunks(b, rows):
    """``(start, stop, phi, psi)`` chunks of a bind's coordinates, read into two reused buffers."""
    from .budget import ranges

    n, (nv, nt) = b.points, (b.phi.shape[1], b.psi.shape[1])
    store_rows = getattr(b.phi, "chunk_rows", None)
    if store_rows and store_rows <= rows:  # a store's whole chunks, one at a time: no chunk decoded twice
        rows = store_rows
    checked = getattr(b.phi, "checksum_rows", None)
    if checked and checked <= rows:  # whole checksummed chunks of an .npz: none read twice
        rows -= rows % checked
    bufs = (np.empty((min(rows, n), nv), dtype=b.phi.dtype), np.empty((min(rows, n), nt), dtype=b.psi.dtype))
    for s, e in ranges(n, rows):
        phi, psi = b.rows(s, e, out=(bufs[0][:e - s], bufs[1][:e - s]), finite=False)  # the positions are checked
        yield s, e, phi, psi


def _positions(client, source, n, rest, stack, rows, *, dtype=np.float64, binder=None, where=None,
               progress=None):
    """One pose group's positions (K, n, d), here or on a cluster, from ``source``:
    ``("bind", bind)`` (stored coordinates) or ``("mesh", points)`` with ``binder`` (computed, ``where`` filled);
    ``rest`` the rest cage (:class:`_Rest`)."""
    from . import distributed, streaming
    from .constants import PLAIN_MAX_WORDS
    from .plain import small

    args = (n, rest.vertices, stack, rest.faces)
    words = n * (len(rest.vertices) + len(rest.faces))  # the coordinates (about: a split's centres aside)
    plain = small(words, PLAIN_MAX_WORDS)  # a small job: numpy's product and checksums, nothing compiled
    if client is not None:
        spec = ("bind", _shared_path(source[1].path)) if source[0] == "bind" else source
        return distributed.positions(client, spec, *args, rows, dtype=dtype, where=where, binder=binder,
                                     progress=progress, split=rest.split)
    if source[0] == "bind":
        from .constants import APPLY_SPAN_BYTES, ROT64_MIN_ROW_BYTES
        from .deformation import ROW_KERNEL_COLUMNS
        from .plain import thread_count

        b, span = source[1], source[1].span_rows
        if span:  # whole checksummed chunks, about APPLY_SPAN_BYTES of them
            span *= max(1, APPLY_SPAN_BYTES // (span * (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize))
        # every thread's span within what the budget gives one chunk, and few columns (the row kernel)
        if span and span * thread_count() <= rows and len(stack) * stack.shape[2] <= ROW_KERNEL_COLUMNS:
            # checksummed chunks, each read, checked and multiplied by one thread while in cache; with
            # ROT64s and rows wide enough, checked by the product's own pass (the CRC-32C pass costs ~25%)
            rot = b.rot64_checked and (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize >= ROT64_MIN_ROW_BYTES
            return streaming.positions_read(lambda s, e, bufs: b.rows(s, e, out=bufs, finite=False, verify=not rot),
                                            n, (b.phi.shape[1], b.psi.shape[1]), span, *args[1:], dtype=dtype,
                                            split=rest.split, explain=b.check_finite,
                                            verify=b.check_rot64 if rot else None, chunk_rows=b.span_rows,
                                            plain=plain)
        chunks = _stored_chunks(b, rows)
    else:
        chunks = streaming.bind_chunks(binder, source[1], rows, where, progress=progress)
    return streaming.positions(chunks, *args, dtype=dtype, split=rest.split,
                               explain=b.check_finite if source[0] == "bind" else None, plain=plain)


def _shared_path(path):
    """A bind's path as workers must open it: absolute, unless it is a URL."""
    return path if "://" in path else os.path.abspath(path)


def _cluster(ctx, scheduler, budget):
    """(client or None, budget per worker thread): connect when a scheduler is given or set in the environment."""
    from .distributed import connect, scheduler_address, worker_budget

    address = scheduler_address(scheduler)
    if address is None:
        return None, budget
    client = ctx.enter_context(connect(address))
    return client, worker_budget(client, budget)


@_outputs_together
def apply_files(coords, cages, output, *, frames=None, fps=24.0, float32=False, normals=None, force=True,
                memory=None, scheduler=None, events=None):
    """Deform the bound mesh of the bind file ``coords`` by each deformed cage file in ``cages``.

    output  : one output path, or with several poses a pattern with ``{stem}``
              and/or ``{index}`` (format spec allowed, e.g. ``f{index:04d}.ply``)
    frames  : write this many frames evenly spaced along the linear path through the cages
    fps     : with several poses (or ``frames``) and one ``.glb`` name without a pattern, the poses go
              into that one file as an animation (a morph target per frame, a weights channel stepping
              through them at ``fps`` frames per second) over the rest mesh
    float32 : write float32 positions
    normals : ``"jacobian"`` (the default when the bound mesh has normals: each moved by the map,
              ``cof(J) n`` normalised, so hard edges stay hard), ``"recompute"`` (area-weighted from
              the written positions; the default otherwise, for the formats that store normals),
              ``"keep"`` (written unchanged) or ``"drop"``
    memory  : the memory budget (bytes or e.g. ``"2GB"``; default ``GCDEFORM_MEMORY`` or 1 GB)
    scheduler : run the chunks on a Dask cluster (see :func:`bind_file`); the workers read the
              bind file, which must be on a path (or URL) they reach

    The coordinates are read a chunk of rows at a time (never the whole
    matrix) and applied to a group of poses with one product per chunk; a
    group is as many poses as the budget holds the positions of, so the
    coordinates are read once per group. Each output is written (atomically)
    as its group completes. Returns an :class:`ApplyResult`.
    """
    from .budget import chunk_rows, memory_budget

    run = _Run(events)
    _early_folder_check(output)
    budget, fps = memory_budget(memory), _check_fps(fps)
    b = _load_bind(run, coords)
    normals = _normals_mode(normals, b)
    rest = _Rest.of_bind(b)
    stack, labels, names = _pose_plan(cages, output, rest, frames, [coords], force)
    run.kernels("apply", *([_kernel_module(b.kind, b.dim, gradients=True)] if normals == "jacobian" else []),
                scheduler=scheduler)
    n, d = b.points, b.dim
    update, close = run.progress(len(stack), "apply", unit="pose")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = _cluster(ctx, scheduler, budget)
            rows = chunk_rows(task_budget, (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize)
            anim = np.empty((len(stack), n, d)) if is_animation(output, len(stack), frames) else None
            for g0, g1 in _pose_groups(budget, len(stack), n, d, _normal_count(b, normals)):
                pos = _positions(client, ("bind", b), n, rest, stack[g0:g1], rows, dtype=b.phi.dtype)
                if anim is not None:
                    anim[g0:g1] = pos
                else:
                    _write_poses(run, names[g0:g1], pos, b, float32, stack[g0:g1], normals,
                                 _jacobian_rows(budget, g1 - g0))
                update(g1)
            if anim is not None:
                _write_animation(run, names[0], b, anim, fps, stack, normals, _jacobian_rows(budget, len(stack)))
    finally:
        close()
    return ApplyResult(outputs=names, poses=labels, warnings=run.warnings)


# ----------------------------------------------------------------------------- deform


@dataclass
class DeformResult:
    """What :func:`deform_files` wrote: one output per pose, in order, and where the points lay."""

    outputs: list
    poses: list
    kind: str
    points: int
    exterior: int
    on_surface: int
    cage_flipped: bool
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return dict(schema="gcdeform.deform/1", **{k: v for k, v in self.__dict__.items() if k != "warnings"})


@_outputs_together
def deform_files(mesh, cage, cages, output, *, coords="green", exit_faces=None, frames=None, fps=24.0,
                 float32=False, normals=None, fix_orientation=False, merge=False, quads=None, force=True,
                 memory=None, scheduler=None, events=None):
    """Bind and apply in one pass: deform the mesh file ``mesh`` by each deformed cage file in ``cages``.

    The options are those of :func:`bind_file` and :func:`apply_files`
    (``float32`` writes float32 positions and ``normals`` chooses what becomes
    of the mesh's normals, as in apply). The coordinates are
    computed a chunk of points at a time, applied to every pose of a group,
    then dropped: they are never stored, so a mesh whose bind file would not
    fit on disk deforms in the memory budget. When the poses' positions do not
    fit in half the budget at once, the coordinates are computed again for
    each group of poses (computing them is as fast as reading them). The
    result equals bind + apply (to rounding). Returns a :class:`DeformResult`.
    """
    from .budget import coordinate_rows, memory_budget
    from .coordinates import Binder
    from .io import bindfile
    from .streaming import Locations

    run = _Run(events)
    _early_folder_check(output)
    kind = _parse_kinds([coords])[0]
    mesh, cage = os.fspath(mesh), os.fspath(cage)
    budget, fps = memory_budget(memory), _check_fps(fps)
    _kinds_for_dim([kind], _cage_dim(cage))
    m = _read_mesh(mesh, merge, run)
    rest = _checked_cage(cage, run, fix_orientation, _default_quads(quads, kind, exit_faces),
                         exit_faces if kind == "green" else None)
    cv, cf, flipped = rest.vertices, rest.faces, rest.flipped
    _warn_split_exit_faces(cage, rest, exit_faces, run)
    pts = _mesh_points(m.vertices, cv, mesh)
    stack, labels, names = _pose_plan(cages, output, rest, frames, [mesh, cage], force)
    binder = Binder(kind, cv, cf, exit_faces=exit_faces, split=rest.split, plain=_plain(len(pts), cf, scheduler))
    where, n = Locations(len(pts)), len(pts)
    attrs = bindfile.from_mesh(None, None, where.arrays, m, cv, cf, kind=kind,  # what the outputs carry
                               cage_flipped=flipped, cage_split=rest.split)
    normals = _normals_mode(normals, attrs)
    run.kernels(_kernel_module(kind, cv.shape[1]), "apply",
                *([_kernel_module(kind, cv.shape[1], gradients=True)] if normals == "jacobian" else []),
                scheduler=scheduler)
    groups = _pose_groups(budget, len(stack), n, cv.shape[1],
                          _normal_count(attrs, normals))
    update, close = run.progress(n * len(groups), "deform")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = _cluster(ctx, scheduler, budget)
            rows = coordinate_rows(task_budget, binder.columns, binder.dtype.itemsize)
            if client is None:
                rows = binder.reserve(rows, n)
            anim = np.empty((len(stack), n, cv.shape[1])) if is_animation(output, len(stack), frames) else None
            for gi, (g0, g1) in enumerate(groups):
                pos = _positions(client, ("mesh", pts), n, rest, stack[g0:g1], rows, binder=binder, where=where,
                                 progress=lambda e, gi=gi: update(gi * n + e))
                b = bindfile.from_mesh(None, None, where.arrays, m, cv, cf, kind=kind, mesh_source=mesh,
                                       cage_flipped=flipped, cage_split=rest.split)
                if anim is not None:
                    anim[g0:g1] = pos
                else:
                    _write_poses(run, names[g0:g1], pos, b, float32, stack[g0:g1], normals,
                                 _jacobian_rows(budget, g1 - g0))
            if anim is not None:
                _write_animation(run, names[0], b, anim, fps, stack, normals, _jacobian_rows(budget, len(stack)))
    except PointsOutsideCageError as e:
        raise e.about(mesh) from None
    finally:
        close()
    return DeformResult(outputs=names, poses=labels, kind=kind, points=int(n),
                        exterior=int(where["exterior"].sum()), on_surface=int(where["on_surface"].sum()),
                        cage_flipped=bool(flipped), warnings=run.warnings)


# ----------------------------------------------------------------------------- report


@dataclass
class GateFailure:
    """A report gate a pose did not pass."""

    cage: str
    gate: str  # "max_distortion" | "no_inversions"
    value: float  # the pose's maximum conformal distortion, or its inverted vertex count
    threshold: float  # the gate's limit (0 inverted vertices for no_inversions)

    def __str__(self):
        if self.gate == "max_distortion":
            return f"{self.cage}: maximum conformal distortion {self.value:.6g} exceeds {self.threshold:g}"
        return f"{self.cage}: {int(self.value)} inverted vertex(es) (det DF <= 0)"


@dataclass
class ReportResult:
    """The distortion report of :func:`report_files`: ``doc`` is its JSON (``gcdeform.report/1``)."""

    doc: dict
    outputs: list
    gate_failures: list
    warnings: list = field(default_factory=list)

    @property
    def passed(self):
        return not self.gate_failures

    def as_dict(self):
        return self.doc


def _gate_failures(summaries, max_distortion, no_inversions):
    out = []
    for s in summaries:
        if s["gates"]["max_distortion"] is False:
            out.append(GateFailure(s["cage"], "max_distortion", s["metrics"]["conformal"]["max"], max_distortion))
        if s["gates"]["no_inversions"] is False:
            out.append(GateFailure(s["cage"], "no_inversions", s["inverted"], 0))
    return out


@_outputs_together
def report_files(coords, cages, *, per_vertex=None, heatmap=None, metric="conformal", vmin=None, vmax=None,
                 plot=None, max_distortion=None, no_inversions=False, force=True, memory=None, scheduler=None,
                 events=None):
    """Distortion of the deformation by each deformed cage file in ``cages``, for the bind file ``coords``.

    per_vertex     : write per-vertex data (.npz): jacobian, singular_values and each metric
    heatmap        : write the deformed mesh coloured by ``metric`` (.ply); a pattern for several cages
    vmin, vmax     : the colour range (default: the data's minimum and 99th percentile)
    plot           : write a picture of ``metric`` (.png): histograms, or a per-pose summary for many poses
    max_distortion : gate: fails where a pose's maximum conformal distortion exceeds it
    no_inversions  : gate: fails where a pose inverts any vertex (det DF <= 0)
    memory         : the memory budget (bytes or e.g. ``"2GB"``; default ``GCDEFORM_MEMORY`` or 1 GB)
    scheduler      : run the chunks on a Dask cluster (see :func:`bind_file`)

    Poses go in groups, the Jacobians of a group chunk by chunk of points;
    each pose's statistics are exact (computed from all its points once the
    group is done), and the per-vertex data are written group by group.
    ``heatmap`` and ``plot`` keep the chosen metric of every point and pose
    (8 K N bytes, on top of the budget): the colour range and the pictures
    need all of it.
    Returns a :class:`ReportResult`; ``gate_failures`` lists the failed gates
    (the JSON's ``gates`` booleans are true where a gate passed).
    """
    from .analysis import plots
    from .analysis import report as rp
    from .budget import chunk_rows, memory_budget, pose_group, ranges
    from .distributed import distortion
    from .io import atomic_write, write_mesh
    from .io.npzstream import NpzStreamWriter
    from .streaming import distortion_chunks

    run = _Run(events)
    if metric not in rp.METRICS:
        raise OptionError(f"unknown metric {metric!r}; choose from {', '.join(rp.METRICS)}")
    if vmin is not None and vmax is not None and not vmin < vmax:
        raise OptionError(f"the colour range start {vmin} must be below its end {vmax}", reason="vrange")
    cages = [os.fspath(c) for c in cages]
    if not cages:
        raise OptionError("no deformed cages given")
    for name in (per_vertex, heatmap, plot):
        _early_folder_check(name)
    budget = memory_budget(memory)
    _require_extension(plot, ".png", "the plot")
    _require_extension(per_vertex, ".npz", "per-vertex data")
    b = _load_bind(run, coords)
    rest = _Rest.of_bind(b)
    stack, stems, labels = _read_poses(cages, rest)
    heat_names = output_names(heatmap, stems, len(stack) > 1) if heatmap else []
    outputs = heat_names + [os.fspath(x) for x in (per_vertex, plot) if x]
    _check_outputs(outputs, [coords, *cages], force)
    run.kernels(_kernel_module(b.kind, b.dim, gradients=True), f"svd3._kernel{b.dim}",  # this dimension's only
                scheduler=scheduler)
    n, k_poses, d = b.points, len(stack), b.dim
    pts = np.ascontiguousarray(b.mesh_vertices[:, :d])
    has_faces = len(b.mesh_faces) > 0
    weights = rp.vertex_areas(b.mesh_vertices, b.mesh_faces, relative=True) if has_faces else None
    # per point and pose: the metrics and singular values, and with per-vertex data the Jacobian
    per_point = 8 * (len(rp.METRICS) + d + (d * d if per_vertex else 0))
    group = pose_group(budget, n * per_point)
    kept = np.empty((k_poses, n)) if (plot or heatmap) else None  # the pictures' metric, every pose
    summaries = []
    update, close = run.progress(n * k_poses, "report")
    try:
        with contextlib.ExitStack() as ctx:
            client, task_budget = _cluster(ctx, scheduler, budget)
            rows = chunk_rows(task_budget, group * per_point * 4)  # a chunk's Jacobians, metrics, kernel scratch
            pv = None
            if per_vertex:
                pv = ctx.enter_context(NpzStreamWriter(ctx.enter_context(atomic_write(per_vertex))))
            for g0, g1 in ranges(k_poses, group):
                run_chunks = distortion_chunks if client is None else functools.partial(distortion, client)
                m = run_chunks(b.kind, pts, b.cage_vertices, b.cage_faces, stack[g0:g1], rows,
                               exit_face=b.extra.get("exit_face"), on_surface=b.extra.get("on_surface"),
                               keep_jacobians=bool(per_vertex), split=b.split,
                               progress=lambda e, g0=g0, g1=g1: update(g0 * n + (g1 - g0) * e))
                for k in range(g0, g1):
                    summaries.append(rp.cage_summary(labels[k], k, {x: m[x][k - g0] for x in rp.METRICS}, weights,
                                                     max_distortion, no_inversions))
                if kept is not None:
                    kept[g0:g1] = m[metric]
                if pv is not None:
                    _write_per_vertex(pv, m, g0, k_poses, n, d)
            if pv is not None:
                pv.put("cages", np.array(labels, dtype=np.str_))
    finally:
        close()
    doc = dict(schema=rp.SCHEMA, coords=os.fspath(coords), points=int(n),
               exterior=int(b.extra.get("exterior", np.zeros(0, bool)).sum()),
               on_surface=int(b.extra.get("on_surface", np.zeros(0, bool)).sum()),
               weighting="vertex-area" if has_faces else "uniform", cages=summaries)
    if heatmap:
        lo = float(np.nanmin(kept)) if vmin is None else vmin
        hi = float(np.nanquantile(kept, 0.99)) if vmax is None else vmax
        doc["heatmap"] = dict(metric=metric, vmin=lo, vmax=hi, files=heat_names)
        rows_c = chunk_rows(budget, (b.phi.shape[1] + b.psi.shape[1]) * b.phi.dtype.itemsize)
        faces = _output_faces(b)
        for g0, g1 in _pose_groups(budget, k_poses, n, d):
            pos = _with_z(_positions(None, ("bind", b), n, rest, stack[g0:g1], rows_c, dtype=b.phi.dtype),
                          b.mesh_vertices)
            for k in range(g0, g1):
                run.warn(write_mesh(heat_names[k], pos[k - g0], faces=faces,
                                    colors=plots.colormap(kept[k], lo, hi), quality=kept[k]))
    if plot:
        with atomic_write(plot, "wb") as fh:
            plots.plot_report(fh, labels, list(kept), weights, metric,
                              threshold=max_distortion if metric == "conformal" else None)
    return ReportResult(doc=doc, outputs=outputs, gate_failures=_gate_failures(summaries, max_distortion,
                                                                               no_inversions),
                        warnings=run.warnings)


def _write_per_vertex(writer, m, g0, k_poses, n, d):
    """One pose group's per-vertex data into the per-vertex .npz: members (K, n, ...), or (n, ...) for one pose."""
    for key, v in m.items():
        if g0 == 0:
            writer.create(key, ((k_poses,) if k_poses > 1 else ()) + v.shape[1:], v.dtype)
        writer.write_rows(key, g0, v if k_poses > 1 else v[0])


# ----------------------------------------------------------------------------- check


@dataclass
class CheckResult:
    """The findings of :func:`check_files`; ``ok`` is False when any finding is an error."""

    doc: dict
    findings: list

    @property
    def ok(self):
        return self.doc["ok"]

    def as_dict(self):
        return self.doc


@_notice_scoped
def check_files(cage, mesh=None, *, quads=None, events=None):
    """Validate the cage file ``cage`` and, with a mesh file, how it encloses the mesh's vertices.

    Returns a :class:`CheckResult` whose ``doc`` is the JSON document
    ``gcdeform.check/1``: ``cage``, ``dim``, ``vertices``, ``faces``, with a
    mesh ``mesh``, ``mesh_vertices``, ``inside_fraction``, ``outside``,
    ``on_surface``, ``max_outside_distance``, ``min_clearance`` (null when no
    vertex is strictly inside); ``findings`` (level, code, message, count) and
    ``ok``. A cage that is not usable is a finding, not an exception; an
    unreadable file raises. Faces of more than three corners are checked as
    ``quads`` splits them (as in :func:`bind_file`; ``faces`` counts the triangles).
    """
    from .analysis.check import check_enclosure

    run = _Run(events)
    cage = os.fspath(cage)
    rest = _load_cage(cage, run, quads)
    cv, cf = rest.surface() if rest.vertices.shape[1] == 3 else (rest.vertices, rest.faces)  # as bind sees it
    dim = int(cv.shape[1])
    run.kernels(*_check_kernels(dim), *((f"distance._distance_{dim}d",) if mesh else ()))
    findings = _run_checks(rest, run)
    doc = dict(schema="gcdeform.check/1", cage=cage, dim=dim, vertices=int(len(rest.vertices)), faces=int(len(cf)))
    if rest.split is not None:
        doc.update(polygons=len(rest.split.polygons), split=rest.split.rule)
    if mesh and not any(x.level == "error" for x in findings):
        mesh = os.fspath(mesh)
        m = _read_mesh(mesh, True, run)  # positions only: UV seams are no concern here
        summary, more = check_enclosure(cv, cf, _mesh_points(m.vertices, cv, mesh))
        doc.update(mesh=mesh, mesh_vertices=int(len(m.vertices)), **summary)
        findings += more
    doc["findings"] = [x.as_dict() for x in findings]
    doc["ok"] = not any(x.level == "error" for x in findings)
    return CheckResult(doc=doc, findings=findings)


# ----------------------------------------------------------------------------- cage


@dataclass
class CageResult:
    """What :func:`cage_file` wrote; ``as_dict()`` is the JSON ``gcdeform.cage/1``."""

    output: str
    mesh: str
    mesh_vertices: int
    mesh_faces: int
    stats: dict
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return dict(schema="gcdeform.cage/1", output=self.output, mesh=self.mesh, mesh_vertices=self.mesh_vertices,
                    mesh_faces=self.mesh_faces, **self.stats, warnings=list(self.warnings))


@_outputs_together
def cage_file(mesh, output, *, faces=500, offset=None, quads=False, force=True, events=None):
    """Generate a cage for the mesh (or point set) file ``mesh`` and write it to ``output``.

    faces  : at most this many faces (at least 20)
    quads  : a quad-dominant cage: triangles paired into quads where nearly coplanar, checked as
             bind splits them (``split4``); write it to a format that keeps polygons (OBJ, PLY, OFF)
    offset : the offset surface's distance, a fraction of the mesh's bounding-box
             diagonal (default 0.02, then 0.025, 0.015, 0.03 in turn; see
             :func:`gcdeform.cagegen.generate_cage`)

    The cage is closed, manifold, outward, free of self-intersections, and
    holds every mesh vertex strictly inside with a clearance of at least half
    the offset: ``gcdeform check CAGE MESH`` accepts it. The write is atomic.
    Returns a :class:`CageResult` (faces, vertices, genus, clearances, fit,
    volume ratio, seconds).
    """
    from .cagegen import generate_cage
    from .io import write_mesh

    run = _Run(events)
    mesh, output = os.fspath(mesh), os.fspath(output)
    if isinstance(faces, bool) or not isinstance(faces, (int, np.integer)):
        raise OptionError(f"the face count must be an integer, got {faces!r}", reason="faces")
    _check_output(output, [mesh], force)
    from .io import read_mesh

    m = read_mesh(mesh, merge=True)  # positions only: what a loader says of UVs is no concern here
    run.warn([w for w in m.warnings if "UVs dropped" not in w])
    if m.vertices.shape[1] != 3:
        raise MeshIOError(f"{mesh}: a cage is generated around 3D vertices, got {m.vertices.shape[1]} columns")
    mf = m.faces if len(m.faces) else None
    run.kernels("distance._distance_3d", "winding", "intersect", "green3d._kernel")
    bar = {}

    def update(done, total):  # stages: shown however small the mesh (each takes a second or more)
        if "update" not in bar:
            bar["update"], bar["close"] = run.progress(total, "cage", "stage")
        bar["update"](done)

    try:
        c = generate_cage(m.vertices, mf, max_faces=int(faces), offset=offset, quads=bool(quads), progress=update)
    except CageError as e:
        raise e.about(mesh) from None
    finally:
        bar.get("close", lambda: None)()
    run.warn(write_mesh(output, c.vertices, faces=c.polygons if c.polygons is not None else c.faces))
    return CageResult(output=output, mesh=mesh, mesh_vertices=int(len(m.vertices)),
                      mesh_faces=int(len(m.faces)), stats=c.stats, warnings=run.warnings)


@dataclass
class RepairResult:
    """What :func:`repair_file` wrote; ``as_dict()`` is the JSON ``gcdeform.repair/1``."""

    output: str
    cage: str
    vertices: int
    faces: int
    changes: list
    kept: list  # the input vertex each output vertex is (a pose of the input cage: pose[kept])
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return dict(schema="gcdeform.repair/1", cage=self.cage, output=self.output, vertices=self.vertices,
                    faces=self.faces, changes=[c.as_dict() for c in self.changes], kept=self.kept)


@_outputs_together
def repair_file(cage, output, *, force=True, events=None):
    """Repair the cage file ``cage`` (:func:`gcdeform.cagerepair.repair_cage`) and write it to ``output``.

    Removes OBJ line elements, faces that use a vertex twice, duplicate faces
    and unreferenced vertices; closes holes of at most
    :data:`~gcdeform.cagerepair.MAX_HOLE_EDGES` edges; orients every face
    consistently and outward. Vertices keep their order; faces keep theirs,
    the hole patches come last. Each change names the faces it touched (see
    :class:`~gcdeform.cagerepair.Change`). What cannot be fixed without
    changing the shape raises :class:`CageError` with the reason, and nothing
    is written. Returns a :class:`RepairResult`.
    """
    from .cagerepair import Change, repair_cage
    from .io import read_mesh, write_mesh

    run = _Run(events)
    cage, output = os.fspath(cage), os.fspath(output)
    _check_output(output, [cage], force)
    if output.lower().endswith(".stl"):
        raise OptionError(f"{output}: STL stores no shared vertices (they would be merged and renumbered); "
                          "write the repaired cage as .obj, .ply or .off", reason="repair_format")
    m = read_mesh(cage, merge=True)
    run.warn([w for w in m.warnings if "UVs dropped" not in w])
    if m.is_point_set:
        raise MeshIOError(f"{cage}: has no faces; a cage needs faces")
    if m.vertices.shape[1] != 3:
        raise MeshIOError(f"{cage}: a cage needs 3-D vertices, got {m.vertices.shape[1]} columns")
    polygons = m.polygons if m.polygons is not None else list(m.faces)
    try:
        r = repair_cage(m.vertices, polygons)
    except CageError as e:
        raise CageError(f"{cage}: cannot repair: {e}", reason=e.reason) from None
    lines = [ln for ln in (m.obj_lines[0] if m.obj_lines is not None else []) if ln.split()[:1] in (["l"], ["p"])]
    changes = list(r.changes)
    if lines:
        changes.insert(0, Change("lines", f"removed {len(lines)} line/point element(s) (OBJ l, p)"))
    if output.lower().endswith((".glb", ".gltf")) and any(len(p) > 3 for p in r.polygons):
        raise OptionError(f"{output}: glTF holds triangles only; write a cage with quads as .obj, .ply or .off",
                          reason="repair_format")
    run.warn(write_mesh(output, r.vertices, faces=r.polygons))
    return RepairResult(output=output, cage=cage, vertices=int(len(r.vertices)), faces=len(r.polygons),
                        changes=changes, kept=[int(x) for x in r.kept], warnings=run.warnings)


# ----------------------------------------------------------------------------- info


@dataclass
class InfoResult:
    """What a bind file holds (:func:`info_file`); ``doc`` is the JSON ``gcdeform.info/1``."""

    doc: dict

    def as_dict(self):
        return self.doc


def _face_table(faces, split):
    """Each cage triangle (as bind numbers them) with its corners and the cage file's face it comes from;
    then a bilinear cage's quads, numbered after the triangles."""
    owner = split.face_polygon if split is not None else np.arange(len(faces))
    polys = split.polygons if split is not None else list(faces)
    cells = list(faces) + (list(split.quads) if split is not None and split.quads is not None else [])
    owner = np.concatenate([owner, split.quad_polygon]) if len(cells) > len(faces) else owner
    return [dict(face=j, corners=[int(x) for x in f], polygon=int(owner[j]),
                 polygon_corners=[int(x) for x in polys[owner[j]]]) for j, f in enumerate(cells)]


@_notice_scoped
def info_file(coords, *, faces=False, quads=None, events=None):
    """Sizes, dtype, sources, hashes and version of the bind file ``coords`` -- or, for a cage file, its
    vertices and faces as ``bind`` would split them (``quads``, as in :func:`bind_file`).

    ``split`` says how the cage's faces of more than three corners became its
    ``cage_faces`` triangles (``split4``, ``fan``, or ``none`` for a triangle
    cage). For a cage file with polygons and no ``quads``, ``split`` is split4's
    (the numbering ``--exit-faces`` takes) and ``bind_split`` says how a bind
    without ``--exit-faces`` takes its faces (``bilinear`` for triangles and quads).
    ``faces=True`` adds ``faces``: each triangle's index (what
    ``--exit-faces`` takes), its corners (indices from ``cage_vertices`` up are
    polygon centres) and the cage file's face it comes from. A cage file's
    document has ``kind`` ``"cage"`` and only the cage's members.
    """
    from .io import bindfile

    path = os.fspath(coords)
    if not (bindfile.is_store(path) or path.lower().endswith(".npz")):
        try:
            rest = _load_cage(path, _Run(events), quads or "split4")  # the numbers --exit-faces takes by default
        except MeshIOError as e:
            raise BindFileError(f"{path}: not a gcdeform bind file (.npz, .zarr) or a cage file "
                                f"({str(e).removeprefix(path + ': ')})") from None
        split = rest.split
        doc = dict(schema="gcdeform.info/1", file=path, kind="cage", dim=int(rest.vertices.shape[1]),
                   cage_vertices=int(len(rest.vertices)), cage_faces=int(len(rest.faces)),
                   split=split.rule if split is not None else "none",
                   cage_polygons=len(split.polygons) if split is not None else int(len(rest.faces)))
        if quads is None and split is not None:
            # the faces listed are split4's, the numbers --exit-faces takes; a plain bind may split otherwise
            from .polygons import default_split

            doc["bind_split"] = default_split(split.polygons)
        if faces:
            doc["faces"] = _face_table(rest.faces, split)
        return InfoResult(doc)
    if quads is not None:
        raise OptionError(f"{path}: a bind file's split is fixed at bind time (it is {quads!r} only if bound so); "
                          "--quads applies to a cage file", reason="quads")
    b = bindfile.load(coords, lazy=True)
    doc = dict(
        schema="gcdeform.info/1", file=os.fspath(coords), format_version=b.format_version, kind=b.kind,
        dim=b.dim, points=int(b.phi.shape[0]), mesh_faces=int(len(b.mesh_faces)),
        cage_vertices=int(b.cage_vertices.shape[0]), cage_faces=int(b.cage_faces.shape[0]),
        split=b.split.rule if b.split is not None else "none",
        cage_polygons=len(b.split.polygons) if b.split is not None else int(b.cage_faces.shape[0]),
        exterior=int(b.extra.get("exterior", np.zeros(0, bool)).sum()),
        on_surface=int(b.extra.get("on_surface", np.zeros(0, bool)).sum()),
        dtype=str(b.phi.dtype), uv=_uv_kind(b.extra),
        normals="per corner" if "mesh_corner_vn" in b.extra else "none",
        mesh_source=b.mesh_source, cage_source=b.cage_source,
        mesh_sha256=b.mesh_sha256, cage_sha256=b.cage_sha256, written_by=b.version,
        size_bytes=bindfile.size_bytes(coords))
    if faces:
        doc["faces"] = _face_table(b.cage_faces, b.split)
    return InfoResult(doc)


def _uv_kind(extra):
    """How a bind carries UVs: per face corner (OBJ vt indices), per vertex, or none."""
    return "per corner" if "mesh_corner_vt" in extra else ("per vertex" if "mesh_uv" in extra else "none")


# ----------------------------------------------------------------------------- compare


@dataclass
class CompareResult:
    """Distortion per pose and coordinate kind (:func:`compare_files`); ``doc`` is ``gcdeform.compare/1``."""

    doc: dict
    outputs: list
    warnings: list = field(default_factory=list)

    def as_dict(self):
        return self.doc


@_outputs_together
def compare_files(mesh, cage, poses, *, kinds=("green", "mvc"), plot=None, output=None, exit_faces=None,
                  merge=False, quads=None, force=True, events=None):
    """Deform the mesh file by each pose with several coordinate kinds and compare their distortion.

    kinds  : coordinate kinds, e.g. ``("green", "mvc")`` or ``"green,mvc"``
    quads  : how the cage's faces of more than three corners are taken (:data:`gcdeform.polygons.SPLITS`),
             or several, e.g. ``"bilinear,split4,fan"``: every kind with every one (mean value
             coordinates skip ``bilinear``), labelled ``kind-scheme``
    plot   : write the conformal distortion histograms of the kinds overlaid (.png)
    output : write each deformed mesh: a pattern with ``{kind}`` (and ``{stem}``/``{index}``)

    Every kind is checked against the cage's dimension before any work.
    Returns a :class:`CompareResult`.
    """
    from .analysis import plots
    from .analysis import report as rp
    from .coordinates import bind_kind, jacobians_kind
    from .deformation import deform
    from .io import atomic_write, write_mesh
    from .metrics import distortion
    from .polygons import check_split

    run = _Run(events)
    chosen = _parse_kinds(kinds)
    schemes = [None] if quads is None else [check_split(q.strip()) for q in
                                            (quads.split(",") if isinstance(quads, str) else quads) if q.strip()]
    # no --quads: each kind as bind takes it by default (Green: bilinear quads, mean value: split4)
    mesh, cage, poses = os.fspath(mesh), os.fspath(cage), [os.fspath(p) for p in poses]
    if not poses:
        raise OptionError("no deformed cages given")
    if not schemes:
        raise OptionError("no quad scheme given", reason="quads")
    _require_extension(plot, ".png", "the plot")
    if output and "{kind}" not in os.fspath(output):
        raise OptionError(f"{output}: the output pattern needs {{kind}}")
    for name in (plot, output):
        _early_folder_check(name)
    _kinds_for_dim(chosen, _cage_dim(cage))  # before any work
    m = _read_mesh(mesh, merge, run)
    default = {k: _default_quads(None, k, exit_faces if k == "green" else None) for k in chosen}
    wanted = {default[k] for k in chosen} if schemes == [None] else set(schemes)
    rests = {q: _checked_cage(cage, run, False, q) for q in sorted(wanted, key=str)}
    rest = next(iter(rests.values()))
    if rest.split is None:  # no faces of more than three corners: one scheme is all of them
        schemes = schemes[:1]
    if schemes == [None]:
        columns = [(kind, default[kind]) for kind in chosen]
    else:
        columns = [(kind, q) for q in schemes for kind in chosen if not (kind == "mvc" and q == "bilinear")]
    if not columns:
        raise OptionError("mean value coordinates do not take bilinear quads: add a split (split4, fan) or "
                          "--coords green", reason="quads")
    name_of = {c: c[0] if len(schemes) == 1 else f"{c[0]}-{c[1]}" for c in columns}
    cv = rest.vertices
    if exit_faces is not None and chosen == ["mvc"]:
        raise OptionError("exit faces apply to Green Coordinates only")
    pts = _mesh_points(m.vertices, cv, mesh)
    run.kernels(*{_kernel_module(k, cv.shape[1], g) for k in chosen for g in (False, True)},
                f"svd3._kernel{cv.shape[1]}")
    stack, stems, labels = _read_poses(poses, rest)
    names = {c: output_names(os.fspath(output).replace("{kind}", name_of[c]), stems, len(stack) > 1)
             for c in columns} if output else {}
    outputs = [n for c in columns for n in names.get(c, [])] + ([os.fspath(plot)] if plot else [])
    _check_outputs(outputs, [mesh, cage, *poses], force)
    has_faces = len(m.faces) > 0
    weights = rp.vertex_areas(m.vertices, m.faces, relative=True) if has_faces else None
    results, on_surface = {}, None  # on_surface from the first Green bind: left out of every kind's statistics
    for c in sorted(columns, key=lambda c: c[0] != "green"):
        kind, r = c[0], rests[c[1]]
        update, close = run.progress(len(pts), name_of[c])
        try:
            phi, psi, where = bind_kind(kind, pts, cv, r.faces, exit_faces=exit_faces if kind == "green" else None,
                                        progress=update, split=r.split, plain=_plain(len(pts), r.faces))
        except PointsOutsideCageError as e:
            raise e.about(mesh) from None
        finally:
            close()
        on_surface = where["on_surface"] if kind == "green" and on_surface is None else on_surface
        jac = jacobians_kind(kind, pts, cv, r.faces, stack, exit_face=where["exit_face"], on_surface=on_surface,
                             split=r.split)
        results[name_of[c]] = distortion(jac)
        if output:
            positions = _with_z(deform(phi, psi, cv, stack, r.faces, split=r.split), m.vertices)
            for k, name in enumerate(names[c]):
                run.warn(write_mesh(name, positions[k], faces=m.faces if has_faces else None,
                                    normals=_stores_normals(name)))
    shown = [name_of[c] for c in columns]
    doc = dict(schema="gcdeform.compare/1", mesh=mesh, cage=cage, points=int(len(pts)),
               weighting="vertex-area" if has_faces else "uniform", kinds=shown, poses=[])
    for k, label in enumerate(labels):
        doc["poses"].append(dict(cage=label, index=k, kinds={
            kind: rp.cage_summary(label, k, {x: results[kind][x][k] for x in rp.METRICS}, weights)
            for kind in shown}))
    if plot:
        with atomic_write(plot, "wb") as fh:
            plots.plot_comparison(fh, labels, {kind: list(results[kind]["conformal"]) for kind in shown}, weights)
    return CompareResult(doc=doc, outputs=outputs, warnings=run.warnings)


__all__ = ["Events", "cage_file", "repair_file", "bind_file", "apply_files", "deform_files", "report_files",
           "check_files", "info_file", "compare_files", "CageResult", "RepairResult", "DeformResult", "BindResult",
           "ApplyResult", "ReportResult", "GateFailure", "CheckResult", "InfoResult", "CompareResult", "output_names"]
