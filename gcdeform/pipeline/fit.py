"""``fit``: the cage pose that best produces a target (a mesh of the bound topology, markers, or a surface)."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .._typing import Memory, PathLike
from ..errors import MeshIOError, OptionError, PoseError
from ._animations import CACHE_OUTPUTS, USD_OUTPUTS, CacheOptions, as_3d, check_fps
from ._inputs import (
    RestCage,
    check_frame_range,
    load_bind,
    parse_frame_range,
    pose_labels,
    read_animation,
    read_poses,
    stated,
)
from ._outputs import check_outputs, early_folder_check, output_names, writable_formats
from ._run import Events, Run, outputs_together


@dataclass
class FitFrame:
    """One target's fit.

    Attributes
    ----------
    target : str
        The target's label (its file, ``FILE[k]`` in a stack, or the markers' file).
    output : str
        The pose file written (or the stack holding it).
    iterations : int
        Levenberg-Marquardt's accepted steps.
    converged : bool
        The stopping test passed (not the iteration limit).
    regularize : float
        The lambda used (``auto``: 0 where a pose reproduces the target, else the default).
    rms, max : float
        The residual over the target's points, as fractions of the bound mesh's diagonal (for ``surface``:
        the distances to the surface).
    unreachable : float
        The RMS of the part of the target no pose can reach (outside the range of the coordinates), the same
        unit: the model's error, where ``rms`` beyond it is the fit's.
    condition : float
        The condition number of the data's Jacobian at the pose (inf: the data cannot determine it).
    unobserved : list of int
        Cage vertices the data cannot see: they follow the regulariser alone.
    min_area : float
        The smallest face area of the pose over its rest area (2D: edge length).
    """

    target: str
    output: str
    iterations: int
    converged: bool
    regularize: float
    rms: float
    max: float
    unreachable: float
    condition: float
    unobserved: list[int]
    min_area: float

    def as_dict(self) -> dict:
        """This fit in the ``gcdeform.fit/1`` document (a number that is not finite as null: JSON has none)."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in self.__dict__.items()}


@dataclass
class FitResult:
    """What :func:`fit_files` wrote.

    Attributes
    ----------
    outputs : list of str
        The pose files written, in order (one ``.npy`` stack for a sequence into one ``.npy`` name).
    frames : list of FitFrame
        Each target's fit.
    warnings : list of str
        The warnings the call gave, each once.
    poses : (K, V, d) ndarray
        The fitted poses.
    """

    outputs: list[str]
    frames: list[FitFrame]
    warnings: list[str] = field(default_factory=list)
    poses: np.ndarray | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """Every fit converged."""
        return all(f.converged for f in self.frames)

    def as_dict(self) -> dict:
        """The command's JSON document, ``gcdeform.fit/1``."""
        return dict(schema="gcdeform.fit/1", outputs=self.outputs, frames=[f.as_dict() for f in self.frames],
                    warnings=self.warnings)


# ---------------------------------------------------------------------------------------------- inputs

def read_targets(paths, b, frame_range=None):
    """Targets from files -> ((K, N, d) stack, stems, labels, (fps, up_axis, meters_per_unit) the animations
    state): meshes or point files with the bound mesh's vertex count and order, ``.npy`` arrays (N, d) /
    (K, N, d), or the mesh's animation (a point cache, a USD stage, an animated glTF: a target per frame,
    ``frame_range`` selecting which; a file that records faces must have the mesh's)."""
    from ..io import read_mesh
    from ..io.points import read_npy_array
    from ..poses import match_pose_faces

    n, d = b.points, b.dim
    stacks, stems, labels, animations = [], [], [], []
    frame_range = parse_frame_range(frame_range)
    for p in expand_patterns(paths):
        anim = read_animation(p, n, frame_range, "the bound mesh")
        if anim is not None:
            a, tags = anim.positions, anim.tags
            animations.append(anim)
            if anim.polygons is not None and len(anim.polygons) and len(b.mesh_faces):
                try:
                    match_pose_faces(b.mesh_faces, anim.polygons)
                except PoseError as e:
                    raise PoseError(f"{p}: the target's faces differ from the bound mesh's: {e}") from None
        elif p.lower().endswith(".npy"):
            a = read_npy_array(p)
            a = a[None] if a.ndim == 2 else a
            if a.ndim != 3 or not len(a):
                raise MeshIOError(f"{p}: a target is (N, {d}) or a stack (K, N, {d}) with K >= 1, got shape {a.shape}")
        elif p.lower().endswith(".stl"):
            raise MeshIOError(f"{p}: STL keeps no vertex order (each triangle has its own corners); give the target "
                              "as .ply, .obj, .off, .glb or .npy, or fit it as a surface target (surface)")
        else:
            a = read_mesh(p, merge=True).vertices[None]
        if a.shape[1] != n:
            raise MeshIOError(f"{p}: the target has {a.shape[1]} vertices, the bound mesh {n}: a target must have "
                              "the bound mesh's vertices in its order (for another topology use --surface)")
        a = _planar(a, d, p)
        if not np.isfinite(a).all():
            raise MeshIOError(f"{p}: the target holds NaN or inf")
        _near(a, b, p)
        stacks.append(a)
        stem = os.path.splitext(os.path.basename(p))[0]
        stems += [stem] * len(a)
        labels += pose_labels(p, len(a), tags if anim is not None else None)
    check_frame_range(frame_range, bool(animations))
    return np.concatenate(stacks), stems, labels, stated(animations)


def _near(a, b, path):
    """Refuse positions beyond :data:`gcdeform.arrays.FAR` cage sizes of the cage (unit-frame squares
    would overflow)."""
    from ..arrays import FAR, unit_frame

    center, scale = unit_frame(b.cage_vertices)
    with np.errstate(over="ignore", invalid="ignore"):
        far = ~(np.abs((a - center) / scale) <= FAR).all(axis=-1)
    if far.any():
        raise MeshIOError(f"{path}: a position lies more than {FAR:.0e} cage sizes from the cage: too far to fit")


def expand_patterns(paths):
    """Paths, with a quoted shell pattern (``'frames/f*.ply'``) that names no file expanded, sorted."""
    import glob

    out = []
    for p in map(os.fspath, paths):
        if not os.path.lexists(p) and glob.has_magic(p):
            found = sorted(glob.glob(p))
            if not found:
                raise MeshIOError(f"{p}: the pattern matches no file")
            out += found
        else:
            out.append(p)
    return out


def _planar(a, d, path):
    if a.shape[2] == d:
        return np.asarray(a, dtype=np.float64)
    if d == 2 and a.shape[2] == 3:
        return np.ascontiguousarray(a[..., :2], dtype=np.float64)
    raise MeshIOError(f"{path}: a target of dimension {a.shape[2]} for a {d}D bind")


def read_markers(path, dim):
    """A markers file -> ``(where, targets)``: ``where`` (M,) int vertex indices or (M, d) rest positions.

    CSV (a header optional): ``index,x,y,z`` or ``rest_x,rest_y,rest_z,x,y,z`` per line (2D: two numbers
    each). JSON: a list of ``{"vertex": i, "target": [x, y, z]}`` or ``{"rest": [...], "target": [...]}``.
    """
    p = os.fspath(path)
    try:
        with open(p, encoding="utf-8") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as e:
        raise MeshIOError(f"{p}: cannot read the markers: {e}") from None
    rows = []
    try:
        if p.lower().endswith(".json"):
            for m in json.loads(text):
                rows.append(([m["vertex"]] if "vertex" in m else list(m["rest"])) + list(m["target"]))
        else:
            first = True
            for line in text.splitlines():
                cells = [c.strip() for c in line.replace(";", ",").split(",") if c.strip()]
                if not cells or line.lstrip().startswith("#"):
                    continue
                try:
                    rows.append([float(c) for c in cells])
                except ValueError:
                    if not first:
                        raise ValueError(f"not numbers: {line.strip()[:60]!r}") from None
                first = False  # a header, if any, is the first line
        if len({len(r) for r in rows}) > 1:
            raise ValueError("rows of different lengths")
        arr = np.array(rows, dtype=np.float64)
    except (ValueError, KeyError, TypeError) as e:
        raise MeshIOError(f"{p}: bad markers ({e}); expected index,x,y,z or rest_x,rest_y,rest_z,x,y,z lines, or "
                          "JSON [{\"vertex\": i, \"target\": [x, y, z]}, ...]") from None
    if arr.ndim != 2 or arr.shape[1] not in (1 + dim, 2 * dim) or len(arr) == 0:
        raise MeshIOError(f"{p}: markers need {1 + dim} (vertex index and target) or {2 * dim} (rest position "
                          f"and target) numbers per row, got {arr.shape[1] if arr.ndim == 2 else 0}")
    if not np.isfinite(arr).all():
        raise MeshIOError(f"{p}: the markers hold NaN or inf")
    if arr.shape[1] == 1 + dim:
        idx = arr[:, 0]
        if np.any(idx != np.round(idx)):
            raise MeshIOError(f"{p}: a marker's vertex index is not an integer")
        return idx.astype(np.int64), arr[:, 1:]
    return arr[:, :dim], arr[:, dim:]


def parse_vertices(spec, count, what="fixed"):
    """A vertex list ``"0,4,7-9"`` (or a sequence of int) -> sorted unique (M,) int64, each in [0, count)."""
    if spec is None:
        return np.zeros(0, np.int64)
    items = []
    parts = spec.split(",") if isinstance(spec, str) else list(spec)
    for part in parts:
        try:
            if isinstance(part, str) and "-" in part.strip()[1:]:
                a, b = (int(t) for t in part.split("-", 1))
                span = (a, b)
            elif str(part).strip():
                if isinstance(part, (float, np.floating)) and part != int(part):
                    raise ValueError(part)
                a = b = int(part)
                span = None
            else:
                continue
        except (ValueError, TypeError):
            raise OptionError(f"{what} must be cage vertex indices like 0,4,7-9, got {spec!r}") from None
        if span is not None and not 0 <= a <= b < count:
            raise OptionError(f"{what}: {part.strip()} is not a range of cage vertices (0..{count - 1})")
        items += list(range(a, b + 1)) if span is not None else [a]
    if not items:
        raise OptionError(f"{what} names no vertex: {spec!r}")
    v = np.unique(np.asarray(items, dtype=np.int64))
    if len(v) and (v.min() < 0 or v.max() >= count):
        raise OptionError(f"{what}: vertex {int(v.max() if v.max() >= count else v.min())} is not a cage vertex "
                          f"(0..{count - 1})")
    if len(v) == count:
        raise OptionError(f"{what}: every cage vertex is held: nothing is left to fit")
    return v


def read_weights(path, n):
    """Per-vertex weights (N,) >= 0 from a ``.npy`` or a text file (one number per line)."""
    from ..io.points import read_npy_array

    p = os.fspath(path)
    try:
        w = read_npy_array(p) if p.lower().endswith(".npy") else np.loadtxt(p, dtype=np.float64, ndmin=1)
    except (OSError, ValueError) as e:
        raise MeshIOError(f"{p}: cannot read the weights: {e}") from None
    w = np.asarray(w, dtype=np.float64).reshape(-1)
    if len(w) != n:
        raise MeshIOError(f"{p}: {len(w)} weights for the bound mesh's {n} vertices")
    if not (np.isfinite(w).all() and (w >= 0).all() and w.sum() > 0):
        raise MeshIOError(f"{p}: weights must be finite, >= 0 and not all 0")
    return w


# ---------------------------------------------------------------------------------------------- outputs

def pose_faces(b):
    """The rest cage's faces as its file had them: polygons (or 2D edges), unflipped."""
    rest = RestCage.of_bind(b)
    faces = list(b.split.polygons) if b.split is not None else [np.asarray(f) for f in b.cage_faces]
    if rest.flipped and b.dim == 3:
        faces = [np.asarray(f)[::-1] for f in faces]
    return faces


def check_pose_output(name, dim):
    from ..io import WRITE_FORMATS

    ext = os.path.splitext(name)[1].lower()
    if ext in CACHE_OUTPUTS:
        return writable_formats([name])  # a USD stage needs its extra: said before any work
    if dim == 2 and ext != ".npy":
        raise OptionError(f"{name}: a 2D pose is written as .npy (V, 2) or as a point cache")
    if ext not in WRITE_FORMATS or ext in (".stl", ".xyz", ".glb", ".gltf"):
        raise OptionError(f"{name}: a pose is written as .obj, .ply, .off (the cage's polygons) or .npy, and poses "
                          f"as a point cache ({' '.join(CACHE_OUTPUTS)})")


def write_cage_cache(name, poses, faces, fps, options):
    """Poses (K, V, d) as one point cache of the cage (:mod:`gcdeform.io.cache`; USD: with the polygons)."""
    poses = as_3d(poses)
    if name.lower().endswith(USD_OUTPUTS):
        from ..io.usd import UsdCacheWriter

        writer = UsdCacheWriter(name, points=poses.shape[1], frames=len(poses), fps=fps, faces=faces,
                                up_axis=options.up_axis, meters_per_unit=options.meters_per_unit)
    else:
        from ..io.cache import PointCacheWriter

        writer = PointCacheWriter(name, points=poses.shape[1], frames=len(poses), fps=fps)
    with writer as w:
        w.write(poses)


def write_pose(run, name, poses, faces, fps=24.0, options=None):
    """Write one pose (V, d) as a cage file, or a (K, V, d) stack as one ``.npy`` or point cache, atomically."""
    from ..io import write_mesh
    from ..io.atomic import atomic_write

    if name.lower().endswith(CACHE_OUTPUTS):
        return write_cage_cache(name, np.asarray(poses).reshape(-1, *np.shape(poses)[-2:]), faces, fps, options)
    if name.lower().endswith(".npy"):
        with atomic_write(name, "wb") as fh:
            np.save(fh, np.ascontiguousarray(poses), allow_pickle=False)
        return
    run.warn(write_mesh(name, poses, faces=faces))


# ---------------------------------------------------------------------------------------------- the job

def _gather(b, rows):
    """Coordinate rows ``rows`` (M,) of a bind, read chunk by chunk."""
    phi = np.empty((len(rows), b.phi.shape[1]))
    psi = np.empty((len(rows), b.psi.shape[1]))
    for r in np.unique(rows):
        p, s = b.rows(int(r), int(r) + 1)
        phi[rows == r], psi[rows == r] = p[0], s[0]
    return phi, psi


def _marker_rows(b, where, path):
    """The markers' coordinate rows: the bind's rows of vertex markers, or the coordinates of rest positions
    (computed as bind computes them)."""
    if where.ndim == 1:
        if where.min() < 0 or where.max() >= b.points:
            bad = int(where.max() if where.max() >= b.points else where.min())
            raise OptionError(f"{path}: marker vertex {bad} is not a vertex of the bound mesh (0..{b.points - 1})")
        return _gather(b, where), b.mesh_vertices[where, :b.dim]
    from ..coordinates import bind_kind

    exterior = b.extra.get("exterior")
    exit_faces = "auto" if exterior is not None and np.any(exterior) else None
    phi, psi, _ = bind_kind(b.kind, where, b.cage_vertices, b.cage_faces, exit_faces=exit_faces, split=b.split)
    return (phi, psi), where


@outputs_together
def fit_files(bind: PathLike, targets: Sequence[PathLike] | PathLike, output: PathLike, *,
              markers: PathLike | None = None, surface: PathLike | None = None, start: PathLike | None = None,
              regularize: float | str = "auto", fixed: str | Sequence[int] | None = None,
              weights: PathLike | None = None, temporal: float = 0.0, frame_range: str | slice | None = None,
              fps: float | None = None, up_axis: str | None = None, meters_per_unit: float | None = None,
              force: bool = True,
              memory: Memory = None, events: Events | None = None) -> FitResult:
    """Fit the cage pose that best produces each target: the inverse of :func:`apply_files`.

    Parameters
    ----------
    bind : path
        The bind file.
    targets : path or sequence of paths
        Meshes (any format ``apply`` writes but STL, which keeps no vertex order) or ``.npy`` arrays
        with the bound mesh's vertices in its order: one pose each (a (K, N, d) ``.npy`` gives K, an
        animation of the mesh (``.pc2``, ``.mdd``, a USD stage, an animated ``.glb``) one per frame,
        ``frame_range`` choosing which; the faces of one that records them must be the mesh's).
        Several are a sequence, each fit started from the last two. A shell pattern that names no file
        (``'frames/f*.ply'``) is expanded, sorted. Empty (``[]``) with ``markers`` or ``surface``.
    output : path
        The pose file (``.obj``, ``.ply``, ``.off``: the rest cage's polygons; ``.npy``), a ``{stem}`` /
        ``{index}`` pattern for several, or one ``.npy`` name for a (K, V, d) stack (which ``apply``
        takes as K poses), or one point-cache name (``.pc2``, ``.mdd``, ``.usd*``: every pose a frame, at
        ``fps``; a USD stage states ``up_axis`` and ``meters_per_unit``; each by default what the target
        animations state, as in :func:`apply_files`).
    markers : path, optional
        Instead of targets: a CSV or JSON of (vertex index or rest position, target position)
        (:func:`read_markers`).
    surface : path, optional
        Instead of targets: a surface of any topology (a scan, a remesh) to fit the bound mesh onto by
        iterated closest points.
    start : path, optional
        A pose to start from (default: the best similarity of the rest cage; for ``surface``, the rest cage,
        or the markers' fit if ``markers`` are given).
    regularize : float or "auto"
        lambda, the weight of the as-similar-as-possible prior on the cage. ``auto``: 0 where a pose
        reproduces the target (no more than 1e-6 of it beyond every pose's reach, and a fit of 8 steps or
        fewer reaching the rest to 1e-9: :func:`gcdeform.fitting.solve_target`), else
        :data:`gcdeform.fitting.DEFAULT_REGULARIZE`.
    fixed : str or sequence of int, optional
        Cage vertices held at rest (``"0,4,7-9"``).
    weights : path, optional
        Per-vertex weights of the targets (``.npy`` or text, N numbers >= 0).
    temporal : float
        mu, the weight of a sequence's smoothness: each frame's pose is drawn towards the last two poses
        extrapolated (the pose a constant velocity gives: no lag), as ``mu / V sum_i |v'_i - v^_i|^2`` in
        the unit frame beside the data's mean squared residual. 0: none; 1e-4 to 1e-2 smooth jitter.
        With ``regularize="auto"`` a frame a pose reproduces exactly is not smoothed.
    force : bool
        Replace existing outputs.
    memory : int or str, optional
        The memory budget (bytes or e.g. ``"2GB"``). A bind whose coordinates do not fit it five times over
        is read chunk by chunk (targets only: a surface fit then refuses).
    events : Events, optional

    Returns
    -------
    FitResult

    Examples
    --------
    >>> import gcdeform, tempfile, os
    >>> from gcdeform.data import example
    >>> d = tempfile.mkdtemp()
    >>> b = gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"), os.path.join(d, "arm.npz"))
    >>> a = gcdeform.apply_files(b.output, [example("arm_cage_pose1.obj")], os.path.join(d, "posed.ply"))
    >>> f = gcdeform.fit_files(b.output, a.outputs, os.path.join(d, "pose.obj"))
    >>> f.frames[0].rms < 1e-10, f.frames[0].regularize
    (True, 0.0)
    """
    from ..budget import memory_budget
    from ..fitting import Surface

    run = Run(events)
    output = os.fspath(output)
    early_folder_check(output)
    budget = memory_budget(memory)
    regularize, temporal = check_options(regularize, temporal)
    paths: list[str] = expand_patterns([targets] if isinstance(targets, (str, os.PathLike)) else targets)
    if not output:
        raise OptionError("no output given: name the pose file")
    if paths and (markers is not None or surface is not None):
        raise OptionError("give targets, or markers, or a surface (with markers or a start pose), not several")
    if not paths and markers is None and surface is None:
        raise OptionError("no targets given (nor markers, nor a surface)")
    if weights is not None and markers is not None and surface is None:
        raise OptionError("weights weigh a target's or a surface fit's points; markers have none")
    b = load_bind(bind)
    if surface is not None and not in_memory(b, budget):
        raise OptionError(f"a surface fit holds the coordinates and their factor in memory: "
                          f"{coordinate_bytes(b) * 5 / 2**20:.0f} MB, beyond the budget of {budget / 2**20:.0f} MB; "
                          "raise memory")
    # checked now, before any work; taken again from the targets, once read, where the options leave them open
    options, asked_fps = CacheOptions(up_axis, meters_per_unit), fps
    options.checked()
    fps = 24.0 if fps is None else check_fps(fps)
    rest = RestCage.of_bind(b)
    held = parse_vertices(fixed, len(b.cage_vertices))
    w = read_weights(weights, b.points) if weights is not None else None
    start_pose = read_poses([start], rest)[0][0] if start is not None else None
    inputs = [os.fspath(bind), *paths, *(os.fspath(x) for x in (markers, surface, weights, start) if x is not None)]

    marker_data = None
    if markers is not None:
        where, goal = read_markers(markers, b.dim)
        if len(goal) < b.dim:
            raise MeshIOError(f"{markers}: {len(goal)} marker(s); a fit needs at least {b.dim}, not on one line "
                              "(30 spread over the mesh fit well: see the fit guide)")
        marker_data = (_marker_rows(b, where, os.fspath(markers)), goal)
    surf = None
    if surface is not None:
        from ..io import read_mesh

        m = read_mesh(os.fspath(surface), merge=True)
        try:
            surf = Surface(*check_surface((m.vertices, m.faces), b.dim))
        except OptionError as e:
            raise MeshIOError(f"{surface}: {e}") from None

    if paths:
        stack, stems, labels, (given_fps, given_up, given_unit) = read_targets(paths, b, frame_range)
        fps = check_fps(asked_fps if asked_fps is not None else given_fps or 24.0)  # the targets' rate, if given
        options = options.checked(given_up, given_unit)
    else:
        options = options.checked()
        given = surface if surface is not None else markers
        assert given is not None  # checked above
        source = os.fspath(given)
        stack, stems, labels = None, [os.path.splitext(os.path.basename(source))[0]], [source]
    k = len(labels)
    one_stack = "{" not in output and (output.lower().endswith(".npy") and k > 1 or
                                       output.lower().endswith(CACHE_OUTPUTS))
    if k > 1 and not one_stack and "{" not in output:
        raise OptionError(f"{output}: {k} targets need an output pattern with {{stem}} or {{index}} (e.g. "
                          "'poses/{stem}.obj'), or one .npy name for a (K, V, d) stack that apply takes as K poses, "
                          "or one point cache (.pc2 .mdd .usd)")
    names = [output] if one_stack else output_names(output, stems, k > 1)
    for name in names:
        check_pose_output(name, b.dim)
    check_outputs(names, inputs, force)

    poses, frames = fit_poses(run, b, stack, labels, markers=marker_data, surface=surf, start=start_pose,
                              regularize=regularize, fixed=held, weights=w, temporal=temporal, budget=budget)
    for i, f in enumerate(frames):
        f.output = names[0] if one_stack else names[i]
    faces = pose_faces(b)
    if one_stack:
        write_pose(run, names[0], np.stack(poses), faces, fps, options)
    else:
        for name, pose in zip(names, poses, strict=True):
            write_pose(run, name, pose, faces)
    return FitResult(outputs=names, frames=frames, warnings=run.warnings, poses=np.stack(poses))


#: A surface fit ending farther than this from its surface (RMS, of the diagonal) warns.
SURFACE_WARN = 1e-3


def check_options(regularize, temporal):
    """``(regularize, temporal)`` checked: ``"auto"`` or a number >= 0, and a number >= 0."""
    if not (isinstance(regularize, str) and regularize == "auto"):
        try:
            regularize = float(regularize)
        except (TypeError, ValueError):
            raise OptionError(f"regularize must be 'auto' or a number >= 0, got {regularize!r}") from None
        if not (np.isfinite(regularize) and regularize >= 0):
            raise OptionError(f"regularize must be 'auto' or a number >= 0, got {regularize!r}")
    try:
        temporal = float(temporal)
    except (TypeError, ValueError):
        temporal = float("nan")
    if not (np.isfinite(temporal) and temporal >= 0):
        raise OptionError(f"temporal must be a number >= 0, got {temporal!r}")
    return regularize, temporal


def check_surface(surface, dim):
    """A surface target ``(vertices (n, 3), triangles (m, 3))`` checked: finite, triangles indexing them."""
    if dim != 3:
        raise OptionError("a surface target is for a 3D bind")
    try:
        v, f = surface
        v = np.asarray(v, dtype=np.float64)
        f = np.asarray(f)
    except (TypeError, ValueError):
        raise OptionError("a surface target is (vertices (n, 3), triangles (m, 3))") from None
    if v.ndim != 2 or v.shape[1] != 3 or not len(v) or not np.isfinite(v).all():
        raise OptionError(f"a surface needs finite (n, 3) vertices, got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not len(f) or not np.issubdtype(f.dtype, np.integer) or \
            f.min() < 0 or f.max() >= len(v):
        raise OptionError(f"a surface needs (m, 3) triangles indexing its {len(v)} vertices (a mesh, not a point "
                          "set; quads triangulated)")
    return v, f.astype(np.int64)


def coordinate_bytes(b):
    return b.points * (b.phi.shape[1] + b.psi.shape[1]) * 8


def in_memory(b, budget):
    """Whether a fit in memory fits the budget: the coordinates as read, in the unit frame (float64), Q, and
    the factorisation's copy: five times their float64 bytes (measured: bench/NOTES.md)."""
    return budget is None or 5 * coordinate_bytes(b) <= budget


def fit_poses(run, b, stack, labels, *, markers=None, surface=None, start=None, regularize="auto", fixed=(),
              weights=None, temporal=0.0, budget=None):
    """The fits of one job: ``(poses [(V, d)], frames [FitFrame])`` for a bind record ``b`` and

    - ``stack`` (K, N, d) targets, fitted in order, each started from the last (the first from ``start``
      or the best similarity), or
    - ``markers`` ``((phi, psi), rest positions)`` and their targets, and/or
    - ``surface`` (:class:`gcdeform.fitting.Surface`), started from the markers' fit, ``start`` or the rest.

    Targets of a bind whose coordinates do not fit ``budget`` (bytes) twice are fitted from the coordinates
    read chunk by chunk: one pass projects every target (TSQR), one computes the residuals.
    """
    from ..arrays import bounding_diagonal
    from ..fitting import Fitter, pose_model

    nv = len(b.cage_vertices)
    fixed_mask = np.zeros(nv, bool)
    fixed_mask[np.asarray(fixed, dtype=np.int64)] = True
    model, frame = pose_model(b.cage_vertices, b.cage_faces, b.split, b.kind)
    c, scale = frame
    diagonal = bounding_diagonal(b.mesh_vertices[:, :b.dim])

    def unit(pose):
        x = (np.asarray(pose, dtype=np.float64) - c) / scale
        x[fixed_mask] = model.rest[fixed_mask]
        return x

    frames, poses = [], []
    fitter = None
    if stack is not None and not in_memory(b, budget):
        return _streamed(run, b, stack, labels, model, frame, diagonal, unit, start, regularize, fixed_mask,
                         weights, temporal, budget)
    if stack is not None or surface is not None:
        phi, psi = b.rows(0, b.points)
        fitter = Fitter(model, frame, phi, psi, diagonal, weights)
    update, close = run.progress(len(labels), "fit", unit="target")
    try:
        previous = before = None
        for i, label in enumerate(labels):
            mf = None
            if markers is not None:
                ((mphi, mpsi), where), goal = markers
                mf = Fitter(model, frame, mphi, mpsi, diagonal)
                x0 = unit(mf.start(where, goal) * scale + c if start is None else start)
                fit = mf.fit(goal, x0, regularize=regularize, fixed=fixed_mask)
            if surface is not None:  # from the markers' fit, holding them
                first = fit.pose if markers is not None else (start if start is not None else b.cage_vertices)
                from ..fitting import SURFACE_ROUNDS

                step, done = run.progress(SURFACE_ROUNDS, "surface fit", unit="round")
                try:
                    fit, _ = fitter.fit_surface(surface, unit(first), regularize=regularize, fixed=fixed_mask,
                                                markers=None if mf is None else (mf, goal),
                                                anneal=markers is None and start is None, progress=step)
                finally:
                    done()
                if fit.rms > SURFACE_WARN:
                    run.warn([f"{label}: the fit ends {fit.rms:.3g} of the diagonal from the surface (RMS): it may "
                              "have matched the wrong parts; start closer (start, markers)"])
            elif stack is not None:
                y = stack[i]
                if previous is not None:  # the last poses, or afresh if the target jumped away from them
                    x0 = [warm_start(model, previous, before), unit(fitter.start(b.mesh_vertices[:, :b.dim], y) *
                                                                    scale + c)]
                elif start is not None:
                    x0 = unit(start)
                else:
                    x0 = unit(fitter.start(b.mesh_vertices[:, :b.dim], y) * scale + c)
                anchor = None if previous is None else warm_start(model, previous, before)
                fit = fitter.fit(y, x0, regularize=regularize, fixed=fixed_mask, previous=anchor,
                                 temporal=temporal)
                previous, before = (fit.pose - c) / scale, previous
            frames.append(_frame(run, label, fit, markers is not None and surface is None))
            poses.append(fit.pose)
            update(i + 1)
    finally:
        close()
    return poses, frames


def warm_start(model, previous, before):
    """A sequence's next start: the last two poses extrapolated (a smooth motion's next pose to second
    order), or the last pose where that would pass the area barrier."""
    if before is None:
        return previous
    guess = 2.0 * previous - before
    return guess if model.admissible(guess, previous) else previous


def _frame(run, label, fit, markers_only):
    """A :class:`FitFrame` from a :class:`gcdeform.fitting.Fit`, with its warnings given."""
    from ..fitting import AREA_FLOOR, CONDITION_WARN

    rep = fit.report
    _warn_conditioning(run, label, rep, CONDITION_WARN, markers_only)
    if rep.blocked:
        run.warn([f"{label}: a cage face reached the area floor ({AREA_FLOOR:g} of its rest area) and the fit stopped "
                  f"there, {fit.rms:.3g} of the diagonal from the target (RMS): it may have missed it; start "
                  "closer (start, markers) or raise regularize"])
    elif not rep.converged and rep.rounds:
        run.warn([f"{label}: the surface fit stopped after {rep.rounds} rounds of closest points, its distance "
                  f"still falling ({fit.rms:.3g} of the diagonal, RMS): start closer (start, markers)"])
    elif not rep.converged:
        run.warn([f"{label}: the fit stopped at its iteration limit ({rep.iterations} steps) before converging; "
                  "raise regularize, or start closer (start, markers)"])
    return FitFrame(target=label, output="", iterations=rep.iterations, converged=rep.converged,
                    regularize=fit.regularize, rms=fit.rms, max=fit.max, unreachable=fit.unreachable,
                    condition=rep.condition, unobserved=[int(v) for v in rep.unobserved], min_area=fit.min_area)


def _streamed(run, b, stack, labels, model, frame, diagonal, unit, start, regularize, fixed_mask, weights,
              temporal, budget):
    """:func:`fit_poses` for targets of a bind larger than the budget: the coordinates read chunk by chunk."""
    from .. import fitting
    from ..budget import chunk_rows
    from .apply import stored_chunks

    c, scale = frame
    f, n, d = stack.shape
    width = model.columns + f * d
    rows = max(width, chunk_rows(budget // 2, 3 * width * 8))  # the chunk, stacked under R, and its QR's copy
    r, projections, sums = fitting.streamed_projections(stored_chunks(b, rows), model, frame, stack, weights)
    wsum = float(n if weights is None else weights.sum())
    points = b.mesh_vertices[:, :b.dim]
    reports, previous, before = [], None, None
    update, close = run.progress(f, "fit", unit="target")
    try:
        for i, (z, outside) in enumerate(projections):
            if previous is not None:
                x0 = warm_start(model, previous, before)
            elif start is not None:
                x0 = unit(start)
            else:
                sr, t = fitting.similarity_start(points, stack[i], weights)
                x0 = unit(b.cage_vertices @ sr.T + t)
            rep, lam = fitting.solve_target(model, r, z, x0, outside=outside, weight_sum=wsum,
                                            regularize=regularize, fixed=fixed_mask,
                                            previous=None if previous is None else warm_start(model, previous, before),
                                            temporal=temporal, beyond=outside,
                                            noise=fitting.target_noise(stack[i], c, scale))
            reports.append((rep, lam, outside))
            previous, before = rep.x, previous
            update(i + 1)
    finally:
        close()
    err = fitting.streamed_residuals(stored_chunks(b, rows), model, frame, stack, [r_[0].x for r_ in reports], sums)
    w = np.ones(n) if weights is None else weights
    frames, poses = [], []
    for i, (rep, lam, outside) in enumerate(reports):
        fit = fitting.Fit(pose=c + scale * rep.x, report=rep, regularize=lam,
                          rms=float(np.sqrt(np.sum(w * err[i] ** 2) / wsum)) / diagonal,
                          max=float(err[i].max()) / diagonal,
                          unreachable=float(np.sqrt(outside / wsum)) * scale / diagonal,
                          min_area=float(model.area_ratios(rep.x).min(initial=np.inf)))
        frames.append(_frame(run, labels[i], fit, False))
        poses.append(fit.pose)
    return poses, frames


def _warn_conditioning(run, label, rep, bound, markers_only):
    if markers_only:
        return  # markers alone leave the pose to the regulariser by design (see the docs)
    if rep.condition > bound or len(rep.unobserved):
        what = [f"condition {rep.condition:.2g}" if np.isfinite(rep.condition) else "a rank-deficient fit"]
        if len(rep.unobserved):
            shown = ", ".join(str(int(v)) for v in rep.unobserved[:8])
            what.append(f"cage vertices {shown}{' ...' if len(rep.unobserved) > 8 else ''} unobserved")
        run.warn([f"{label}: the target determines the pose poorly ({'; '.join(what)}): those vertices follow "
                  "the regulariser; add target points near them, hold them with fixed, or raise regularize"])


