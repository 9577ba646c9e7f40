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
    .ply      plyfile (ascii, binary little/big endian; polygons kept, any
              mix of sizes; face indices must be integers in range); gcdeform
              maps the names ``red green blue [alpha]``, ``texture_u
              texture_v`` / ``s t`` / ``u v``, per-face ``texcoord``, MeshLab's
              ``quality``; other properties are ignored.  trimesh 5.2 is not
              used: it reads binary list properties as if every list had the
              first one's length, so mixed triangle/quad binary files fail
              ("PLY is unexpected length!") or, when the sizes happen to
              balance, come back as garbage faces without an error.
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
    positions at full float64 precision by default (PLY ``double`` properties,
    written by plyfile; OBJ/OFF/XYZ ``%.17g``, which reads back bit-exactly).  ``float32=True``
    writes float32 PLY / ``%.9g`` text.  STL and glTF/GLB store float32 by
    definition.  Every write goes through :func:`atomic_write`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshIOError
from ._common import (
    TRIANGULATION_RULE,
    AttrNote,
    Corners,
    Corrupt,
    Mesh,
    OutMesh,
    as_float64,
    check_file,
    check_finite,
    checked_colors,
    ext_of,
    flatten_polygons,
    one_line,
    read_bytes,
    require_regular_file,
    to_uint8_colors,
    triangulate,
    unit_scale,
)
from .gltf import read_gltf
from .meshlab import read_pymeshlab
from .obj import read_obj, write_obj
from .off import read_off, write_off
from .ply import read_ply, write_ply
from .points import read_npy, read_npy_array, read_xyz, write_npy, write_xyz
from .stl_gltf import read_trimesh, write_gltf, write_stl

__all__ = [
    "MeshIOError",
    "Mesh",
    "Corners",
    "CageInfo",
    "read_mesh",
    "read_cage",
    "read_cage_stack",
    "triangulate",
    "write_mesh",
    "READ_FORMATS",
    "WRITE_FORMATS",
    "TRIANGULATION_RULE",
]


_OWN_READERS = (".obj", ".ply", ".off", ".xyz", ".npy")
_TRIMESH_READERS = (".stl", ".glb", ".gltf")
_PYMESHLAB_READERS = (
    ".3ds", ".apts", ".asc", ".bre", ".ctm", ".dae", ".e57", ".fbx",
    ".pts", ".ptx", ".qobj", ".tri", ".vmi", ".wrl", ".x3d", ".x3dv",
)
READ_FORMATS = _OWN_READERS + _TRIMESH_READERS + _PYMESHLAB_READERS
WRITE_FORMATS = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf", ".npy", ".xyz")


@dataclass
class CageInfo:
    """What :func:`read_cage` did to the file's faces.

    n_polygons   : faces in the file
    n_split      : faces with more than 3 vertices that were triangulated
    polygons     : the file's faces as index tuples when ``n_split > 0``, else None
    face_polygon : (T,) int64, the file face each returned triangle comes from
    n_folded     : split polygons with a triangle facing against the polygon's
                   (Newell) normal on the rest cage -- non-convex or strongly
                   non-planar faces the split handles badly
    rule         : the triangulation rule (:data:`TRIANGULATION_RULE`), or ``"split4"``
    split        : the :class:`gcdeform.polygons.CageSplit` when ``n_split > 0``, else None
    warnings     : one-line notes for the CLI
    """

    source: str
    n_polygons: int
    n_split: int
    polygons: list | None = field(repr=False)
    face_polygon: np.ndarray = field(repr=False)
    n_folded: int = 0
    rule: str = TRIANGULATION_RULE
    split: object = field(default=None, repr=False)
    warnings: list = field(default_factory=list)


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


def read_cage(path, split="fan"):
    """Read a cage: ``(vertices (V,3) float64, faces (T,3) int64, CageInfo)``.

    Faces with 4 or more vertices are split into triangles by ``split``
    (:func:`gcdeform.polygons.split_cage`): ``"fan"`` by :func:`triangulate`
    (:data:`TRIANGULATION_RULE`), ``"split4"`` around each polygon's centre (the
    faces then index the centres as V, V+1, ...; ``info.split.centres``).  Either
    rule depends on the face's vertex indices only, never on the coordinates,
    so a deformed cage with the same polygons is split into exactly the same
    triangles (same order).  UVs and colours are ignored (UV seams are no
    error here).  A file without faces is an error.  Geometric validity
    (orientation, degenerate faces) is left to :func:`gcdeform.arrays.as_cage`.
    """
    from ..polygons import check_split, default_split, split_cage

    if split != "auto":
        check_split(split)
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
        split = default_split(mesh.polygons) if split == "auto" else split
        s = split_cage(mesh.polygons, len(v), split)
        faces, face_polygon = s.faces, s.face_polygon
        n_split = sum(1 for p in mesh.polygons if len(p) > 3)
        info = CageInfo(str(path), len(mesh.polygons), n_split, mesh.polygons, face_polygon,
                        rule=TRIANGULATION_RULE if split == "fan" else "split4", split=s)
        info.n_folded = count_folded(mesh.polygons, v if s.centres is None else s.centres.points(v), faces,
                                     face_polygon)
        if split == "fan":
            info.warnings.append(
                f"{path}: {n_split} of {len(mesh.polygons)} cage faces have more than 3 vertices "
                f"and were split into triangles ({TRIANGULATION_RULE}; the result depends on each face's first "
                "corner; quads='split4' does not)"
            )
        if info.n_folded:
            how = "a fan" if split == "fan" else "a split around the centre"
            info.warnings.append(
                f"{path}: {info.n_folded} split cage face(s) are not convex/planar enough for {how}: "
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
    if ext_of(p) == ".npy":
        arr = read_npy_array(p)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[2] not in (2, 3) or arr.shape[1] == 0 or arr.shape[0] == 0:
            raise MeshIOError(f"{p}: expected a cage (V,3) or a cage stack (K,V,3), got shape {arr.shape}")
        check_finite(p, arr)
        return np.ascontiguousarray(arr), None
    v, f, _info = read_cage(p)
    return v[None].copy(), f


def write_mesh(path, vertices, faces=None, uv=None, colors=None, quality=None,
               float32=False, normals=False, corners=None, point_normals=None, obj_lines=None,
               vertex_record=None, face_record=None):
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
    corners  : :class:`~gcdeform.io.Corners`, per face corner UV and normal
               indices (OBJ ``f v/vt/vn``): OBJ writes them, its ``vt`` lines
               verbatim and ``vn`` as given; other formats store per vertex
               and drop them, noted (``uv`` still gives their per-vertex UVs).
    point_normals : (N,3) per-vertex normals written as given (OBJ ``vn``, PLY
               ``nx ny nz``), instead of recomputed ones.
    obj_lines : ``(lines, before)`` (:attr:`Mesh.obj_lines`): OBJ statements (groups,
               materials, smoothing groups, lines, points) written verbatim before
               the faces they preceded; other formats note that they drop them.
    vertex_record : (N,) structured array (:attr:`Mesh.vertex_record`): PLY writes it as its
               vertex element, every property in its order and type, with x y z set to
               ``vertices`` (and nx ny nz, where it has them, to the normals); other formats
               note that they drop its other properties.
    face_record : ``(record, order)`` (:attr:`Mesh.face_record`): a PLY face element's
               scalar properties, written back by PLY in their order and types.

    ``.npy`` and ``.xyz`` hold positions only.  Whatever a format cannot hold
    is dropped and named in the returned list of one-line notes.  The write is
    atomic (:func:`atomic_write`); a missing output folder is an error.
    """
    p = os.fspath(path)
    ext = ext_of(p)
    if ext not in _WRITERS:
        raise MeshIOError(f"{p}: cannot write '{ext or '(no extension)'}' files; use one of {' '.join(WRITE_FORMATS)}")
    notes = []
    data = _prepare_write(p, vertices, faces, uv, colors, quality, notes)
    _prepare_normals(p, data, corners, point_normals, notes)
    if vertex_record is not None:
        rec = np.asarray(vertex_record)
        if rec.shape != (len(data.vertices),) or rec.dtype.names is None or not {"x", "y", "z"} <= set(rec.dtype.names):
            raise MeshIOError(f"{p}: the vertex record must be ({len(data.vertices)},) with x, y, z fields")
        if ext == ".ply":
            data.vertex_record = rec
        else:
            notes.append(f"{p}: {ext[1:].upper()} cannot hold the PLY's other vertex properties; dropped")
    if face_record is not None:
        if len(face_record[0]) != data.n_faces:
            raise MeshIOError(f"{p}: the face record has {len(face_record[0])} rows for {data.n_faces} faces")
        if ext == ".ply":
            data.face_record = face_record
        else:
            notes.append(f"{p}: {ext[1:].upper()} cannot hold the PLY's face properties; dropped")
    if obj_lines is not None and len(obj_lines[0]):
        if ext == ".obj":
            data.obj_lines = obj_lines
        else:
            notes.append(f"{p}: {ext[1:].upper()} has no place for the OBJ's groups, materials and smoothing "
                         "groups; dropped")
    writer = _WRITERS[ext]
    try:
        writer(p, data, bool(float32), bool(normals), notes)
    except MeshIOError:
        raise
    except OSError as exc:
        raise MeshIOError(f"{p}: cannot write ({exc.strerror or exc})") from exc
    return notes


def _load(path, merge, attributes=True):
    p = os.fspath(path)
    ext = ext_of(p)
    if ext not in READ_FORMATS:
        require_regular_file(p)  # a folder, a missing file: named as such, whatever its name
        raise MeshIOError(f"{p}: unknown mesh format '{ext or '(no extension)'}'; readable: {' '.join(READ_FORMATS)}")
    try:
        if ext == ".npy":
            mesh = read_npy(p, None, merge)
        elif ext == ".ply":  # plyfile reads the file itself (memory-mapped when it can)
            mesh = read_ply(p, merge)
        elif ext in _OWN_READERS:
            mesh = _OWN[ext](p, read_bytes(p), merge)
        elif ext in (".glb", ".gltf"):  # pygltflib: the scene, written back into it by apply
            mesh = read_gltf(p)
        elif ext in _TRIMESH_READERS:
            check_file(p)
            mesh = read_trimesh(p, ext)
        else:
            check_file(p)
            mesh = read_pymeshlab(p)
    except MeshIOError:
        raise
    except Corrupt as exc:
        raise MeshIOError(f"{p}: corrupt {ext[1:].upper()} file: {one_line(exc)}") from None
    except Exception as exc:  # anything a third-party reader throws at bad data
        raise MeshIOError(f"{p}: cannot read {ext[1:].upper()} file: {one_line(exc)}") from None
    mesh.source, mesh.format = p, ext
    if not attributes:
        mesh.uv = mesh.colors = mesh.quality = mesh.corners = mesh.normals = mesh.obj_lines = None
        mesh.vertex_record = mesh.gltf = mesh.face_record = None
        mesh.warnings = [w for w in mesh.warnings if not isinstance(w, AttrNote)]
    return _finish(p, mesh)


def _finish(path, mesh):
    v = np.ascontiguousarray(as_float64(mesh.vertices))
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise MeshIOError(f"{path}: vertices have shape {v.shape}, expected (N,3)")
    if len(v) == 0:
        raise MeshIOError(f"{path}: contains no vertices")
    check_finite(path, v)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        bad = f.min() if f.min() < 0 else f.max()
        raise MeshIOError(f"{path}: face index {int(bad)} is out of range for {len(v)} vertices")
    mesh.vertices, mesh.faces = v, f
    n = len(v)
    if mesh.uv is not None:
        uv = np.ascontiguousarray(as_float64(mesh.uv))
        if uv.shape != (n, 2) or not np.all(np.isfinite(uv)):
            mesh.warnings.append(f"{path}: UVs dropped (shape {uv.shape} or non-finite values)")
            uv = None
        mesh.uv = uv
    if mesh.colors is not None:
        c = np.asarray(mesh.colors)
        if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
            mesh.warnings.append(f"{path}: vertex colours dropped (shape {c.shape})")
            c = None
        mesh.colors = None if c is None else checked_colors(path, c)
    if mesh.quality is not None:
        q = np.ascontiguousarray(as_float64(mesh.quality)).reshape(-1)
        mesh.quality = q if q.shape == (n,) else None
    if mesh.normals is not None:
        nrm = np.ascontiguousarray(as_float64(mesh.normals))
        mesh.normals = nrm if nrm.shape == (n, 3) else None
    return mesh


def _prepare_write(path, vertices, faces, uv, colors, quality, notes):
    v = np.asarray(vertices)
    if v.dtype.kind not in "fiu":
        raise MeshIOError(f"{path}: vertices must be real numbers, got {v.dtype}")
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] not in (2, 3) or len(v) == 0:
        raise MeshIOError(f"{path}: vertices must have shape (N,3) with N >= 1, got {v.shape}")
    check_finite(path, v)
    if v.shape[1] == 2 and ext_of(path) != ".npy":
        v = np.column_stack((v, np.zeros(len(v))))
        notes.append(f"{path}: 2-D positions written with z = 0")
    n = len(v)
    tri, polys = np.zeros((0, 3), dtype=np.int64), None
    if faces is not None:
        try:
            if isinstance(faces, np.ndarray) and faces.size == 0:
                flat, sizes = np.zeros(0, np.int64), np.zeros(0, np.int64)
            else:
                flat, sizes = flatten_polygons(faces)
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
        colors = to_uint8_colors(c)
    if quality is not None:
        quality = np.ascontiguousarray(quality, dtype=np.float64).reshape(-1)
        if quality.shape != (n,):
            raise MeshIOError(f"{path}: quality must have shape ({n},), got {quality.shape}")
    return OutMesh(v, tri if polys is None else None, polys, uv, colors, quality)


def _prepare_normals(path, data, corners, point_normals, notes):
    """Check and attach per-corner data and given vertex normals; note what the format cannot store."""
    n = len(data.vertices)
    if point_normals is not None:
        pn = np.ascontiguousarray(point_normals, dtype=np.float64)
        if pn.shape != (n, 3) or not np.all(np.isfinite(pn)):
            raise MeshIOError(f"{path}: normals must be finite with shape ({n}, 3), got {pn.shape}")
        if ext_of(path) in (".obj", ".ply"):
            data.normals = pn
        else:
            notes.append(f"{path}: {ext_of(path)[1:].upper()} normals are not written from the given ones; dropped")
    if not corners:
        return
    count = sum(len(q) for q in data.polygons) if data.polygons is not None else data.faces.size
    for name, idx, table in (("texture", corners.corner_vt, None), ("normal", corners.corner_vn, corners.vn)):
        if idx is not None and (idx.shape != (count,) or (table is not None and idx.size and (
                idx.min() < 0 or idx.max() >= len(table)))):
            raise MeshIOError(f"{path}: {name} indices do not fit the {count} face corners")
    if ext_of(path) == ".obj":
        data.corners = corners
        return
    fmt = ext_of(path)[1:].upper()
    if corners.corner_vt is not None and data.uv is None:
        notes.append(f"{path}: {fmt} stores one UV per vertex; the per-corner UVs (UV seams) are dropped")
    if corners.corner_vn is not None and data.normals is None:
        notes.append(f"{path}: {fmt} stores no per-corner normals; dropped")


_OWN = {".obj": read_obj, ".off": read_off, ".xyz": read_xyz, ".npy": read_npy}


_WRITERS = {
    ".obj": write_obj, ".ply": write_ply, ".off": write_off, ".stl": write_stl,
    ".glb": write_gltf, ".gltf": write_gltf, ".npy": write_npy, ".xyz": write_xyz,
}


def count_folded(polygons, vertices, faces, face_polygon):
    """Split polygons whose fan has a triangle facing against the polygon's Newell normal."""
    sizes = np.fromiter((len(q) for q in polygons), dtype=np.int64, count=len(polygons))
    split = sizes[face_polygon] > 3
    if not split.any():
        return 0
    vertices = unit_scale(vertices)  # the test is scale-free: no overflow in the products at 1e200
    newell = np.zeros((len(polygons), 3))
    for j in np.flatnonzero(sizes > 3):
        p = vertices[list(polygons[j])]
        newell[j] = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
    a = vertices[faces[:, 0]]
    tn = np.cross(vertices[faces[:, 1]] - a, vertices[faces[:, 2]] - a)
    bad = split & (np.einsum("ij,ij->i", tn, newell[face_polygon]) <= 0)
    return int(np.unique(face_polygon[bad]).size)
