"""Reading and checking the inputs of a job: the rest cage (:class:`RestCage`), the mesh's points, the
poses matched against the cage, the coordinate kinds, and the bind file."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..constants import PLANAR_TOL
from ..errors import CageError, MeshIOError, OptionError, PoseError


@dataclass
class RestCage:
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

    @property
    def dim(self):
        return int(self.vertices.shape[1])

    @property
    def scheme(self):
        """How faces of more than three corners were taken: ``split4``, ``fan``, ``bilinear`` or ``none``."""
        return self.split.rule if self.split is not None else "none"

    @property
    def polygon_count(self):
        """The cage file's faces."""
        return len(self.split.polygons) if self.split is not None else int(len(self.faces))

    @property
    def quad_count(self):
        """Of them, bilinear quads."""
        return int(len(self.split.quads)) if self.bilinear else 0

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


def load_cage(path, run, quads=None):
    """A cage file -> :class:`RestCage` (not yet checked); 2-D for polygon cages. ``quads``: how faces of
    more than three corners are split (:data:`gcdeform.polygons.SPLITS`; default
    :func:`gcdeform.polygons.default_split`: ``bilinear`` for triangles and quads)."""
    from ..io import is_polygon_cage_file, read_cage, read_polygon_cage

    if is_polygon_cage_file(path):
        return RestCage(*read_polygon_cage(path))
    try:
        vertices, faces, info = read_cage(path, split=quads or "auto")
    except (CageError, OptionError) as e:  # a face the split cannot take: the file is the input at fault
        raise type(e)(f"{path}: {e}", reason=e.reason) from None
    run.warn(info.warnings)  # each names the file already
    return RestCage(vertices, faces, split=info.split)


def check_exit_faces(exit_faces, rest):
    """Refuse exit faces that name no face of ``rest`` as bind numbers them (its triangles; a bilinear cage's
    quads named are refused as such): the Binder's own checks, run before the cage checks' kernels."""
    if exit_faces is None:
        return
    from ..binders import check_bilinear_exit_faces, exit_candidates

    if rest.bilinear:
        check_bilinear_exit_faces(exit_faces, len(rest.faces), len(rest.split.quads))
    exit_candidates(exit_faces, len(rest.faces))


def checked_cage(path, run, fix_orientation, quads=None, exit_faces=None):
    """Read a cage, refuse what Green Coordinates can't use, warn about the rest: a :class:`RestCage`.
    ``exit_faces`` are checked against it first, before any check that compiles a kernel."""
    rest = load_cage(path, run, quads)
    check_exit_faces(exit_faces, rest)
    return check_rest(rest, run, fix_orientation, path)


def check_rest(rest, run, fix_orientation=False, name=None):
    """Run the cage checks on a :class:`RestCage`: raise :class:`CageError` for an error (prefixed by the
    cage's ``name``), warn about the rest; an inside-out cage is flipped with ``fix_orientation``."""
    prefix = f"{name}: " if name else ""
    dim = rest.dim
    run.kernels(*check_kernels(dim))
    findings = run_checks(rest, run)
    if fix_orientation and any(x.code == "inverted" for x in findings):
        if rest.bilinear:  # the patches turn with their corners' order: split the reversed polygons
            from ..polygons import split_cage

            rest.split = split_cage([p[::-1] for p in rest.split.polygons], len(rest.vertices), rest.split.rule)
            rest.faces, rest.flipped = rest.split.faces, True
        else:
            rest.faces, rest.flipped = rest.faces[:, ::-1].copy(), True
        run.warn(f"{prefix}cage was inside out; its {'edges' if dim == 2 else 'faces'} were flipped")
        findings = [x for x in findings if x.code != "inverted"]
    for x in findings:
        if x.level == "error":
            err = CageError(f"{prefix}{x.message}", reason=x.code)
            err.path = name
            raise err
        if x.level == "warning":
            run.warn(f"{prefix}{x.message}")
    return rest


def use_plain(points, faces, scheduler=None):
    """Whether a job's Green Coordinates are computed by :mod:`gcdeform.plain` (numpy, nothing compiled): at
    most :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face pairs, and not on a cluster."""
    from ..constants import PLAIN_MAX_PAIRS
    from ..distributed import scheduler_address
    from ..plain import small

    return small(points * len(faces), PLAIN_MAX_PAIRS) and scheduler_address(scheduler) is None


def default_quads(quads, kind, exit_faces):
    """The split a bind uses: ``quads`` if given; else ``split4`` for mean value coordinates (no bilinear
    form) and with exit faces (which continue through flat faces; their numbers are split4's, as ``info
    --faces`` lists them); else None, the cage's :func:`gcdeform.polygons.default_split` (bilinear quads)."""
    if quads is not None:
        return quads
    return "split4" if kind != "green" or exit_faces is not None else None


def warn_split_exit_faces(cage, rest, exit_faces, run):
    """Exit faces named by number on a split4 cage: say which numbering they are in (it changed with split4)."""
    if rest.centres is not None and exit_faces is not None and not isinstance(exit_faces, str):
        run.warn(f"{cage}: exit_faces numbers index the {len(rest.faces)} triangles of the split4 split (info_file("
                 f"{cage!r}, faces=True) lists them; quads='fan' numbers the faces as the file has them)")


def run_checks(rest, run):
    """The cage checks of :mod:`gcdeform.analysis.check` on a :class:`RestCage` (as split), with progress over
    the self-intersection test."""
    from ..analysis.check import check_cage, check_polygon_cage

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
        from ..analysis.check import Finding
        from ..kernels.bilinear import folded_quads

        bad = folded_quads(rest.vertices, rest.split.quads)
        if len(bad):
            q = rest.split.quad_polygon[bad]
            findings.append(Finding("error", "folded_quad",
                                    f"{len(bad)} quad(s) fold over as bilinear patches (corner normals against "
                                    f"their mean), e.g. face {int(q[0])}: make them flatter or use quads='split4'",
                                    len(bad)))
    return findings


def load_mesh(path, merge, run):
    from ..io import read_mesh

    m = read_mesh(path, merge=merge)
    run.warn(m.warnings)
    return m


def planar(points, dim, path):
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


def mesh_points(points, cage_vertices, path):
    """The mesh's vertices as a cage of ``cage_vertices`` binds them (:func:`planar`), each within
    :data:`gcdeform.arrays.FAR` cage sizes of the cage: farther, the kernels' unit-frame arithmetic
    would overflow (the library's own check does not know the file)."""
    from ..arrays import FAR, unit_frame

    pts = planar(points, cage_vertices.shape[1], path)
    center, scale = unit_frame(cage_vertices)
    with np.errstate(over="ignore", invalid="ignore"):
        far = ~(np.abs((pts - center) / scale) <= FAR).all(axis=1)
    if far.any():
        more = f" (and {int(far.sum()) - 1} more)" if far.sum() > 1 else ""
        raise MeshIOError(f"{path}: vertex {int(np.flatnonzero(far)[0])}{more} lies more than {FAR:.0e} cage sizes "
                          "from the cage: too far to bind in float64")
    return pts


def with_z(positions, rest):
    """Deformed (..., N, 2) positions of a planar mesh get its constant z back."""
    if positions.shape[-1] == rest.shape[1]:
        return positions
    z = np.broadcast_to(rest[:, 2:3], positions.shape[:-1] + (1,))
    return np.concatenate([positions, z], axis=-1)


def parse_frame_range(text):
    """``"A:B[:STEP]"`` -> ``slice(A, B, STEP)``: frames A, A+STEP, ... before B, counted from 0 in each
    animation file (either end may be left out, and negative ends count from the last, as in Python).

    >>> parse_frame_range("10:"), parse_frame_range(":50:5")
    (slice(10, None, None), slice(None, 50, 5))
    """
    if text is None or isinstance(text, slice):
        return text
    parts = str(text).split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        a, b, *step = (int(x) if x.strip() else None for x in parts)
    except ValueError:
        raise OptionError(f"frame range {text!r}: expected A:B or A:B:STEP (whole numbers, ends optional), "
                          "e.g. 0:100 or 10::2") from None
    if step and step[0] is not None and step[0] < 1:
        raise OptionError(f"frame range {text!r}: the step must be at least 1")
    return slice(a, b, step[0] if step else None)


#: Cage animations read through usd-core (the ``usd`` extra).
USD_INPUTS = (".usd", ".usda", ".usdc", ".usdz")


@dataclass
class Frames:
    """The frames of an animation file that a frame range selects (:func:`read_animation`).

    positions : (K, V, 3) float64; tags : a name per frame, its place in the file and its own number or time
    (``"[11] (frame 12)"``, ``"[4] (t=0.5s)"``, ``"[3] (time 4)"``); polygons : the faces the file records (USD,
    glTF), else None; fps : the selected frames' rate where the file gives times (MDD, USD, glTF; None for
    PC2, which counts frames, or a single frame); up_axis, meters_per_unit : a USD stage's (else None).
    """

    positions: np.ndarray
    tags: list
    polygons: object = None
    fps: float | None = None
    up_axis: str | None = None
    meters_per_unit: float | None = None


def _selected(p, total, frame_range):
    index = np.arange(total)[frame_range if frame_range is not None else slice(None)]
    if not len(index):
        raise PoseError(f"{p}: the frame range selects none of its {total} frames (counted from 0)")
    return index


def _rate(seconds):
    """Frames per second of frames at ``seconds`` (float32 times allowed), if they are evenly spaced."""
    d = np.diff(np.asarray(seconds, dtype=np.float64))
    if len(d) == 0 or not np.all(d > 0) or np.ptp(d) > 1e-4 * d.mean():
        return None
    return float(f"{1 / d.mean():.6g}")


def read_animation(p, count, frame_range, what):
    """A point cache or animation file's frames as :class:`Frames`, or None if ``p`` is no animation (a glTF
    without one is a single cage). ``what`` names what must have ``count`` vertices ("the rest cage"). A
    frame with NaN or inf is refused, naming it."""
    from ..io.cache import cache_format, read_point_cache

    if cache_format(p):
        c = read_point_cache(p)
        if c.positions.shape[1] != count:
            raise PoseError(f"{p}: point cache has {c.positions.shape[1]} vertices, {what} {count}")
        index = _selected(p, len(c.frames), frame_range)
        unit = [f"frame {f:g}" if c.unit == "frame" else f"t={f:g}s" for f in c.frames]
        out = Frames(np.asarray(c.positions[index], dtype=np.float64), [f"[{i}] ({unit[i]})" for i in index],
                     fps=_rate(c.frames[index]) if c.unit == "s" else None)
    elif p.lower().endswith(USD_INPUTS):
        from ..io.usd import read_usd_animation

        u = read_usd_animation(p, count)
        index = _selected(p, len(u.times), frame_range)
        when = ["default time" if np.isnan(t) else f"time {t:g}" for t in u.times]  # nothing time-sampled: one
        polygons = u.polygons if u.orientation != "leftHanded" else [q[::-1] for q in u.polygons]  # as ours
        out = Frames(u.positions[index], [f"[{i}] ({when[i]})" for i in index], polygons,
                     _rate(u.times[index] / u.fps) if len(index) > 1 else None, u.up_axis, u.meters_per_unit)
    elif p.lower().endswith((".glb", ".gltf")):
        from ..io.gltf import read_gltf_animation

        try:
            g = read_gltf_animation(p, count)
        except MeshIOError as e:
            if e.reason == "no_animation":
                return None  # a cage, read as one pose
            raise
        index = _selected(p, len(g.times), frame_range)
        out = Frames(g.positions[index], [f"[{i}] (t={g.times[i]:g}s)" for i in index], g.faces, _rate(g.times[index]))
    else:
        return None
    bad = ~np.isfinite(out.positions).all(axis=2)
    if bad.any():
        k, v = np.argwhere(bad)[0]
        raise PoseError(f"{p}{out.tags[k]}: coordinates contain NaN or inf (first at vertex {v})")
    return out


@dataclass
class PoseFiles:
    """What :func:`read_poses` read, in detail: the poses and, from the animation files among them, the rate,
    up axis and unit length they state (None where they state none, or disagree)."""

    stack: np.ndarray
    stems: list
    labels: list
    sources: list
    fps: float | None = None
    up_axis: str | None = None
    meters_per_unit: float | None = None


def read_poses(paths, rest, frame_range=None, detail=False, warn=None):
    """Deformed cages from files -> ((K,V,d) stack, [stem per pose], [label per pose]), or with
    ``detail=True`` a :class:`PoseFiles`.

    Each file's faces are matched against the rest cage (a :class:`RestCage`;
    :mod:`gcdeform.poses`): its triangles, or for a ``split4`` cage its polygons.
    A label is the file as given, with ``[k]`` appended for the poses of a
    (K,V,d) ``.npy`` stack. A cage animation, a point cache (PC2, MDD), a USD
    stage or a glTF with an animation (:func:`read_animation`), gives a pose
    per frame, labelled with the frame's place in the file and its number or
    time, ``frame_range`` (a slice or ``"A:B[:STEP]"``,
    :func:`parse_frame_range`) selecting which; ``warn`` (a callable) is told
    when an animation's first frame is the rest cage turned by an axis
    conversion (:func:`turned_by`).
    """
    from ..io import is_polygon_cage_file, read_cage, read_cage_stack, read_polygon_cage
    from ..poses import match_pose_faces, match_pose_polygons

    cage_vertices, cage_faces, flipped = rest.vertices, rest.faces, rest.flipped
    frame_range = parse_frame_range(frame_range)

    stacks, stems, labels, source, animations = [], [], [], [], []
    for i, p in enumerate(paths):
        p = os.fspath(p)
        faces = tags = None
        anim = read_animation(p, len(cage_vertices), frame_range, "the rest cage")
        if anim is not None:
            stack, tags, faces = planar_frames(p, anim, rest.vertices), anim.tags, anim.polygons
            animations.append(anim)
            turn = turned_by(rest.vertices, stack[0])
            if turn and warn is not None:
                warn(f"{p}{tags[0]}: is the rest cage turned {turn}: an exporter's axis conversion (Blender's PC2 "
                     "'Convert to Y-up', or an MDD of a rotated object)? The poses are used as they are")
        elif p.lower().endswith(".npy"):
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
        check_poses(rest, stack, f"{p}: ", tags=tags)
        stacks.append(stack)
        stem = os.path.splitext(os.path.basename(p))[0]
        stems += [stem] * len(stack)
        source += [i] * len(stack)
        labels += pose_labels(p, len(stack), tags)
    check_frame_range(frame_range, bool(animations))
    stack = np.concatenate(stacks)
    if not detail:
        return stack, stems, labels
    return PoseFiles(stack, stems, labels, source, *stated(animations))


def stated(animations):
    """``(fps, up_axis, meters_per_unit)`` that the :class:`Frames` of animation files agree on, each None
    where none states it or they differ."""
    def agreed(values):
        values = {v for v in values if v is not None}
        return values.pop() if len(values) == 1 else None

    return (agreed(a.fps for a in animations), agreed(a.up_axis for a in animations),
            agreed(a.meters_per_unit for a in animations))


def planar_frames(p, anim, rest):
    """An animation's (K, V, 3) frames for a rest cage (or mesh) ``rest`` of dimension 2 or 3: a 2D one's
    frames must lie in a plane z = constant (as the file's z of a 2D cage), their z dropped."""
    if rest.shape[1] == 3:
        return anim.positions
    z = anim.positions[..., 2]
    size = float(np.abs(anim.positions[..., :2]).max()) or 1.0
    if np.ptp(z) > PLANAR_TOL * size:
        k = int(np.argmax(np.ptp(z, axis=1)))
        raise PoseError(f"{p}{anim.tags[k]}: a 2D cage's frames lie in a plane z = constant; this one's z spans "
                        f"{np.ptp(z[k]):.3g}")
    return np.ascontiguousarray(anim.positions[..., :2])


def turned_by(rest, frame):
    """How ``frame`` (V, 3) is ``rest`` turned a quarter or half turn about a coordinate axis, through the
    origin, to 1e-4 of the cage's size (``"90 degrees about x"``), else ``""``: what an exporter's axis
    conversion does to a cage animation whose first frame is the rest pose."""
    if rest.shape[1] != 3 or frame.shape != rest.shape:
        return ""
    tol = 1e-4 * float(np.linalg.norm(np.ptp(rest, axis=0)))
    for axis in range(3):
        i, j = [a for a in range(3) if a != axis]
        for quarter in (1, 2, 3):
            c, s = [(0, 1), (-1, 0), (0, -1)][quarter - 1]
            r = np.eye(3)
            r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
            if np.abs(frame - rest @ r.T).max() <= tol:
                return f"{90 * quarter} degrees about {'xyz'[axis]}"
    return ""


def pose_labels(p, count, tags=None):
    """The labels of the ``count`` poses of file ``p``: the file; ``FILE[k]`` for a stack's; ``FILE`` and each
    frame's tag (:func:`read_animation`) for an animation's."""
    if tags is not None:
        return [f"{p}{t}" for t in tags]
    return [p] if count == 1 else [f"{p}[{k}]" for k in range(count)]


def check_frame_range(frame_range, animated):
    """A frame range needs an animation file among the inputs."""
    if frame_range is not None and not animated:
        raise OptionError("a frame range selects frames of a point cache or animation (.pc2 .mdd .usd .glb); none "
                          "given")


def check_poses(rest, stack, prefix="", tags=None):
    """Refuse poses (K, V, d) of a :class:`RestCage` with a collapsed face (or 2D edge), which has no normal,
    or a bilinear quad folded over; ``prefix`` names where they come from,
    ``tags`` (one per pose) which frame of an animation."""
    from ..poses import collapsed_cells

    def of(k):
        if tags is not None:
            return f" at {tags[k]}"
        return f" (cage {k} of the stack)" if len(stack) > 1 else ""

    cells = rest.faces
    bad = collapsed_cells(*rest.surface(stack)) if rest.bilinear else collapsed_cells(rest.points(stack), cells)
    if len(bad):
        k, j = bad[0]
        what = "face" if cells.shape[1] == 3 else "edge"
        where = of(k)
        raise PoseError(rest.file_faces(f"{prefix}deformed cage has {len(bad)} collapsed {what}(s), e.g. {what} {j}"
                                        f"{where}; a {what} needs a normal"))
    if rest.bilinear:
        from ..kernels.bilinear import folded_quads

        for k, pose in enumerate(stack):
            folds = folded_quads(pose, rest.split.quads)
            if len(folds):
                raise PoseError(f"{prefix}deformed cage folds {len(folds)} bilinear quad(s) over (a corner normal "
                                f"against their mean), e.g. face {int(rest.split.quad_polygon[folds[0]])} of the "
                                f"file" + of(k))


def parse_kinds(kinds):
    from ..binders import KINDS

    chosen = [k.strip() for k in (kinds.split(",") if isinstance(kinds, str) else kinds) if k.strip()]
    bad = [k for k in chosen if k not in KINDS]
    if bad or not chosen:
        raise OptionError(f"unknown coordinate kind(s) {', '.join(bad) or '(none)'}; choose from {', '.join(KINDS)}",
                          reason="kinds")
    return chosen


def kernel_module(kind, dim, gradients=False):
    """The kernel (``module.function``) that computes ``kind`` coordinates, or their gradients, for a ``dim``-D cage."""
    if kind == "mvc":
        return "mvc._gradient_kernel" if gradients else "mvc._kernel"
    return "green2d._kernel" if dim == 2 else ("gradients3d._gradient_kernel" if gradients else "green3d._kernel")


def check_kernels(dim):
    """The kernels the cage checks run: winding numbers, and the self-intersection test in 3D."""
    return ("green2d._kernel",) if dim == 2 else ("green3d._kernel", "intersect")


def cage_dim(path):
    """2 for a polygon (2D) cage file, else 3, from the file's kind alone."""
    from ..io import is_polygon_cage_file

    return 2 if is_polygon_cage_file(path) else 3


def kinds_for_dim(kinds, dim):
    """Refuse, before any work, a kind that the cage's dimension does not have."""
    if dim == 2 and "mvc" in kinds:
        raise OptionError("mean value coordinates are implemented for 3D cages only; a 2D cage takes "
                          "Green Coordinates only", reason="mvc_2d")


def load_bind(coords):
    """The bind file ``coords``, read lazily."""
    from .. import bindfile

    return bindfile.load(coords, lazy=True)
