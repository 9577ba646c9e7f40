"""Mesh, point-set and cage file I/O: plain functions, numpy arrays in and out.

Every failure (unknown extension, missing or unreadable file, corrupt data,
empty mesh, NaN/inf coordinates, a missing output folder, ...) raises
:class:`MeshIOError` with a one-line message that names the file.

Reading
    :func:`read_mesh` -> :class:`Mesh`; :func:`read_cage` -> ``(vertices,
    faces, CageInfo)``; :func:`read_cage_stack` -> ``((K,V,3), faces|None)``.
    Vertex order and count are always the file's own positions:

    ========  =================================================================
    format    reader and what it keeps
    ========  =================================================================
    .obj      gcdeform's own parser (``v`` with optional ``r g b [a]``, ``vt``,
              ``f`` with any ``i/t/n`` form and negative (relative) indices;
              polygons kept; ``vn``, groups, materials, ``l``/``p`` ignored).
              trimesh 5.2 is not used: with ``maintain_order=False`` it splits
              and reorders vertices at UV seams, with ``maintain_order=True`` it
              keeps the order but silently gives a seam position one of its UVs,
              and it triangulates quads as "all first halves, then all second
              halves".
    .ply      own parser (ascii, binary little/big endian; polygons kept;
              ``red green blue [alpha]``, ``texture_u texture_v`` / ``s t`` /
              ``u v``, per-face ``texcoord``, MeshLab's ``quality``).  trimesh
              5.2 reads binary list properties as if every list had the first
              one's length: mixed triangle/quad binary files fail ("PLY is
              unexpected length!") or, when the sizes happen to balance, come
              back as garbage faces without an error.
    .off      own parser (OFF, COFF, NOFF, CNOFF; polygons kept; COFF colours).
    .stl      trimesh, ``process=False``, then exact merge (see below).
    .glb      trimesh, ``process=False`` (float32 positions, as stored).
    .gltf
    .xyz      own parser: ``x y z`` per line, extra columns ignored, ``#``
              comments, whitespace or commas.
    .npy      numpy, ``allow_pickle=False``: (N,3) or (N,2) real numbers.
    others    pymeshlab (3ds apts asc bre ctm dae e57 fbx pts ptx qobj tri vmi
              wrl x3d x3dv): taken as MeshLab loads them (its own vertex
              handling, polygons triangulated); no independent count check.
    ========  =================================================================

    *UV seams.* OBJ (and PLY per-face ``texcoord``) give UVs per face corner.
    When a position carries several distinct UVs, a UV-aware loader would split
    it into several vertices and the vertex count would no longer be the file's
    position count.  That is an error unless ``merge=True``, which keeps the
    file's positions and faces (the position indices the file gives) and drops
    the UVs, with a note in ``Mesh.warnings``.  UVs that are consistent (one
    value per position) are always kept as ``Mesh.uv``.

    *STL* has no shared vertices (three per facet).  It is always merged, with
    or without ``merge``: exactly equal coordinates (bitwise float32 values read
    from the file; 0.0 == -0.0) become one vertex, numbered in the order of
    their first occurrence in the file, so the result is deterministic.
    Unreferenced vertices and distinct-but-coincident vertices of the original
    mesh cannot survive an STL round trip.

    *Scenes* (glTF/GLB with several geometries): all mesh or all point-cloud
    geometries are concatenated, each with its node's world transform applied
    (an identity transform leaves the coordinates bit-exact), in the natural
    sort order of the scene's node names ("mesh2" before "mesh10"); a note is
    added to ``Mesh.warnings``.  A scene that mixes meshes and point clouds is
    refused.

    *Polygons.* Faces with more than 3 vertices are kept as ``Mesh.polygons``
    (a list of index tuples, file order) and ``Mesh.faces`` is their
    :func:`triangulate` result.  ``Mesh.polygons`` is ``None`` when every face
    is already a triangle.

Writing
    :func:`write_mesh` picks the format from the extension (.obj .ply .off .stl
    .glb .gltf .npy .xyz), keeps vertex and face order exactly, and writes
    positions at full float64 precision by default (PLY ``double`` properties;
    OBJ/OFF/XYZ ``%.17g``, which reads back bit-exactly).  ``float32=True``
    writes float32 PLY / ``%.9g`` text.  STL and glTF/GLB store float32 by
    definition.  Every write goes through :func:`atomic_write`.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import re
import secrets
import struct
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "MeshIOError",
    "Mesh",
    "CageInfo",
    "read_mesh",
    "read_cage",
    "read_cage_stack",
    "triangulate",
    "write_mesh",
    "atomic_write",
    "READ_FORMATS",
    "WRITE_FORMATS",
    "TRIANGULATION_RULE",
]


class MeshIOError(ValueError):
    """A mesh/cage file cannot be read or written; the message is one line naming the file."""


TRIANGULATION_RULE = "fan from each polygon's first vertex, polygons and triangles in file order"

_OWN_READERS = (".obj", ".ply", ".off", ".xyz", ".npy")
_TRIMESH_READERS = (".stl", ".glb", ".gltf")
_PYMESHLAB_READERS = (
    ".3ds", ".apts", ".asc", ".bre", ".ctm", ".dae", ".e57", ".fbx",
    ".pts", ".ptx", ".qobj", ".tri", ".vmi", ".wrl", ".x3d", ".x3dv",
)
READ_FORMATS = _OWN_READERS + _TRIMESH_READERS + _PYMESHLAB_READERS
WRITE_FORMATS = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf", ".npy", ".xyz")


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
    source: str = ""
    format: str = ""
    warnings: list = field(default_factory=list)

    @property
    def is_point_set(self) -> bool:
        return len(self.faces) == 0


@dataclass
class CageInfo:
    """What :func:`read_cage` did to the file's faces.

    n_polygons   : faces in the file
    n_split      : faces with more than 3 vertices that were triangulated
    polygons     : the file's faces as index tuples when ``n_split > 0``, else None
    face_polygon : (T,) int64, the file face each returned triangle comes from
    n_folded     : split polygons whose fan has a triangle facing against the
                   polygon's (Newell) normal on the rest cage -- non-convex or
                   strongly non-planar faces the fan rule handles badly
    rule         : the triangulation rule (:data:`TRIANGULATION_RULE`)
    warnings     : one-line notes for the CLI
    """

    source: str
    n_polygons: int
    n_split: int
    polygons: list | None = field(repr=False)
    face_polygon: np.ndarray = field(repr=False)
    n_folded: int = 0
    rule: str = TRIANGULATION_RULE
    warnings: list = field(default_factory=list)


# --------------------------------------------------------------------------- public API


def read_mesh(path, merge=False) -> Mesh:
    """Read a mesh or point set; see the module docstring for formats and rules.

    The vertices are the file's positions, in the file's order and number.
    ``merge=False``: if the positions cannot carry the file's UVs one to one
    (UV seams in OBJ or PLY per-face texcoords), raise :class:`MeshIOError`.
    ``merge=True``: keep the file's positions and faces anyway and drop the
    UVs (noted in ``Mesh.warnings``).  STL is always merged (it has no shared
    vertices): exactly coincident vertices, first-occurrence order.
    """
    return _load(path, merge=bool(merge))


def read_cage(path):
    """Read a cage: ``(vertices (V,3) float64, faces (T,3) int64, CageInfo)``.

    Faces with 4 or more vertices are triangulated by :func:`triangulate`
    (:data:`TRIANGULATION_RULE`).  The rule depends on the face's vertex
    indices only, never on the coordinates, so a deformed cage with the same
    polygons is split into exactly the same triangles (same order); the CLI can
    also reuse the returned ``faces`` directly for every deformed cage.  UVs and
    colours are ignored (UV seams are no error here).  A file without faces is
    an error.  Geometric validity (orientation, degenerate faces) is left to
    :func:`gcdeform.cage.as_cage`.
    """
    mesh = _load(path, merge=True, attributes=False)
    if mesh.is_point_set:
        raise MeshIOError(f"{path}: has no faces; a cage needs faces")
    v = mesh.vertices
    if v.shape[1] != 3:
        raise MeshIOError(f"{path}: a cage needs 3-D vertices, got shape {v.shape}")
    if mesh.polygons is None:
        faces = mesh.faces
        info = CageInfo(str(path), len(faces), 0, None, np.arange(len(faces), dtype=np.int64))
    else:
        faces, face_polygon = triangulate(mesh.polygons, v, return_index=True)
        n_split = sum(1 for p in mesh.polygons if len(p) > 3)
        info = CageInfo(str(path), len(mesh.polygons), n_split, mesh.polygons, face_polygon)
        info.n_folded = _count_folded(mesh.polygons, v, faces, face_polygon)
        info.warnings.append(
            f"{path}: {n_split} of {len(mesh.polygons)} cage faces have more than 3 vertices "
            f"and were split into triangles ({TRIANGULATION_RULE})"
        )
        if info.n_folded:
            info.warnings.append(
                f"{path}: {info.n_folded} split cage face(s) are not convex/planar enough for a fan: "
                "some of their triangles face the wrong way; triangulate them in a modeller"
            )
    info.warnings.extend(mesh.warnings)
    return v, faces, info


def read_cage_stack(path):
    """Read one or several deformed cages: ``(stack (K,V,3) float64, faces or None)``.

    ``.npy`` of shape (V,3) is one cage -> (1,V,3); (K,V,3) is K cages; the
    faces are None (a .npy holds positions only).  Any mesh file is read with
    :func:`read_cage` -> (1,V,3) and its (triangulated) faces, so the CLI can
    check that the topology matches the rest cage.  (V,2)/(K,V,2) ``.npy``
    stacks are accepted for 2-D cages.
    """
    p = os.fspath(path)
    if _ext(p) == ".npy":
        arr = _read_npy_array(p)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[2] not in (2, 3) or arr.shape[1] == 0 or arr.shape[0] == 0:
            raise MeshIOError(f"{p}: expected a cage (V,3) or a cage stack (K,V,3), got shape {arr.shape}")
        _check_finite(p, arr)
        return np.ascontiguousarray(arr), None
    v, f, _info = read_cage(p)
    return v[None].copy(), f


def triangulate(polygons, vertices=None, *, return_index=False):
    """Triangulate polygons by :data:`TRIANGULATION_RULE`.

    Polygon ``(p0, p1, ..., pk-1)`` becomes ``(p0, p1, p2), (p0, p2, p3), ...,
    (p0, pk-2, pk-1)``: a quad ``(a, b, c, d)`` is split along ``a-c`` into
    ``(a, b, c), (a, c, d)``.  Triangles keep the polygon's orientation, come
    in polygon order, and a triangle is left as it is.

    The result depends only on the indices, so the rest cage and any deformed
    cage with the same polygons give identical faces.  ``vertices`` (or a
    vertex count) is used only to check that every index is in range; it never
    changes the result.

    polygons : a (P,k) int array or a sequence of index sequences (k >= 3)
    returns  : faces (T,3) int64; with ``return_index=True`` also (T,) int64,
               the polygon each triangle comes from.
    """
    flat, sizes = _flatten_polygons(polygons)
    if sizes.size and sizes.min() < 3:
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise MeshIOError(f"polygon {bad} has {int(sizes[bad])} vertices; a face needs at least 3")
    if flat.size and flat.min() < 0:
        raise MeshIOError(f"polygon vertex index {int(flat.min())} is negative")
    if vertices is not None:
        n = int(vertices) if np.ndim(vertices) == 0 else len(vertices)
        if flat.size and flat.max() >= n:
            raise MeshIOError(f"polygon vertex index {int(flat.max())} is out of range for {n} vertices")
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64) if sizes.size else sizes
    ntri = sizes - 2
    poly = np.repeat(np.arange(len(sizes), dtype=np.int64), ntri)
    # position of each triangle inside its polygon's fan: 1 .. k-2
    first_tri = np.concatenate(([0], np.cumsum(ntri)[:-1])) if ntri.size else ntri
    local = np.arange(len(poly), dtype=np.int64) - np.repeat(first_tri, ntri) + 1
    s = starts[poly]
    faces = np.stack((flat[s], flat[s + local], flat[s + local + 1]), axis=1).astype(np.int64)
    faces = faces.reshape(-1, 3)
    if return_index:
        return faces, poly
    return faces


def write_mesh(path, vertices, faces=None, uv=None, colors=None, quality=None,
               float32=False, normals=False):
    """Write a mesh or point set; the format comes from the extension.

    vertices : (N,3) float ((N,2) is padded with z = 0, noted)
    faces    : None or (F,3) ints for triangles, or a sequence of index
               sequences for polygons (OBJ/PLY/OFF write them as they are;
               STL/glTF triangulate them by :func:`triangulate`).  None or an
               empty array writes a point set (vertices only).
    uv       : (N,2) float -- OBJ ``vt``, PLY ``texture_u texture_v``, glTF TEXCOORD_0
    colors   : (N,3|4) uint8 (floats in [0,1] are scaled) -- OBJ ``v x y z r g b``
               (RGB only), PLY ``red green blue [alpha]``, OFF as COFF, glTF COLOR_0
    quality  : (N,) float -- PLY ``property float quality`` (what MeshLab reads and
               writes as its per-vertex quality)
    float32  : write float32 PLY properties / 9 significant digits instead of
               float64 / 17 digits.  ``.npy`` is then float32 too.
    normals  : False (default) writes no normals -- nothing stale is ever written
               and viewers compute their own.  True writes area-weighted vertex
               normals recomputed from the written positions and faces: OBJ ``vn``,
               PLY ``nx ny nz``, glTF NORMAL (trimesh's).  STL always carries
               facet normals recomputed by trimesh.

    ``.npy`` and ``.xyz`` hold positions only.  Whatever a format cannot hold
    is dropped and named in the returned list of one-line notes.  The write is
    atomic (:func:`atomic_write`); a missing output folder is an error.
    """
    p = os.fspath(path)
    ext = _ext(p)
    if ext not in _WRITERS:
        raise MeshIOError(f"{p}: cannot write '{ext or '(no extension)'}' files; use one of {' '.join(WRITE_FORMATS)}")
    notes = []
    data = _prepare_write(p, vertices, faces, uv, colors, quality, notes)
    writer = _WRITERS[ext]
    try:
        writer(p, data, bool(float32), bool(normals), notes)
    except MeshIOError:
        raise
    except OSError as exc:
        raise MeshIOError(f"{p}: cannot write ({exc.strerror or exc})") from exc
    return notes


@contextlib.contextmanager
def atomic_write(path, mode="wb", *, encoding="utf-8"):
    """Context manager: write ``path`` atomically.

    Yields a file object on a temporary file in the target folder (a hidden
    name ``.<name>.tmp-XXXXXXXX``).  On normal exit it is flushed, fsync'ed and
    moved over ``path`` with :func:`os.replace` (the folder is fsync'ed too);
    the file gets the permissions of the file it replaces, or the usual
    ``0o666 & ~umask``.  On any exception the temporary file is removed and
    ``path`` is left as it was.  ``mode`` is ``"wb"`` or ``"w"``/``"wt"``
    (text: ``encoding``, ``"\\n"`` newlines).  The folder is not created: a
    missing folder raises :class:`MeshIOError`, as do OS errors while creating,
    syncing or renaming the file.

    A symbolic link is written through (the file it points to is replaced,
    the link kept), and an existing device or FIFO (``/dev/null``, a pipe) is
    written to directly: neither is ever replaced by a regular file.
    """
    if mode not in ("wb", "w", "wt"):
        raise ValueError(f"atomic_write mode must be 'wb', 'w' or 'wt', got {mode!r}")
    p = os.path.realpath(os.fspath(path)) if os.path.islink(os.fspath(path)) else os.fspath(path)
    if os.path.exists(p) and not os.path.isdir(p) and not os.path.isfile(p):
        with open(p, mode, **({} if "b" in mode else {"encoding": encoding, "newline": "\n"})) as fh:
            yield fh
        return
    folder = os.path.dirname(os.path.abspath(p))
    name = os.path.basename(p)
    if not name:
        raise MeshIOError(f"{p}: not a file name")
    if not os.path.isdir(folder):
        raise MeshIOError(f"{p}: output folder {folder} does not exist")
    if os.path.isdir(p):
        raise MeshIOError(f"{p}: is a folder")
    try:
        perm = os.stat(p).st_mode & 0o7777
    except OSError:
        umask = os.umask(0o022)
        os.umask(umask)
        perm = 0o666 & ~umask
    # The temporary file is created inside the try, so that an interrupt arriving
    # at any point after its creation (even before its name is known to us in a
    # variable of mkstemp's) still removes it.
    tmp = os.path.join(folder, f".{name}.tmp-{secrets.token_hex(4)}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            fh = os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": encoding, "newline": "\n"}))
        except BaseException:
            os.close(fd)
            raise
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, perm)
        os.replace(tmp, p)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, MeshIOError):
            raise MeshIOError(f"{p}: cannot write in {folder} ({exc.strerror or exc})") from exc
        raise
    _fsync_folder(folder)


# --------------------------------------------------------------------------- reading


class _AttrNote(str):
    """Internal: a warning about UVs/colours (irrelevant to cages, so read_cage drops it)."""


class _Corrupt(Exception):
    """Internal: a parser found the data malformed (turned into MeshIOError)."""


def _ext(path):
    return os.path.splitext(os.fspath(path))[1].lower()


def _read_bytes(path):
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise MeshIOError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise MeshIOError(f"{path}: is a folder, not a file") from None
    except OSError as exc:
        raise MeshIOError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not data.strip():
        raise MeshIOError(f"{path}: file is empty")
    return data


def _check_file(path):
    if not os.path.exists(path):
        raise MeshIOError(f"{path}: no such file")
    if os.path.isdir(path):
        raise MeshIOError(f"{path}: is a folder, not a file")
    if not os.access(path, os.R_OK):
        raise MeshIOError(f"{path}: cannot read (permission denied)")
    if os.path.getsize(path) == 0:
        raise MeshIOError(f"{path}: file is empty")


def _one_line(exc):
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _load(path, merge, attributes=True):
    p = os.fspath(path)
    ext = _ext(p)
    if ext not in READ_FORMATS:
        raise MeshIOError(f"{p}: unknown mesh format '{ext or '(no extension)'}'; readable: {' '.join(READ_FORMATS)}")
    try:
        if ext == ".npy":
            mesh = _read_npy(p, None, merge)
        elif ext in _OWN_READERS:
            mesh = _OWN[ext](p, _read_bytes(p), merge)
        elif ext in _TRIMESH_READERS:
            _check_file(p)
            mesh = _read_trimesh(p, ext)
        else:
            _check_file(p)
            mesh = _read_pymeshlab(p)
    except MeshIOError:
        raise
    except _Corrupt as exc:
        raise MeshIOError(f"{p}: corrupt {ext[1:].upper()} file: {_one_line(exc)}") from None
    except Exception as exc:  # anything a third-party reader throws at bad data
        raise MeshIOError(f"{p}: cannot read {ext[1:].upper()} file: {_one_line(exc)}") from None
    mesh.source, mesh.format = p, ext
    if not attributes:
        mesh.uv = mesh.colors = mesh.quality = None
        mesh.warnings = [w for w in mesh.warnings if not isinstance(w, _AttrNote)]
    return _finish(p, mesh)


def _finish(path, mesh):
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise MeshIOError(f"{path}: vertices have shape {v.shape}, expected (N,3)")
    if len(v) == 0:
        raise MeshIOError(f"{path}: contains no vertices")
    _check_finite(path, v)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        bad = f.min() if f.min() < 0 else f.max()
        raise MeshIOError(f"{path}: face index {int(bad)} is out of range for {len(v)} vertices")
    mesh.vertices, mesh.faces = v, f
    n = len(v)
    if mesh.uv is not None:
        uv = np.ascontiguousarray(mesh.uv, dtype=np.float64)
        if uv.shape != (n, 2) or not np.all(np.isfinite(uv)):
            mesh.warnings.append(f"{path}: UVs dropped (shape {uv.shape} or non-finite values)")
            uv = None
        mesh.uv = uv
    if mesh.colors is not None:
        c = np.asarray(mesh.colors)
        if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
            mesh.warnings.append(f"{path}: vertex colours dropped (shape {c.shape})")
            c = None
        mesh.colors = None if c is None else _to_uint8_colors(c)
    if mesh.quality is not None:
        q = np.ascontiguousarray(mesh.quality, dtype=np.float64).reshape(-1)
        mesh.quality = q if q.shape == (n,) else None
    return mesh


def _check_finite(path, arr):
    ok = np.isfinite(arr)
    if not ok.all():
        row = int(np.flatnonzero(~ok.reshape(len(arr), -1).all(axis=1))[0]) if arr.ndim == 2 else None
        where = f" (first at vertex {row})" if row is not None else ""
        raise MeshIOError(f"{path}: coordinates contain NaN or inf{where}")


def _to_uint8_colors(c):
    c = np.asarray(c)
    if c.dtype == np.uint8:
        return np.ascontiguousarray(c)
    if np.issubdtype(c.dtype, np.floating):
        c = np.where(np.isfinite(c), c, 0.0)
        if c.size and c.max() <= 1.0:
            c = c * 255.0
        c = np.rint(c)
    return np.ascontiguousarray(np.clip(c, 0, 255).astype(np.uint8))


def _flatten_polygons(polygons):
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        arr = np.asarray(polygons)
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            if not np.all(np.mod(arr, 1) == 0):
                raise MeshIOError("faces must hold integer vertex indices")
        return arr.astype(np.int64).reshape(-1), np.full(len(arr), arr.shape[1], dtype=np.int64)
    polys = list(polygons)
    sizes = np.fromiter((len(q) for q in polys), dtype=np.int64, count=len(polys))
    try:
        flat = np.fromiter(itertools.chain.from_iterable(polys), dtype=np.float64, count=int(sizes.sum()))
    except (TypeError, ValueError):
        raise MeshIOError("faces must be sequences of integer vertex indices") from None
    if flat.size and not np.all(np.mod(flat, 1) == 0):
        raise MeshIOError("faces must hold integer vertex indices")
    return flat.astype(np.int64), sizes


def _faces_from_polygons(polys):
    """(faces (F,3), polygons or None) from a list of index sequences."""
    for j, q in enumerate(polys):
        if len(q) < 3:
            raise _Corrupt(f"face {j} has {len(q)} vertices; a face needs at least 3")
    if polys and all(len(q) == 3 for q in polys):
        return np.array(polys, dtype=np.int64).reshape(-1, 3), None
    tuples = [tuple(int(i) for i in q) for q in polys]
    return triangulate(tuples), tuples


def _corner_uvs(path, n, corner_v, corner_uv, merge, warnings):
    """Per-position UVs from per-corner UVs, or None; raise on seams unless merge."""
    corner_v = np.asarray(corner_v, dtype=np.int64)
    corner_uv = np.asarray(corner_uv, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(corner_uv)):
        warnings.append(_AttrNote(f"{path}: UVs dropped (NaN or inf texture coordinates)"))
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
                f"load would make {split} vertices; merge them (--merge; merge=True in Python) to keep the {n} positions (UVs are then dropped)"
            )
        warnings.append(_AttrNote(
            f"{path}: UVs dropped: {len(seam)} positions carry several UVs (UV seams); "
            f"kept the file's {n} positions"
        ))
        return None
    missing = n - int(np.count_nonzero(np.bincount(corner_v, minlength=n)))
    if missing:
        warnings.append(_AttrNote(f"{path}: {missing} positions have no UV (set to 0, 0)"))
    return uv


# -- OBJ


def _obj_relative(i, count, lineno, what):
    if i >= 0:
        return i
    if count + 1 + i < 1:
        raise _Corrupt(f"line {lineno}: relative {what} index {i} points before the first one")
    return count + 1 + i


def _read_obj(path, data, merge):
    text = data.decode("utf-8", errors="replace")
    if "\\\n" in text or "\\\r\n" in text:
        text = re.sub(r"\\\r?\n", " ", text)
    pos, vts = [], []
    corner_v, corner_t, sizes = [], [], []  # flat 1-based indices as written, corners per face
    textured = []  # per face: gives texture indices
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise _Corrupt(f"line {lineno}: a 'v' line needs 3 coordinates")
            pos.append(parts)
        elif key == "vt":
            if len(parts) < 2:
                raise _Corrupt(f"line {lineno}: a 'vt' line needs a coordinate")
            vts.append((parts[1], parts[2] if len(parts) > 2 else "0"))
        elif key == "f":
            k = len(parts) - 1
            if k < 3:
                raise _Corrupt(f"line {lineno}: a face needs at least 3 vertices")
            try:
                if "/" not in line:
                    fv, ft = [int(t) for t in parts[1:]], None
                else:
                    split = [t.split("/") for t in parts[1:]]
                    fv = [int(a[0]) for a in split]
                    ft = [int(a[1]) for a in split if len(a) > 1 and a[1]]
                    if not ft:
                        ft = None
                    elif len(ft) != k:
                        raise _Corrupt(f"line {lineno}: face gives texture indices for some corners only")
            except ValueError:
                raise _Corrupt(f"line {lineno}: bad face {line.strip()!r}") from None
            if "-" in line:  # relative indices count back from the last 'v'/'vt' line so far
                fv = [_obj_relative(i, len(pos), lineno, "vertex") for i in fv]
                if ft is not None:
                    ft = [_obj_relative(i, len(vts), lineno, "texture") for i in ft]
            corner_v.extend(fv)
            sizes.append(k)
            textured.append(ft is not None)
            if ft is not None:
                corner_t.extend(ft)
        # vn, vp, l, p, o, g, s, usemtl, mtllib, ...: not needed here
    warnings = []
    if not pos:
        raise MeshIOError(f"{path}: contains no vertices ('v' lines)")
    n = len(pos)
    widths = {len(r) for r in pos}
    try:
        if len(widths) == 1:
            arr = np.array([r[1:] for r in pos], dtype=np.float64)
        else:
            arr = np.array([r[1:4] for r in pos], dtype=np.float64)
    except ValueError:
        raise _Corrupt("a 'v' line holds something that is not a number") from None
    vertices = arr[:, :3]
    colors = None
    if len(widths) == 1 and arr.shape[1] in (6, 7):
        colors = arr[:, 3:]
    elif max(widths) >= 7:
        warnings.append(_AttrNote(f"{path}: vertex colours dropped (only some 'v' lines have them)"))
    cv = np.array(corner_v, dtype=np.int64) - 1
    if cv.size and (cv.min() < 0 or cv.max() >= n):
        bad = int(cv.min() + 1 if cv.min() < 0 else cv.max() + 1)
        raise _Corrupt(f"a face refers to vertex {bad}, but the file has {n} 'v' lines")
    sizes = np.array(sizes, dtype=np.int64)
    if np.all(sizes == 3):  # also a point set: no faces
        faces, polygons = cv.reshape(-1, 3), None
    else:
        polygons = [tuple(q.tolist()) for q in np.split(cv, np.cumsum(sizes)[:-1])]
        faces = triangulate(polygons)
    uv = None
    has_t = any(textured)
    if has_t and not all(textured):
        warnings.append(_AttrNote(f"{path}: UVs dropped (only some faces give texture indices)"))
    elif has_t:
        try:
            vt = np.array(vts, dtype=np.float64).reshape(-1, 2)
        except ValueError:
            raise _Corrupt("a 'vt' line holds something that is not a number") from None
        ct = np.array(corner_t, dtype=np.int64) - 1
        if ct.min() < 0 or ct.max() >= len(vt):
            bad = int(ct.min() + 1 if ct.min() < 0 else ct.max() + 1)
            raise _Corrupt(f"a face refers to texture coordinate {bad}, but the file has {len(vt)} 'vt' lines")
        uv = _corner_uvs(path, n, cv, vt[ct], merge, warnings)
    return Mesh(vertices, faces, uv=uv, colors=colors, polygons=polygons, warnings=warnings)


# -- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


def _ply_type(name):
    try:
        return _PLY_TYPES[name]
    except KeyError:
        raise _Corrupt(f"unknown PLY property type '{name}'") from None


def _parse_ply(data):
    """{element: {property: array}}; list properties are (n,k) arrays or lists of arrays."""
    if not data.startswith(b"ply"):
        raise _Corrupt("missing the 'ply' magic line")
    m = re.search(rb"end_header[ \t]*\r?\n", data)
    if m is None:
        raise _Corrupt("header has no 'end_header' line")
    header = data[: m.start()].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for line in header[1:]:
        t = line.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        if t[0] == "format" and len(t) >= 2:
            fmt = t[1]
        elif t[0] == "element" and len(t) == 3:
            try:
                elements.append((t[1], int(t[2]), []))
            except ValueError:
                raise _Corrupt(f"bad header line {line!r}") from None
        elif t[0] == "property" and elements and len(t) == 5 and t[1] == "list":
            elements[-1][2].append((t[4], _ply_type(t[2]), _ply_type(t[3])))
        elif t[0] == "property" and elements and len(t) == 3:
            elements[-1][2].append((t[2], _ply_type(t[1]), None))
        else:
            raise _Corrupt(f"bad header line {line!r}")
    body = data[m.end():]
    if fmt == "ascii":
        return _ply_ascii(body, elements)
    if fmt in ("binary_little_endian", "binary_big_endian"):
        return _ply_binary(body, elements, "<" if fmt == "binary_little_endian" else ">")
    raise _Corrupt(f"unsupported PLY format {fmt!r}")


def _ply_ascii(body, elements):
    tokens = body.split()
    at, out = 0, {}
    for name, count, props in elements:
        if not any(p[2] for p in props):
            k = len(props)
            chunk = tokens[at: at + count * k]
            if len(chunk) < count * k:
                raise _Corrupt(f"element '{name}' is truncated")
            at += count * k
            try:
                table = np.array(chunk, dtype=np.float64).reshape(count, k)
            except ValueError:
                raise _Corrupt(f"element '{name}' holds something that is not a number") from None
            out[name] = {p[0]: table[:, j].astype(p[1]) for j, p in enumerate(props)}
            continue
        cols = {p[0]: [] for p in props}
        try:
            for _ in range(count):
                for pname, ptype, item in props:
                    if item is None:
                        cols[pname].append(float(tokens[at]))
                        at += 1
                    else:
                        k = int(tokens[at])
                        vals = tokens[at + 1: at + 1 + k]
                        if len(vals) < k:
                            raise IndexError
                        cols[pname].append(np.array(vals, dtype=np.float64).astype(item))
                        at += 1 + k
        except IndexError:
            raise _Corrupt(f"element '{name}' is truncated") from None
        except ValueError:
            raise _Corrupt(f"element '{name}' holds something that is not a number") from None
        out[name] = {p[0]: (cols[p[0]] if p[2] else np.array(cols[p[0]]).astype(p[1])) for p in props}
    return out


def _ply_binary(body, elements, endian):
    at, out, size = 0, {}, len(body)
    for name, count, props in elements:
        if not any(p[2] for p in props):
            dt = np.dtype([(p[0], endian + p[1]) for p in props])
            if at + count * dt.itemsize > size:
                raise _Corrupt(f"element '{name}' is truncated")
            arr = np.frombuffer(body, dt, count=count, offset=at)
            at += count * dt.itemsize
            out[name] = {p[0]: arr[p[0]].astype(p[1]) for p in props}
            continue
        if count == 0:
            out[name] = {p[0]: ([] if p[2] else np.zeros(0, p[1])) for p in props}
            continue
        fixed = _ply_binary_fixed(body, at, count, props, endian)
        if fixed is not None:
            out[name], at = fixed
            continue
        # lists of varying length: walk the rows
        cols = {p[0]: [] for p in props}
        try:
            for _ in range(count):
                for pname, ptype, item in props:
                    if item is None:
                        cols[pname].append(struct.unpack_from(endian + _STRUCT[ptype], body, at)[0])
                        at += np.dtype(ptype).itemsize
                    else:
                        k = struct.unpack_from(endian + _STRUCT[ptype], body, at)[0]
                        at += np.dtype(ptype).itemsize
                        nbytes = k * np.dtype(item).itemsize
                        if at + nbytes > size:
                            raise struct.error
                        cols[pname].append(np.frombuffer(body, endian + item, count=k, offset=at).astype(item))
                        at += nbytes
        except struct.error:
            raise _Corrupt(f"element '{name}' is truncated") from None
        out[name] = {p[0]: (cols[p[0]] if p[2] else np.array(cols[p[0]]).astype(p[1])) for p in props}
    return out


def _ply_binary_fixed(body, at, count, props, endian):
    """Vectorised read when every list in the element has the first row's length."""
    fields, pos = [], at
    try:
        for pname, ptype, item in props:
            if item is None:
                fields.append((pname, endian + ptype))
                pos += np.dtype(ptype).itemsize
            else:
                k = struct.unpack_from(endian + _STRUCT[ptype], body, pos)[0]
                fields.append((f"__count_of_{pname}", endian + ptype))
                fields.append((pname, endian + item, (k,)))
                pos += np.dtype(ptype).itemsize + k * np.dtype(item).itemsize
    except struct.error:
        raise _Corrupt("file is truncated") from None
    dt = np.dtype(fields)
    if at + count * dt.itemsize > len(body):
        return None
    arr = np.frombuffer(body, dt, count=count, offset=at)
    cols = {}
    for pname, ptype, item in props:
        if item is None:
            cols[pname] = arr[pname].astype(ptype)
        else:
            k = arr.dtype[pname].shape[0]
            if not np.all(arr[f"__count_of_{pname}"] == k):
                return None
            cols[pname] = arr[pname].astype(item).reshape(count, k)
    return cols, at + count * dt.itemsize


def _read_ply(path, data, merge):
    try:
        elements = _parse_ply(data)
    except (ValueError, struct.error) as exc:
        raise _Corrupt(_one_line(exc)) from None
    vert = elements.get("vertex")
    if not vert or not all(k in vert for k in "xyz"):
        raise MeshIOError(f"{path}: has no vertex element with x, y, z")
    n = len(vert["x"])
    if n == 0:
        raise MeshIOError(f"{path}: contains no vertices")
    vertices = np.column_stack([np.asarray(vert[k], dtype=np.float64) for k in "xyz"])
    warnings, polygons = [], None
    faces = np.zeros((0, 3), dtype=np.int64)
    face = elements.get("face", {})
    index_name = next((k for k in ("vertex_indices", "vertex_index") if k in face), None)
    raw = face.get(index_name) if index_name else None
    if raw is not None and len(raw):
        if isinstance(raw, np.ndarray) and raw.ndim == 2:
            if raw.shape[1] == 3:
                faces = raw.astype(np.int64)
            else:
                polygons = [tuple(int(i) for i in r) for r in raw]
                faces = triangulate(raw)
        else:
            faces, polygons = _faces_from_polygons([list(r) for r in raw])
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise _Corrupt(f"a face refers to vertex {int(faces.max() if faces.max() >= n else faces.min())} of {n}")
    colors = None
    for names in (("red", "green", "blue", "alpha"), ("diffuse_red", "diffuse_green", "diffuse_blue", "diffuse_alpha"),
                  ("r", "g", "b", "a")):
        if all(k in vert for k in names[:3]):
            cols = [vert[k] for k in names if k in vert]
            colors = np.column_stack(cols)
            break
    uv = None
    for a, b in (("texture_u", "texture_v"), ("s", "t"), ("u", "v"), ("texture_s", "texture_t")):
        if a in vert and b in vert:
            uv = np.column_stack((vert[a], vert[b])).astype(np.float64)
            break
    if uv is None and "texcoord" in face and len(face["texcoord"]) and raw is not None:
        tc = face["texcoord"]
        def flat(lists, dtype):
            if isinstance(lists, np.ndarray) and lists.ndim == 2:
                return lists.astype(dtype).reshape(-1)
            return np.concatenate([np.asarray(r, dtype=dtype) for r in lists])

        corner_v, corner_uv = flat(raw, np.int64), flat(tc, np.float64)
        if len(corner_uv) != 2 * len(corner_v):
            warnings.append(_AttrNote(f"{path}: per-face texcoords dropped (not 2 values per corner)"))
        else:
            uv = _corner_uvs(path, n, corner_v, corner_uv, merge, warnings)
    quality = np.asarray(vert["quality"], dtype=np.float64) if "quality" in vert else None
    return Mesh(vertices, faces, uv=uv, colors=colors, quality=quality, polygons=polygons, warnings=warnings)


# -- OFF


def _read_off(path, data, merge):
    text = data.decode("utf-8", errors="replace")
    lines = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append(line.split())
    if not lines:
        raise MeshIOError(f"{path}: file is empty")
    m = re.fullmatch(r"(ST)?(C)?(N)?(4)?(n)?OFF", lines[0][0])
    if m is None:
        raise _Corrupt(f"first keyword is {lines[0][0]!r}, not OFF")
    if m.group(1) or m.group(4) or m.group(5):
        raise _Corrupt(f"{lines[0][0]} variant is not supported (only OFF, COFF, NOFF, CNOFF)")
    has_c, has_n = bool(m.group(2)), bool(m.group(3))
    rest = lines[0][1:]
    if rest and rest[0].upper() == "BINARY":
        raise _Corrupt("binary OFF is not supported")
    body = lines[1:]
    if not rest:
        if not body:
            raise _Corrupt("missing the vertex/face count line")
        rest, body = body[0], body[1:]
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise _Corrupt("bad vertex/face count line") from None
    if nv == 0:
        raise MeshIOError(f"{path}: contains no vertices")
    if len(body) < nv + nf:
        raise _Corrupt(f"expects {nv} vertices and {nf} faces but has {len(body)} data lines")
    vrows = body[:nv]
    try:
        vertices = np.array([r[:3] for r in vrows], dtype=np.float64)
    except ValueError:
        raise _Corrupt("a vertex line holds something that is not a number, or fewer than 3") from None
    colors = None
    if has_c:
        start = 6 if has_n else 3
        crow = [r[start:] for r in vrows]
        if all(len(c) in (3, 4) for c in crow) and len({len(c) for c in crow}) == 1:
            is_float = any(("." in t or "e" in t.lower()) for c in crow[:50] for t in c)
            colors = np.array(crow, dtype=np.float64)
            if not is_float:
                colors = colors.astype(np.int64)
            elif colors.size and colors.max() > 1.0:
                colors = colors / 255.0
        else:
            colors = None
    polys = []
    for j, r in enumerate(body[nv: nv + nf]):
        try:
            k = int(r[0])
            idx = [int(t) for t in r[1: 1 + k]]
        except ValueError:
            raise _Corrupt(f"face {j} is not a list of integers") from None
        if len(idx) != k or k < 3:
            raise _Corrupt(f"face {j} is malformed")
        polys.append(idx)
    faces, polygons = _faces_from_polygons(polys)
    if faces.size and (faces.min() < 0 or faces.max() >= nv):
        raise _Corrupt(f"a face refers to a vertex outside 0..{nv - 1}")
    mesh = Mesh(vertices, faces, colors=colors, polygons=polygons)
    if has_c and colors is None:
        mesh.warnings.append(_AttrNote(f"{path}: vertex colours dropped (unsupported COFF colour form)"))
    return mesh


# -- XYZ and NPY


def _read_xyz(path, data, merge):
    text = data.decode("utf-8", errors="replace")
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = re.split(r"[,\s]+", line)
        if len(parts) < 3:
            raise _Corrupt(f"line {lineno} has fewer than 3 numbers")
        rows.append(parts[:3])
    if not rows:
        raise MeshIOError(f"{path}: contains no points")
    try:
        vertices = np.array(rows, dtype=np.float64)
    except ValueError:
        raise _Corrupt("a line holds something that is not a number") from None
    return Mesh(vertices, np.zeros((0, 3), dtype=np.int64))


def _read_npy_array(path):
    _check_file(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise MeshIOError(f"{path}: cannot read NPY file: {_one_line(exc)}") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise MeshIOError(f"{path}: expected an array of real numbers, got {getattr(arr, 'dtype', type(arr))}")
    return arr.astype(np.float64)


def _read_npy(path, data, merge):
    arr = _read_npy_array(path)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise MeshIOError(f"{path}: expected points of shape (N,3) or (N,2), got {arr.shape}")
    return Mesh(arr, np.zeros((0, 3), dtype=np.int64))


_OWN = {".obj": _read_obj, ".ply": _read_ply, ".off": _read_off, ".xyz": _read_xyz, ".npy": _read_npy}


# -- trimesh (STL, glTF/GLB) and pymeshlab


def _natural_key(name):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(name))]


def _read_trimesh(path, ext):
    import trimesh

    scene = trimesh.load_scene(path, file_type=ext[1:], process=False)
    parts = []
    for node in sorted(scene.graph.nodes_geometry, key=_natural_key):
        transform, gname = scene.graph[node]
        geom = scene.geometry[gname]
        if isinstance(geom, trimesh.Trimesh):
            kind = "mesh"
        elif isinstance(geom, trimesh.PointCloud):
            kind = "points"
        else:
            continue
        parts.append((node, kind, geom, np.asarray(transform, dtype=np.float64)))
    if not parts:
        raise MeshIOError(f"{path}: contains no mesh or point geometry")
    if len({k for _, k, _, _ in parts}) > 1:
        raise MeshIOError(f"{path}: scene mixes meshes and point clouds; export them separately")
    warnings = []
    if len(parts) > 1:
        warnings.append(
            f"{path}: concatenated {len(parts)} geometries in node-name order: "
            + ", ".join(str(p[0]) for p in parts[:8]) + (" ..." if len(parts) > 8 else "")
        )
    vs, fs, uvs, cols, offset = [], [], [], [], 0
    for _node, kind, geom, tf in parts:
        v = np.asarray(geom.vertices, dtype=np.float64)
        if not np.array_equal(tf, np.eye(4)):
            v = v @ tf[:3, :3].T + tf[:3, 3]
        vs.append(v)
        if kind == "mesh":
            fs.append(np.asarray(geom.faces, dtype=np.int64) + offset)
        offset += len(v)
        vis = getattr(geom, "visual", None)
        uv = getattr(vis, "uv", None) if vis is not None else None
        uvs.append(None if uv is None or len(uv) != len(v) else np.asarray(uv, dtype=np.float64))
        col = None
        if vis is not None and getattr(vis, "kind", None) == "vertex":
            col = np.asarray(vis.vertex_colors)
        cols.append(col if col is not None and len(col) == len(v) else None)
    vertices = np.concatenate(vs)
    faces = np.concatenate(fs) if fs else np.zeros((0, 3), dtype=np.int64)
    uv = np.concatenate(uvs) if all(u is not None for u in uvs) else None
    if uv is None and any(u is not None for u in uvs):
        warnings.append(_AttrNote(f"{path}: UVs dropped (only some geometries have them)"))
    colors = np.concatenate(cols) if all(c is not None for c in cols) else None
    if colors is None and any(c is not None for c in cols):
        warnings.append(_AttrNote(f"{path}: vertex colours dropped (only some geometries have them)"))
    if ext == ".stl":
        vertices, faces = _merge_exact(vertices, faces)
        uv = colors = None
    return Mesh(vertices, faces, uv=uv, colors=colors, warnings=warnings)


def _merge_exact(vertices, faces):
    """Merge bitwise-equal positions; new vertices numbered by first occurrence."""
    if len(vertices) == 0:
        return vertices, faces
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inverse.reshape(-1)][faces]


def _read_pymeshlab(path):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(path)
    m = ms.current_mesh()
    vertices = np.asarray(m.vertex_matrix(), dtype=np.float64)
    faces = np.asarray(m.face_matrix(), dtype=np.int64).reshape(-1, 3)
    colors = uv = None
    if m.has_vertex_color():
        colors = np.asarray(m.vertex_color_matrix(), dtype=np.float64)
    if m.has_vertex_tex_coord():
        uv = np.asarray(m.vertex_tex_coord_matrix(), dtype=np.float64)
    return Mesh(vertices, faces, uv=uv, colors=colors)


# --------------------------------------------------------------------------- writing


@dataclass
class _Out:
    vertices: np.ndarray
    faces: np.ndarray | None  # (F,3) int64 triangles, or None when polygons is set
    polygons: list | None
    uv: np.ndarray | None
    colors: np.ndarray | None
    quality: np.ndarray | None

    @property
    def n_faces(self):
        return len(self.polygons) if self.polygons is not None else len(self.faces)

    def triangles(self):
        return self.faces if self.polygons is None else triangulate(self.polygons)


def _prepare_write(path, vertices, faces, uv, colors, quality, notes):
    v = np.asarray(vertices)
    if v.dtype.kind not in "fiu":
        raise MeshIOError(f"{path}: vertices must be real numbers, got {v.dtype}")
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] not in (2, 3) or len(v) == 0:
        raise MeshIOError(f"{path}: vertices must have shape (N,3) with N >= 1, got {v.shape}")
    _check_finite(path, v)
    if v.shape[1] == 2 and _ext(path) != ".npy":
        v = np.column_stack((v, np.zeros(len(v))))
        notes.append(f"{path}: 2-D positions written with z = 0")
    n = len(v)
    tri, polys = np.zeros((0, 3), dtype=np.int64), None
    if faces is not None:
        try:
            if isinstance(faces, np.ndarray) and faces.size == 0:
                flat, sizes = np.zeros(0, np.int64), np.zeros(0, np.int64)
            else:
                flat, sizes = _flatten_polygons(faces)
        except MeshIOError as exc:
            raise MeshIOError(f"{path}: {exc}") from None
        if sizes.size and sizes.min() < 3:
            raise MeshIOError(f"{path}: face {int(np.argmin(sizes))} has fewer than 3 vertices")
        if flat.size and (flat.min() < 0 or flat.max() >= n):
            bad = flat.min() if flat.min() < 0 else flat.max()
            raise MeshIOError(f"{path}: face index {int(bad)} is out of range for {n} vertices")
        if sizes.size and np.all(sizes == 3):
            tri = flat.reshape(-1, 3)
        elif sizes.size:
            polys = [tuple(q.tolist()) for q in np.split(flat, np.cumsum(sizes)[:-1])]
    if uv is not None:
        uv = np.ascontiguousarray(uv, dtype=np.float64)
        if uv.shape != (n, 2):
            raise MeshIOError(f"{path}: uv must have shape ({n}, 2), got {uv.shape}")
        if not np.all(np.isfinite(uv)):
            raise MeshIOError(f"{path}: uv contains NaN or inf")
    if colors is not None:
        c = np.asarray(colors)
        if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
            raise MeshIOError(f"{path}: colors must have shape ({n}, 3) or ({n}, 4), got {c.shape}")
        if c.dtype.kind == "f" and not np.all(np.isfinite(c)):
            raise MeshIOError(f"{path}: colors contain NaN or inf")
        colors = _to_uint8_colors(c)
    if quality is not None:
        quality = np.ascontiguousarray(quality, dtype=np.float64).reshape(-1)
        if quality.shape != (n,):
            raise MeshIOError(f"{path}: quality must have shape ({n},), got {quality.shape}")
    return _Out(v, tri if polys is None else None, polys, uv, colors, quality)


def _vertex_normals(v, tri):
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


def _drop(notes, path, fmt, **given):
    for name, value in given.items():
        if value is not None:
            notes.append(f"{path}: {fmt} does not store {name}; dropped")


def _fmt(float32):
    return "%.9g" if float32 else "%.17g"


def _positions(d, float32):
    return d.vertices.astype(np.float32) if float32 else d.vertices


def _text_polys(fh, prefix, polys, corner):
    for q in polys:
        fh.write(prefix + " ".join(corner(i) for i in q) + "\n")


def _write_obj(path, d, float32, normals, notes):
    f = _fmt(float32)
    with atomic_write(path, "w") as fh:
        fh.write(f"# written by gcdeform\n# {len(d.vertices)} vertices, {d.n_faces} faces\n")
        vcols = _positions(d, float32)
        vfmt = f"v {f} {f} {f}"
        if d.colors is not None:
            if d.colors.shape[1] == 4:
                notes.append(f"{path}: OBJ stores RGB vertex colours only; alpha dropped")
            vcols = np.column_stack((vcols.astype(np.float64), d.colors[:, :3] / 255.0))
            vfmt += " %.6g %.6g %.6g"
        np.savetxt(fh, vcols, fmt=vfmt)
        if d.uv is not None:
            np.savetxt(fh, d.uv.astype(np.float32) if float32 else d.uv, fmt=f"vt {f} {f}")
        has_n = normals and d.n_faces > 0
        if has_n:
            np.savetxt(fh, _vertex_normals(d.vertices, d.triangles()), fmt="vn %.9g %.9g %.9g")
        _drop(notes, path, "OBJ", quality=d.quality)
        if d.n_faces == 0:
            return
        if d.uv is not None and has_n:
            reps, corner = 3, "%d/%d/%d"
        elif d.uv is not None:
            reps, corner = 2, "%d/%d"
        elif has_n:
            reps, corner = 2, "%d//%d"
        else:
            reps, corner = 1, "%d"
        if d.polygons is None:
            np.savetxt(fh, np.repeat(d.faces + 1, reps, axis=1), fmt="f " + " ".join([corner] * 3))
        else:
            _text_polys(fh, "f ", d.polygons, lambda i: corner % ((i + 1,) * reps))


def _write_ply(path, d, float32, normals, notes):
    real = "float" if float32 else "double"
    rt = "<f4" if float32 else "<f8"
    fields, props = [("x", rt), ("y", rt), ("z", rt)], [f"property {real} {k}" for k in "xyz"]
    has_n = normals and d.n_faces > 0
    if has_n:
        fields += [("nx", rt), ("ny", rt), ("nz", rt)]
        props += [f"property {real} {k}" for k in ("nx", "ny", "nz")]
    cnames = ("red", "green", "blue", "alpha")
    if d.colors is not None:
        k = d.colors.shape[1]
        fields += [(c, "u1") for c in cnames[:k]]
        props += [f"property uchar {c}" for c in cnames[:k]]
    if d.uv is not None:
        fields += [("texture_u", rt), ("texture_v", rt)]
        props += [f"property {real} texture_u", f"property {real} texture_v"]
    if d.quality is not None:
        fields += [("quality", "<f4")]
        props += ["property float quality"]
    arr = np.empty(len(d.vertices), dtype=np.dtype(fields))
    for j, k in enumerate("xyz"):
        arr[k] = d.vertices[:, j]
    if has_n:
        nrm = _vertex_normals(d.vertices, d.triangles())
        for j, k in enumerate(("nx", "ny", "nz")):
            arr[k] = nrm[:, j]
    if d.colors is not None:
        for j in range(d.colors.shape[1]):
            arr[cnames[j]] = d.colors[:, j]
    if d.uv is not None:
        arr["texture_u"], arr["texture_v"] = d.uv[:, 0], d.uv[:, 1]
    if d.quality is not None:
        arr["quality"] = d.quality
    lines = ["ply", "format binary_little_endian 1.0", "comment written by gcdeform",
             f"element vertex {len(d.vertices)}", *props]
    if d.n_faces:
        sizes = [len(q) for q in d.polygons] if d.polygons is not None else [3]
        ctype = "uchar" if max(sizes) <= 255 else "int"
        lines += [f"element face {d.n_faces}", f"property list {ctype} int vertex_indices"]
    lines.append("end_header")
    with atomic_write(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(arr.tobytes())
        if not d.n_faces:
            return
        if d.polygons is None:
            fa = np.empty(len(d.faces), dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
            fa["n"], fa["i"] = 3, d.faces
            fh.write(fa.tobytes())
        else:
            cfmt = "<B" if ctype == "uchar" else "<i"
            fh.write(b"".join(struct.pack(cfmt, len(q)) + np.asarray(q, dtype="<i4").tobytes() for q in d.polygons))


def _write_off(path, d, float32, normals, notes):
    f = _fmt(float32)
    _drop(notes, path, "OFF", uv=d.uv, quality=d.quality)
    if normals:
        notes.append(f"{path}: OFF normals are not written")
    with atomic_write(path, "w") as fh:
        pos = _positions(d, float32)
        if d.colors is not None:
            c = d.colors if d.colors.shape[1] == 4 else np.column_stack((d.colors, np.full(len(pos), 255, np.uint8)))
            fh.write(f"COFF\n{len(pos)} {d.n_faces} 0\n")
            np.savetxt(fh, np.column_stack((pos.astype(np.float64), c)), fmt=f"{f} {f} {f} %d %d %d %d")
        else:
            fh.write(f"OFF\n{len(pos)} {d.n_faces} 0\n")
            np.savetxt(fh, pos, fmt=f"{f} {f} {f}")
        if d.polygons is None:
            if len(d.faces):
                np.savetxt(fh, d.faces, fmt="3 %d %d %d")
        else:
            for q in d.polygons:
                fh.write(f"{len(q)} " + " ".join(str(i) for i in q) + "\n")


def _write_xyz(path, d, float32, normals, notes):
    _drop(notes, path, "XYZ", faces=d.polygons if d.polygons is not None else (d.faces if len(d.faces) else None),
          uv=d.uv, colors=d.colors, quality=d.quality)
    f = _fmt(float32)
    with atomic_write(path, "w") as fh:
        np.savetxt(fh, _positions(d, float32), fmt=f"{f} {f} {f}")


def _write_npy(path, d, float32, normals, notes):
    _drop(notes, path, "NPY", faces=d.polygons if d.polygons is not None else (d.faces if len(d.faces) else None),
          uv=d.uv, colors=d.colors, quality=d.quality)
    with atomic_write(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(_positions(d, float32)), allow_pickle=False)


def _write_stl(path, d, float32, normals, notes):
    import trimesh

    if d.n_faces == 0:
        raise MeshIOError(f"{path}: STL cannot store a point set (no faces)")
    _drop(notes, path, "STL", uv=d.uv, colors=d.colors, quality=d.quality)
    if d.polygons is not None:
        notes.append(f"{path}: polygons triangulated for STL ({TRIANGULATION_RULE})")
    notes.append(f"{path}: STL stores float32 positions and no shared vertices")
    data = trimesh.Trimesh(d.vertices, d.triangles(), process=False).export(file_type="stl")
    with atomic_write(path, "wb") as fh:
        fh.write(data)


def _write_gltf(path, d, float32, normals, notes):
    import trimesh

    ext = _ext(path)
    _drop(notes, path, ext[1:].upper(), quality=d.quality)
    notes.append(f"{path}: glTF stores float32 positions")
    if d.n_faces == 0:
        geom = trimesh.PointCloud(d.vertices, colors=d.colors)
        _drop(notes, path, "a glTF point cloud", uv=d.uv)
    else:
        if d.polygons is not None:
            notes.append(f"{path}: polygons triangulated for glTF ({TRIANGULATION_RULE})")
        visual = None
        if d.uv is not None:
            visual = trimesh.visual.TextureVisuals(uv=d.uv)
            _drop(notes, path, "trimesh's textured glTF export", colors=d.colors)
        elif d.colors is not None:
            visual = trimesh.visual.ColorVisuals(vertex_colors=d.colors)
        geom = trimesh.Trimesh(d.vertices, d.triangles(), process=False, visual=visual)
    if ext == ".glb":
        data = geom.export(file_type="glb", include_normals=bool(normals))
    else:
        files = geom.export(file_type="gltf", embed_buffers=True, include_normals=bool(normals))
        data = files["model.gltf"]
    with atomic_write(path, "wb") as fh:
        fh.write(data if isinstance(data, bytes) else bytes(data))


_WRITERS = {
    ".obj": _write_obj, ".ply": _write_ply, ".off": _write_off, ".stl": _write_stl,
    ".glb": _write_gltf, ".gltf": _write_gltf, ".npy": _write_npy, ".xyz": _write_xyz,
}


def _fsync_folder(folder):
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _count_folded(polygons, vertices, faces, face_polygon):
    """Split polygons whose fan has a triangle facing against the polygon's Newell normal."""
    sizes = np.fromiter((len(q) for q in polygons), dtype=np.int64, count=len(polygons))
    split = sizes[face_polygon] > 3
    if not split.any():
        return 0
    newell = np.zeros((len(polygons), 3))
    for j in np.flatnonzero(sizes > 3):
        p = vertices[list(polygons[j])]
        newell[j] = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
    a = vertices[faces[:, 0]]
    tn = np.cross(vertices[faces[:, 1]] - a, vertices[faces[:, 2]] - a)
    bad = split & (np.einsum("ij,ij->i", tn, newell[face_polygon]) <= 0)
    return int(np.unique(face_polygon[bad]).size)


# --------------------------------------------------------------------------- 2D cages

POLYGON_FORMATS = (".txt", ".xy", ".csv")


def is_polygon_cage_file(path):
    """Whether ``path`` holds a 2D cage: a polygon text/CSV file, a (V,2) or (K,V,2)
    ``.npy``, or an OBJ with ``l`` polylines and no faces."""
    p = os.fspath(path)
    ext = _ext(p)
    if ext in POLYGON_FORMATS:
        return True
    if ext == ".npy" and os.path.isfile(p):
        try:
            return np.load(p, mmap_mode="r", allow_pickle=False).shape[-1] == 2
        except Exception:
            return False
    if ext == ".obj" and os.path.isfile(p):
        kinds = set()
        with open(p, "rb") as fh:
            for line in fh:
                kinds.add(line[:2])
        return b"l " in kinds and b"f " not in kinds
    return False


def read_polygon_cage(path):
    """Read a 2D cage: ``(vertices (V,2) float64, edges (E,2) int64)``.

    Formats:

    - ``.txt`` / ``.xy``: ``x y`` per line (further columns ignored, ``#``
      comments), a blank line between loops;
    - ``.csv``: ``x,y`` per line, a header line allowed, a blank line between loops;
    - ``.npy`` (V,2): one polygon;
    - ``.obj`` with ``v`` lines (a z column must be constant) and ``l`` polylines;
      a polyline that ends where it starts, or has 3+ vertices, is a closed loop;
      two-vertex ``l`` lines are single edges.

    Loops are given without repeating the first vertex (a repeated closing vertex
    is dropped). Edge j of a loop runs from its vertex j to j+1. Orientation is
    not changed: the outer boundary must be counter-clockwise, holes clockwise.
    """
    p = os.fspath(path)
    ext = _ext(p)
    if ext == ".npy":
        arr = _read_npy_array(p)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise MeshIOError(f"{p}: a 2D cage .npy must have shape (V,2), got {arr.shape}")
        _check_finite(p, arr)
        return _loops_to_edges(p, [arr])
    if ext == ".obj":
        return _read_obj_polylines(p)
    if ext not in POLYGON_FORMATS:
        raise MeshIOError(f"{p}: unknown 2D cage format (use .txt, .xy, .csv, .npy or .obj with 'l' lines)")
    _check_file(p)
    sep = "," if ext == ".csv" else None
    loops, current = [], []
    for n, raw in enumerate(_read_bytes(p).decode("utf-8", "replace").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            if current:
                loops.append(current)
                current = []
            continue
        parts = [t for t in line.split(sep) if t.strip()] if sep else line.split()
        try:
            current.append([float(parts[0]), float(parts[1])])
        except (ValueError, IndexError):
            if ext == ".csv" and n == 1:
                continue  # a header
            raise MeshIOError(f"{p}: line {n}: expected two numbers 'x y', got {raw.strip()[:40]!r}") from None
    if current:
        loops.append(current)
    return _loops_to_edges(p, [np.array(lp) for lp in loops])


def _loops_to_edges(path, loops):
    verts, edges, start = [], [], 0
    for lp in loops:
        if len(lp) > 1 and np.array_equal(lp[0], lp[-1]):
            lp = lp[:-1]
        if len(lp) < 3:
            raise MeshIOError(f"{path}: a cage loop needs at least 3 vertices, got {len(lp)}")
        k = np.arange(len(lp))
        verts.append(lp)
        edges.append(np.stack([start + k, start + (k + 1) % len(lp)], axis=1))
        start += len(lp)
    if not verts:
        raise MeshIOError(f"{path}: no cage vertices")
    v = np.concatenate(verts).astype(np.float64)
    _check_finite(path, v)
    return v, np.concatenate(edges).astype(np.int64)


def _read_obj_polylines(path):
    _check_file(path)
    verts, edges = [], []
    for n, raw in enumerate(_read_bytes(path).decode("utf-8", "replace").splitlines(), 1):
        parts = raw.split("#", 1)[0].split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                verts.append([float(t) for t in parts[1:4]])
            elif parts[0] == "l":
                idx = [int(t.split("/")[0]) for t in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                if len(idx) == 2:
                    edges.append(idx)
                else:
                    if idx[0] == idx[-1]:
                        idx = idx[:-1]
                    edges += [[idx[k], idx[(k + 1) % len(idx)]] for k in range(len(idx))]
        except (ValueError, IndexError):
            raise MeshIOError(f"{path}: line {n}: cannot read {raw.strip()[:40]!r}") from None
    if not verts or not edges:
        raise MeshIOError(f"{path}: an OBJ 2D cage needs 'v' lines and 'l' polylines")
    v = np.array([(x + [0.0] * 3)[:3] for x in verts], dtype=np.float64)
    _check_finite(path, v)
    if np.ptp(v[:, 2]) > 0:
        raise MeshIOError(f"{path}: a 2D cage must lie in a plane z = constant")
    e = np.array(edges, dtype=np.int64)
    if e.min() < 0 or e.max() >= len(v):
        raise MeshIOError(f"{path}: 'l' indices outside the {len(v)} vertices")
    return v[:, :2].copy(), e
