"""What every mesh format module shares: the Mesh record, errors, checks, polygons."""

from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshIOError
from ..polygons import TRIANGULATION_RULE, flatten_polygons, triangulate  # noqa: F401 (the formats' names)


@dataclass
class Corners:
    """Attributes per face corner, as an OBJ gives them (``f v/vt/vn``).

    Corners come face by face in the file's order, each face's in its own
    order: ``Mesh.polygons`` flattened, or ``Mesh.faces`` flattened when every
    face is a triangle (C corners in all).

    vt_text   : str -- the file's ``vt`` lines verbatim, newline-terminated
                (written back byte for byte); "" when corner_vt is None
    corner_vt : (C,) int64 -- each corner's ``vt`` line (0-based), or None
    vn        : (Q,3) float64 -- normals (the ``vn`` lines), or None
    corner_vn : (C,) int64 -- each corner's ``vn`` line (0-based), or None
    """

    vt_text: str = ""
    corner_vt: np.ndarray | None = None
    vn: np.ndarray | None = None
    corner_vn: np.ndarray | None = None

    def __bool__(self):
        return self.corner_vt is not None or self.corner_vn is not None


@dataclass
class Mesh:
    """A mesh or point set as read from a file.

    vertices : (N,3) float64 -- the file's positions in the file's order
               ((N,2) only for a 2-D point set read from a (N,2) ``.npy``)
    faces    : (F,3) int64 triangles; (0,3) for a point set
    uv       : (N,2) float64 or None
    colors   : (N,3) or (N,4) uint8 or None
    quality  : (N,) float64 or None (PLY ``quality``, MeshLab's per-vertex scalar)
    polygons : the file's faces as index tuples when any has more than 3
               vertices (``faces == triangulate(polygons)``), else None
    corners  : :class:`Corners` (OBJ texture and normal indices per face corner) or None
    normals  : (N,3) float64 per-vertex normals (PLY ``nx ny nz``) or None
    obj_lines : an OBJ's other statements kept verbatim, ``(lines, before)``: each line
               (``o g s usemtl mtllib l p``) and the face it precedes (F for trailing ones)
    vertex_record : (N,) structured array, a PLY's vertex element (its scalar properties, in
               the file's order and types) when it has properties gcdeform does not map
               (e.g. a 3D Gaussian splat's); written back with x y z (and nx ny nz) replaced
    face_record : a PLY face element's scalar properties (per-face colours, flags...):
               ``(record (F,) structured, order)``, order the element's ``(name, type)``
               list with the index list as ``(name, "list")``; written back by PLY
    gltf     : a glTF scene's file as GLB bytes (:mod:`gcdeform.io.gltf`): vertices are its
               primitives' world positions, written back into it
    source   : the path read
    format   : the extension, e.g. ``".obj"``
    warnings : notes about data that was dropped or combined (for the CLI to print)
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    colors: np.ndarray | None = None
    quality: np.ndarray | None = None
    polygons: list | None = None
    corners: Corners | None = None
    normals: np.ndarray | None = None
    obj_lines: tuple | None = None
    vertex_record: np.ndarray | None = None
    face_record: tuple | None = None
    gltf: bytes | None = None
    source: str = ""
    format: str = ""
    warnings: list = field(default_factory=list)

    @property
    def is_point_set(self) -> bool:
        return len(self.faces) == 0


class AttrNote(str):
    """Internal: a warning about UVs/colours (irrelevant to cages, so read_cage drops it)."""


class Corrupt(Exception):
    """Internal: a parser found the data malformed (turned into MeshIOError)."""


def ext_of(path):
    return os.path.splitext(os.fspath(path))[1].lower()


def require_regular_file(path):
    """The ``os.stat`` of ``path`` (symlinks followed) when it is a regular file; else :class:`MeshIOError`.

    Every reader calls this before it opens its input: a FIFO blocks ``open()``
    forever, ``/dev/zero`` reads without end until memory runs out, and a folder
    or a device is no mesh.  Only ``os.stat`` is used, never ``open()``, so the
    check itself cannot block.  A missing file, a broken symlink and a folder
    are named as such.
    """
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise MeshIOError(f"{path}: no such file") from None
    except OSError as exc:
        raise MeshIOError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise MeshIOError(f"{path}: is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a special file")
        raise MeshIOError(f"{path}: is {kind}, not a regular file; gcdeform reads regular files only")
    return st


def read_bytes(path):
    """The whole file, after :func:`require_regular_file`; an empty or blank file is an error."""
    check_file(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise MeshIOError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not data.strip():
        raise MeshIOError(f"{path}: file is empty")
    return data


def check_file(path):
    """An input file that can be read: a regular file (:func:`require_regular_file`), readable, not empty."""
    st = require_regular_file(path)
    if not os.access(path, os.R_OK):
        raise MeshIOError(f"{path}: cannot read (permission denied)")
    if st.st_size == 0:
        raise MeshIOError(f"{path}: file is empty")
    return st


@contextlib.contextmanager
def library_log(name):
    """The records the library logger ``name`` (e.g. ``"trimesh"``) emits in the block, kept off stderr.

    Yields a list that fills as records come (every level the logger passes); they
    do not propagate, so Python's last-resort handler cannot print them (and a
    traceback with them).  The reader decides what they mean: a warning while
    parsing is a defect of the file.
    """
    logger = logging.getLogger(name)
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger.addHandler(handler)
    propagate, logger.propagate = logger.propagate, False
    try:
        yield records
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def one_line(exc):
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def check_finite(path, arr):
    ok = np.isfinite(arr)
    if not ok.all():
        row = int(np.flatnonzero(~ok.reshape(len(arr), -1).all(axis=1))[0]) if arr.ndim == 2 else None
        where = f" (first at vertex {row})" if row is not None else ""
        raise MeshIOError(f"{path}: coordinates contain NaN or inf{where}")


def as_float64(a):
    """``a`` (any real dtype) as float64, without a numpy warning.

    The cast is exact for every float32 and every integer up to 2**53; the one
    thing numpy flags is a float32 *signalling* NaN (a file's bit pattern),
    "invalid value encountered in cast", which becomes a quiet NaN: the same
    value. The finite checks that follow (:func:`check_finite`) then name it.
    """
    with np.errstate(invalid="ignore"):
        return np.asarray(a, dtype=np.float64)


def checked_uint8(path, values, what="vertex"):
    """``values`` (N,k) of any real dtype as uint8 when every one is an integer in 0..255, else MeshIOError
    naming ``path``, the row (``what`` j: a vertex) and the value as read.

    The check comes before the cast, which would wrap 300 to 44, turn 1e19 or NaN into garbage with a
    numpy "invalid value encountered in cast" warning, and truncate 2.5 to 2.
    """
    c = np.asarray(values)
    if c.dtype == np.uint8:
        return np.ascontiguousarray(c)
    with np.errstate(invalid="ignore"):
        bad = (c < 0) | (c > 255) | (c != np.round(c)) if c.dtype.kind == "f" else (c < 0) | (c > 255)
    if bad.any():
        row, col = (int(x[0]) for x in np.nonzero(bad.reshape(len(c), -1)))
        x = c.reshape(len(c), -1)[row, col]
        raise MeshIOError(f"{path}: {what} {row} has colour value {_shown_index(x)}; a colour is an integer "
                          "in 0..255 (or a float in 0..1)")
    return np.ascontiguousarray(c.astype(np.uint8))


def checked_colors(path, c, what="vertex"):
    """A file's colours (N,k) as uint8: integers must lie in 0..255; floats are 0..1 (scaled by 255) unless
    one exceeds 1, then 0..255 (rounded). NaN, inf and values outside the range are refused with the
    file, the row and the value (:func:`checked_uint8`), never clipped or cast with a warning."""
    c = np.asarray(c)
    if c.dtype.kind == "f":
        c = as_float64(c)
        finite = np.isfinite(c)
        if finite.all() and c.size and c.max() <= 1.0:
            c = c * 255.0
        c = np.where(finite, np.rint(c), c)
    return checked_uint8(path, c, what)


def to_uint8_colors(c):
    c = np.asarray(c)
    if c.dtype == np.uint8:
        return np.ascontiguousarray(c)
    if np.issubdtype(c.dtype, np.floating):
        c = np.where(np.isfinite(c), c, 0.0)
        if c.size and c.max() <= 1.0:
            c = c * 255.0
        c = np.rint(c)
    return np.ascontiguousarray(np.clip(c, 0, 255).astype(np.uint8))


def _shown_index(x):
    """An index as the file gave it: integers in full, other numbers in their shortest form."""
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x) if not isinstance(x, np.floating) else x
    return str(int(x)) if np.isfinite(x) and x == int(x) and abs(x) < 1e16 else str(x)


def corner_indices(values, sizes, n, element="face", what="vertex", base=0):
    """Checked 0-based corner indices (C,) int64 of faces with ``sizes`` corners: each an integer in 0..n-1
    (``base`` .. n-1+base as the file counts: 1 for an OBJ's).

    values : (C,) the indices as read, of any numeric dtype (a PLY's float or uint32 lists) or a list of
             Python ints (an OFF's, of any size)
    sizes  : (F,) corners per face; the first offending face j is named "face j", or ``element(j)`` when
             ``element`` is a callable (an OBJ's ``j -> "line L: face"``)
    The checks come before any cast, which would truncate 3.7 to 3 and wrap 4294967297 or 1e308 to a
    negative number (with a numpy cast warning on stderr); the error names the face and the index as read.
    """
    if isinstance(values, np.ndarray):
        v = values.reshape(-1)
    else:
        try:
            v = np.asarray(values, dtype=np.int64)
        except OverflowError:  # Python ints past int64: kept as they are, to be named
            v = np.asarray(values, dtype=object)
    where = element if callable(element) else (lambda j: f"{element} {j}")

    def face_of(at):
        return int(np.searchsorted(np.cumsum(sizes), at, side="right"))

    if v.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(v) | (v != np.round(v))
        if bad.any():
            at = int(np.flatnonzero(bad)[0])
            raise Corrupt(f"{where(face_of(at))} has a non-integer {what} index {_shown_index(v[at])}")
    if v.dtype == object:  # Python ints too big for int64: out of range by any count
        big = np.array([not (isinstance(x, (int, np.integer)) and base <= x < n + base) for x in v])
    else:
        big = (v < base) | (v >= n + base)
    if big.any():
        at = int(np.flatnonzero(big)[0])
        plural = {"vertex": "vertices"}.get(what, what + "s")
        raise Corrupt(f"{where(face_of(at))} refers to {what} {_shown_index(v[at])}, but the file has {n} {plural}")
    return v.astype(np.int64) - base


def faces_from_polygons(polys):
    """(faces (F,3), polygons or None) from a list of index sequences."""
    for j, q in enumerate(polys):
        if len(q) < 3:
            raise Corrupt(f"face {j} has {len(q)} vertices; a face needs at least 3")
    if polys and all(len(q) == 3 for q in polys):
        return np.array(polys, dtype=np.int64).reshape(-1, 3), None
    tuples = [tuple(int(i) for i in q) for q in polys]
    return triangulate(tuples), tuples


def corner_uvs(path, n, corner_v, corner_uv, merge, warnings):
    """Per-position UVs from per-corner UVs, or None; raise on seams unless merge."""
    corner_v = np.asarray(corner_v, dtype=np.int64)
    corner_uv = np.asarray(corner_uv, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(corner_uv)):
        warnings.append(AttrNote(f"{path}: UVs dropped (NaN or inf texture coordinates)"))
        return None
    uv = np.zeros((n, 2))
    uv[corner_v] = corner_uv  # one of each position's corner UVs: equal to all of them unless seams
    differs = np.any(uv[corner_v] != corner_uv, axis=1)
    if differs.any():
        seam = np.unique(corner_v[differs])
        on_seam = np.isin(corner_v, seam)
        pairs = np.unique(np.column_stack((corner_v[on_seam].astype(np.float64), corner_uv[on_seam])), axis=0)
        split = n - len(seam) + len(pairs)  # what a UV-aware loader makes of the file
        if not merge:
            raise MeshIOError(
                f"{path}: UV seams: {len(seam)} of the file's {n} positions carry several UVs, so a UV-aware "
                f"load would make {split} vertices; merging them keeps the {n} positions and "
                "drops the UVs", reason="uv_seams"
            )
        warnings.append(AttrNote(
            f"{path}: UVs dropped: {len(seam)} positions carry several UVs (UV seams); "
            f"kept the file's {n} positions"
        ))
        return None
    missing = n - int(np.count_nonzero(np.bincount(corner_v, minlength=n)))
    if missing:
        warnings.append(AttrNote(f"{path}: {missing} positions have no UV (set to 0, 0)"))
    return uv


@dataclass
class OutMesh:
    vertices: np.ndarray
    faces: np.ndarray | None  # (F,3) int64 triangles, or None when polygons is set
    polygons: list | None
    uv: np.ndarray | None
    colors: np.ndarray | None
    quality: np.ndarray | None
    corners: Corners | None = None  # per-corner UVs / normals (OBJ)
    normals: np.ndarray | None = None  # (N,3) per-vertex normals to write as they are
    obj_lines: tuple | None = None  # (lines, face each precedes): OBJ statements written back verbatim
    vertex_record: np.ndarray | None = None  # (N,) a PLY vertex element, written back with x y z replaced
    face_record: tuple | None = None  # (record, order): a PLY face element's scalar properties

    @property
    def n_faces(self):
        return len(self.polygons) if self.polygons is not None else len(self.faces)

    def triangles(self):
        return self.faces if self.polygons is None else triangulate(self.polygons)


def unit_scale(v):
    """``v`` times the power of two that brings its largest magnitude into [0.5, 1): exact (bar subnormals), so
    sign tests and directions computed from it are those of ``v``, and products of a few coordinates cannot
    overflow (coordinates of 1e200 would, squared)."""
    v = np.asarray(v, dtype=np.float64)
    scale = np.abs(v).max() if v.size else 0.0
    if not np.isfinite(scale) or scale == 0:
        return v
    return np.ldexp(v, -int(np.frexp(scale)[1]))


def vertex_normals(v, tri):
    """Area-weighted vertex normals (unit; zero where a vertex has no face)."""
    out = np.zeros_like(v)
    scale = np.abs(v).max() if v.size else 0.0
    if len(tri) and scale > 0:
        v = v / scale  # normals are scale-free; this keeps huge coordinates from overflowing
        a = v[tri[:, 0]]
        cross = np.cross(v[tri[:, 1]] - a, v[tri[:, 2]] - a)
        for k in range(3):
            np.add.at(out, tri[:, k], cross)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, norm, out=np.zeros_like(out), where=norm > 0)


def drop_notes(notes, path, fmt, **given):
    for name, value in given.items():
        if value is not None:
            notes.append(f"{path}: {fmt} does not store {name}; dropped")


def float_format(float32):
    return "%.9g" if float32 else "%.17g"


def positions(d, float32):
    return d.vertices.astype(np.float32) if float32 else d.vertices


def text_polys(fh, prefix, polys, corner):
    for q in polys:
        fh.write(prefix + " ".join(corner(i) for i in q) + "\n")
