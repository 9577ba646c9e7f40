"""``fit``: the pose that best produces a target, checked by its properties.

- derivatives against central differences (error bound h^2 |f'''| / 6 + eps |f| / h);
- the projection against an independent least squares;
- targets made by gcdeform from a known pose recovered to 1e-10 of the diagonal, for every kind of bind;
- similarity covariance, held vertices, weights, markers, sequences and the files' round trip.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
from targets import smooth_pose, spread, two_bone_bend

import gcdeform
from gcdeform import fitting
from gcdeform.data import example

RNG = np.random.default_rng(7)
#: 64 points inside the unit cube: more than the 32 coordinates of its quads, so that they determine a pose
_G = np.linspace(0.15, 0.85, 4)
INSIDE = np.stack(np.meshgrid(_G, _G + 0.02, _G - 0.03, indexing="ij"), axis=-1).reshape(-1, 3)


def diag(p):
    return float(np.linalg.norm(np.ptp(p, axis=0)))


# ---------------------------------------------------------------------------------------------- derivatives

def central(f, x, h):
    """d f / d x by central differences, (f.size, x.size)."""
    x = np.asarray(x, dtype=np.float64)
    cols = []
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        cols.append(((f((x.ravel() + e).reshape(x.shape)) - f((x.ravel() - e).reshape(x.shape))) / (2 * h)).ravel())
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("seed", range(4))
def test_face_basis_derivative_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    rest = rng.standard_normal((3, 3))
    pose = rest + 0.3 * rng.standard_normal((3, 3))
    faces = np.array([[0, 1, 2]])

    def g(x):
        return gcdeform.scale_factors(rest, faces, x)[:, None] * gcdeform.face_normals(x, faces)

    d = fitting.face_basis_jacobian(rest, faces, pose)[0]  # (3 out, 3 corners, 3 in)
    h = 1e-5
    fd = central(g, pose, h).reshape(3, 3, 3)
    # central differences: h^2/6 |g'''| (g'''~ |g| / |edge|^3 ~ 10) plus rounding eps |g| / h
    assert np.abs(d - fd).max() <= 1e-8 * max(1.0, np.abs(d).max())


def test_2d_edge_basis_derivative_matches_central_differences():
    rest = np.array([[0.0, 0.0], [1.0, 0.2]])
    pose = np.array([[0.1, -0.1], [0.8, 0.9]])
    edges = np.array([[0, 1]])

    def g(x):
        return gcdeform.scale_factors(rest, edges, x)[:, None] * fitting_normals_2d(x, edges)

    d = fitting.face_basis_jacobian(rest, edges, pose)[0]
    fd = central(g, pose, 1e-6).reshape(2, 2, 2)
    assert np.abs(d - fd).max() <= 1e-9  # linear: only rounding, eps / h


def fitting_normals_2d(x, edges):
    from gcdeform.deformation import edge_normals_2d

    return edge_normals_2d(x, edges)


@pytest.mark.parametrize("quads", [None, "split4", "bilinear"])
def test_the_model_jacobian_matches_central_differences(quads):
    v, f = gcdeform.unit_cube(quads=quads is not None)
    b = gcdeform.bind(INSIDE, v, f, quads=quads)
    model, (c, s) = fitting.pose_model(b.cage_vertices, b.cage_faces, b.split, b.kind)
    x = (smooth_pose(v) - c) / s
    jac = model.jacobian(x).reshape(model.columns * 3, -1)
    fd = central(model.basis, x, 1e-5)
    # the triangles' rows are exact; the bilinear rows are central differences themselves (relative step 1e-5
    # of the quad: truncation ~1e-10), compared with central differences: the bound of both
    tol = 1e-6 if quads == "bilinear" else 1e-8
    assert np.abs(jac - fd).max() <= tol * max(1.0, np.abs(jac).max())


# ---------------------------------------------------------------------------------------------- the data term

def test_projection_matches_an_independent_least_squares():
    c = RNG.standard_normal((200, 30))
    y = RNG.standard_normal((200, 3))
    p = fitting.Projection(c)
    z = p.project(y)
    x, res, *_ = np.linalg.lstsq(c, y, rcond=None)
    assert np.allclose(np.linalg.solve(p.r, z), x, rtol=0, atol=1e-12 * np.abs(x).max())
    b = RNG.standard_normal((30, 3))
    fit, outside = p.residuals(y, p.r @ b, z)
    assert outside == pytest.approx(float(res.sum()), rel=1e-12)
    assert np.allclose(fit, y - c @ b, rtol=0, atol=1e-12 * np.abs(y).max())


def test_the_large_path_projects_as_the_small_one(monkeypatch):
    c = RNG.standard_normal((300, 20))
    y = RNG.standard_normal((300, 3))
    small = fitting.Projection(c)
    monkeypatch.setattr(fitting.Projection, "EXPLICIT_Q", 0)
    large = fitting.Projection(c)
    # R is unique up to the signs of its rows: compare the least-squares solutions, which are not; Q = C R^-1
    # is orthogonal to cond(C) * eps (cond ~ 2 here)
    assert np.allclose(np.linalg.solve(large.r, large.project(y)), np.linalg.solve(small.r, small.project(y)),
                       rtol=0, atol=1e-12)
    assert np.abs(large.q.T @ large.q - np.eye(20)).max() <= 1e-13


def test_tsqr_gives_the_whole_matrix_r():
    a = RNG.standard_normal((500, 12))
    r = fitting.tsqr([a[:170], a[170:171], a[171:]], 12)
    # unique up to row signs
    assert np.allclose(np.abs(r), np.abs(np.linalg.qr(a, mode="r")), atol=1e-12)


def test_the_plane_system_is_the_point_to_plane_energy():
    c = RNG.standard_normal((50, 6))
    m = RNG.standard_normal((50, 3))
    m /= np.linalg.norm(m, axis=1)[:, None]
    y = RNG.standard_normal((50, 3))
    w = RNG.random(50)
    bmat = RNG.standard_normal((6, 3))
    r, z, const = fitting.plane_system(c, m, y, w, rows=7)
    direct = np.sum(w * np.einsum("ij,ij->i", m, c @ bmat - y) ** 2)
    assert np.sum((r @ bmat.ravel() - z) ** 2) + const == pytest.approx(direct, rel=1e-9)  # the ridge: 1e-12


# ---------------------------------------------------------------------------------------------- exact targets

def bindings():
    v, f = gcdeform.unit_cube()
    vq, q = gcdeform.unit_cube(quads=True)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    outside = np.vstack([INSIDE, [[0.5, 0.5, 1.3], [0.4, 0.6, 1.2]]])
    return {
        "triangles": gcdeform.bind(INSIDE, v, f),
        "split4": gcdeform.bind(INSIDE, vq, q, quads="split4"),
        "bilinear": gcdeform.bind(INSIDE, vq, q, quads="bilinear"),
        "mvc": gcdeform.bind(INSIDE, v, f, kind="mvc"),
        "2d": gcdeform.bind(np.unique(INSIDE[:, :2], axis=0), square),
        "exit faces": gcdeform.bind(outside, v, f, exit_faces=[2, 3]),
    }


BINDINGS = bindings()


@pytest.mark.parametrize("name", list(BINDINGS))
def test_a_pose_made_by_gcdeform_is_recovered(name):
    b = BINDINGS[name]
    pose = smooth_pose(b.cage_vertices)
    r = b.fit(b.deform(pose))
    frame = r.frames[0]
    size = diag(b.points)
    assert np.abs(r.poses[0] - pose).max() <= 1e-10 * size
    assert frame.rms <= 1e-10 and frame.max <= 1e-10
    assert frame.iterations <= 8 and frame.converged and frame.regularize == 0.0


@pytest.mark.parametrize("name", list(BINDINGS))
def test_a_similarity_is_recovered_in_two_steps(name):
    b = BINDINGS[name]
    d = b.dim
    angle = 0.7
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    if d == 3:
        rot = np.block([[rot, np.zeros((2, 1))], [np.zeros((1, 2)), np.ones((1, 1))]])
    pose = 1.7 * b.cage_vertices @ rot.T + 5.0
    r = b.fit(b.deform(pose))
    assert np.abs(r.poses[0] - pose).max() <= 1e-10 * diag(pose)
    assert r.frames[0].iterations <= 2


def test_a_fit_is_similarity_covariant():
    b = BINDINGS["triangles"]
    pose = smooth_pose(b.cage_vertices, 0.2)
    y = b.deform(pose) + 0.01 * np.sin(7 * b.points)  # a target no pose reaches
    first = b.fit(y, regularize=0.05).poses[0]
    q, _ = np.linalg.qr(RNG.standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))
    moved = b.fit(3.0 * y @ q.T - 2.0, regularize=0.05).poses[0]
    # the same minimiser in another frame: the solver's tolerance (steps of 1e-13, energies to 1e-10)
    assert np.abs(moved - (3.0 * first @ q.T - 2.0)).max() <= 1e-5 * diag(moved)


def test_held_vertices_stay_at_rest_and_weights_ignore_what_they_zero():
    b = BINDINGS["triangles"]
    pose = smooth_pose(b.cage_vertices)
    y = b.deform(pose)
    held = b.fit(y, fixed=[0, 6]).poses[0]
    assert np.array_equal(held[[0, 6]], b.cage_vertices[[0, 6]])
    noisy = y.copy()
    noisy[:3] += 5.0  # far off: weight 0 must make them count for nothing
    w = np.ones(len(y))
    w[:3] = 0.0
    assert np.abs(b.fit(noisy, weights=w).poses[0] - pose).max() <= 1e-10 * diag(pose)


# ---------------------------------------------------------------------------------------------- the arm

@pytest.fixture(scope="module")
def arm():
    return gcdeform.load(gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"),
                                            _tmp() + "/arm.npz").output)


def _tmp():
    import tempfile

    return tempfile.mkdtemp()


def test_the_arm_under_a_skinning_bend(arm):
    y = two_bone_bend(arm.points)
    r = arm.fit(y)
    f = r.frames[0]
    assert f.regularize == fitting.DEFAULT_REGULARIZE  # no pose reaches it: auto regularises
    assert f.rms <= 2.5e-3 and f.max <= 1.5e-2 and f.min_area >= 0.05
    # the reported residual is that of the pose applied (an independent product)
    err = np.linalg.norm(arm.deform(r.poses[0]) - y, axis=1) / diag(arm.points)
    assert f.rms == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-9)


def test_markers(arm):
    pose = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    y = arm.deform(pose)
    size = diag(arm.points)
    rng = np.random.default_rng(3)
    five = rng.choice(len(y), 5, replace=False)
    similarity = 0.5 * arm.points[five] @ np.diag([1.0, -1.0, -1.0]) + 3.0
    r = arm.fit(markers=(five, similarity))
    assert np.abs(arm.deform(r.poses[0])[five] - similarity).max() <= 1e-9 * size  # a similarity: exact
    thirty = spread(arm.points, 30)  # markers spread over the mesh, as the docs advise
    r = arm.fit(markers=(thirty, y[thirty]))
    rms = np.sqrt(np.mean(np.sum((arm.deform(r.poses[0]) - y) ** 2, axis=1))) / size
    assert rms <= 2e-3
    by_position = arm.fit(markers=(arm.points[thirty], y[thirty])).poses[0]
    assert np.abs(by_position - r.poses[0]).max() <= 1e-6 * size  # the same markers named by rest position


def test_a_sequence_round_trips_through_apply(arm, tmp_path):
    rest = arm.cage_vertices
    pose = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    poses = np.stack([rest + t * (pose - rest) for t in np.linspace(0.0, 1.0, 5)])
    targets = arm.deform(poses)
    np.save(tmp_path / "frames.npy", targets)
    bind = arm.save(tmp_path / "arm.npz")
    r = gcdeform.fit_files(bind, [tmp_path / "frames.npy"], tmp_path / "cage_anim.npy")
    assert [f.iterations <= 8 for f in r.frames] == [True] * 5
    a = gcdeform.apply_files(bind, [tmp_path / "cage_anim.npy"], tmp_path / "out_{index}.npy")
    for k, name in enumerate(a.outputs):
        assert np.abs(np.load(name) - targets[k]).max() <= 1e-10 * diag(arm.points)


# ---------------------------------------------------------------------------------------------- the command

def gc(*args):
    return subprocess.run([sys.executable, "-m", "gcdeform", *map(str, args)], capture_output=True, text=True)


@pytest.fixture(scope="module")
def arm_files(arm, tmp_path_factory):
    d = tmp_path_factory.mktemp("fitcli")
    bind = arm.save(d / "arm.npz")
    posed = gcdeform.apply_files(bind, [example("arm_cage_pose1.obj")], d / "posed.obj").outputs[0]
    return d, bind, posed


def test_the_command_writes_a_pose_that_apply_and_report_take(arm_files):
    d, bind, posed = arm_files
    p = gc("fit", bind, posed, "-o", d / "pose.ply", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["schema"] == "gcdeform.fit/1" and doc["frames"][0]["rms"] <= 1e-10
    pose = gcdeform.io.read_cage(str(d / "pose.ply"))[0]
    truth = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    assert np.abs(pose - truth).max() <= 1e-10 * diag(truth)
    assert gc("report", bind, d / "pose.ply", "--json").returncode == 0


@pytest.mark.parametrize("case", ["count", "nan", "marker", "regularize", "fixed", "both"])
def test_bad_input_is_one_line_and_no_output(arm_files, case):
    d, bind, posed = arm_files
    out = d / f"bad_{case}.obj"
    args = [bind, posed]
    if case == "count":
        np.save(d / "short.npy", np.zeros((10, 3)))
        args = [bind, d / "short.npy"]
    elif case == "nan":
        y = np.load(d / "short.npy") if False else gcdeform.io.read_mesh(posed).vertices.copy()
        y[5, 1] = np.nan
        np.save(d / "nan.npy", y)
        args = [bind, d / "nan.npy"]
    elif case == "marker":
        (d / "m.csv").write_text("index,x,y,z\n99999,0,0,0\n")
        args = [bind, "--markers", d / "m.csv"]
    elif case == "regularize":
        args += ["--regularize", "-1"]
    elif case == "fixed":
        args += ["--fixed", "3,900"]
    elif case == "both":
        (d / "m.csv").write_text("0,1,2,3\n")
        args += ["--markers", d / "m.csv"]
    p = gc("fit", *args, "-o", out)
    assert p.returncode in (1, 2), p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcdeform: error:"), p.stderr
    assert not out.exists()


def test_a_bind_beyond_the_budget_is_fitted_chunk_by_chunk(arm, tmp_path, monkeypatch):
    import gcdeform.pipeline.fit as pf

    rest = arm.cage_vertices
    pose = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    targets = arm.deform(np.stack([rest + 0.5 * (pose - rest), pose]))
    targets[0] += 0.01 * np.sin(arm.points)  # one no pose reaches: regularised, not exact
    np.save(tmp_path / "t.npy", targets)
    bind = arm.save(tmp_path / "arm.npz")
    whole = gcdeform.fit_files(bind, [tmp_path / "t.npy"], tmp_path / "a.npy")
    monkeypatch.setattr(pf, "in_memory", lambda b, budget: False)
    chunks = []
    from gcdeform.pipeline import apply as apply_module

    stored = apply_module.stored_chunks
    monkeypatch.setattr(apply_module, "stored_chunks", lambda b, rows: (chunks.append(rows), stored(b, rows))[1])
    streamed = gcdeform.fit_files(bind, [tmp_path / "t.npy"], tmp_path / "b.npy", memory="16MB")
    assert chunks and chunks[0] < len(arm.points)  # read in more than one chunk
    size = diag(arm.points)
    # two factorisations of the same data (Householder on the whole, TSQR): the poses agree to the solver's
    # tolerance, the exact one to rounding
    assert np.abs(streamed.poses[1] - pose).max() <= 1e-10 * size
    assert np.abs(streamed.poses[0] - whole.poses[0]).max() <= 1e-6 * size
    for a, b in zip(whole.frames, streamed.frames, strict=True):
        assert a.regularize == b.regularize
        assert b.rms == pytest.approx(a.rms, rel=1e-6, abs=1e-14)
        assert b.unreachable == pytest.approx(a.unreachable, rel=1e-6, abs=1e-14)


def test_a_surface_of_another_topology(arm):
    """The arm posed by gcdeform, decimated to half its vertices (none corresponds), fitted from 30 markers:
    the floor of the issue, measured; from the rest pose alone this pose is out of ICP's reach (docs/guides/fit)."""
    import pymeshlab

    pose = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    y = arm.deform(pose)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(y, arm.mesh_faces))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=len(arm.mesh_faces) // 2, preservenormal=True)
    tv, tf = ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix()
    assert len(tv) <= 0.55 * len(y)
    markers = spread(arm.points, 30)
    r = arm.fit(surface=(tv, tf), markers=(markers, y[markers]))
    size = diag(arm.points)
    err = np.linalg.norm(arm.deform(r.poses[0]) - y, axis=1) / size
    assert np.sqrt(np.mean(err**2)) <= 3e-3  # vertex by vertex, against the true posed mesh
    assert r.frames[0].rms <= 1e-3  # to the target surface
    from gcdeform.fitting import Surface

    d = Surface(tv, tf).closest(arm.deform(r.poses[0]))[2] / size  # the distances, independently of the fit
    assert r.frames[0].rms == pytest.approx(float(np.sqrt(np.mean(d**2))), rel=1e-9)


@pytest.mark.parametrize("form", ["csv", "json", "rest-csv"])
def test_markers_files(arm_files, form, arm):
    d, bind, posed = arm_files
    y = gcdeform.io.read_mesh(posed).vertices
    idx = spread(arm.points, 30)
    if form == "csv":
        text = "index,x,y,z\n" + "".join(f"{i}," + ",".join(f"{v:.17g}" for v in y[i]) + "\n" for i in idx)
        name = d / "m.csv"
    elif form == "rest-csv":
        text = "".join(",".join(f"{v:.17g}" for v in (*arm.points[i], *y[i])) + "\n" for i in idx)
        name = d / "mr.csv"
    else:
        text = json.dumps([{"vertex": int(i), "target": y[i].tolist()} for i in idx])
        name = d / "m.json"
    name.write_text(text)
    p = gc("fit", bind, "--markers", name, "-o", d / f"m_{form}.obj", "--json")
    assert p.returncode == 0, p.stderr
    pose = gcdeform.io.read_cage(str(d / f"m_{form}.obj"))[0]
    expected = arm.fit(markers=(idx, y[idx])).poses[0]
    assert np.abs(pose - expected).max() <= 1e-6 * diag(arm.points)  # the same fit (OBJ keeps 17 digits)


def test_temporal_smoothing_pulls_frames_together(arm):
    y = two_bone_bend(arm.points, 40.0)
    stack = np.stack([y, y + 0.02 * diag(arm.points) * np.sin(3 * arm.points)])
    free = arm.fit(stack).poses
    smooth = arm.fit(stack, temporal=10.0).poses
    assert np.abs(smooth[1] - smooth[0]).max() < np.abs(free[1] - free[0]).max()
    assert np.array_equal(smooth[0], free[0])  # the first frame has no previous one


def test_data_that_cannot_see_the_cage_warn(arm):
    """Weights on one end of the arm only: the far cage vertices are unobserved, and the fit says so."""
    from gcdeform.pipeline import Events

    said = []

    class Heard(Events):
        def warning(self, message):
            said.append(message)

    axis = arm.points[:, np.argmax(np.ptp(arm.points, axis=0))]
    w = (axis < np.quantile(axis, 0.15)).astype(float)
    frames = []
    from gcdeform.pipeline._run import Run
    from gcdeform.pipeline.fit import fit_poses

    run = Run(Heard())
    poses, frames = fit_poses(run, arm._b, arm.points[None], ["end only"], weights=w)
    f = frames[0]
    assert f.unobserved and (f.condition > fitting.CONDITION_WARN or not np.isfinite(f.condition))
    assert len(said) == 1 and "determines the pose poorly" in said[0] and "unobserved" in said[0]


def test_a_2d_bind_through_the_command(tmp_path):
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    b = gcdeform.bind(np.unique(INSIDE[:, :2], axis=0), square)
    bind = b.save(tmp_path / "sq.npz")
    pose = smooth_pose(square)
    np.save(tmp_path / "target.npy", b.deform(pose))
    p = gc("fit", bind, tmp_path / "target.npy", "-o", tmp_path / "pose.obj")
    assert p.returncode == 1 and "2D pose is written as .npy" in p.stderr
    p = gc("fit", bind, tmp_path / "target.npy", "-o", tmp_path / "pose.npy")
    assert p.returncode == 0, p.stderr
    assert np.abs(np.load(tmp_path / "pose.npy") - pose).max() <= 1e-10


def test_the_command_fits_a_surface_from_markers_and_a_start(arm_files, arm):
    d, bind, posed = arm_files
    y = gcdeform.io.read_mesh(posed).vertices
    idx = spread(arm.points, 30)
    (d / "s.csv").write_text("".join(f"{i}," + ",".join(f"{v:.17g}" for v in y[i]) + "\n" for i in idx))
    gcdeform.io.write_mesh(str(d / "scan.ply"), y[::-1].copy(), faces=(len(y) - 1 - arm.mesh_faces))  # renumbered
    p = gc("fit", bind, "--surface", d / "scan.ply", "--markers", d / "s.csv", "-o", d / "s_pose.obj", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["frames"][0]["rms"] <= 1e-3  # the distance to the surface
    assert doc["frames"][0]["converged"] and not doc["warnings"]
    truth = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    pose = gcdeform.io.read_cage(str(d / "s_pose.obj"))[0]
    err = np.linalg.norm(arm.deform(pose) - arm.deform(truth), axis=1) / diag(arm.points)
    assert np.sqrt(np.mean(err**2)) <= 3e-3
    # started from the truth itself, unregularised, the fit stays there (distance 0: a minimum); with the prior
    # it would slide along the surface, which no distance sees, towards the prior's own minimum
    p = gc("fit", bind, "--surface", d / "scan.ply", "--start", example("arm_cage_pose1.obj"), "--regularize", "0",
           "-o", d / "s2.obj")
    assert p.returncode == 0, p.stderr
    again = gcdeform.io.read_cage(str(d / "s2.obj"))[0]
    assert np.abs(arm.deform(again) - arm.deform(truth)).max() <= 1e-9 * diag(arm.points)


def test_a_quoted_pattern_is_a_sorted_sequence(arm, tmp_path):
    rest = arm.cage_vertices
    pose = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    for k, t in enumerate((0.0, 0.5, 1.0)):
        np.save(tmp_path / f"f{k}.npy", arm.deform(rest + t * (pose - rest)))
    bind = arm.save(tmp_path / "arm.npz")
    r = gcdeform.fit_files(bind, [str(tmp_path / "f*.npy")], tmp_path / "p{index}.npy")
    assert [f.target for f in r.frames] == [str(tmp_path / f"f{k}.npy") for k in range(3)]
    assert np.abs(r.poses[2] - pose).max() <= 1e-10 * diag(arm.points)
    with pytest.raises(gcdeform.MeshIOError, match="matches no file"):
        gcdeform.fit_files(bind, [str(tmp_path / "g*.npy")], tmp_path / "q.npy")


def test_rounded_targets_are_reproduced_unregularised(arm):
    """A target a pose makes, stored in float32 (glTF, apply --float32) or to six decimals (OBJ as DCCs write
    it): auto keeps lambda = 0, and the pose is as exact as the rounding allows."""
    pose = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    y = arm.deform(pose)
    size = diag(arm.points)
    for rounded, unit in ((y.astype(np.float32).astype(np.float64), 6e-8), (np.round(y, 6), 5e-7 / size)):
        r = arm.fit(rounded)
        f = r.frames[0]
        assert f.regularize == 0.0 and f.converged
        # the rounding (unit of the last place, relative, or 5e-7 absolute) amplified by the condition (~75)
        assert np.abs(r.poses[0] - pose).max() <= 1e3 * unit * size


def test_more_bad_input(arm_files, arm, tmp_path):
    d, bind, posed = arm_files
    y = gcdeform.io.read_mesh(posed).vertices
    cases = {
        "stl": ([d / "posed.stl"], {}, "STL keeps no vertex order"),
        "empty stack": ([d / "k0.npy"], {}, "K >= 1"),
        "collapse": ([d / "collapse.npy"], {}, "collapses"),
        "far": ([d / "far.npy"], {}, "too far"),
        "all fixed": ([posed], {"fixed": f"0-{len(arm.cage_vertices) - 1}"}, "nothing is left"),
        "reversed range": ([posed], {"fixed": "9-3"}, "not a range"),
        "markers with weights": ([], {"markers": d / "mm.csv", "weights": d / "w.npy"}, "markers have none"),
    }
    gcdeform.io.write_mesh(str(d / "posed.stl"), y, faces=arm.mesh_faces)
    np.save(d / "k0.npy", np.zeros((0, len(y), 3)))
    np.save(d / "collapse.npy", np.zeros_like(y) + 3.0)
    np.save(d / "far.npy", y * 1e300)
    np.save(d / "w.npy", np.ones(len(y)))
    (d / "mm.csv").write_text("0,1,2,3\n5,1,2,4\n9,2,2,3\n")
    for name, (targets, options, message) in cases.items():
        out = tmp_path / f"{name}.obj"
        with pytest.raises(gcdeform.GcdeformError, match=message):
            gcdeform.fit_files(bind, targets, out, **options)
        assert not out.exists(), name
    with pytest.raises(gcdeform.OptionError, match="regularize"):
        arm.fit(y, regularize="abc")
    with pytest.raises(gcdeform.OptionError, match="temporal"):
        arm.fit(y, temporal=float("nan"))
    with pytest.raises(gcdeform.OptionError, match="integers"):
        arm.fit(markers=(np.array([1.7, 2.0]), y[:2]))
    with pytest.raises(gcdeform.OptionError, match="triangles"):
        arm.fit(surface=(y, np.zeros((0, 3), int)))


def test_held_vertices_with_smoothing_and_json_without_nan(arm_files, arm):
    d, bind, posed = arm_files
    y = two_bone_bend(arm.points, 30.0)
    np.save(d / "seq.npy", np.stack([y, y, y]))
    p = gc("fit", bind, d / "seq.npy", "--temporal", "0.01", "--fixed", "0", "-o", d / "seq_{index}.obj", "--json")
    assert p.returncode == 0, p.stderr
    assert "NaN" not in p.stdout and "Infinity" not in p.stdout
    doc = json.loads(p.stdout)
    assert len(doc["frames"]) == 3 and all(f["regularize"] == fitting.DEFAULT_REGULARIZE for f in doc["frames"])
