"""Normals that follow the deformation: the cofactor rule, and OBJ per-corner UVs and normals through
bind, apply and deform (hard edges stay hard, vt lines byte for byte)."""

import numpy as np
import pytest
import trimesh

import gcdeform
from gcdeform import bindfile
from gcdeform.errors import BindFileError, OptionError
from gcdeform.io import read_mesh, write_mesh
from gcdeform.normals import cofactor_apply, transform_normals, transform_tangents

from test_cli import gcdeform_cmd


def rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# ----------------------------------------------------------------------------- the math


def test_cofactor_is_det_times_inverse_transpose():
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(50, 3, 3))
    n = rng.normal(size=(50, 3))
    want = np.linalg.det(jac)[:, None] * np.einsum("kcr,kc->kr", np.linalg.inv(jac), n)  # det J J^-T n
    assert np.abs(cofactor_apply(jac, n) - want).max() < 1e-12 * np.abs(want).max()


def test_normals_of_a_mapped_surface_are_the_cross_product_of_mapped_tangents():
    rng = np.random.default_rng(1)
    jac, t1, t2 = rng.normal(size=(40, 3, 3)), rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    want = np.cross(np.einsum("krc,kc->kr", jac, t1), np.einsum("krc,kc->kr", jac, t2))
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    assert np.abs(transform_normals(jac, np.cross(t1, t2)) - want).max() < 1e-12


def test_similarity_rotates_normals_and_tangents():
    rng = np.random.default_rng(2)
    r, n = rotation(rng), rng.normal(size=(30, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.abs(transform_normals(3e5 * r, n) - n @ r.T).max() < 1e-15 * 10
    assert np.abs(transform_tangents(1e-7 * r, n) - n @ r.T).max() < 1e-15 * 10


def test_planar_jacobians_and_degenerate_ones():
    j2 = np.array([[2.0, 1.0], [0.0, 3.0]])
    assert transform_normals(j2, [0.0, 0.0, 1.0]).tolist() == [0.0, 0.0, 1.0]  # a planar map keeps z
    assert transform_normals(-np.eye(2), [0.0, 0.0, 1.0]).tolist() == [0.0, 0.0, 1.0]  # a rotation by pi
    assert np.isnan(transform_normals(np.zeros((3, 3)), [1.0, 0.0, 0.0])).all()
    assert np.isnan(transform_normals(np.full((3, 3), np.nan), [1.0, 0.0, 0.0])).all()


# ----------------------------------------------------------------------------- files

CORNERS = 3  # corners per face of the test mesh


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A sphere of 320 faces inside a box cage, written as an OBJ with per-corner UVs (a seam on every
    face: each corner its own vt) and flat per-face normals (hard edges everywhere), and poses."""
    d = tmp_path_factory.mktemp("normals")
    s = trimesh.creation.icosphere(2, radius=0.6)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    rng = np.random.default_rng(3)
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
    lines += [f"vt {u:.4f} {w:.4f}" for u, w in rng.random((3 * len(f), 2))]  # 4 digits: verbatim back
    lines += [f"vn {x:.17g} {y:.17g} {z:.17g}" for x, y, z in fn]
    lines += ["f " + " ".join(f"{a + 1}/{3 * i + k + 1}/{i + 1}" for k, a in enumerate(tri)) for i, tri in enumerate(f)]
    (d / "ball.obj").write_text("\n".join(lines) + "\n")
    box = trimesh.creation.box(extents=(2.0, 2.2, 2.4)).subdivide()
    cv, cf = np.asarray(box.vertices), np.asarray(box.faces)
    write_mesh(d / "cage.obj", cv, faces=cf)
    r = rotation(rng)
    write_mesh(d / "similar.obj", 2.5 * cv @ r.T + [3.0, -1.0, 7.0], faces=cf)
    write_mesh(d / "bent.obj", cv + 0.15 * np.sin(2.0 * cv[:, [1, 2, 0]]), faces=cf)
    gcdeform.bind_file(d / "ball.obj", d / "cage.obj", d / "b.npz")
    return dict(dir=d, v=v, f=f, fn=fn, cv=cv, cf=cf, r=r)


def corner_normals(path):
    m = read_mesh(path)
    return m, m.corners.vn[m.corners.corner_vn]


def test_a_similarity_rotates_every_corner_normal(scene, tmp_path):
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "similar.obj"], tmp_path / "o.obj")
    m, n = corner_normals(tmp_path / "o.obj")
    want = np.repeat(scene["fn"], CORNERS, axis=0) @ scene["r"].T
    assert np.abs(n - want).max() < 1e-12
    assert np.abs(np.linalg.norm(n, axis=1) - 1).max() < 1e-15 * 10


def test_a_general_pose_moves_normals_as_finite_differences_of_the_map(scene, tmp_path):
    """n' at a vertex = the normal of the image of the face's plane there: F's tangent images by central
    differences of the real map (coordinates of displaced points), crossed."""
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "o.obj")
    m, n = corner_normals(tmp_path / "o.obj")
    v, f, fn = scene["v"], scene["f"], scene["fn"]
    bent = read_mesh(d / "bent.obj").vertices
    rng = np.random.default_rng(4)
    corners = rng.choice(len(n), 40, replace=False)
    h = 1e-5
    for c in corners:
        x, nn = v[f.reshape(-1)[c]], fn[c // CORNERS]
        t1 = np.cross(nn, [1.0, 0.0, 0.0] if abs(nn[0]) < 0.9 else [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(nn, t1)
        pts = np.array([x + h * t1, x - h * t1, x + h * t2, x - h * t2])
        phi, psi = gcdeform.green_coordinates(pts, scene["cv"], scene["cf"])
        y = gcdeform.deform(phi, psi, scene["cv"], scene["cf"], bent)
        want = np.cross(y[0] - y[1], y[2] - y[3])
        assert np.abs(n[c] - want / np.linalg.norm(want)).max() < 1e-6


def test_hard_edges_stay_hard_and_positions_uvs_untouched(scene, tmp_path):
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "o.obj")
    m, n = corner_normals(tmp_path / "o.obj")
    src = (d / "ball.obj").read_text().splitlines()
    out = (tmp_path / "o.obj").read_text().splitlines()
    assert [ln for ln in out if ln.startswith("vt ")] == [ln for ln in src if ln.startswith("vt ")]
    corner_v = scene["f"].reshape(-1)
    # two corners at one vertex, of faces with different normals: different moved normals
    first = np.flatnonzero(corner_v == corner_v[0])
    assert len(first) >= 5 and np.ptp(n[first], axis=0).max() > 0.1
    # positions = apply without normals
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "p.npy")
    assert np.abs(m.vertices - np.load(tmp_path / "p.npy")).max() == 0


def test_normal_modes(scene, tmp_path):
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "keep.obj", normals="keep")
    _, n = corner_normals(tmp_path / "keep.obj")
    assert np.array_equal(n, np.repeat(scene["fn"], CORNERS, axis=0))
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "drop.obj", normals="drop")
    text = (tmp_path / "drop.obj").read_text()
    assert "\nvn " not in text and read_mesh(tmp_path / "drop.obj").corners.corner_vt is not None
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "re.obj", normals="recompute")
    m = read_mesh(tmp_path / "re.obj")
    assert np.array_equal(m.corners.corner_vn, scene["f"].reshape(-1))  # one per vertex: smooth
    with pytest.raises(OptionError, match="choose from"):
        gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "x.obj", normals="smooth")
    assert not (tmp_path / "x.obj").exists()


def test_jacobian_normals_need_normals(tmp_path):
    v, f = gcdeform.unit_cube()
    write_mesh(tmp_path / "m.obj", 0.25 + 0.5 * v, faces=f)
    write_mesh(tmp_path / "cage.obj", 2 * v - 0.5, faces=f)
    gcdeform.bind_file(tmp_path / "m.obj", tmp_path / "cage.obj", tmp_path / "b.npz")
    for mode in ("jacobian", "keep"):
        with pytest.raises(OptionError, match="no normals"):
            gcdeform.apply_files(tmp_path / "b.npz", [tmp_path / "cage.obj"], tmp_path / "o.obj", normals=mode)
    r = gcdeform_cmd("apply", tmp_path / "b.npz", tmp_path / "cage.obj", "-o", tmp_path / "o.obj",
                     "--normals", "jacobian")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "no normals" in r.stderr
    assert not (tmp_path / "o.obj").exists()


def test_deform_zarr_and_npz_agree(scene, tmp_path):
    d = scene["dir"]
    gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "a.obj")
    gcdeform.deform_files(d / "ball.obj", d / "cage.obj", [d / "bent.obj"], tmp_path / "d.obj")
    gcdeform.bind_file(d / "ball.obj", d / "cage.obj", tmp_path / "b.zarr")
    gcdeform.apply_files(tmp_path / "b.zarr", [d / "bent.obj"], tmp_path / "z.obj")
    _, want = corner_normals(tmp_path / "a.obj")
    for name in ("d.obj", "z.obj"):
        m, n = corner_normals(tmp_path / name)
        assert np.abs(n - want).max() < 1e-12
        assert m.corners.vt_text == read_mesh(d / "ball.obj").corners.vt_text


def test_info_says_how_uvs_and_normals_are_carried(scene):
    doc = gcdeform.info_file(scene["dir"] / "b.npz").as_dict()
    assert doc["uv"] == "per corner" and doc["normals"] == "per corner"


def test_per_vertex_formats_say_what_they_drop(scene, tmp_path):
    d = scene["dir"]
    r = gcdeform.apply_files(d / "b.npz", [d / "bent.obj"], tmp_path / "o.ply")
    assert any("per-corner UVs" in w for w in r.warnings) and any("per-corner normals" in w for w in r.warnings)


def test_bind_files_with_bad_corner_members_are_refused(scene, tmp_path):
    d = scene["dir"]
    arrays = dict(np.load(d / "b.npz"))
    bad = dict(arrays, mesh_corner_vn=arrays["mesh_corner_vn"] + len(arrays["mesh_vn"]))
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(BindFileError, match="mesh_corner_vn"):
        bindfile.load(tmp_path / "bad.npz")
    lone = {k: v for k, v in arrays.items() if k != "mesh_vt_text"}
    np.savez(tmp_path / "lone.npz", **lone)
    with pytest.raises(BindFileError, match="together"):
        bindfile.load(tmp_path / "lone.npz")


@pytest.mark.parametrize("point_set", [False, True])
def test_ply_vertex_normals_follow_the_map(scene, tmp_path, point_set):
    """PLY nx ny nz, on a mesh and on a point cloud: rotated by a similarity, and under a general pose
    the normal of the image of the tangent plane (finite differences of the map)."""
    d = scene["dir"]
    v, f = scene["v"], scene["f"]
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    from plyfile import PlyData, PlyElement

    rows = np.empty(len(v), dtype=[(k, "f8") for k in ("x", "y", "z", "nx", "ny", "nz")])
    for j, k in enumerate(("x", "y", "z")):
        rows[k], rows["n" + k] = v[:, j], n[:, j]
    elements = [PlyElement.describe(rows, "vertex")]
    if not point_set:
        faces = np.empty(len(f), dtype=[("vertex_indices", "i4", (3,))])
        faces["vertex_indices"] = f
        elements.append(PlyElement.describe(faces, "face"))
    PlyData(elements).write(str(tmp_path / "m.ply"))
    gcdeform.bind_file(tmp_path / "m.ply", d / "cage.obj", tmp_path / "b.npz")
    gcdeform.apply_files(tmp_path / "b.npz", [d / "similar.obj", d / "bent.obj"], str(tmp_path / "o_{stem}.ply"))
    got = PlyData.read(str(tmp_path / "o_similar.ply"))["vertex"]
    moved = np.column_stack([got[k] for k in ("nx", "ny", "nz")])
    assert np.abs(moved - n @ scene["r"].T).max() < 1e-12
    got = PlyData.read(str(tmp_path / "o_bent.ply"))["vertex"]
    moved = np.column_stack([got[k] for k in ("nx", "ny", "nz")])
    bent, h = read_mesh(d / "bent.obj").vertices, 1e-5
    for i in np.random.default_rng(5).choice(len(v), 25, replace=False):
        t1 = np.cross(n[i], [1.0, 0.0, 0.0] if abs(n[i, 0]) < 0.9 else [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n[i], t1)
        pts = v[i] + h * np.array([t1, -t1, t2, -t2])
        y = gcdeform.deform(*gcdeform.green_coordinates(pts, scene["cv"], scene["cf"]), scene["cv"], scene["cf"],
                            bent)
        want = np.cross(y[0] - y[1], y[2] - y[3])
        assert np.abs(moved[i] - want / np.linalg.norm(want)).max() < 1e-6
    # deform (no bind file) gives the same normals
    gcdeform.deform_files(tmp_path / "m.ply", d / "cage.obj", [d / "bent.obj"], tmp_path / "d.ply")
    got = PlyData.read(str(tmp_path / "d.ply"))["vertex"]
    assert np.abs(np.column_stack([got[k] for k in ("nx", "ny", "nz")]) - moved).max() < 1e-12
    # the .obj of a per-vertex bind takes them too (v//v corners)
    gcdeform.apply_files(tmp_path / "b.npz", [d / "similar.obj"], tmp_path / "o.obj")
    if not point_set:
        m = read_mesh(tmp_path / "o.obj")
        assert np.abs(m.corners.vn - n @ scene["r"].T).max() < 1e-12


def test_obj_groups_materials_and_smoothing_stay_in_place(tmp_path):
    v, f = gcdeform.unit_cube()
    x = 0.3 + 0.4 * v
    quads = [[0, 1, 3, 2], [4, 6, 7, 5]]  # two of the cube's faces as quads, the rest triangles
    body = ["mtllib box.mtl", "o box", "g top", "usemtl red", "s 1"]
    body += [f"v {a:.17g} {b:.17g} {c:.17g}" for a, b, c in x]
    body += ["f " + " ".join(str(i + 1) for i in q) for q in quads]
    body += ["g rest", "usemtl blue", "s off"]
    body += ["f " + " ".join(str(i + 1) for i in t) for t in f[4:]]
    body += ["l 1 2 4", "p 8", "l -1 -2"]
    (tmp_path / "m.obj").write_text("\n".join(body) + "\n")
    write_mesh(tmp_path / "cage.obj", 2 * v - 0.5, faces=f)
    write_mesh(tmp_path / "pose.obj", 3 * v, faces=f)
    r = gcdeform.bind_file(tmp_path / "m.obj", tmp_path / "cage.obj", tmp_path / "b.npz")
    assert any("relative indices dropped" in w for w in r.warnings)
    gcdeform.apply_files(tmp_path / "b.npz", [tmp_path / "pose.obj"], tmp_path / "o.obj")
    out = [ln for ln in (tmp_path / "o.obj").read_text().splitlines() if ln and ln.split()[0] not in ("v", "vn", "#")]
    want = [ln for ln in body if ln.split()[0] != "v" and ln != "l -1 -2"]
    def plain(ln):  # a face's v indices (the output adds //vn: recomputed normals)
        return "f " + " ".join(c.split("/")[0] for c in ln.split()[1:]) if ln.startswith("f ") else ln
    assert [plain(ln) for ln in out] == want, "statements and faces in the file's order"
    r = gcdeform.apply_files(tmp_path / "b.npz", [tmp_path / "pose.obj"], tmp_path / "o.ply")
    assert any("groups, materials" in w for w in r.warnings)


def test_obj_vertex_normals_v_slash_slash_v(scene, tmp_path):
    """Corners that use their own vertex's vn (smooth shading): moved one per vertex."""
    d, v, f = scene["dir"], scene["v"], scene["f"]
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    lines = [f"v {a:.17g} {b:.17g} {c:.17g}" for a, b, c in v] + [f"vn {a:.17g} {b:.17g} {c:.17g}" for a, b, c in n]
    lines += ["f " + " ".join(f"{i + 1}//{i + 1}" for i in tri) for tri in f]
    (tmp_path / "smooth.obj").write_text("\n".join(lines) + "\n")
    gcdeform.deform_files(tmp_path / "smooth.obj", d / "cage.obj", [d / "similar.obj"], tmp_path / "o.obj")
    m, moved = corner_normals(tmp_path / "o.obj")
    assert len(m.corners.vn) == len(v) and np.abs(moved - n[f.reshape(-1)] @ scene["r"].T).max() < 1e-12


def test_bad_utf8_text_members_are_refused(scene, tmp_path):
    arrays = dict(np.load(scene["dir"] / "b.npz"))
    np.savez(tmp_path / "u.npz", **dict(arrays, mesh_vt_text=np.frombuffer(b"vt 0 0\xff\n" * 960, np.uint8)))
    with pytest.raises(BindFileError, match="UTF-8"):
        bindfile.load(tmp_path / "u.npz")
