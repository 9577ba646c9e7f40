"""--quads bilinear through the pipeline: bind, apply, deform, report, check, info and the bind file,
on quad and mixed cages (the kernel itself: tests/test_bilinear.py)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from test_polygons import inside_points, mirror, mirror_map, quad_box

import gcdeform
from gcdeform import bindfile
from gcdeform.cli import main
from gcdeform.errors import BindFileError, OptionError
from gcdeform.io import write_mesh
from gcdeform.polygons import split_cage

from cages import random_rotation


def run(*args, ok=True):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert (r.exit_code == 0) == ok, r.output
    return r


def mixed_box():
    """The quad box with its first quad split into two triangles: a mixed cage."""
    v, quads = quad_box(seed=1)
    a, b, c, d = quads[0]
    return v, [[a, b, c], [a, c, d]] + quads[1:]


@pytest.fixture
def files(tmp_path):
    v, quads = quad_box(seed=1)
    rng = np.random.default_rng(11)
    x = inside_points(rng, 40, 0.6)
    np.save(tmp_path / "pts.npy", x)
    write_mesh(str(tmp_path / "cage.obj"), v, faces=quads)
    vm, mixed = mixed_box()
    write_mesh(str(tmp_path / "mixed.obj"), vm, faces=mixed)
    pose = v + 0.1 * np.sin(3 * v[:, [2, 0, 1]])
    write_mesh(str(tmp_path / "pose.obj"), pose, faces=quads)
    write_mesh(str(tmp_path / "mixed_pose.obj"), pose, faces=mixed)
    r, t = random_rotation(rng), np.array([0.5, -2.0, 1.0])
    np.save(tmp_path / "sim.npy", 2.0 * v @ r.T + t)
    return dict(dir=tmp_path, v=v, quads=quads, mixed=mixed, x=x, pose=pose, sim=2.0 * x @ r.T + t)


@pytest.mark.parametrize("cage", ["cage", "mixed"])
def test_bind_apply_deform_report(files, cage):
    d, v, x = files["dir"], files["v"], files["x"]
    polys = files["quads"] if cage == "cage" else files["mixed"]
    s = split_cage(polys, len(v), "bilinear")
    r = run("bind", d / "pts.npy", d / f"{cage}.obj", "-o", d / "b.npz", "--quads", "bilinear")
    assert f"{len(s.quads)} bilinear quads, {len(s.faces)} triangles" in r.output
    b = bindfile.load(d / "b.npz")
    assert b.split.rule == "bilinear" and b.format_version == 2
    assert b.psi.shape == (len(x), len(s.faces) + 4 * len(s.quads))
    phi, psi, _ = gcdeform.bind_points(x, v, s.faces, split=s)
    np.testing.assert_allclose(b.phi, phi, rtol=0, atol=1e-15)
    pose = "pose.obj" if cage == "cage" else "mixed_pose.obj"
    run("apply", d / "b.npz", d / "sim.npy", d / pose, "-o", d / "a_{stem}.npy", "-q")
    np.testing.assert_allclose(np.load(d / "a_sim.npy"), files["sim"], rtol=0, atol=1e-10 * 4)
    want = gcdeform.deform(phi, psi, v, s.faces, files["pose"], split=s)
    np.testing.assert_allclose(np.load(d / f"a_{pose[:-4]}.npy"), want, rtol=0, atol=1e-12)
    run("deform", d / "pts.npy", d / f"{cage}.obj", d / pose, "-o", d / "f.npy", "--quads", "bilinear", "-q")
    np.testing.assert_allclose(np.load(d / "f.npy"), want, rtol=0, atol=1e-12)
    rep = json.loads(run("report", d / "b.npz", d / "sim.npy", "--json").stdout)
    assert rep["cages"][0]["metrics"]["conformal"]["max"] == pytest.approx(1.0, abs=1e-8)
    doc = json.loads(run("info", d / "b.npz", "--json", "--faces").stdout)
    assert doc["split"] == "bilinear" and len(doc["faces"]) == len(s.faces) + len(s.quads)
    assert [len(t["corners"]) for t in doc["faces"]] == [3] * len(s.faces) + [4] * len(s.quads)


def test_a_mirror_symmetric_cage_deforms_symmetrically():
    v, quads = quad_box(seed=1)
    perm = mirror_map(v)
    s = split_cage(quads, len(v), "bilinear")
    x = inside_points(np.random.default_rng(2), 20)
    pose = v.copy()
    pose[:, 2] += 0.3 * (v[:, 2] > 0) * v[:, 0] ** 2
    assert np.allclose(mirror(pose)[perm], pose)
    pts = np.vstack([x, mirror(x)])
    phi, psi, _ = gcdeform.bind_points(pts, v, s.faces, split=s)
    y = gcdeform.deform(phi, psi, v, s.faces, pose, split=s)
    assert np.abs(mirror(y[:20]) - y[20:]).max() < 1e-10


def test_the_jacobian_matches_finite_differences():
    v, polys = mixed_box()
    s = split_cage(polys, len(v), "bilinear")
    x = inside_points(np.random.default_rng(3), 4, 0.5)
    pose = v + 0.15 * np.sin(2 * v[:, [1, 2, 0]])

    def f(p):
        phi, psi, _ = gcdeform.bind_points(p, v, s.faces, split=s)
        return gcdeform.deform(phi, psi, v, s.faces, pose, split=s)

    jac = gcdeform.coordinates.jacobians_kind("green", x, v, s.faces, pose, split=s)
    h = 1e-5
    fd = np.stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    assert np.abs(jac - fd).max() < 1e-6 * np.abs(jac).max()


def test_points_where_a_triangle_meets_a_quad_get_the_inside_limit():
    """On the edges and corners the mixed box's triangles share with its quads (and on the triangles'
    own diagonal): sum phi = 1, the identity reproduces them, and under a pose they are the limit of
    points moved inside (the gap shrinks with the distance, O(h))."""
    v, polys = mixed_box()
    s = split_cage(polys, len(v), "bilinear")
    a, b, c = s.faces[0]
    assert s.faces[1][0] == a and s.faces[1][1] == c  # the two triangles are the first quad, cut along a-c
    on = np.array([(v[a] + v[b]) / 2, 0.3 * v[b] + 0.7 * v[c], v[a], v[b], v[c], (v[a] + v[c]) / 2])
    phi, psi, where = gcdeform.bind_points(on, v, s.faces, split=s)
    assert where["on_surface"].all()
    assert np.abs(phi.sum(axis=1) - 1).max() < 1e-12
    np.testing.assert_allclose(gcdeform.deform(phi, psi, v, s.faces, v, split=s), on, rtol=0, atol=1e-11)
    pose = v + 0.15 * np.sin(2 * v[:, [1, 2, 0]])
    y = gcdeform.deform(phi, psi, v, s.faces, pose, split=s)
    inward = (v.mean(axis=0) - on) / np.linalg.norm(v.mean(axis=0) - on, axis=1)[:, None]
    gaps = []
    for h in (1e-5, 1e-7):
        p2, s2, _ = gcdeform.bind_points(on + h * inward, v, s.faces, split=s)
        gaps.append(np.abs(gcdeform.deform(p2, s2, v, s.faces, pose, split=s) - y).max(axis=1) / h)
    assert np.all(gaps[1] < 2.0) and np.all(gaps[1] < 1.1 * gaps[0])  # Lipschitz: the limit, not a jump


def _beyond_the_triangles(v, s, heights):
    """Points outside the mixed box, above its two triangles' centroids at ``heights`` along their normals."""
    out = []
    for t in s.faces:
        a, b, c = v[t]
        n = np.cross(b - a, c - a)
        out += [(a + b + c) / 3 + h * n / np.linalg.norm(n) for h in heights]
    return np.array(out)


def test_exit_faces_through_the_triangles_of_a_bilinear_cage():
    """Points outside beyond the mixed box's two triangles, continued through them: a similarity and the
    identity move them exactly; the map is continuous across the exit triangle (a pose's positions just
    inside and just outside agree); the Jacobian there matches finite differences."""
    v, polys = mixed_box()
    s = split_cage(polys, len(v), "bilinear")
    x = _beyond_the_triangles(v, s, [0.05, 0.3, 1.0])
    phi, psi, where = gcdeform.bind_points(x, v, s.faces, exit_faces=[0, 1], split=s)
    assert where["exterior"].all() and set(where["exit_face"].tolist()) == {0, 1}
    np.testing.assert_allclose(gcdeform.deform(phi, psi, v, s.faces, v, split=s), x, rtol=0, atol=1e-12)
    r, t = random_rotation(np.random.default_rng(4)), np.array([0.3, -1.0, 2.0])
    got = gcdeform.deform(phi, psi, v, s.faces, 1.7 * v @ r.T + t, split=s)
    np.testing.assert_allclose(got, 1.7 * x @ r.T + t, rtol=0, atol=1e-11)
    pose = v + 0.15 * np.sin(2 * v[:, [1, 2, 0]])
    across = _beyond_the_triangles(v, s, [-1e-7, 1e-7])  # just inside, just outside each triangle
    pa, sa, wa = gcdeform.bind_points(across, v, s.faces, exit_faces=[0, 1], split=s)
    assert wa["exterior"].tolist() == [False, True, False, True]
    y = gcdeform.deform(pa, sa, v, s.faces, pose, split=s)
    assert np.abs(y[0::2] - y[1::2]).max() < 1e-5

    def f(p):
        a, b, _ = gcdeform.bind_points(p, v, s.faces, exit_faces=[0, 1], split=s)
        return gcdeform.deform(a, b, v, s.faces, pose, split=s)

    jac = gcdeform.coordinates.jacobians_kind("green", x, v, s.faces, pose, split=s, exit_face=where["exit_face"])
    h = 1e-5
    fd = np.stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    assert np.abs(jac - fd).max() < 1e-6 * np.abs(jac).max()


def test_exit_faces_through_the_triangles_end_to_end(files, tmp_path):
    """bind --exit-faces on a mixed bilinear cage, then apply and report: the similarity is exact outside;
    naming a quad is refused with the quad's number and the reason."""
    d = files["dir"]
    v, polys = mixed_box()
    s = split_cage(polys, len(v), "bilinear")
    x = np.vstack([files["x"], _beyond_the_triangles(v, s, [0.1, 0.5])])
    np.save(tmp_path / "pts.npy", x)
    run("bind", tmp_path / "pts.npy", d / "mixed.obj", "-o", tmp_path / "b.npz", "--quads", "bilinear",
        "--exit-faces", "0,1", "-q")
    run("apply", tmp_path / "b.npz", d / "sim.npy", "-o", tmp_path / "a.npy", "-q")
    m = np.linalg.lstsq(np.c_[files["x"], np.ones(len(files["x"]))], files["sim"], rcond=None)[0]  # the map
    np.testing.assert_allclose(np.load(tmp_path / "a.npy"), np.c_[x, np.ones(len(x))] @ m, rtol=0, atol=1e-9)
    rep = json.loads(run("report", tmp_path / "b.npz", d / "sim.npy", "--json").stdout)
    assert rep["cages"][0]["metrics"]["conformal"]["max"] == pytest.approx(1.0, abs=1e-8)
    quad = len(s.faces) + 2
    r = run("bind", tmp_path / "pts.npy", d / "mixed.obj", "-o", tmp_path / "q.npz", "--quads", "bilinear",
            "--exit-faces", f"0,{quad}", ok=False)
    assert f"exit face(s) {quad} are bilinear quads" in r.output and not (tmp_path / "q.npz").exists()


def test_points_on_a_quad_or_a_triangle_get_the_inside_limit():
    v, polys = mixed_box()
    s = split_cage(polys, len(v), "bilinear")
    on = np.array([v[s.quads[3]].mean(axis=0),   # x(1/2, 1/2) of a quad: the mean of its corners
                   v[s.faces[0]].mean(axis=0)])  # a triangle's centroid
    phi, psi, where = gcdeform.bind_points(on, v, s.faces, split=s)
    assert where["on_surface"].all()
    assert np.abs(phi.sum(axis=1) - 1).max() < 1e-10
    np.testing.assert_allclose(gcdeform.deform(phi, psi, v, s.faces, v, split=s), on, rtol=0, atol=1e-10)


def test_what_bilinear_does_not_do_is_refused(files, tmp_path):
    d, v = files["dir"], files["v"]
    s = split_cage(files["quads"], len(v), "bilinear")
    with pytest.raises(OptionError, match="exit faces"):
        gcdeform.bind_points(files["x"], v, s.faces, exit_faces="auto", split=s)
    r = run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "e.npz", "--quads", "bilinear", "--exit-faces", "auto",
            ok=False)
    assert "exit faces" in r.output and not (d / "e.npz").exists()
    r = run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "m.npz", "--quads", "bilinear", "--coords", "mvc",
            ok=False)
    assert "Green" in r.output
    fold = v.copy()  # one quad folded over: its corner c pulled past the opposite corner a
    a, _, c, _ = files["quads"][0]
    fold[c] = fold[a] + 0.2 * (fold[a] - fold[c])
    write_mesh(str(tmp_path / "fold.obj"), fold, faces=files["quads"])
    doc = json.loads(run("check", tmp_path / "fold.obj", "--json", "--quads", "bilinear", ok=False).stdout)
    assert "folded_quad" in [x["code"] for x in doc["findings"]]
    r = run("bind", d / "pts.npy", tmp_path / "fold.obj", "-o", d / "f.npz", "--quads", "bilinear", ok=False)
    assert "fold over" in r.output and "face 0" in r.output and not (d / "f.npz").exists()


def test_fix_orientation_turns_an_inside_out_bilinear_cage(files, tmp_path):
    """Every face of the cage reversed (quads and triangles): refused without --fix-orientation; with it,
    bind, apply (poses as inside out as the rest cage), deform and report give what the outward cage
    gives, and the bind file stores the turned polygons."""
    d, v = files["dir"], files["v"]
    polys = files["mixed"]
    write_mesh(str(tmp_path / "inv.obj"), v, faces=[p[::-1] for p in polys])
    write_mesh(str(tmp_path / "inv_pose.obj"), files["pose"], faces=[p[::-1] for p in polys])
    r = run("bind", d / "pts.npy", tmp_path / "inv.obj", "-o", tmp_path / "i.npz", "--quads", "bilinear", ok=False)
    assert "--fix-orientation" in r.output and not (tmp_path / "i.npz").exists()
    r = run("bind", d / "pts.npy", tmp_path / "inv.obj", "-o", tmp_path / "i.npz", "--quads", "bilinear",
            "--fix-orientation")
    assert "inside out" in r.output
    run("bind", d / "pts.npy", d / "mixed.obj", "-o", tmp_path / "o.npz", "--quads", "bilinear", "-q")
    b, o = bindfile.load(tmp_path / "i.npz"), bindfile.load(tmp_path / "o.npz")
    assert bool(b.extra["cage_flipped"]) and b.split.rule == "bilinear"
    assert [list(p) for p in b.split.polygons] == [list(p) for p in polys]  # the inverted file's, turned back
    np.testing.assert_allclose(b.phi, o.phi, rtol=0, atol=1e-15)
    np.testing.assert_allclose(b.psi, o.psi, rtol=0, atol=1e-15)
    run("apply", tmp_path / "i.npz", tmp_path / "inv_pose.obj", d / "sim.npy", "-o", tmp_path / "i_{stem}.npy", "-q")
    run("apply", tmp_path / "o.npz", d / "mixed_pose.obj", "-o", tmp_path / "o.npy", "-q")
    np.testing.assert_allclose(np.load(tmp_path / "i_inv_pose.npy"), np.load(tmp_path / "o.npy"), rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.load(tmp_path / "i_sim.npy"), files["sim"], rtol=0, atol=4e-10)
    r = run("apply", tmp_path / "i.npz", d / "mixed_pose.obj", "-o", tmp_path / "x.npy", ok=False)  # not inverted
    assert "topology differs" in r.output
    run("deform", d / "pts.npy", tmp_path / "inv.obj", tmp_path / "inv_pose.obj", "-o", tmp_path / "f.npy",
        "--quads", "bilinear", "--fix-orientation", "-q")
    np.testing.assert_allclose(np.load(tmp_path / "f.npy"), np.load(tmp_path / "o.npy"), rtol=0, atol=1e-13)
    rep = json.loads(run("report", tmp_path / "i.npz", d / "sim.npy", "--json").stdout)
    assert rep["cages"][0]["metrics"]["conformal"]["max"] == pytest.approx(1.0, abs=1e-8)


def test_a_five_corner_face_is_refused_for_bilinear():
    from test_polygons import hexagonal_prism

    v, polys = hexagonal_prism()
    with pytest.raises(OptionError, match="6 corners"):
        split_cage(polys, len(v), "bilinear")


def test_a_tampered_bilinear_bind_is_refused(files, tmp_path):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "mixed.obj", "-o", d / "b.npz", "--quads", "bilinear", "-q")
    z = dict(np.load(d / "b.npz"))
    bad = dict(z, psi=z["psi"][:, :-4])  # a quad's four columns gone
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(BindFileError, match="normal coordinates"):
        bindfile.load(tmp_path / "bad.npz")


def test_compare_puts_the_quad_schemes_side_by_side(files):
    d = files["dir"]
    doc = json.loads(run("compare", d / "pts.npy", d / "cage.obj", d / "sim.npy", d / "pose.obj", "--json",
                         "--quads", "bilinear,split4,fan").stdout)
    assert sorted(doc["kinds"]) == ["green-bilinear", "green-fan", "green-split4", "mvc-fan", "mvc-split4"]
    sim = doc["poses"][0]["kinds"]
    for kind in ("green-bilinear", "green-split4", "green-fan"):  # Green Coordinates: a similarity is conformal
        assert sim[kind]["metrics"]["conformal"]["max"] == pytest.approx(1.0, abs=1e-8)
    pose = doc["poses"][1]["kinds"]
    assert len({round(pose[k]["metrics"]["conformal"]["p95"], 9) for k in pose}) == len(pose)  # they differ
    text = run("compare", d / "pts.npy", d / "cage.obj", d / "pose.obj", "--quads", "bilinear,split4").stdout
    assert "green-bilinear" in text and "mvc-split4" in text and "mvc-bilinear" not in text


def test_the_quad_defaults_are_what_the_help_says(files):
    """bind, deform and compare --help: bilinear for Green Coordinates on a cage of triangles and quads
    without --exit-faces, split4 with them and for mean value coordinates; info on a cage says both."""
    d = files["dir"]
    for cmd in ("bind", "deform"):
        assert "bilinear (the default for a cage of triangles and quads" in " ".join(
            run(cmd, "--help").stdout.split())
    assert "Default: each kind as bind takes it (green: bilinear on a cage of triangles and quads without " \
           "--exit-faces, split4 otherwise; mvc: split4)" in " ".join(run("compare", "--help").stdout.split())
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "plain.npz", "-q")
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "exit.npz", "--exit-faces", "0", "-q")
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "mvc.npz", "--coords", "mvc", "-q")
    splits = {n: json.loads(run("info", d / f"{n}.npz", "--json").stdout)["split"] for n in ("plain", "exit", "mvc")}
    assert splits == {"plain": "bilinear", "exit": "split4", "mvc": "split4"}
    info = json.loads(run("info", d / "cage.obj", "--json").stdout)
    assert (info["split"], info["bind_split"]) == ("split4", "bilinear")
    default = json.loads(run("compare", d / "pts.npy", d / "cage.obj", d / "pose.obj", "--json").stdout)
    green = json.loads(run("compare", d / "pts.npy", d / "cage.obj", d / "pose.obj", "--json", "--coords", "green",
                           "--quads", "bilinear").stdout)
    mvc = json.loads(run("compare", d / "pts.npy", d / "cage.obj", d / "pose.obj", "--json", "--coords", "mvc",
                         "--quads", "split4").stdout)
    kinds = default["poses"][0]["kinds"]
    assert kinds["green"] == green["poses"][0]["kinds"]["green"] and kinds["mvc"] == mvc["poses"][0]["kinds"]["mvc"]


@pytest.mark.parametrize("cage", ["cage", "mixed"])
def test_check_with_a_mesh_measures_the_bilinear_surface(files, cage):
    d = files["dir"]
    doc = json.loads(run("check", d / f"{cage}.obj", d / "pts.npy", "--json", "--quads", "bilinear").stdout)
    assert doc["ok"] and doc["inside_fraction"] == 1.0 and doc["outside"] == 0 and doc["split"] == "bilinear"


@pytest.mark.parametrize("change, match", [
    (dict(cage_flipped=np.bool_(True)), "not the bilinear split"),  # flipped: the polygons are stored turned
    (dict(kind=np.str_("mvc")), "Green"),
    ("exit", "exit_face names face 0 for point 0, which is not outside"),
    ("float32 psi", "one precision"),
])
def test_crafted_bilinear_binds_are_refused(files, tmp_path, change, match):
    d = files["dir"]
    run("bind", d / "pts.npy", d / "mixed.obj", "-o", d / "b.npz", "--quads", "bilinear", "-q")
    z = dict(np.load(d / "b.npz"))
    if change == "exit":
        z["exit_face"] = z["exit_face"].copy()
        z["exit_face"][0] = 0
    elif change == "float32 psi":
        z["psi"] = z["psi"].astype(np.float32)
    else:
        z.update(change)
        if "cage_flipped" in change:
            z["cage_faces"] = z["cage_faces"][:, ::-1].copy()
            z["cage_sha256"] = np.str_(bindfile.array_hash(z["cage_vertices"], z["cage_faces"]))
        if "kind" in change:
            z["psi"] = z["psi"][:, :0]
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(BindFileError, match=match):
        bindfile.load(tmp_path / "bad.npz")


def test_a_pose_that_folds_a_quad_is_refused_naming_the_file_face(files, tmp_path):
    d, v, quads = files["dir"], files["v"], files["quads"]
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "--quads", "bilinear", "-q")
    pose = v.copy()
    a, _, c, _ = quads[5]
    pose[c] = pose[a] + 0.2 * (pose[a] - pose[c])
    write_mesh(str(tmp_path / "fold.obj"), pose, faces=quads)
    r = run("apply", d / "b.npz", tmp_path / "fold.obj", "-o", tmp_path / "o.npy", ok=False)
    assert "folds" in r.output and "face 5 of the file" in r.output and not (tmp_path / "o.npy").exists()


def test_a_quad_with_a_repeated_corner_is_named(files, tmp_path):
    v, quads = files["v"], [list(q) for q in files["quads"]]
    quads[3][2] = quads[3][1]
    write_mesh(str(tmp_path / "deg.obj"), v, faces=quads)
    r = run("bind", files["dir"] / "pts.npy", tmp_path / "deg.obj", "-o", tmp_path / "b.npz", "--quads", "bilinear",
            ok=False)
    assert "deg.obj: face 3 repeats a corner" in r.output and not (tmp_path / "b.npz").exists()
