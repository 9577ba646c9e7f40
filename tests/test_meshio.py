"""File I/O layer: round trips, point sets, STL merging, UV seams, polygon cages,
atomic writes and bad inputs.  Fixtures are generated in tmp_path, except the real
meshes (arm, arm cage, spot), which are read from the repository's fixtures/ folder."""

import errno
import io
import os
import pathlib

import numpy as np
import pytest

from gcdeform import io as mi
from gcdeform.io import MeshIOError

from facilities import require_module

FIXTURES = pathlib.Path(__file__).resolve().parent.parent / "fixtures"
ARM, ARM_CAGE, SPOT = FIXTURES / "arm/arm.obj", FIXTURES / "arm/arm_cage.obj", FIXTURES / "spot/spot.obj"

FLOAT64_FORMATS = [".obj", ".ply", ".off", ".xyz", ".npy"]
MESH64_FORMATS = [".obj", ".ply", ".off"]


def full_mantissa(rng, n):
    """float64 coordinates with full 53-bit mantissas over many magnitudes, plus edge values."""
    v = rng.standard_normal((n, 3)) * 10.0 ** rng.uniform(-6, 6, (n, 3))
    v[0] = [-0.0, 5e-324, 1.7976931348623157e308]
    v[1] = [0.1, -2.0 / 3.0, 1e-310]
    return v


def random_mesh(rng, n=60, f=100):
    v = full_mantissa(rng, n)
    faces = np.array([rng.choice(n, 3, replace=False) for _ in range(f)], dtype=np.int64)
    return v, faces


def bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def file_v_lines(path):
    with open(path) as fh:
        return np.array([ln.split()[1:4] for ln in fh if ln.startswith("v ")], dtype=np.float64)


def cube_quads():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64)
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    return v, quads


def signed_volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def leftovers(folder):
    return sorted(os.listdir(folder))


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("ext", MESH64_FORMATS)
def test_mesh_round_trip_is_bit_exact(tmp_path, ext):
    v, f = random_mesh(np.random.default_rng(1))
    path = tmp_path / f"m{ext}"
    assert mi.write_mesh(path, v, f) == []
    m = mi.read_mesh(path)
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert np.array_equal(bits(m.vertices), bits(v))  # bitwise, so -0.0 and subnormals too
    assert np.array_equal(m.faces, f)
    assert m.polygons is None and m.warnings == [] and m.source == str(path) and m.format == ext


@pytest.mark.parametrize("ext", [".xyz", ".npy"])
def test_point_formats_round_trip_is_bit_exact(tmp_path, ext):
    v = full_mantissa(np.random.default_rng(2), 50)
    path = tmp_path / f"p{ext}"
    mi.write_mesh(path, v)
    m = mi.read_mesh(path)
    assert np.array_equal(bits(m.vertices), bits(v))
    assert m.faces.shape == (0, 3) and m.is_point_set


@pytest.mark.parametrize("ext", FLOAT64_FORMATS)
def test_float32_option_writes_float32_values_exactly(tmp_path, ext):
    v, f = random_mesh(np.random.default_rng(3))
    v[0] = [1.0, -0.5, 3.25]  # keep within float32 range
    v[1] = [0.1, 2.0 / 3.0, 1e-3]
    v = np.clip(v, -1e30, 1e30)
    path = tmp_path / f"m{ext}"
    mi.write_mesh(path, v, f if ext in MESH64_FORMATS else None, float32=True)
    got = mi.read_mesh(path).vertices
    if ext in (".ply", ".npy"):  # binary float32
        assert np.array_equal(got, v.astype(np.float32).astype(np.float64))
    else:  # 9 significant digits: the float32 value comes back when parsed as float32
        assert np.array_equal(got.astype(np.float32), v.astype(np.float32))
        assert max(len(t) for t in path.read_text().split()[:200]) <= 15
    assert not np.array_equal(got, v)
    if ext == ".ply":
        assert b"property float x" in path.read_bytes()[:300]
    if ext == ".npy":
        assert np.load(path).dtype == np.float32


def test_ply_header_uses_double_by_default(tmp_path):
    v, f = random_mesh(np.random.default_rng(4))
    mi.write_mesh(tmp_path / "m.ply", v, f)
    head = (tmp_path / "m.ply").read_bytes()[:400]
    assert b"property double x" in head and b"property list uchar int vertex_indices" in head


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_gltf_round_trip_keeps_order_at_float32(tmp_path, ext):
    rng = np.random.default_rng(5)
    v, f = random_mesh(rng)
    v = rng.standard_normal(v.shape) * 100
    uv = rng.random((len(v), 2))
    path = tmp_path / f"m{ext}"
    notes = mi.write_mesh(path, v, f, uv=uv)
    assert any("float32" in n for n in notes)
    m = mi.read_mesh(path)
    assert np.array_equal(m.vertices, v.astype(np.float32).astype(np.float64))
    assert np.array_equal(m.faces, f)
    assert np.allclose(m.uv, uv, atol=1e-6)


def test_glb_vertex_colours_round_trip(tmp_path):
    rng = np.random.default_rng(6)
    v, f = rng.random((30, 3)), rng.integers(0, 30, (20, 3))
    c = rng.integers(0, 256, (30, 4), dtype=np.uint8)
    mi.write_mesh(tmp_path / "c.glb", v, f, colors=c)
    assert np.array_equal(mi.read_mesh(tmp_path / "c.glb").colors, c)


def test_stl_round_trip_float32_in_first_occurrence_order(tmp_path):
    rng = np.random.default_rng(7)
    n = 40
    f = np.array([rng.choice(n, 3, replace=False) for _ in range(80)])
    # renumber so that vertices appear in first-occurrence order and all are used
    used, first = np.unique(f.reshape(-1), return_index=True)
    order = used[np.argsort(first)]
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(len(order))
    f = rank[f]
    v = rng.standard_normal((len(order), 3))
    notes = mi.write_mesh(tmp_path / "m.stl", v, f)
    assert any("float32" in n for n in notes)
    m = mi.read_mesh(tmp_path / "m.stl")
    assert np.array_equal(m.vertices, v.astype(np.float32).astype(np.float64))
    assert np.array_equal(m.faces, f)


def test_obj_uv_and_colours_round_trip(tmp_path):
    rng = np.random.default_rng(8)
    v, f = random_mesh(rng)
    uv = full_mantissa(rng, len(v))[:, :2]
    c = rng.integers(0, 256, (len(v), 3), dtype=np.uint8)
    mi.write_mesh(tmp_path / "m.obj", v, f, uv=uv, colors=c)
    m = mi.read_mesh(tmp_path / "m.obj")
    assert np.array_equal(bits(m.vertices), bits(v)) and np.array_equal(m.faces, f)
    assert np.array_equal(bits(m.uv), bits(uv))
    assert np.array_equal(m.colors, c)


def test_obj_alpha_is_dropped_with_a_note(tmp_path):
    v, f = cube_quads()[0], np.array([[0, 1, 2]])
    c = np.full((8, 4), 7, np.uint8)
    notes = mi.write_mesh(tmp_path / "m.obj", v, f, colors=c)
    assert any("alpha" in n for n in notes)
    assert np.array_equal(mi.read_mesh(tmp_path / "m.obj").colors, c[:, :3])


def test_ply_attributes_round_trip(tmp_path):
    rng = np.random.default_rng(9)
    v, f = random_mesh(rng)
    uv = rng.random((len(v), 2))
    c = rng.integers(0, 256, (len(v), 4), dtype=np.uint8)
    q = rng.standard_normal(len(v))
    mi.write_mesh(tmp_path / "m.ply", v, f, uv=uv, colors=c, quality=q)
    m = mi.read_mesh(tmp_path / "m.ply")
    assert np.array_equal(bits(m.vertices), bits(v)) and np.array_equal(m.faces, f)
    assert np.array_equal(m.uv, uv) and np.array_equal(m.colors, c)
    assert np.array_equal(m.quality, q.astype(np.float32).astype(np.float64))


def test_ply_is_read_by_meshlab_with_quality_and_double_positions(tmp_path):
    pymeshlab = require_module("pymeshlab")
    rng = np.random.default_rng(10)
    v, f = random_mesh(rng)
    q = rng.standard_normal(len(v))
    c = rng.integers(0, 256, (len(v), 3), dtype=np.uint8)
    uv = rng.random((len(v), 2))
    mi.write_mesh(tmp_path / "m.ply", v, f, quality=q, colors=c, uv=uv, normals=True)
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(tmp_path / "m.ply"))
    m = ms.current_mesh()
    assert np.array_equal(m.vertex_matrix(), v)
    assert np.array_equal(m.face_matrix(), f)
    assert m.has_vertex_scalar() and np.array_equal(m.vertex_scalar_array(), q.astype(np.float32))
    assert np.allclose(m.vertex_color_matrix()[:, :3] * 255, c)
    assert m.has_vertex_tex_coord() and np.allclose(m.vertex_tex_coord_matrix(), uv, atol=1e-7)


def test_off_colours_round_trip(tmp_path):
    rng = np.random.default_rng(11)
    v, f = random_mesh(rng)
    c = rng.integers(0, 256, (len(v), 4), dtype=np.uint8)
    notes = mi.write_mesh(tmp_path / "m.off", v, f, colors=c, uv=rng.random((len(v), 2)))
    assert any("uv" in n for n in notes)
    m = mi.read_mesh(tmp_path / "m.off")
    assert (tmp_path / "m.off").read_text().startswith("COFF\n")
    assert np.array_equal(bits(m.vertices), bits(v)) and np.array_equal(m.colors, c)


def octahedron():
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, f


def test_normals_are_recomputed_not_copied(tmp_path):
    v, f = octahedron()
    assert signed_volume(v, f) > 0
    v = v * 3.0 + 1.0  # normals are still the directions from the centre
    mi.write_mesh(tmp_path / "n.obj", v, f, normals=True)
    text = (tmp_path / "n.obj").read_text()
    vn = np.array([ln.split()[1:] for ln in text.splitlines() if ln.startswith("vn ")], float)
    assert np.allclose(vn, (v - 1.0) / 3.0, atol=1e-8)
    assert "f 1//1 3//3 5//5" in text
    mi.write_mesh(tmp_path / "n.ply", v, f, normals=True)
    assert b"property double nx" in (tmp_path / "n.ply").read_bytes()[:400]
    mi.write_mesh(tmp_path / "d.obj", v, f)  # default: no normals
    assert "vn " not in (tmp_path / "d.obj").read_text()


@pytest.mark.parametrize("ext", MESH64_FORMATS)
def test_real_arm_round_trip(tmp_path, ext):
    m = mi.read_mesh(ARM)
    mi.write_mesh(tmp_path / f"arm{ext}", m.vertices, m.faces)
    r = mi.read_mesh(tmp_path / f"arm{ext}")
    assert np.array_equal(bits(r.vertices), bits(m.vertices)) and np.array_equal(r.faces, m.faces)


# --------------------------------------------------------------------------- OBJ specifics


def test_obj_order_matches_file_and_trimesh():
    trimesh = require_module("trimesh")
    m = mi.read_mesh(ARM)
    assert m.vertices.shape == (2089, 3)
    assert np.array_equal(m.vertices, file_v_lines(ARM))
    t = trimesh.load(str(ARM), process=False, maintain_order=True)
    assert np.array_equal(m.vertices, t.vertices) and np.array_equal(m.faces, t.faces)


def test_spot_uv_seams_are_kept_per_corner():
    m = mi.read_mesh(SPOT)
    assert m.vertices.shape == (2930, 3) and np.array_equal(m.vertices, file_v_lines(SPOT))
    with open(SPOT) as fh:
        lines = fh.read().splitlines()
    corners = [t.split("/") for ln in lines if ln.startswith("f ") for t in ln.split()[1:]]
    assert np.array_equal(m.faces.reshape(-1), [int(c[0]) - 1 for c in corners])  # the file's positions
    assert np.array_equal(m.corners.corner_vt, [int(c[1]) - 1 for c in corners])  # each corner's vt, as written
    assert m.corners.vt_text == "".join(ln + "\n" for ln in lines if ln.startswith("vt "))
    assert m.uv is None and m.corners.corner_vn is None and m.warnings == []  # seams: no UV per position


def test_spot_merge_is_a_no_op():
    trimesh = require_module("trimesh")
    m, plain = mi.read_mesh(SPOT, merge=True), mi.read_mesh(SPOT)
    assert np.array_equal(m.vertices, plain.vertices) and np.array_equal(m.corners.corner_vt, plain.corners.corner_vt)
    assert m.warnings == []  # check and cage read with merge=True: no noise
    # a UV-aware loader would split the file's 2930 positions at the seams
    assert len(trimesh.load(str(SPOT), process=False, maintain_order=False).vertices) == 3225


def test_obj_consistent_uvs_are_kept_even_with_distinct_vt_indices(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nvt 0 0\n" \
           "f 1/1 2/2 3/3\nf 1/4 3/3 4/1\n"
    (tmp_path / "t.obj").write_text(text)
    m = mi.read_mesh(tmp_path / "t.obj")
    assert np.array_equal(m.uv, [[0, 0], [1, 0], [0, 1], [0, 0]])
    assert m.warnings == []


def test_obj_seam_on_small_file(tmp_path):
    (tmp_path / "s.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt .5 .5\n"
                                    "f 1/1 2/2 3/3\nf 3/4 2/2 1/1\n")
    m = mi.read_mesh(tmp_path / "s.obj")
    assert m.vertices.shape == (3, 3) and m.uv is None and m.corners.corner_vt.tolist() == [0, 1, 2, 3, 1, 0]
    # per-vertex formats cannot hold the seam: said, not silently
    notes = mi.write_mesh(tmp_path / "s.ply", m.vertices, faces=m.faces, corners=m.corners)
    assert any("per-corner UVs" in n for n in notes)
    mi.write_mesh(tmp_path / "t.obj", m.vertices, faces=m.faces, corners=m.corners)
    assert (tmp_path / "t.obj").read_text().splitlines()[-2:] == ["f 1/1 2/2 3/3", "f 3/4 2/2 1/1"]


def test_obj_index_forms_and_negative_indices(tmp_path):
    (tmp_path / "i.obj").write_text(
        "o x\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\n"
        "f 1//1 2//1 3//1\ng grp\nusemtl m\nv 0 0 1\nf -4/1/1 -3/1/1 -1/1/1\nl 1 2\np 3\n")
    m = mi.read_mesh(tmp_path / "i.obj")
    assert np.array_equal(m.faces, [[0, 1, 2], [0, 1, 3]])
    assert m.uv is None and any("only some faces" in w for w in m.warnings)


PLY_TEXCOORD = """ply
format ascii 1.0
element vertex 4
property double x
property double y
property double z
element face 2
property list uchar int vertex_indices
property list uchar float texcoord
end_header
0 0 0
1 0 0
0 1 0
0 0 1
3 0 1 2 6 0 0 1 0 0 1
3 0 2 3 6 0 0 0 1 {u} 0.5
"""


def test_ply_per_face_texcoords(tmp_path):
    (tmp_path / "ok.ply").write_text(PLY_TEXCOORD.format(u="0.25"))
    m = mi.read_mesh(tmp_path / "ok.ply")
    assert np.array_equal(m.uv, np.array([[0, 0], [1, 0], [0, 1], [0.25, 0.5]], dtype=np.float32))
    (tmp_path / "seam.ply").write_text(PLY_TEXCOORD.replace("0 0 0 1 {u}", "0.5 0.5 0 1 {u}").format(u="0.25"))
    _expect_error(tmp_path / "seam.ply", "would make 5 vertices")
    m = mi.read_mesh(tmp_path / "seam.ply", merge=True)
    assert m.vertices.shape == (4, 3) and m.uv is None and m.warnings


def test_off_variants(tmp_path):
    (tmp_path / "n.off").write_text("NOFF\n# c\n3 1 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n")
    assert mi.read_mesh(tmp_path / "n.off").vertices.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    (tmp_path / "c.off").write_text("COFF 3 1 0\n0 0 0 1.0 0.5 0 1\n1 0 0 0 0 0 1\n0 1 0 1 1 1 1\n4 0 1 2 0\n")
    m = mi.read_mesh(tmp_path / "c.off")
    assert m.colors.tolist()[0] == [255, 128, 0, 255] and m.polygons == [(0, 1, 2, 0)]
    (tmp_path / "d.off").write_text("nOFF\n4\n3 1 0\n")
    _expect_error(tmp_path / "d.off", "not supported")
    (tmp_path / "two.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n")
    _expect_error(tmp_path / "two.off", "face 0 has 2 vertices; a face needs at least 3")
    (tmp_path / "two.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n")
    _expect_error(tmp_path / "two.ply", "needs at least 3")


def test_vertex_only_obj_and_ply_are_point_sets(tmp_path):
    v = full_mantissa(np.random.default_rng(12), 20)
    for ext in (".obj", ".ply"):
        mi.write_mesh(tmp_path / f"p{ext}", v, np.zeros((0, 3), int))
        m = mi.read_mesh(tmp_path / f"p{ext}")
        assert m.is_point_set and m.faces.shape == (0, 3)
        assert np.array_equal(bits(m.vertices), bits(v))
    assert b"element face" not in (tmp_path / "p.ply").read_bytes()[:300]
    assert "\nf " not in (tmp_path / "p.obj").read_text()


def test_xyz_parsing_comments_extra_columns_and_commas(tmp_path):
    (tmp_path / "a.xyz").write_text("# header\n1 2 3 255 0 0\n\n4.5,5,6e-1  # trailing\n-7\t8 9 0.1 0.2 0.3\n")
    m = mi.read_mesh(tmp_path / "a.xyz")
    assert np.array_equal(m.vertices, [[1, 2, 3], [4.5, 5, 0.6], [-7, 8, 9]])


def test_npy_point_sets(tmp_path):
    p3 = np.random.default_rng(13).random((10, 3))
    np.save(tmp_path / "p3.npy", p3.astype(np.float32))
    np.save(tmp_path / "p2.npy", p3[:, :2])
    assert np.array_equal(mi.read_mesh(tmp_path / "p3.npy").vertices, p3.astype(np.float32))
    assert mi.read_mesh(tmp_path / "p2.npy").vertices.shape == (10, 2)


# --------------------------------------------------------------------------- STL merging


def test_stl_merges_exactly_coincident_vertices_in_first_occurrence_order(tmp_path):
    trimesh = require_module("trimesh")
    v, quads = cube_quads()
    f = mi.triangulate(quads)
    soup = trimesh.Trimesh(v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3), process=False)
    (tmp_path / "b.stl").write_bytes(soup.export(file_type="stl"))
    (tmp_path / "a.stl").write_text(soup.export(file_type="stl_ascii"))
    for name in ("b.stl", "a.stl"):
        m = mi.read_mesh(tmp_path / name)
        assert m.vertices.shape == (8, 3) and m.faces.shape == (12, 3)
        first = np.unique(f.reshape(-1), return_index=True)
        order = first[0][np.argsort(first[1])]  # cube vertex ids in first-occurrence order
        assert np.array_equal(m.vertices, v[order])
        assert np.array_equal(m.vertices[m.faces], v[f])
        assert signed_volume(m.vertices, m.faces) == pytest.approx(1.0)
    # merge=True changes nothing for STL: it is always merged
    assert np.array_equal(mi.read_mesh(tmp_path / "b.stl", merge=True).faces, m.faces)


def test_stl_point_set_cannot_be_written(tmp_path):
    with pytest.raises(MeshIOError, match="point set"):
        mi.write_mesh(tmp_path / "p.stl", np.zeros((3, 3)))
    assert leftovers(tmp_path) == []


# --------------------------------------------------------------------------- polygons and cages


def test_triangulate_rule():
    faces, poly = mi.triangulate([(0, 1, 2, 3), (4, 5, 6), (7, 8, 9, 10, 11)], return_index=True)
    assert faces.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]
    assert poly.tolist() == [0, 0, 1, 2, 2, 2]
    assert mi.triangulate(np.array([[0, 1, 2, 3]])).tolist() == [[0, 1, 2], [0, 2, 3]]
    assert mi.triangulate([]).shape == (0, 3)
    with pytest.raises(MeshIOError):
        mi.triangulate([(0, 1)])
    with pytest.raises(MeshIOError, match="out of range"):
        mi.triangulate([(0, 1, 5)], np.zeros((3, 3)))


def test_triangulation_does_not_depend_on_geometry():
    v, quads = cube_quads()
    rng = np.random.default_rng(14)
    rest = mi.triangulate(quads, v)
    for _ in range(3):
        assert np.array_equal(mi.triangulate(quads, v + rng.standard_normal(v.shape)), rest)


@pytest.mark.parametrize("ext", [".obj", ".ply", ".off"])
def test_quad_cage_is_triangulated_the_same_on_rest_and_deformed(tmp_path, ext):
    v, quads = cube_quads()
    rest, deformed = tmp_path / f"rest{ext}", tmp_path / f"deformed{ext}"
    mi.write_mesh(rest, v, quads)
    d = v * [2.0, 1.0, 0.5] + np.random.default_rng(15).normal(0, 0.05, v.shape)
    mi.write_mesh(deformed, d, quads)
    cv, cf, info = mi.read_cage(rest)
    assert np.array_equal(cv, v)
    assert cf.tolist() == mi.triangulate(quads).tolist() and cf.shape == (12, 3)
    assert info.n_polygons == 6 and info.n_split == 6 and info.polygons == quads
    assert info.face_polygon.tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
    assert info.n_folded == 0 and any("6 of 6" in w for w in info.warnings)
    assert signed_volume(cv, cf) == pytest.approx(1.0)  # orientation kept
    stack, sf = mi.read_cage_stack(deformed)
    assert stack.shape == (1, 8, 3) and np.array_equal(stack[0], d)
    assert np.array_equal(sf, cf)
    m = mi.read_mesh(rest)
    assert m.polygons == quads and np.array_equal(m.faces, cf)


def test_binary_ply_with_mixed_polygons(tmp_path):
    """The case trimesh 5.2 misreads: binary lists of different lengths that balance out."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0]], float)
    polys = [(0, 1, 2, 3), (0, 1, 4), (0, 1, 5, 2, 3)]
    mi.write_mesh(tmp_path / "m.ply", v, polys)
    m = mi.read_mesh(tmp_path / "m.ply")
    assert m.polygons == polys
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4], [0, 1, 5], [0, 5, 2], [0, 2, 3]]
    # the same as ascii and big-endian, written by hand
    head = "ply\nformat {fmt} 1.0\nelement vertex 6\nproperty float x\nproperty float y\nproperty float z\n" \
           "element face 3\nproperty list uchar int vertex_indices\nend_header\n"
    body = "".join(" ".join(map(str, r)) + "\n" for r in v) + "".join(
        f"{len(q)} " + " ".join(map(str, q)) + "\n" for q in polys)
    (tmp_path / "a.ply").write_text(head.format(fmt="ascii") + body)
    raw = v.astype(">f4").tobytes() + b"".join(bytes([len(q)]) + np.array(q, ">i4").tobytes() for q in polys)
    (tmp_path / "b.ply").write_bytes(head.format(fmt="binary_big_endian").encode() + raw)
    for name in ("a.ply", "b.ply"):
        r = mi.read_mesh(tmp_path / name)
        assert r.polygons == polys and np.array_equal(r.faces, m.faces) and np.array_equal(r.vertices, v)


def test_folded_fan_is_reported(tmp_path):
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [1.5, 0.5, 0]])  # reflex at the last vertex
    mi.write_mesh(tmp_path / "dart.obj", v, [(0, 1, 2, 3)])
    _, f, info = mi.read_cage(tmp_path / "dart.obj")
    assert f.tolist() == [[0, 1, 2], [0, 2, 3]] and info.n_folded == 1
    assert any("wrong way" in w for w in info.warnings)


def test_real_cage_and_stacks(tmp_path):
    v, f, info = mi.read_cage(ARM_CAGE)
    assert v.shape == (58, 3) and f.shape == (112, 3) and info.n_split == 0 and info.polygons is None
    from gcdeform.arrays import as_cage

    as_cage(v, f)  # a valid cage for the kernel
    k = np.stack([v, 2 * v, v + 1])
    np.save(tmp_path / "k.npy", k)
    np.save(tmp_path / "one.npy", v)
    stack, faces = mi.read_cage_stack(tmp_path / "k.npy")
    assert faces is None and np.array_equal(stack, k)
    assert mi.read_cage_stack(tmp_path / "one.npy")[0].shape == (1, 58, 3)


def test_spot_as_cage_ignores_uv_seams():
    v, f, info = mi.read_cage(SPOT)
    assert v.shape == (2930, 3) and info.warnings == []


def test_cage_stack_bad_shapes(tmp_path):
    np.save(tmp_path / "bad.npy", np.zeros((2, 5, 4)))
    with pytest.raises(MeshIOError, match="bad.npy"):
        mi.read_cage_stack(tmp_path / "bad.npy")
    np.save(tmp_path / "nan.npy", np.full((1, 5, 3), np.nan))
    with pytest.raises(MeshIOError, match="NaN"):
        mi.read_cage_stack(tmp_path / "nan.npy")
    np.save(tmp_path / "pts.npy", np.zeros((5, 3)))
    with pytest.raises(MeshIOError, match="no faces"):
        mi.read_cage(tmp_path / "pts.npy")


# --------------------------------------------------------------------------- scenes and pymeshlab formats


def test_glb_scene_is_concatenated_in_scene_order(tmp_path):
    trimesh = require_module("trimesh")
    rng = np.random.default_rng(16)
    a, b = rng.random((5, 3)), rng.random((4, 3))
    fa, fb = np.array([[0, 1, 2], [2, 3, 4]]), np.array([[0, 1, 2], [1, 2, 3]])
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(a, fa, process=False), node_name="part10", geom_name="g10")
    scene.add_geometry(trimesh.Trimesh(b, fb, process=False), node_name="part2", geom_name="g2",
                       transform=trimesh.transformations.translation_matrix([1.0, 2.0, 3.0]))
    (tmp_path / "s.glb").write_bytes(scene.export(file_type="glb"))
    m = mi.read_mesh(tmp_path / "s.glb")
    from pygltflib import GLTF2

    g = GLTF2().load(str(tmp_path / "s.glb"))
    order = [g.nodes[i].name for i in g.scenes[g.scene or 0].nodes]  # the file's own order
    f32 = lambda x: x.astype(np.float32).astype(np.float64)  # noqa: E731
    parts = {"part10": (f32(a), fa), "part2": (f32(b) + [1, 2, 3], fb)}
    want_v = np.vstack([parts[n][0] for n in order])
    want_f = np.vstack([parts[order[0]][1], parts[order[1]][1] + len(parts[order[0]][0])])
    assert np.allclose(m.vertices, want_v, atol=1e-12) and np.array_equal(m.faces, want_f)
    assert any("concatenated 2" in w for w in m.warnings)


def test_pymeshlab_fallback_format(tmp_path):
    pymeshlab = require_module("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(ARM_CAGE))
    ms.save_current_mesh(str(tmp_path / "cage.wrl"))
    m = mi.read_mesh(tmp_path / "cage.wrl")
    assert m.vertices.shape == (58, 3) and m.faces.shape == (112, 3)


# --------------------------------------------------------------------------- atomic writes


def test_atomic_write_failure_leaves_nothing(tmp_path):
    target = tmp_path / "out.npz"
    with pytest.raises(RuntimeError):
        with mi.atomic_write(target, "wb") as fh:
            fh.write(b"x" * 1000)
            assert leftovers(tmp_path)[0].startswith(".out.npz.tmp-")  # hidden temp beside the target
            raise RuntimeError("boom")
    assert leftovers(tmp_path) == []


def test_atomic_write_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    os.chmod(target, 0o640)
    with pytest.raises(KeyboardInterrupt):
        with mi.atomic_write(target, "w") as fh:
            fh.write("new")
            raise KeyboardInterrupt
    assert target.read_text() == "old" and leftovers(tmp_path) == ["out.txt"]
    with mi.atomic_write(target, "w") as fh:
        fh.write("new\n")
    assert target.read_text() == "new\n" and (target.stat().st_mode & 0o777) == 0o640
    assert leftovers(tmp_path) == ["out.txt"]


def test_atomic_write_new_file_gets_umask_permissions(tmp_path):
    old = os.umask(0o027)
    try:
        with mi.atomic_write(tmp_path / "n.bin") as fh:
            fh.write(b"1")
    finally:
        os.umask(old)
    assert ((tmp_path / "n.bin").stat().st_mode & 0o777) == 0o640


def test_write_mesh_failure_mid_write_leaves_nothing(tmp_path, monkeypatch):
    v, f = random_mesh(np.random.default_rng(17))
    real = np.savetxt
    calls = []

    def flaky(fh, *args, **kw):  # vertices are written, then the disk "fills up"
        calls.append(1)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fh, *args, **kw)

    monkeypatch.setattr(np, "savetxt", flaky)
    with pytest.raises(MeshIOError, match="No space left") as exc:
        mi.write_mesh(tmp_path / "m.obj", v, f)
    assert "m.obj" in str(exc.value) and len(calls) == 2
    assert leftovers(tmp_path) == []


def test_write_mesh_into_missing_folder_is_an_error(tmp_path):
    with pytest.raises(MeshIOError, match="does not exist"):
        mi.write_mesh(tmp_path / "nope" / "m.ply", np.zeros((3, 3)))
    assert leftovers(tmp_path) == []


# --------------------------------------------------------------------------- bad inputs


def _expect_error(path, match=None, merge=False):
    with pytest.raises(MeshIOError, match=match) as exc:
        mi.read_mesh(path, merge=merge)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    assert isinstance(exc.value, ValueError)
    return msg


def test_bad_paths(tmp_path):
    _expect_error(tmp_path / "missing.obj", "no such file")
    _expect_error(tmp_path / "missing.glb", "no such file")
    (tmp_path / "dir.obj").mkdir()
    _expect_error(tmp_path / "dir.obj", "folder")
    (tmp_path / "dir").mkdir()  # a folder is a folder, whatever its name says
    assert _expect_error(tmp_path / "dir", "folder") == f"{tmp_path / 'dir'}: is a folder, not a file"
    _expect_error(tmp_path / "missing", "no such file")
    (tmp_path / "m.foo").write_text("v 0 0 0\n")
    _expect_error(tmp_path / "m.foo", "unknown mesh format")
    (tmp_path / "noext").write_text("v 0 0 0\n")
    _expect_error(tmp_path / "noext", "unknown mesh format")
    with pytest.raises(MeshIOError, match="cannot write '.foo'"):
        mi.write_mesh(tmp_path / "o.foo", np.zeros((3, 3)))


@pytest.mark.parametrize("name,content,match", [
    ("empty.obj", "", "empty"),
    ("blank.ply", "\n\n", "empty"),
    ("nov.obj", "# nothing\nvt 0 0\n", "no vertices"),
    ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
    ("inf.xyz", "0 0 0\n1 inf 2\n", "NaN or inf"),
    ("badnum.obj", "v 0 0 zero\n", "not a number"),
    ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "refers to vertex 4, but the file has 3"),
    ("rel.obj", "v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n", "relative vertex index -3"),
    ("vt.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n", "texture coordinate 2"),
    ("short.obj", "v 0 0\n", "3 coordinates"),
    ("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "refers to vertex 0"),
    ("noply.ply", "hello\n", "magic"),
    ("trunc.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                  "property float z\nend_header\n0 0 0\n1 1\n", "truncated"),
    ("range.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                  "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                  "0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "vertex 7"),
    ("nan.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty double x\nproperty double y\n"
                "property double z\nend_header\n0 nan 0\n", "NaN"),
    ("novert.ply", "ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\n"
                   "end_header\n", "no vertex element"),
    ("bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n", "expects 3 vertices"),
    ("bad2.off", "FOO\n", "not OFF"),
    ("short.xyz", "1 2\n", "fewer than 3"),
    ("junk.glb", "this is not a glb file at all", None),
    ("junk.stl", "solid x\n facet normal 0 0 1\n  outer loop\n   vertex 0 0\n", None),
])
def test_bad_files(tmp_path, name, content, match):
    (tmp_path / name).write_text(content)
    _expect_error(tmp_path / name, match)


def test_truncated_binary_ply(tmp_path):
    v, f = random_mesh(np.random.default_rng(18))
    mi.write_mesh(tmp_path / "m.ply", v, f)
    data = (tmp_path / "m.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(data[: len(data) - 7])
    _expect_error(tmp_path / "t.ply", "truncated")


def test_bad_npy(tmp_path):
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _expect_error(tmp_path / "obj.npy")
    np.save(tmp_path / "shape.npy", np.zeros((4, 5)))
    _expect_error(tmp_path / "shape.npy", "shape")
    np.save(tmp_path / "empty.npy", np.zeros((0, 3)))
    _expect_error(tmp_path / "empty.npy", "no vertices")
    (tmp_path / "garbage.npy").write_bytes(b"\x93NUMPY garbage")
    _expect_error(tmp_path / "garbage.npy")


@pytest.mark.parametrize("kwargs,match", [
    (dict(vertices=np.array([[0, 0, np.nan]])), "NaN"),
    (dict(vertices=np.zeros((0, 3))), "shape"),
    (dict(vertices=np.zeros((3, 4))), "shape"),
    (dict(vertices=np.zeros((3, 3)), faces=[[0, 1, 3]]), "out of range"),
    (dict(vertices=np.zeros((3, 3)), faces=[[0, 1]]), "fewer than 3"),
    (dict(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]], uv=np.zeros((2, 2))), "uv"),
    (dict(vertices=np.zeros((3, 3)), colors=np.zeros((3, 5), np.uint8)), "colors"),
    (dict(vertices=np.zeros((3, 3)), quality=np.zeros(4)), "quality"),
])
def test_bad_write_arguments(tmp_path, kwargs, match):
    with pytest.raises(MeshIOError, match=match) as exc:
        mi.write_mesh(tmp_path / "o.ply", **kwargs)
    assert "o.ply" in str(exc.value) and "\n" not in str(exc.value)
    assert leftovers(tmp_path) == []


def test_notes_name_what_was_dropped(tmp_path):
    v, f = cube_quads()[0], np.array([[0, 1, 2]])
    notes = mi.write_mesh(tmp_path / "p.xyz", v, f, colors=np.zeros((8, 3), np.uint8))
    assert any("faces" in n for n in notes) and any("colors" in n for n in notes)
    notes = mi.write_mesh(tmp_path / "p2.npy", v[:, :2])
    assert notes == [] and np.load(tmp_path / "p2.npy").shape == (8, 2)
    notes = mi.write_mesh(tmp_path / "p2.obj", v[:, :2])
    assert any("z = 0" in n for n in notes)


def test_atomic_write_is_usable_for_npz(tmp_path):
    with mi.atomic_write(tmp_path / "r.npz") as fh:
        np.savez(fh, a=np.arange(3))
    assert np.array_equal(np.load(tmp_path / "r.npz")["a"], np.arange(3))
    buf = io.BytesIO()
    np.savez(buf, a=np.arange(3))
    assert (tmp_path / "r.npz").stat().st_size == len(buf.getvalue())
