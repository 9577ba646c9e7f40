"""Cages with quads and n-gons: the split4 rule (a centre per polygon, folded into its corners) against fan.

Every property test of the triangle kernels holds for a split cage: linear
reproduction, partition of unity, similarity invariance, the Jacobian
against finite differences. split4 also keeps a mirror symmetry that fan breaks.
"""

import json

import numpy as np
import pytest
from click.testing import CliRunner

import gcdeform
from gcdeform import bindfile
from gcdeform.cli import main
from gcdeform.coordinates import bind_kind, jacobians_kind
from gcdeform.errors import BindFileError, PoseError
from gcdeform.io import write_mesh
from gcdeform.polygons import split_cage

from cages import central_difference, random_rotation
from facilities import require_module


def quad_box(n=(3, 2, 2), seed=None, wobble=0.08):
    """The surface of an n[0] x n[1] x n[2] grid of cells on [-1,1]^3 as outward quads; its vertices moved by
    a field that is mirror-symmetric in x (odd x part, even y and z parts), so the quads are not planar."""
    axes = [np.linspace(-1, 1, k + 1) for k in n]
    ids, verts = {}, []

    def vid(ijk):
        if ijk not in ids:
            ids[ijk] = len(verts)
            verts.append([axes[a][ijk[a]] for a in range(3)])
        return ids[ijk]

    quads = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for side in (0, n[a]):
            for u in range(n[b]):
                for w in range(n[c]):
                    q = []
                    for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        ijk = [0, 0, 0]
                        ijk[a], ijk[b], ijk[c] = side, u + du, w + dw
                        q.append(vid(tuple(ijk)))
                    # (b, c) in that order is right-handed about axis a: outward at the far side
                    quads.append(q if side else q[::-1])
    v = np.array(verts)
    if seed is not None:
        x, y, z = v.T
        d = np.column_stack([np.sin(3 * x) * (1 + y * z), np.cos(2 * x) * y * z, np.cos(3 * x) * (y + z)])
        v = v + wobble * d
    return v, quads


def mirror(v):
    return v * [-1.0, 1.0, 1.0]


def mirror_map(v):
    """The vertex permutation of x -> -x: vertex i goes where vertex mirror_map[i] is."""
    m = mirror(v)
    d = np.linalg.norm(m[:, None] - v[None], axis=-1)
    perm = d.argmin(axis=1)
    assert np.allclose(d[np.arange(len(v)), perm], 0, atol=1e-12)
    return perm


def hexagonal_prism():
    """Two hexagons and six quads: an n-gon cage."""
    t = np.arange(6) * np.pi / 3
    ring = np.column_stack([np.cos(t), np.sin(t)])
    v = np.vstack([np.column_stack([ring, -np.ones(6)]), np.column_stack([ring, np.ones(6)])])
    polys = [list(range(5, -1, -1)), list(range(6, 12))] + [[i, (i + 1) % 6, 6 + (i + 1) % 6, 6 + i]
                                                              for i in range(6)]
    return v, polys


def inside_points(rng, n, scale=0.7):
    return scale * rng.uniform(-1, 1, (n, 3))


CAGES = {"box": lambda: quad_box(seed=1), "prism": hexagonal_prism}


# ----------------------------------------------------------------------------- the math


def test_folding_the_centres_is_exact():
    v, quads = quad_box(seed=1)
    s = split_cage(quads, len(v))
    rng = np.random.default_rng(0)
    phi_ext = rng.standard_normal((7, len(v) + len(s.centres)))
    pose = v + 0.1 * rng.standard_normal(v.shape)
    folded = s.centres.fold(phi_ext)
    assert folded.shape == (7, len(v))
    np.testing.assert_allclose(folded @ pose, phi_ext @ s.centres.points(pose), rtol=0, atol=1e-13)
    # every centre is its polygon's mean, and each polygon has one
    assert len(s.centres) == len(quads) and np.allclose(s.centres.points(v)[len(v):],
                                                        [v[q].mean(axis=0) for q in quads])


@pytest.mark.parametrize("name", sorted(CAGES))
@pytest.mark.parametrize("kind", ["green", "mvc"])
def test_split4_reproduces_points_and_similarities(name, kind):
    v, polys = CAGES[name]()
    s = split_cage(polys, len(v))
    rng = np.random.default_rng(1)
    x = inside_points(rng, 40)
    phi, psi, _ = bind_kind(kind, x, v, s.faces, split=s)
    assert phi.shape == (40, len(v)) and psi.shape == (40, len(s.faces) if kind == "green" else 0)
    assert np.abs(phi.sum(axis=1) - 1).max() < 1e-13                          # partition of unity
    np.testing.assert_allclose(gcdeform.deform(phi, psi, v, s.faces, v, split=s), x, rtol=0, atol=1e-13)
    r, c, t = random_rotation(rng), 2.5, np.array([3.0, -1.0, 7.0])
    y = gcdeform.deform(phi, psi, v, s.faces, c * v @ r.T + t, split=s)
    if kind == "green":  # Green Coordinates: similarities exactly (the scale factors of the split triangles)
        np.testing.assert_allclose(y, c * x @ r.T + t, rtol=0, atol=1e-12 * c)
    a = np.array([[1.0, 0.4, 0.0], [0.0, 1.2, 0.3], [0.2, 0.0, 0.8]])  # affine: MVC only
    if kind == "mvc":
        y = gcdeform.deform(phi, psi, v, s.faces, v @ a.T + t, split=s)
        np.testing.assert_allclose(y, x @ a.T + t, rtol=0, atol=1e-12)


@pytest.mark.parametrize("rule", ["split4", "fan"])
def test_a_mirror_symmetric_cage_deforms_symmetrically_with_split4_only(rule):
    v, quads = quad_box(seed=1)  # symmetric under x -> -x, quads not planar
    perm = mirror_map(v)
    s = split_cage(quads, len(v), rule)
    rng = np.random.default_rng(2)
    x = inside_points(rng, 30)
    pose = v.copy()  # a symmetric, non-affine pose: the top bulges up, more at the ends
    pose[:, 2] += 0.3 * (v[:, 2] > 0) * v[:, 0] ** 2
    pose[:, 1] += 0.2 * np.sin(v[:, 2])
    assert np.allclose(mirror(pose)[perm], pose)
    pts = np.vstack([x, mirror(x)])
    phi, psi, _ = gcdeform.bind_points(pts, v, s.faces, split=s)
    y = gcdeform.deform(phi, psi, v, s.faces, pose, split=s)
    gap = np.abs(mirror(y[:30]) - y[30:]).max()
    if rule == "split4":
        assert gap < 1e-12
    else:  # the fan's diagonals are not mirror images of each other
        assert gap > 1e-4


def test_the_jacobian_of_a_split_cage_matches_finite_differences():
    v, quads = quad_box(seed=2)
    s = split_cage(quads, len(v))
    rng = np.random.default_rng(3)
    x = inside_points(rng, 6, 0.5)
    pose = v + 0.15 * np.sin(2 * v[:, [1, 2, 0]])

    def f(pts):
        phi, psi, _ = gcdeform.bind_points(pts, v, s.faces, split=s)
        return gcdeform.deform(phi, psi, v, s.faces, pose, split=s)

    jac = jacobians_kind("green", x, v, s.faces, pose, split=s)
    fd = central_difference(f, x, 1e-5)
    assert np.abs(jac - fd).max() < 1e-6 * np.abs(jac).max()


def test_exit_faces_are_triangles_of_the_split():
    v, quads = quad_box(seed=None)
    s = split_cage(quads, len(v))
    top = [j for j, p in enumerate(s.face_polygon) if np.all(v[quads[p], 2] == 1.0)]  # the quads at z = 1
    x = np.array([[0.1, 0.2, 1.3], [-0.4, 0.3, 1.1]])
    phi, psi, where = gcdeform.bind_points(x, v, s.faces, exit_faces=top, split=s)
    assert where["exterior"].all() and set(where["exit_face"]) <= set(top)
    rng = np.random.default_rng(4)
    r, t = random_rotation(rng), np.array([1.0, 2.0, 3.0])
    y = gcdeform.deform(phi, psi, v, s.faces, 1.5 * v @ r.T + t, split=s)
    np.testing.assert_allclose(y, 1.5 * x @ r.T + t, rtol=0, atol=1e-11)


def test_poses_must_have_the_same_polygons():
    from gcdeform.poses import match_pose_polygons

    v, quads = quad_box()
    rng = np.random.default_rng(5)
    shuffled = [list(np.roll(q, int(rng.integers(4)))) for q in quads][::-1]
    match_pose_polygons(quads, shuffled)
    with pytest.raises(PoseError, match="reflected"):
        match_pose_polygons(quads, [q[::-1] for q in quads])
    tris = gcdeform.io.triangulate(quads)
    with pytest.raises(PoseError, match="same polygons"):
        match_pose_polygons(quads, tris)
    with pytest.raises(PoseError, match="missing"):
        match_pose_polygons(quads, quads[1:])


# ----------------------------------------------------------------------------- files and commands


def run(*args, ok=True):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert (r.exit_code == 0) == ok, r.output
    return r


@pytest.fixture
def files(tmp_path):
    v, quads = quad_box(seed=1)
    rng = np.random.default_rng(6)
    x = inside_points(rng, 50)
    np.save(tmp_path / "pts.npy", x)
    write_mesh(str(tmp_path / "cage.obj"), v, faces=quads)
    pose = v + 0.1 * np.sin(3 * v[:, [2, 0, 1]])
    write_mesh(str(tmp_path / "pose.obj"), pose, faces=[list(np.roll(q, 1)) for q in quads])  # rotated corners
    r, t = random_rotation(rng), np.array([0.5, -2.0, 1.0])
    write_mesh(str(tmp_path / "sim.obj"), 2.0 * v @ r.T + t, faces=quads)
    return dict(dir=tmp_path, v=v, quads=quads, x=x, pose=pose, sim=(2.0 * x @ r.T + t))


def test_the_default_split_is_bilinear_for_triangles_and_quads_only(files, tmp_path):
    """No --quads: bilinear quads for a cage of quads (and triangles), split4 for one with a face of more
    than four corners, with exit faces (flat faces to continue through) and for mean value coordinates."""
    d = files["dir"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", tmp_path / "b.npz", "-q")
    assert bindfile.load(tmp_path / "b.npz").split.rule == "bilinear"
    run("bind", d / "pts.npy", d / "cage.obj", "-o", tmp_path / "e.npz", "--exit-faces", "auto", "-q")
    assert bindfile.load(tmp_path / "e.npz").split.rule == "split4"
    run("bind", d / "pts.npy", d / "cage.obj", "-o", tmp_path / "m.npz", "--coords", "mvc", "-q")
    assert bindfile.load(tmp_path / "m.npz").split.rule == "split4"
    doc = json.loads(run("check", d / "cage.obj", "--json").stdout)
    assert doc["split"] == "bilinear"
    t = 2 * np.pi * np.arange(5) / 5  # a pentagonal prism: two faces of five corners, five quads
    prism = np.vstack([np.c_[np.cos(t), np.sin(t), np.zeros(5)], np.c_[np.cos(t), np.sin(t), np.ones(5)]])
    faces = [[4, 3, 2, 1, 0], [5, 6, 7, 8, 9]] + [[k, (k + 1) % 5, 5 + (k + 1) % 5, 5 + k] for k in range(5)]
    write_mesh(str(tmp_path / "prism.obj"), prism, faces=faces)
    np.save(tmp_path / "p.npy", np.array([[0.1, 0.2, 0.5], [-0.3, 0.1, 0.3]]))
    run("bind", tmp_path / "p.npy", tmp_path / "prism.obj", "-o", tmp_path / "p.npz", "-q")
    assert bindfile.load(tmp_path / "p.npz").split.rule == "split4"


def test_bind_apply_deform_and_report_with_split4(files):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "split4", "-q")
    b = bindfile.load(d / "b.npz")
    s = split_cage(files["quads"], len(files["v"]))
    assert b.phi.shape == (50, len(files["v"])) and b.psi.shape == (50, 4 * len(files["quads"]))
    assert b.split.rule == "split4" and np.array_equal(b.cage_faces, s.faces)
    assert int(np.load(d / "b.npz")["format_version"]) == 2
    run("apply", d / "b.npz", d / "sim.obj", d / "pose.obj", "-o", d / "a_{stem}.npy", "-q")
    np.testing.assert_allclose(np.load(d / "a_sim.npy"), files["sim"], rtol=0, atol=1e-12)
    phi, psi, _ = gcdeform.bind_points(files["x"], files["v"], s.faces, split=s)
    want = gcdeform.deform(phi, psi, files["v"], s.faces, files["pose"], split=s)
    np.testing.assert_allclose(np.load(d / "a_pose.npy"), want, rtol=0, atol=1e-12)
    run("deform", d / "pts.npy", d / "cage.obj", d / "pose.obj", "-o", d / "f.npy", "--quads", "split4", "-q")
    np.testing.assert_allclose(np.load(d / "f.npy"), want, rtol=0, atol=1e-12)
    rep = json.loads(run("report", d / "b.npz", d / "sim.obj", "--json").stdout)
    assert rep["cages"][0]["metrics"]["conformal"]["max"] == pytest.approx(1.0, abs=1e-9)
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "z.zarr", "--quads", "split4", "-q")
    run("apply", d / "z.zarr", d / "pose.obj", "-o", d / "z.npy", "-q")
    np.testing.assert_allclose(np.load(d / "z.npy"), want, rtol=0, atol=1e-12)


def test_fan_binds_keep_format_1_and_the_old_triangles(files):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "fan", "-q")
    b = bindfile.load(d / "b.npz")
    assert b.split.rule == "fan" and b.centres is None and b.format_version == 1
    assert np.array_equal(b.cage_faces, gcdeform.io.triangulate(files["quads"]))
    run("apply", d / "b.npz", d / "sim.obj", "-o", d / "a.npy", "-q")
    np.testing.assert_allclose(np.load(d / "a.npy"), files["sim"], rtol=0, atol=1e-12)


def test_a_triangulated_pose_of_a_split4_bind_is_refused(files):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "split4", "-q")
    write_mesh(str(d / "tri.obj"), files["pose"], faces=gcdeform.io.triangulate(files["quads"]))
    r = run("apply", d / "b.npz", d / "tri.obj", "-o", d / "a.npy", ok=False)
    assert "same polygons" in r.output and not (d / "a.npy").exists()
    np.save(d / "pose.npy", files["pose"])  # positions only: no faces to compare
    run("apply", d / "b.npz", d / "pose.npy", "-o", d / "a.npy", "-q")


def test_info_lists_the_split_faces(files):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "split4", "-q")
    doc = json.loads(run("info", d / "b.npz", "--json", "--faces").stdout)
    nv = len(files["v"])
    assert doc["split"] == "split4" and doc["cage_polygons"] == len(files["quads"]) and doc["format_version"] == 2
    for t in doc["faces"][:8]:
        q = files["quads"][t["polygon"]]
        assert t["polygon_corners"] == q and t["corners"][:2] in [[q[i], q[(i + 1) % 4]] for i in range(4)]
        assert t["corners"][2] == nv + t["polygon"]  # this cage is all quads: centre q is vertex V + q
    text = run("info", d / "b.npz", "--faces").output
    assert f"{nv}*" in text and "<- 0:" in text


def test_a_tampered_or_too_new_split_bind_is_refused(files, tmp_path, monkeypatch):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "split4", "-q")
    z = dict(np.load(d / "b.npz"))
    bad = dict(z, cage_faces=z["cage_faces"][:, [1, 2, 0]].copy())  # the same triangles, another start
    bad["cage_sha256"] = np.str_(bindfile.array_hash(bad["cage_vertices"], bad["cage_faces"]))
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(BindFileError, match="split"):
        bindfile.load(tmp_path / "bad.npz")
    old = dict(z, format_version=np.int64(1))
    np.savez(tmp_path / "old.npz", **old)
    with pytest.raises(BindFileError, match="version 2"):
        bindfile.load(tmp_path / "old.npz")
    monkeypatch.setattr(bindfile.schema, "FORMAT_VERSION", 1)  # a reader from before split4
    with pytest.raises(BindFileError, match="newer"):
        bindfile.load(d / "b.npz")


def test_check_and_compare_take_the_split(files):
    d = files["dir"]
    doc = json.loads(run("check", d / "cage.obj", d / "pts.npy", "--json", "--quads", "split4").stdout)
    assert doc["ok"] and doc["split"] == "split4" and doc["faces"] == 4 * len(files["quads"])
    doc = json.loads(run("check", d / "cage.obj", "--json", "--quads", "fan").stdout)
    assert doc["split"] == "fan" and doc["faces"] == 2 * len(files["quads"])
    doc = json.loads(run("compare", d / "pts.npy", d / "cage.obj", d / "sim.obj", "--json").stdout)
    assert doc["poses"][0]["kinds"]["green"]["metrics"]["conformal"]["max"] == pytest.approx(1.0, abs=1e-9)


@pytest.mark.slow
def test_a_dask_cluster_binds_and_applies_split4_cages(files):
    distributed = require_module("distributed")
    d = files["dir"]
    s = split_cage(files["quads"], len(files["v"]))
    phi, psi, _ = gcdeform.bind_points(files["x"], files["v"], s.faces, split=s)
    want = gcdeform.deform(phi, psi, files["v"], s.faces, files["pose"], split=s)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env={"NUMBA_NUM_THREADS": "1"}, scheduler_kwargs={"dashboard": False}) as cluster, \
            distributed.Client(cluster) as c:
        gcdeform.bind_file(d / "pts.npy", d / "cage.obj", d / "b.zarr", scheduler=c, quads="split4")
        gcdeform.apply_files(d / "b.zarr", [d / "pose.obj"], d / "a.npy", scheduler=c)
        gcdeform.deform_files(d / "pts.npy", d / "cage.obj", [d / "pose.obj"], d / "f.npy", scheduler=c,
                              quads="split4")
    np.testing.assert_allclose(bindfile.load(d / "b.zarr").phi, phi, rtol=0, atol=1e-15)
    for name in ("a.npy", "f.npy"):
        np.testing.assert_allclose(np.load(d / name), want, rtol=0, atol=1e-12)


def test_normals_follow_a_split4_cage(files):
    import trimesh

    d = files["dir"]
    s = trimesh.creation.icosphere(2, radius=0.5)
    given = np.random.default_rng(7).standard_normal(s.vertices.shape)  # not the surface's: must be moved, not
    given /= np.linalg.norm(given, axis=1, keepdims=True)                # recomputed
    write_mesh(str(d / "ball.obj"), s.vertices, faces=s.faces, point_normals=given)
    run("bind", d / "ball.obj", d / "cage.obj", "-o", d / "ball.npz", "--quads", "split4", "-q")
    run("apply", d / "ball.npz", d / "sim.obj", "-o", d / "out.obj", "-q")
    out = gcdeform.io.read_mesh(str(d / "out.obj"))
    rot = np.linalg.svd(np.linalg.lstsq(s.vertices - s.vertices.mean(0), out.vertices - out.vertices.mean(0),
                                        rcond=None)[0])  # the pose's rotation, recovered from the positions
    r = (rot[0] @ rot[2]).T
    normals = out.corners.vn[out.corners.corner_vn] if out.normals is None else out.normals
    want = given @ r.T
    if out.normals is None:
        want = want[s.faces.reshape(-1)]
    np.testing.assert_allclose(normals, want, rtol=0, atol=1e-9)


def test_info_on_a_cage_file_numbers_the_faces_as_bind_does(files):
    d = files["dir"]
    for quads in ("split4", "fan"):
        run("bind", d / "pts.npy", d / "cage.obj", "-o", d / f"{quads}.npz", "--quads", quads, "-q")
        bound = json.loads(run("info", d / f"{quads}.npz", "--json", "--faces").stdout)
        cage = json.loads(run("info", d / "cage.obj", "--json", "--faces", "--quads", quads).stdout)
        assert cage["kind"] == "cage" and cage["split"] == quads and cage["faces"] == bound["faces"]
    r = run("info", d / "split4.npz", "--quads", "fan", ok=False)
    assert "bind time" in r.output


@pytest.mark.parametrize("member, value, match", [
    ("cage_flipped", np.array([True, False]), "cage_flipped"),
    ("cage_flipped", np.int64(1), "cage_flipped"),
    ("cage_faces", "float", "cage_faces"),
    ("cage_faces", "negative", "cage_faces"),
])
def test_crafted_bind_members_are_one_line_errors(files, tmp_path, member, value, match):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "split4", "-q")
    z = dict(np.load(d / "b.npz"))
    if isinstance(value, str) and value == "float":
        value = z["cage_faces"].astype(np.float64)
    elif isinstance(value, str) and value == "negative":
        value = z["cage_faces"].copy()
        value[0, 0] = -1
    z[member] = value
    z["cage_sha256"] = np.str_(bindfile.array_hash(z["cage_vertices"], z["cage_faces"]))
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(BindFileError, match=match):
        bindfile.load(tmp_path / "bad.npz")
    r = run("apply", tmp_path / "bad.npz", d / "pose.obj", "-o", tmp_path / "o.npy", ok=False)
    assert r.exit_code == 1 and len(r.output.strip().splitlines()) == 1 and not (tmp_path / "o.npy").exists()


def test_a_failing_command_prints_only_its_error_not_the_warnings_before_it(files):
    d = files["dir"]
    r = run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "fan", "--exit-faces", "0,999",
            ok=False)
    assert r.output.count("\n") == 1 and r.output.startswith("gcdeform: error:") and "999" in r.output
    r = run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "fan")  # succeeds: warned
    assert "warning" in r.output and "fan" in r.output
