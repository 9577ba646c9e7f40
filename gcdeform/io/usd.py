"""USD point caches: a deformed mesh's animation written as one stage, a cage's animation read as poses.

Writing (:class:`UsdCacheWriter`) puts the topology (``faceVertexCounts``,
``faceVertexIndices``, UVs) in the stage once and the positions, extents and
normals of each frame as time samples ``start .. start + K - 1``; the stage's
``timeCodesPerSecond`` and ``framesPerSecond`` are the given fps, so a time code
is a frame number. The stage is ``/Root`` (an ``Xform``, the default prim) with
``/Root/Mesh`` (a ``UsdGeom.Mesh``, ``subdivisionScheme = "none"``: the cache is
a render mesh, not a subdivision cage) or, for a point set, ``/Root/Points``
(a ``UsdGeom.Points``) under it. It passes usd-core's validators
(``pxr.UsdValidation``) with no error.

The format follows the extension: ``.usdc`` binary crate, ``.usda`` text,
``.usd`` binary crate (even when ``USD_DEFAULT_FILE_FORMAT`` says usda). The file is
written under a temporary name next to it and renamed into place with the
current output batch (:mod:`gcdeform.io.atomic`): it appears only complete, and
an exception leaves nothing.

*Memory.* A crate file is saved after every block: usd-core appends the new
samples to the file and keeps no copy of the ones already saved (the file's
inode is kept, the bytes written per save are the block's), so the writer holds
one block in float32 (USD's own arrays) beside the caller's block, whatever the
number of frames. Measured (usd-core 26.11, 1M vertices, 2M random triangles,
100 frames in blocks of 10 float32 frames): RSS 70 MB before, 233 MB after the
topology was written (a transient 372 MB peak while usd-core compresses the 6M
indices), 210 MB through the frames, peak 415 MB; 1.2 GB written. Without the
saves the samples stay in memory (peak 1.4 GB). A text layer (``.usda``) holds
every sample until it is written at the end: :func:`usda_bytes_estimate` says
what that needs, in memory and on disk.

*Speed.* Same run, same folder, 1M vertices x 100 frames: ``numpy.save`` of the
(100, 1M, 3) float32 array plus fsync 0.9-1.5 s (3.7 s when the page cache was
cold), this writer 1.4-1.9 s from float64 blocks of 10 (fsync included, with a
1000 x 1000 grid's faces); ``.usda`` 47 s and 3.7 GB. The time goes to
usd-core's save (~0.8 s, numpy.save's own cost), the copy into USD's arrays
(their 4 KiB pages: ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` halves it), the
extents and the fsync.

Reading (:func:`read_usd_animation`) takes one Mesh (or Points) prim's points at
each of its time codes in world space (the points times the prim's
local-to-world matrix at that time), the frames being the union of the time
samples of ``points`` and of the transforms of the prim and its ancestors.

Example
-------
>>> import numpy as np, tempfile, os
>>> rest = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
>>> tets = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
>>> path = os.path.join(tempfile.mkdtemp(), "anim.usdc")  # doctest: +SKIP
>>> with UsdCacheWriter(path, points=4, frames=3, fps=24.0, faces=tets) as w:  # doctest: +SKIP
...     w.write(np.stack([rest + [t, 0, 0] for t in range(3)]))
>>> anim = read_usd_animation(path, vertex_count=4)  # doctest: +SKIP
>>> anim.positions.shape, anim.times.tolist(), anim.fps, anim.prim  # doctest: +SKIP
((3, 4, 3), [0.0, 1.0, 2.0], 24.0, '/Root/Mesh')
"""

import dataclasses
import os

import numpy as np

from .._optional import require
from ..errors import MeshIOError
from . import atomic
from ._common import check_file, ext_of, one_line

#: Bytes of unsaved samples after which a crate writer saves (memory against the tables' copies in the file).
SAVE_BYTES = 64 * 2**20
#: The extensions written and their Sdf file format ids.
FORMATS = {".usdc": "usdc", ".usda": "usda", ".usd": "usd"}
_UP = ("Y", "Z")
_DOC = "gcdeform point cache: deformed positions per frame (Green-coordinate cage deformation)"


def require_usd(what):
    """usd-core's ``pxr``, or :class:`MissingDependencyError` naming the ``usd`` extra (``what`` needs it)."""
    return require("pxr", extra="usd", what=what, package="usd-core")


def _pxr(what):
    """The pxr modules used here, or :class:`MissingDependencyError` naming the ``usd`` extra."""
    require_usd(what)
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    return Usd, UsdGeom, Sdf, Vt, Gf


# ----------------------------------------------------------------------------- writing


def usda_bytes_estimate(points, frames, *, normals=0):
    """What a ``.usda`` cache of ``frames`` frames of ``points`` vertices needs: ``(memory, disk)`` in bytes.

    A text layer holds every time sample in memory until it is saved at the end:
    ``frames * (points + normals) * 12`` bytes of float32 (``normals`` is the
    normals per frame: ``points`` for vertex normals, the corner count for
    face-varying ones, 0 without), plus usd-core's own ~35% while printing it
    (measured: 1.35x the samples' bytes over the process's base). On disk each
    coordinate is ~12.5 characters (float32 printed shortest-round-trip, with
    separators): ``disk = 3.2 * memory_samples``. Topology is not counted (it is
    written once and small beside the frames).

    Parameters
    ----------
    points, frames : int
        Vertices per frame and frames.
    normals : int, optional
        Normals per frame (0: none).

    Returns
    -------
    (memory, disk) : tuple of int
        Peak extra memory over the process's base, and the file's size, both
        approximate (within ~15%).

    Examples
    --------
    >>> mem, disk = usda_bytes_estimate(1_000_000, 100)
    >>> round(mem / 1e9, 2), round(disk / 1e9, 1)
    (1.62, 3.8)
    """
    samples = int(frames) * (int(points) + int(normals)) * 12
    return int(1.35 * samples), int(3.2 * samples)


def _format_of(path):
    ext = ext_of(path)
    if ext not in FORMATS:
        raise MeshIOError(f"{path}: a USD cache is .usdc, .usda or .usd, not {ext or 'no extension'!r}")
    return FORMATS[ext]


def _polygons(faces, n):
    """``faces`` (a list of index arrays, or an (F,k) int array) as (counts, indices) int32, checked in 0..n-1.

    One int32 copy of the indices is made (an (F,k) integer array is checked in place)."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        counts = np.full(len(faces), faces.shape[1], np.int32)
        flat = faces.reshape(-1)
    else:
        polys = [np.asarray(p).reshape(-1) for p in faces]
        counts = np.array([len(p) for p in polys], np.int32)
        flat = np.concatenate(polys) if polys else np.zeros(0, np.int32)
    if flat.size and flat.dtype.kind not in "iu":
        if flat.dtype.kind != "f" or not np.array_equal(flat, np.round(flat)):
            raise ValueError("faces: indices must be integers")
    if len(counts) and counts.min() < 3:
        f = int(np.argmin(counts))
        raise ValueError(f"faces: face {f} has {counts[f]} corners; a polygon has at least 3")
    if flat.size and (flat.min() < 0 or flat.max() >= n):
        bad = int(np.flatnonzero((flat < 0) | (flat >= n))[0])
        raise ValueError(f"faces: corner {bad} is vertex {flat[bad]}, outside 0..{n - 1}")
    return counts, np.ascontiguousarray(flat, np.int32)


_THREADED_POINTS = 1 << 16  # frames of this many points or more are copied and measured on a few threads
_DIRECT: list[bool] = []  # [bool]: whether a new Vt.Vec3fArray's buffer is its storage (probed once)


def _vec3f(Vt, x):
    """The (n, 3) real array ``x`` as a ``Vt.Vec3fArray`` (float32; values beyond float32 become inf).

    ``Vt.Vec3fArray.FromNumpy`` converts at ~0.6 GB/s (20 ms a million points);
    a new array's storage, seen through its (read-only) buffer, is written by
    one numpy cast-and-copy (3 ms). The array is new and not shared with
    anything, so writing it before USD sees it is safe; whether its buffer is
    its storage (not a copy) is checked once on a small array, else
    ``FromNumpy`` is used.
    """
    if not _DIRECT:  # the writer probes on its own thread before any block
        probe = np.arange(6, dtype=np.float64).reshape(2, 3)
        try:
            v = _filled(Vt, probe)
            _DIRECT.append(tuple(v[1]) == (3.0, 4.0, 5.0) and tuple(v[0]) == (0.0, 1.0, 2.0))
        except Exception:  # another usd-core's buffers: the documented way
            _DIRECT.append(False)
    if not _DIRECT[0] or len(x) == 0:
        with np.errstate(over="ignore", invalid="ignore"):
            return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(x, np.float32))
    return _filled(Vt, x)


def _filled(Vt, x):
    import ctypes

    v = Vt.Vec3fArray(len(x))
    address = np.asarray(v).__array_interface__["data"][0]
    storage = np.ctypeslib.as_array((ctypes.c_float * (3 * len(x))).from_address(address)).reshape(len(x), 3)
    with np.errstate(over="ignore", invalid="ignore"):
        np.copyto(storage, x, casting="unsafe")
    return v


def _extent(x):
    """The (2, 3) min and max of the (N, 3) points ``x``, as ``x.min(axis=0)`` and ``x.max(axis=0)``: numpy's
    reduction over rows of 3 runs a 3-long inner loop per row (25 ms a million), over rows of 3072 one
    long loop per row (1 ms); min and max are exact in any order, so the result is the same."""
    n, w = len(x), 1024
    q = n - n % w
    parts = [x[q:]]
    if q:
        wide = x[:q].reshape(-1, 3 * w)
        parts += [wide.min(axis=0).reshape(w, 3), wide.max(axis=0).reshape(w, 3)]
    both = np.concatenate(parts)
    return np.stack([both.min(axis=0), both.max(axis=0)])


class UsdCacheWriter(atomic.Committing):
    """A USD point cache written block by block: topology once, positions per frame as time samples.

    A context manager: leaving the block normally commits the file (:meth:`close`),
    an exception abandons it (:meth:`abort`: the temporary is removed, an existing
    ``path`` kept).

    Parameters
    ----------
    path : str or os.PathLike
        The output, ``.usdc``, ``.usda`` or ``.usd``; its folder must exist.
    points : int
        N, the vertices of every frame.
    frames : int
        K >= 1, the frames the writes will give in all; :meth:`close` refuses fewer.
    fps : float
        Frames per second: the stage's ``timeCodesPerSecond`` and ``framesPerSecond``.
    faces : list of int arrays, or (F, k) int array, or None
        The polygons (vertex indices, 0-based), written as ``faceVertexCounts``
        and ``faceVertexIndices`` (corners in the order given). None: a point set,
        written as a ``UsdGeom.Points`` prim.
    uv : None, (N, 2) array, or pair ((U, 2) array, (C,) int array)
        Texture coordinates as ``primvars:st`` (``texCoord2f[]``): per vertex
        (interpolation ``vertex``), or values and one index per corner, C the
        total corners in ``faceVertexIndices`` order (an indexed ``faceVarying``
        primvar: UV seams). A Mesh only for face-varying ones.
    normals : None, "vertex" or "faceVarying"
        Whether each :meth:`write` gives normals, (g, N, 3) or (g, C, 3), written
        as time-sampled ``normals`` with that interpolation (as given, not
        normalised). "faceVarying" needs faces.
    up_axis : "Y" or "Z"
        The stage's up axis (``UsdGeom.SetStageUpAxis``).
    meters_per_unit : float
        The stage's unit (``UsdGeom.SetStageMetersPerUnit``): 1.0 metres, 0.01 centimetres.
    start : int or float
        The first frame's time code; frame k is at ``start + k``.
    replace : bool, optional
        Whether an existing ``path`` may be replaced; default: the current output batch's (yes outside one).
    save_bytes : int
        Save (``.usdc``) once this many bytes of samples are unsaved.

    Notes
    -----
    Positions and normals are stored as float32: a coordinate ``x`` comes back as
    ``float32(x)``, within ``2**-24 * |x|``. Each frame's ``extent`` is the
    float32 points' min and max. Blocks must be consecutive frames, (g, N, 3),
    g >= 1, finite.

    For ``.usdc`` and ``.usd`` the file is saved whenever ``save_bytes`` (default
    :data:`SAVE_BYTES`) of samples are unsaved, so memory is bounded by that and a
    block; each save appends the new samples and the time-sample tables (16 bytes
    a frame per attribute), so the file holds the data plus about
    ``saves x frames x 48`` bytes. For ``.usda`` everything is held until
    :meth:`close` (see :func:`usda_bytes_estimate`).

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    >>> path = os.path.join(tempfile.mkdtemp(), "quad.usda")  # doctest: +SKIP
    >>> with UsdCacheWriter(path, points=4, frames=2, faces=[[0, 1, 2, 3]], uv=quad[:, :2]) as w:  # doctest: +SKIP
    ...     w.write(quad[None])
    ...     w.write(quad[None] * 2)
    """

    def __init__(self, path, *, points, frames, fps=24.0, faces=None, uv=None, normals=None, up_axis="Y",
                 meters_per_unit=1.0, start=0, replace=None, save_bytes=SAVE_BYTES):
        Usd, UsdGeom, Sdf, Vt, Gf = _pxr("writing USD caches (.usdc, .usda, .usd)")
        self._Usd, self._Vt, self._Gf = Usd, Vt, Gf
        self.path = os.fspath(path)
        fmt = _format_of(self.path)
        self.points, self.frames = int(points), int(frames)
        if self.points < 1 or self.frames < 1:
            raise ValueError(f"points and frames must be at least 1, got {points} and {frames}")
        fps, meters_per_unit, start = float(fps), float(meters_per_unit), float(start)
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        if not (np.isfinite(meters_per_unit) and meters_per_unit > 0):
            raise ValueError(f"meters_per_unit must be positive, got {meters_per_unit}")
        if not np.isfinite(start):
            raise ValueError(f"start must be finite, got {start}")
        if up_axis not in _UP:
            raise ValueError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")
        if normals not in (None, "vertex", "faceVarying"):
            raise ValueError(f"normals must be None, 'vertex' or 'faceVarying', got {normals!r}")
        topo = None if faces is None else _polygons(faces, self.points)
        self.corners = 0 if topo is None else len(topo[1])
        if normals == "faceVarying" and topo is None:
            raise ValueError("faceVarying normals need faces")
        self.normals = normals
        self._normal_rows = {None: 0, "vertex": self.points, "faceVarying": self.corners}[normals]
        uv_spec = self._check_uv(uv, topo)
        self.start, self.written = start, 0
        self._incremental = fmt != "usda"
        self._save_bytes, self._unsaved = int(save_bytes), 0
        _vec3f(Vt, np.zeros((1, 3)))  # the probe of _vec3f, here rather than on the threads of a write

        folder = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(folder):
            raise MeshIOError(f"{self.path}: output folder {folder} does not exist")
        if os.path.isdir(self.path):
            raise MeshIOError(f"{self.path}: is a folder")
        try:
            self._perm = os.stat(self.path).st_mode & 0o7777
        except OSError:
            umask = os.umask(0o022)
            os.umask(umask)
            self._perm = 0o666 & ~umask
        self._replace = replace
        self._temp = atomic.Temp(self.path)
        self._layer = self._stage = self._pool = None
        try:
            os.close(self._temp.create())
            args = {"format": "usdc"} if fmt == "usd" else {}
            layer = Sdf.Layer.New(Sdf.FileFormat.FindById(fmt), self._temp.path, args)
            if not layer:
                raise MeshIOError(f"{self.path}: usd-core cannot create a {fmt} layer")
            self._layer = layer
            self._stage = stage = Usd.Stage.Open(layer)
            self._setup(stage, UsdGeom, Sdf, Vt, fps, up_axis, meters_per_unit, topo, uv_spec)
            self._save()
            # usd-core's first save replaces the file (a new inode): the temporary's lock is taken again
            self._temp.relock()
        except BaseException as exc:
            self._drop()
            self._temp.remove()
            if isinstance(exc, OSError):
                raise MeshIOError(f"{self.path}: cannot write in {folder} ({exc.strerror or exc})") from exc
            raise
        self._open = True

    def __repr__(self):
        return f"UsdCacheWriter({self.path!r}, points={self.points}, frames={self.frames}, written={self.written})"

    def _check_uv(self, uv, topo):
        if uv is None:
            return None
        if isinstance(uv, tuple) and len(uv) == 2:
            values = np.asarray(uv[0], np.float64)
            index = np.asarray(uv[1])
            if topo is None:
                raise ValueError("face-varying uv needs faces")
            if values.ndim != 2 or values.shape[1] != 2 or len(values) == 0:
                raise ValueError(f"uv values must be (U, 2) with U >= 1, got shape {values.shape}")
            if index.shape != (self.corners,) or (index.size and index.dtype.kind not in "iu"):
                raise ValueError(f"uv corner indices must be ({self.corners},) integers (one per corner), "
                                 f"got {index.dtype} {index.shape}")
            if index.size and (index.min() < 0 or index.max() >= len(values)):
                raise ValueError(f"uv corner indices must be in 0..{len(values) - 1}")
            if not np.isfinite(values).all():
                raise ValueError("uv values hold NaN or inf")
            return "faceVarying", np.ascontiguousarray(values, np.float32), np.ascontiguousarray(index, np.int32)
        values = np.asarray(uv, np.float64)
        if values.shape != (self.points, 2):
            raise ValueError(f"per-vertex uv must be ({self.points}, 2), got shape {values.shape}; face-varying "
                             "uv is a pair (values, corner_indices)")
        if not np.isfinite(values).all():
            raise ValueError("uv values hold NaN or inf")
        return "vertex", np.ascontiguousarray(values, np.float32), None

    def _setup(self, stage, UsdGeom, Sdf, Vt, fps, up_axis, meters_per_unit, topo, uv_spec):
        end = self.start + self.frames - 1
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        stage.SetStartTimeCode(self.start)
        stage.SetEndTimeCode(end)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
        self._layer.documentation = _DOC
        root = UsdGeom.Xform.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())
        if topo is None:
            geom = UsdGeom.Points.Define(stage, "/Root/Points")
        else:
            geom = UsdGeom.Mesh.Define(stage, "/Root/Mesh")
            geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(topo[0]))
            geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(topo[1]))
        self._points_attr = geom.CreatePointsAttr()
        self._extent_attr = geom.CreateExtentAttr()
        self._normals_attr = None
        if self.normals is not None:
            self._normals_attr = geom.CreateNormalsAttr()
            geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex if self.normals == "vertex"
                                         else UsdGeom.Tokens.faceVarying)
        if uv_spec is not None:
            kind, values, index = uv_spec
            interp = UsdGeom.Tokens.vertex if kind == "vertex" else UsdGeom.Tokens.faceVarying
            pv = UsdGeom.PrimvarsAPI(geom.GetPrim()).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interp)
            pv.Set(Vt.Vec2fArray.FromNumpy(values))
            if index is not None:
                pv.SetIndices(Vt.IntArray.FromNumpy(index))

    def _save(self):
        if not self._layer.Save():
            raise MeshIOError(f"{self.path}: usd-core could not save the layer")

    def _drop(self):
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        self._points_attr = self._extent_attr = self._normals_attr = None
        self._stage = self._layer = None

    def write(self, block, normals=None):
        """Write the next ``g`` frames.

        Parameters
        ----------
        block : (g, N, 3) array
            Positions of frames ``written .. written + g - 1`` (any real dtype;
            stored as float32), finite.
        normals : (g, N, 3) or (g, C, 3) array, or None
            The frames' normals when the writer was made with ``normals=``
            ("vertex": N rows, "faceVarying": C rows, the corners); else None.
        """
        if not self._open:
            raise ValueError(f"{self.path}: the writer is closed")
        pts = np.asarray(block)
        if pts.ndim != 3 or pts.shape[1:] != (self.points, 3) or len(pts) == 0:
            raise ValueError(f"{self.path}: a block is (g, {self.points}, 3) with g >= 1, got shape {pts.shape}")
        g = len(pts)
        if self.written + g > self.frames:
            raise ValueError(f"{self.path}: {self.written} + {g} frames is more than the {self.frames} announced")
        if pts.dtype.kind not in "fiu":
            raise ValueError(f"{self.path}: positions are real numbers, got dtype {pts.dtype}")
        nrm = None
        if self.normals is None:
            if normals is not None:
                raise ValueError(f"{self.path}: normals given, but the writer was made without normals=")
        else:
            if normals is None:
                raise ValueError(f"{self.path}: the writer was made with normals={self.normals!r}: give them")
            nrm = np.asarray(normals)
            if nrm.shape != (g, self._normal_rows, 3) or nrm.dtype.kind not in "fiu":
                raise ValueError(f"{self.path}: {self.normals} normals of {g} frames are "
                                 f"({g}, {self._normal_rows}, 3) reals, got {nrm.dtype} {nrm.shape}")
        Vt, Usd = self._Vt, self._Usd
        # The float32 arrays USD will hold, filled straight from the input (one pass, no other copy), then
        # checked: nothing of a block that fails goes into the stage.
        parr = self._map(lambda x: _vec3f(Vt, x), pts)
        ext = self._map(lambda v: _extent(np.asarray(v)), parr)  # min and max propagate NaN and inf: the check
        if not np.isfinite(ext).all():
            raise ValueError(f"{self.path}: frames {self.written}..{self.written + g - 1} hold NaN or inf "
                             "(or values beyond float32)")
        narr = None
        if nrm is not None:
            narr = self._map(lambda x: _vec3f(Vt, x), nrm)
            if not all(self._map(lambda v: np.isfinite(np.asarray(v)).all(), narr)):
                raise ValueError(f"{self.path}: normals hold NaN or inf (or values beyond float32)")
        for i in range(g):
            t = Usd.TimeCode(self.start + self.written)
            self._points_attr.Set(parr[i], t)
            self._extent_attr.Set(Vt.Vec3fArray.FromNumpy(ext[i]), t)
            if narr is not None:
                self._normals_attr.Set(narr[i], t)
            self.written += 1
        self._unsaved += g * (self.points + (self._normal_rows if narr is not None else 0)) * 12
        del parr, narr
        # the unsaved samples go to the end of the file, and USD's copies are freed; each save also writes
        # the attributes' time-sample tables anew (they grow with the frames), so not after every block
        if self._incremental and self._unsaved >= self._save_bytes:
            self._save()
            self._unsaved = 0

    def _map(self, fn, frames):
        """``[fn(f) for f in frames]``, on a few threads for big frames: numpy's casts and reductions run
        without the GIL (measured, 1M points: a block's copies and extents in half the time on 2 cores)."""
        if len(frames) < 2 or self.points < _THREADED_POINTS:
            return [fn(f) for f in frames]
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max(1, min(4, os.cpu_count() or 1)), thread_name_prefix="gcdeform-usd")
        return list(self._pool.map(fn, frames))

    def close(self):
        """Save the stage and hand it to the current output batch; fewer frames than announced is an error
        (and nothing is written)."""
        if not self._open:
            return
        try:
            if self.written != self.frames:
                raise MeshIOError(f"{self.path}: {self.written} of the {self.frames} frames announced were written")
            self._save()
            self._drop()
            fd = os.open(self._temp.path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except BaseException as exc:
            self.abort()
            if isinstance(exc, OSError):
                raise MeshIOError(f"{self.path}: cannot write ({exc.strerror or exc})") from exc
            raise
        self._open = False
        atomic.stage(self._temp, self.path, replace=self._replace, perm=self._perm)

    def abort(self):
        """Abandon the output: the temporary is removed, nothing is put in place."""
        if not self._open:
            return
        self._open = False
        self._drop()
        self._temp.remove()


# ----------------------------------------------------------------------------- reading


@dataclasses.dataclass(frozen=True)
class UsdAnimation:
    """One prim's animation from a USD stage, in world space.

    Attributes
    ----------
    positions : (K, V, 3) float64
        The points at each time code times the prim's local-to-world matrix
        then (row vectors, USD's convention: ``p @ M[:3, :3] + M[3, :3]``).
    times : (K,) float64
        The time codes, increasing; ``[nan]`` when nothing is time-sampled (the
        one pose is the default value).
    fps : float
        The stage's ``timeCodesPerSecond``.
    polygons : list of (k,) int64 arrays
        The faces, from ``faceVertexCounts`` and ``faceVertexIndices``, as stored
        (``orientation`` says their winding); empty for a Points prim.
    prim : str
        The prim's path.
    orientation : str
        The Mesh's ``orientation``: "rightHanded" (USD's default, counter-clockwise
        seen from outside) or "leftHanded".
    up_axis, meters_per_unit : str, float
        What the stage states of its space (USD's fallbacks when it states nothing: "Y", 0.01).
    """

    positions: np.ndarray
    times: np.ndarray
    fps: float
    polygons: list
    prim: str
    orientation: str = "rightHanded"
    up_axis: str = "Y"
    meters_per_unit: float = 0.01


def _open_stage(path, Usd):
    check_file(path)
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Exception as e:  # Tf.ErrorException: a corrupt file, an unknown format, a missing reference
        raise MeshIOError(f"{path}: cannot read as USD ({_first(e)})") from None
    if stage is None:
        raise MeshIOError(f"{path}: cannot read as USD")
    return stage


def _first(e):
    return one_line(e)[:300]


def _count(attr, Usd):
    """The point count of ``attr``: of its earliest value (time sample or default); None when it has none."""
    v = attr.Get(Usd.TimeCode.EarliestTime())
    return None if v is None else len(v)


def _candidates(stage, Usd, UsdGeom):
    found = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if prim.IsA(UsdGeom.Mesh) or prim.IsA(UsdGeom.Points):
            found.append((prim, _count(UsdGeom.PointBased(prim).GetPointsAttr(), Usd)))
    return found


def _shown(found, limit=8):
    items = [f"{p.GetPath()} ({p.GetTypeName()}, {'no' if n is None else n} points)" for p, n in found[:limit]]
    return ", ".join(items) + (f" and {len(found) - limit} more" if len(found) > limit else "")


def _pick(path, stage, vertex_count, prim_path, Usd, UsdGeom):
    found = _candidates(stage, Usd, UsdGeom)
    if prim_path is not None:
        prim = stage.GetPrimAtPath(str(prim_path))
        if not prim or not (prim.IsA(UsdGeom.Mesh) or prim.IsA(UsdGeom.Points)):
            raise MeshIOError(f"{path}: no Mesh or Points prim at {prim_path}; the stage has "
                              + (_shown(found) or "none"))
        n = _count(UsdGeom.PointBased(prim).GetPointsAttr(), Usd)
        if vertex_count is not None and n != vertex_count:
            raise MeshIOError(f"{path}: {prim_path} has {n} points, not {vertex_count}")
        return prim
    if not found:
        raise MeshIOError(f"{path}: the stage has no Mesh or Points prim")
    if vertex_count is None:
        if len(found) > 1:
            raise MeshIOError(f"{path}: {len(found)} prims with points: {_shown(found)}; give the vertex count "
                              "(or the prim) to choose one")
        return found[0][0]
    match = [f for f in found if f[1] == vertex_count]
    if not match:
        raise MeshIOError(f"{path}: no Mesh or Points prim has {vertex_count} points; the stage has {_shown(found)}")
    if len(match) > 1:
        raise MeshIOError(f"{path}: {len(match)} prims have {vertex_count} points: {_shown(match)}; keep one "
                          "(a stage of the cage alone)")
    return match[0][0]


def _static_topology(path, prim, attr, Usd):
    """The attribute's value, refused when its time samples differ (the topology changes over time)."""
    times = attr.GetTimeSamples()
    value = attr.Get(times[0] if times else Usd.TimeCode.Default())
    for t in times[1:]:
        if attr.Get(t) != value:
            raise MeshIOError(f"{path}: {prim.GetPath()}'s {attr.GetName()} changes over time (at time {t:g}): "
                              "a topology that changes is not a cage animation")
    return value


def read_usd_animation(path, vertex_count=None, frame_range=None, *, prim=None):
    """A Mesh's (or Points prim's) animation from a USD file, in world space.

    Parameters
    ----------
    path : str or os.PathLike
        A USD file (``.usd``, ``.usda``, ``.usdc``, ``.usdz``); references and payloads are loaded.
    vertex_count : int, optional
        The point count of the prim wanted (the rest cage's vertices): the one
        Mesh or Points prim with that many points is taken; none or several is a
        :class:`MeshIOError` naming the prims and their counts. None: the stage
        must hold exactly one.
    frame_range : slice, optional
        Which frames to read, as positions in the frame list (0-based;
        ``slice(10, None, 2)``). Default: all.
    prim : str, optional
        The prim's path, to take it whatever else the stage holds.

    Returns
    -------
    UsdAnimation
        ``positions`` (K, V, 3) float64 in world space, ``times`` (K,), ``fps``,
        ``polygons``, ``prim``, ``orientation``.

    Notes
    -----
    The frames are the union of the time samples of ``points`` and of every
    xform op of the prim and its ancestors; at each, the points (USD holds or
    interpolates between samples) and the local-to-world matrix ``M`` (4x4,
    row vectors) give ``x_world = x @ M[:3, :3] + M[3, :3]``. Points stored as
    float32 come back exactly (the float64 cast is exact); the transform adds
    one rounding per operation of the float64 product (~1e-16 relative).

    Refused (:class:`MeshIOError`, one line): a file usd-core cannot open, no
    or several matching prims, a topology (``faceVertexCounts`` or
    ``faceVertexIndices``) that changes over time, a point count that changes
    over time, a prim skinned by UsdSkel (its points are the rest pose: bake
    the skinning first), a non-finite point.
    """
    Usd, UsdGeom, Sdf, Vt, Gf = _pxr("reading USD files")
    path = os.fspath(path)
    if frame_range is not None and not isinstance(frame_range, slice):
        raise TypeError(f"frame_range is a slice, got {type(frame_range).__name__}")
    stage = _open_stage(path, Usd)
    p = _pick(path, stage, None if vertex_count is None else int(vertex_count), prim, Usd, UsdGeom)
    name = str(p.GetPath())
    if any(s.startswith("SkelBindingAPI") for s in p.GetAppliedSchemas()):
        raise MeshIOError(f"{path}: {name} is skinned by UsdSkel (its points are the rest pose); bake the "
                          "skinning into point samples first")
    points = UsdGeom.PointBased(p).GetPointsAttr()
    polygons, orientation = [], "rightHanded"
    if p.IsA(UsdGeom.Mesh):
        mesh = UsdGeom.Mesh(p)
        counts = _static_topology(path, p, mesh.GetFaceVertexCountsAttr(), Usd)
        index = _static_topology(path, p, mesh.GetFaceVertexIndicesAttr(), Usd)
        counts = np.asarray(counts if counts is not None else [], np.int64)
        index = np.asarray(index if index is not None else [], np.int64)
        if counts.sum() != len(index) or (len(counts) and counts.min() < 1):
            raise MeshIOError(f"{path}: {name}'s faceVertexCounts (sum {counts.sum()}) do not match its "
                              f"{len(index)} faceVertexIndices")
        polygons = np.split(index, np.cumsum(counts)[:-1]) if len(counts) else []
        orientation = str(mesh.GetOrientationAttr().Get())
    times = set(points.GetTimeSamples())
    a = p
    while a and not a.IsPseudoRoot():
        if a.IsA(UsdGeom.Xformable):
            times.update(UsdGeom.Xformable(a).GetTimeSamples())
        a = a.GetParent()
    times = np.array(sorted(times), np.float64) if times else np.array([np.nan])
    if frame_range is not None:
        times = times[frame_range]
    n = _count(points, Usd)
    if n is None:
        raise MeshIOError(f"{path}: {name} has no points")
    if len(index if polygons else ()) and index.max() >= n:
        raise MeshIOError(f"{path}: {name}'s faceVertexIndices reach {index.max()}, beyond its {n} points")
    cache = UsdGeom.XformCache()
    out = np.empty((len(times), n, 3), np.float64)
    for k, t in enumerate(times):
        code = Usd.TimeCode.Default() if np.isnan(t) else Usd.TimeCode(float(t))
        v = points.Get(code)
        x = np.asarray(v, np.float64) if v is not None else np.zeros((0, 3))
        if x.shape != (n, 3):
            raise MeshIOError(f"{path}: {name} has {len(x)} points at time {t:g}, {n} at the first: a point "
                              "count that changes is not a cage animation")
        cache.SetTime(code)
        m = np.array(cache.GetLocalToWorldTransform(p), np.float64)
        np.matmul(x, m[:3, :3], out=out[k])
        out[k] += m[3, :3]
    if not np.isfinite(out).all():
        k = int(np.flatnonzero(~np.isfinite(out).reshape(len(out), -1).all(axis=1))[0])
        raise MeshIOError(f"{path}: {name}'s points at time {times[k]:g} hold NaN or inf")
    return UsdAnimation(out, times, float(stage.GetTimeCodesPerSecond()), polygons, name, orientation,
                        str(UsdGeom.GetStageUpAxis(stage)), float(UsdGeom.GetStageMetersPerUnit(stage)))
