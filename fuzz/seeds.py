"""Seed files for the fuzz targets, made from ``fixtures/`` at start.

fixtures/ holds OBJ files only (the arm, its cage and a pose, Spot); every
other format is the arm cage (or a small piece of the arm) written by
gcdeform's own writers, by plyfile (ASCII and big-endian PLY) and by trimesh
(ASCII STL), plus a few small hand-written files for the features the
writers never produce (OBJ ``vt``/``vn``/negative indices, COFF colours, PLY
quads with colours and UVs). The bind files (.npz, .zarr) are bound by the
pipeline API, so they carry valid hashes.

:func:`build` writes them into a folder and returns ``{kind: [path, ...]}``;
a kind is a target's seed family (``"obj"``, ``"ply_ascii"``, ``"bind_npz"``...).
"""

import os
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
ARM_CAGE, ARM_POSE = FIXTURES / "arm" / "arm_cage.obj", FIXTURES / "arm" / "arm_cage_pose1.obj"
ARM = FIXTURES / "arm" / "arm.obj"

# A cube of quads with per-corner UVs, normals, a group and negative (relative) indices: what the
# writers never produce from the arm cage.
CUBE_OBJ = """\
# cube, quads
mtllib cube.mtl
v -1 -1 -1
v 1 -1 -1
v 1 1 -1
v -1 1 -1
v -1 -1 1
v 1 -1 1
v 1 1 1 0.5 0.2 0.1
v -1 1 1
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 -1
vn 0 0 1
g cube
usemtl skin
s 1
f 1/1/1 4/4/1 3/3/1 2/2/1
f 5/1/2 6/2/2 7/3/2 8/4/2
f 1//1 2//1 6//1 5//1
f -5 -6 -2 -1
f 1 5 8 4
f 2 3 7 6
"""

COFF = """\
COFF
# a cube of quads with colours
8 6 0
-1 -1 -1 255 0 0 255
1 -1 -1 0 255 0 255
1 1 -1 0 0 255 255
-1 1 -1 9 9 9 255
-1 -1 1 1 2 3 255
1 -1 1 4 5 6 255
1 1 1 7 8 9 255
-1 1 1 10 11 12 255
4 0 3 2 1
4 4 5 6 7
4 0 1 5 4
4 3 7 6 2
4 0 4 7 3
4 1 2 6 5
"""

PLY_QUADS = """\
ply
format ascii 1.0
comment a cube of quads, colours, uv and quality
element vertex 8
property float x
property float y
property float z
property uchar red
property uchar green
property uchar blue
property float s
property float t
property float quality
element face 6
property list uchar int vertex_indices
end_header
-1 -1 -1 255 0 0 0 0 0.5
1 -1 -1 0 255 0 1 0 0.5
1 1 -1 0 0 255 1 1 0.5
-1 1 -1 9 9 9 0 1 0.5
-1 -1 1 1 2 3 0 0 0.5
1 -1 1 4 5 6 1 0 0.5
1 1 1 7 8 9 1 1 0.5
-1 1 1 10 11 12 0 1 0.5
4 0 3 2 1
4 4 5 6 7
4 0 1 5 4
4 3 7 6 2
4 0 4 7 3
4 1 2 6 5
"""

SQUARE_TXT = "# a square with a square hole\n0 0\n4 0\n4 4\n0 4\n\n1 1\n1 3\n3 3\n3 1\n"
SQUARE_CSV = "x,y\n0,0\n4,0\n4,4\n0,4\n"
SQUARE_OBJ = "v 0 0 0\nv 4 0 0\nv 4 4 0\nv 0 4 0\nl 1 2 3 4 1\n"


def _arm_piece(faces=40):
    """A small mesh inside the arm cage: the arm's first ``faces`` triangles, re-indexed."""
    from gcdeform.io import read_mesh

    m = read_mesh(ARM, merge=True)
    f = m.faces[:faces]
    used, inv = np.unique(f, return_inverse=True)
    return m.vertices[used], inv.reshape(f.shape)


def _ply_text(path, vertices, faces, byte_order="="):
    from plyfile import PlyData, PlyElement

    vert = np.array([tuple(p) for p in vertices], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    face = np.empty(len(faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = faces
    data = PlyData([PlyElement.describe(vert, "vertex"), PlyElement.describe(face, "face")],
                   text=byte_order == "=", byte_order=byte_order)
    data.write(str(path))


def build(folder, kinds=None):
    """Write the seed files into ``folder``: every kind, or those in ``kinds``; ``{kind: [path, ...]}``.

    The bind files take a few seconds (the kernels); other kinds are written in well under one.
    """
    import trimesh

    from gcdeform import pipeline
    from gcdeform.io import read_mesh, write_mesh

    d = pathlib.Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    cage = read_mesh(ARM_CAGE)
    cv, cf = cage.vertices, cage.faces
    pv, pf = _arm_piece()
    seeds = {}

    def put(kind, name, text=None):
        p = d / name
        if text is not None:
            p.write_bytes(text.encode() if isinstance(text, str) else text)
        seeds.setdefault(kind, []).append(p)
        return p

    put("obj", "arm_cage.obj", ARM_CAGE.read_bytes())
    put("obj", "arm_pose.obj", ARM_POSE.read_bytes())
    put("obj", "cube.obj", CUBE_OBJ)
    write_mesh(put("obj", "arm_piece.obj"), pv, pf)
    write_mesh(put("off", "arm_cage.off"), cv, cf)
    put("off", "cube.off", COFF)
    _ply_text(put("ply_ascii", "arm_cage_ascii.ply"), cv, cf)
    put("ply_ascii", "cube_ascii.ply", PLY_QUADS)
    write_mesh(put("ply_binary", "arm_cage.ply"), cv, cf)
    write_mesh(put("ply_binary", "arm_piece_f32.ply"), pv, pf, float32=True, normals=True)
    _ply_text(put("ply_binary", "arm_cage_be.ply"), cv, cf, byte_order=">")
    put("stl_ascii", "arm_cage_ascii.stl",
        trimesh.Trimesh(cv, cf, process=False).export(file_type="stl_ascii").encode())
    write_mesh(put("stl_binary", "arm_cage.stl"), cv, cf)
    write_mesh(put("glb", "arm_cage.glb"), cv, cf)
    write_mesh(put("glb", "arm_piece.glb"), pv, pf, colors=np.full((len(pv), 3), 200, np.uint8))
    write_mesh(put("gltf", "arm_cage.gltf"), cv, cf)
    np.save(put("npy", "arm_points.npy"), pv)
    np.save(put("npy", "arm_points_f32.npy"), pv.astype(np.float32))
    np.save(put("npy", "arm_cage_stack.npy"), np.stack([cv, cv * 1.01]))
    write_mesh(put("xyz", "arm_points.xyz"), pv)
    put("polygon2d", "square.txt", SQUARE_TXT)
    put("polygon2d", "square.csv", SQUARE_CSV)
    put("polygon2d", "square_l.obj", SQUARE_OBJ)
    np.save(put("polygon2d", "square.npy"), np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float))

    if kinds is not None and not {"bind_npz", "bind_zarr"} & set(kinds):
        return seeds
    # bind files, with valid hashes: points, a mesh with faces (float32), a 2D bind; .npz and .zarr
    np.save(d / "bind_points.npy", pv[::3])
    np.save(d / "points2d.npy", np.array([[0.5, 0.5], [3.5, 2.0], [2.0, 3.5]]))
    write_mesh(d / "bind_piece.obj", pv, pf)
    for ext, kind in ((".npz", "bind_npz"), (".zarr", "bind_zarr")):
        pipeline.bind_file(d / "bind_points.npy", ARM_CAGE, put(kind, f"points{ext}"))
        pipeline.bind_file(d / "bind_piece.obj", ARM_CAGE, put(kind, f"piece_f32{ext}"), float32=True)
    pipeline.bind_file(d / "points2d.npy", d / "square.txt", put("bind_npz", "square2d.npz"))
    for kind in ("bind_npz", "bind_zarr"):
        seeds[kind] = [p for p in seeds[kind] if os.path.exists(p)]
    return seeds
