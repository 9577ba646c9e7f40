"""STL and glTF/GLB through trimesh (process=False: the file's own vertices)."""

import logging
import re

import numpy as np

from ..errors import MeshIOError
from ._common import TRIANGULATION_RULE, AttrNote, Corrupt, Mesh, drop_notes, ext_of, library_log
from .atomic import atomic_write

_TRIMESH_WORDING = {"failed to extract face_normals": "a 'facet normal' holds something that is not a number"}


def _natural_key(name):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(name))]


def read_trimesh(path, ext):
    """The file's scene through trimesh, its geometries concatenated in node-name order: a :class:`Mesh`.

    numpy's floating-point flags stay in here: a binary STL's float32 signalling NaN ("invalid value
    encountered in cast") and trimesh's face normals of coordinates near 1e300 ("overflow encountered in
    multiply") would warn on stderr. gcdeform uses neither trimesh's normals nor its checks: the vertices
    it takes are checked finite (read_mesh), so a NaN is refused naming the file, and a huge value is read
    as it is.
    """
    with np.errstate(all="ignore"):
        return _read_trimesh(path, ext)


def _read_trimesh(path, ext):
    import trimesh

    with library_log("trimesh") as records:
        scene = trimesh.load_scene(path, file_type=ext[1:], process=False)
    # trimesh logs what it skips and goes on (an ASCII STL's "facet normal 0x10 0 0": "failed to extract
    # face_normals", with a traceback): a token that is not a number is a defect of the file, not a note
    bad = [r.getMessage() for r in records if r.levelno >= logging.WARNING]
    if bad:
        raise Corrupt(_TRIMESH_WORDING.get(bad[0], f"trimesh: {bad[0]}"))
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
        warnings.append(AttrNote(f"{path}: UVs dropped (only some geometries have them)"))
    colors = np.concatenate(cols) if all(c is not None for c in cols) else None
    if colors is None and any(c is not None for c in cols):
        warnings.append(AttrNote(f"{path}: vertex colours dropped (only some geometries have them)"))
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


def write_stl(path, d, float32, normals, notes):
    import trimesh

    if d.n_faces == 0:
        raise MeshIOError(f"{path}: STL cannot store a point set (no faces)")
    drop_notes(notes, path, "STL", uv=d.uv, colors=d.colors, quality=d.quality)
    if d.polygons is not None:
        notes.append(f"{path}: polygons triangulated for STL ({TRIANGULATION_RULE})")
    notes.append(f"{path}: STL stores float32 positions and no shared vertices")
    data = trimesh.Trimesh(d.vertices, d.triangles(), process=False).export(file_type="stl")
    with atomic_write(path, "wb") as fh:
        fh.write(data)


def write_gltf(path, d, float32, normals, notes):
    import trimesh

    ext = ext_of(path)
    drop_notes(notes, path, ext[1:].upper(), quality=d.quality)
    notes.append(f"{path}: glTF stores float32 positions")
    if d.n_faces == 0:
        geom = trimesh.PointCloud(d.vertices, colors=d.colors)
        drop_notes(notes, path, "a glTF point cloud", uv=d.uv)
    else:
        if d.polygons is not None:
            notes.append(f"{path}: polygons triangulated for glTF ({TRIANGULATION_RULE})")
        visual = None
        if d.uv is not None:
            visual = trimesh.visual.TextureVisuals(uv=d.uv)
            drop_notes(notes, path, "trimesh's textured glTF export", colors=d.colors)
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
