"""The in-memory API: gcdeform.bind / gcdeform.load -> Binding, against the array functions and the
files-in, files-out pipeline that compute the same things independently."""

import numpy as np
import pytest

import gcdeform
from gcdeform.arrays import bounding_diagonal, face_normals
from gcdeform.errors import CageError, OptionError, PointsOutsideCageError, PoseError
from gcdeform.io import write_mesh

from bounds import product_bound
from cages import central_difference, inside_ball_points, random_rotation, star_cage, star_polygon, star_quad_cage

# Green coordinates reproduce similarities exactly; what is left is the closed forms' rounding, which
# the suite holds to 1e-12 of the cage's diagonal (test_green3d, test_bilinear)
REPRODUCTION = 1e-12


def similarity(rng, dim=3):
    r, t = (random_rotation(rng) if dim == 3 else np.array([[0.6, -0.8], [0.8, 0.6]])), rng.normal(size=dim)
    return lambda p: 1.7 * np.asarray(p) @ r.T + t


def test_deform_is_the_green_sum():
    rng = np.random.default_rng(1)
    v, f = star_cage(1)
    x = inside_ball_points(rng, 200, 0.5)
    b = gcdeform.bind(x, v, f)
    pose = v + 0.1 * rng.normal(size=v.shape)
    sn = gcdeform.scale_factors(v, f, pose)[:, None] * face_normals(pose, f)
    coords, basis = np.hstack([b.phi, b.psi]), np.vstack([pose, sn])
    # the same s_j n'_j (the same functions); the two products' rounding, each within product_bound
    err = np.abs(b.deform(pose) - coords @ basis)
    assert np.all(err <= 2 * product_bound(coords, basis))
    assert b.kind == "green" and b.scheme == "none" and b.points.shape == (200, 3) and b.mesh_faces is None


@pytest.mark.parametrize("cage", ["triangles", "bilinear quads", "split4 quads", "2D"])
def test_similarities_are_reproduced(cage):
    rng = np.random.default_rng(2)
    if cage == "2D":
        v = star_polygon(3)
        x = rng.uniform(-0.25, 0.25, (50, 2))
        b = gcdeform.bind(x, v)
        move = similarity(rng, dim=2)
    else:
        v, f = star_quad_cage(2) if "quads" in cage else star_cage(2)
        x = inside_ball_points(rng, 50, 0.4)
        b = gcdeform.bind(x, v, f, quads="split4" if cage == "split4 quads" else None)
        move = similarity(rng)
        assert b.scheme == {"triangles": "none", "bilinear quads": "bilinear", "split4 quads": "split4"}[cage]
    poses = np.stack([move(v), v])
    got = b.deform(poses)
    assert got.shape == (2, 50, v.shape[1])
    assert np.abs(got[0] - move(x)).max() <= REPRODUCTION * 1.7 * bounding_diagonal(v)
    assert np.abs(got[1] - x).max() <= REPRODUCTION * bounding_diagonal(v)
    assert np.array_equal(b.deform(poses[0]), got[0])  # one pose is the stack's first


def test_jacobians_are_the_derivative_of_deform():
    rng = np.random.default_rng(3)
    v, f = star_cage(3)
    x = inside_ball_points(rng, 20, 0.3)
    pose = v + 0.15 * rng.normal(size=v.shape)
    b = gcdeform.bind(x, v, f)
    diag = bounding_diagonal(v)
    h = 1e-4 * diag
    fd = central_difference(lambda p: gcdeform.bind(p, v, f).deform(pose), x, h)
    # central differences: truncation h^2/6 |F'''| and rounding u |F| / h. The points lie >= 0.35 of the
    # radius from the cage, where |F'''| <= ~1e3 diag^-2 (harmonic terms, ~1/r^3 of distances >= 0.35):
    # h^2/6 * 1e3 / diag^2 ~ 2e-6; rounding ~ 1e-16 * 2 / 1e-4 ~ 2e-12
    assert np.abs(b.jacobians(pose) - fd).max() <= 1e-5
    assert b.jacobians(np.stack([pose, 2 * pose])).shape == (2, 20, 3, 3)


@pytest.mark.parametrize("ext", [".npz", ".zarr"])
def test_save_and_load_give_the_same_binding(tmp_path, ext):
    rng = np.random.default_rng(4)
    v, q = star_quad_cage(4)
    x = inside_ball_points(rng, 30, 0.4)
    b = gcdeform.bind(x, v, q)
    again = gcdeform.load(b.save(tmp_path / f"b{ext}"))
    assert again.kind == b.kind and again.scheme == b.scheme == "bilinear"
    for name in ("phi", "psi", "points", "cage_vertices", "cage_faces", "exterior", "on_surface", "exit_face"):
        assert np.array_equal(getattr(again, name), getattr(b, name)), name
    pose = v * 1.1
    assert np.array_equal(again.deform(pose), b.deform(pose))  # the same arrays through the same code
    with pytest.raises(gcdeform.MeshIOError, match="exists"):
        b.save(tmp_path / f"b{ext}", force=False)


def test_a_saved_binding_applies_like_the_files(tmp_path):
    rng = np.random.default_rng(5)
    v, f = star_cage(5)
    x = inside_ball_points(rng, 40, 0.4)
    hull_faces = np.array([[0, 1, 2], [0, 2, 3]])  # a mesh's faces travel with the bind
    b = gcdeform.bind(x, v, f, mesh_faces=hull_faces)
    b.save(tmp_path / "b.npz")
    poses = v + 0.1 * rng.normal(size=(2,) + v.shape)
    np.save(tmp_path / "poses.npy", poses)
    r = gcdeform.apply_files(tmp_path / "b.npz", [tmp_path / "poses.npy"], tmp_path / "out{index}.npy")
    coords = np.hstack([b.phi, b.psi])
    for k, name in enumerate(r.outputs):
        sn = gcdeform.scale_factors(v, f, poses[k])[:, None] * face_normals(poses[k], f)
        bound = 2 * product_bound(coords, np.vstack([poses[k], sn]))  # two products of the same sum
        assert np.all(np.abs(np.load(name) - b.deform(poses[k])) <= bound)
    assert np.array_equal(gcdeform.load(tmp_path / "b.npz").mesh_faces, hull_faces)


def test_load_reads_what_bind_file_wrote_and_reports_alike(tmp_path):
    from gcdeform.data import example

    out = tmp_path / "arm.npz"
    gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"), out)
    b = gcdeform.load(out)
    pose = gcdeform.io.read_cage(example("arm_cage_pose1.obj"))[0]
    files = gcdeform.report_files(out, [example("arm_cage_pose1.obj")], max_distortion=1.2)
    mem = b.report(pose, labels=[example("arm_cage_pose1.obj")], max_distortion=1.2)
    assert mem.ok is files.ok is False and [str(g) for g in mem.gate_failures] == [str(g) for g in files.gate_failures]
    a, c = files.doc["cages"][0]["metrics"], mem.doc["cages"][0]["metrics"]
    for metric in a:  # the same Jacobians chunked otherwise: each statistic to rounding of its own size
        for stat, value in a[metric].items():
            assert c[metric][stat] == pytest.approx(value, rel=1e-12, abs=1e-300), (metric, stat)


def test_exit_faces_and_points_outside():
    v, f = gcdeform.unit_cube()
    x = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5]])
    with pytest.raises(PointsOutsideCageError) as e:
        gcdeform.bind(x, v, f)
    assert e.value.indices.tolist() == [1]
    b = gcdeform.bind(x, v, f, exit_faces="auto")
    assert b.exterior.tolist() == [False, True] and b.exit_face[0] == -1 and b.exit_face[1] >= 0
    assert b.scheme == "none"
    # the continuation is the exit face's affine map: a translation moves the outside point with it
    assert np.abs(b.deform(v + [1.0, 2.0, 3.0]) - (x + [1.0, 2.0, 3.0])).max() <= REPRODUCTION * 4


def test_bad_cages_and_inputs_are_refused_in_one_line():
    v, f = gcdeform.unit_cube()
    x = [[0.5, 0.5, 0.5]]
    with pytest.raises(CageError) as e:
        gcdeform.bind(x, v, f[:, ::-1])
    assert e.value.reason == "inverted" and "\n" not in str(e.value)
    flipped = gcdeform.bind(x, v, f[:, ::-1], fix_orientation=True)
    assert np.allclose(flipped.deform(2 * v), 2 * np.asarray(x))
    with pytest.raises(CageError):
        gcdeform.bind(x, v, f[:-1])  # a hole
    with pytest.raises(OptionError, match="points must be"):
        gcdeform.bind([[0.5, 0.5]], v, f)
    with pytest.raises(OptionError, match="faces must be"):
        gcdeform.bind(x, v, f, mesh_faces=[[0, 1, 5]])
    with pytest.raises(OptionError, match="mean value"):
        gcdeform.bind([[0.3, 0.3]], [[0, 0], [1, 0], [1, 1], [0, 1]], kind="mvc")
    with pytest.raises(OptionError, match="unknown coordinate kind"):
        gcdeform.bind(x, v, f, kind="harmonic")
    b = gcdeform.bind(x, v, f)
    with pytest.raises(PoseError, match="poses must be"):
        b.deform(v[:-1])
    with pytest.raises(PoseError, match="NaN"):
        b.jacobians(np.full_like(v, np.nan))


def test_mean_value_bindings_deform_and_report():
    rng = np.random.default_rng(6)
    v, f = star_cage(6)
    x = inside_ball_points(rng, 30, 0.4)
    b = gcdeform.bind(x, v, f, kind="mvc")
    assert b.kind == "mvc" and b.psi.shape == (30, 0)
    move = similarity(rng)
    # mean value coordinates reproduce affine maps: a similarity is one
    assert np.abs(b.deform(move(v)) - move(x)).max() <= REPRODUCTION * 1.7 * bounding_diagonal(v)
    k = b.report(move(v)).doc["cages"][0]["metrics"]["conformal"]["max"]
    assert abs(k - 1.0) <= 1e-9  # K of a similarity is 1; its Jacobian to the rounding above, over h ~ 1


def test_deform_refuses_its_arguments_in_the_old_order():
    v, f = gcdeform.unit_cube()
    phi, psi = gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f)
    with pytest.raises(gcdeform.GcdeformError, match="rest_vertices, faces, deformed_vertices"):
        gcdeform.deform(phi, psi, v, 2 * v, f)
    with pytest.raises(gcdeform.GcdeformError, match="rest_vertices, faces, deformed_vertices"):
        gcdeform.scale_factors(v, 2 * v, f)
    with pytest.raises(PoseError, match="do not match the rest cage"):  # a pose of another cage, said so
        gcdeform.deform(phi, psi, v, f, v[:-1])


def test_the_public_names_are_what_users_hold():
    for name in ("Binding", "bind", "load", "Events", "BindResult", "ApplyResult", "ReportResult",
                 "CheckResult", "GateFailure"):
        assert name in gcdeform.__all__
    for internal in ("CageGeometry", "CageGeometry2D", "MVCGeometry", "green_coordinates_3d"):
        assert internal not in gcdeform.__all__


def test_bind_keeps_a_meshes_faces_for_its_outputs(tmp_path):
    v, f = gcdeform.unit_cube()
    mv = np.array([[0.2, 0.2, 0.5], [0.8, 0.2, 0.5], [0.5, 0.8, 0.5]])
    b = gcdeform.bind(mv, v, f, mesh_faces=[[0, 1, 2]])
    b.save(tmp_path / "t.npz")
    write_mesh(tmp_path / "pose.obj", 2 * v, f)
    r = gcdeform.apply_files(tmp_path / "t.npz", [tmp_path / "pose.obj"], tmp_path / "t.obj")
    m = gcdeform.io.read_mesh(r.outputs[0])
    assert np.array_equal(m.faces, [[0, 1, 2]]) and np.allclose(m.vertices, 2 * mv)


def test_poses_are_checked_as_apply_checks_pose_files():
    v, f = gcdeform.unit_cube()
    b = gcdeform.bind([[0.5, 0.5, 0.5]], v, f)
    flat = v.copy()
    flat[:, 2] = 0.0  # the cube squashed: its side faces collapse to segments
    for call in (b.deform, b.jacobians, b.report):
        with pytest.raises(PoseError, match="collapsed face"):
            call(flat)
    vq, q = gcdeform.unit_cube(quads=True)
    with pytest.raises(CageError, match="integer"):
        gcdeform.bind([[0.5, 0.5, 0.5]], vq, q + 0.7)  # fractional quads are refused, not truncated
    with pytest.raises(CageError, match="negative"):
        gcdeform.bind([[0.5, 0.5, 0.5]], vq, list(q - 8))
    with pytest.raises(OptionError, match="Green Coordinates only"):
        gcdeform.bind([[0.5, 0.5, 0.5]], v, f, kind="mvc", exit_faces=[999])
    with pytest.raises(OptionError, match="float64 or float32"):
        b.deform(v, dtype=np.int32)
    with pytest.raises(OptionError, match="one per pose"):
        b.report(v, labels="ab")


@pytest.mark.parametrize("case", ["float32", "split4", "2D", "exterior"])
def test_saved_bindings_keep_what_they_hold(tmp_path, case):
    v, f = gcdeform.unit_cube()
    x = np.array([[0.3, 0.4, 0.5], [0.6, 0.5, 0.4]])
    if case == "float32":
        b = gcdeform.bind(x, v, f, dtype=np.float32)
    elif case == "split4":
        vq, q = gcdeform.unit_cube(quads=True)
        b = gcdeform.bind(x, vq, q, quads="split4")
    elif case == "2D":
        b = gcdeform.bind(x[:, :2], [[0, 0], [1, 0], [1, 1], [0, 1]])
    else:
        b = gcdeform.bind(np.vstack([x, [[1.5, 0.5, 0.5]]]), v, f, exit_faces="auto")
    again = gcdeform.load(b.save(tmp_path / "b.npz"))
    assert again.phi.dtype == b.phi.dtype and again.scheme == b.scheme
    assert np.array_equal(again.phi, b.phi) and np.array_equal(again.exterior, b.exterior)
    pose = 2.0 * b.cage_vertices
    assert np.array_equal(again.deform(pose), b.deform(pose))


def test_jacobians_of_a_split4_cage_follow_its_centres():
    vq, q = gcdeform.unit_cube(quads=True)
    s = gcdeform.split_cage(q, len(vq), "split4")
    x = np.array([[0.3, 0.4, 0.5]])
    # a uniform scale of the corners scales the centres too: DF = 2 I, to the rounding of the gradients' sums
    assert np.abs(gcdeform.jacobians(x, vq, s.faces, 2 * vq, split=s) - 2 * np.eye(3)).max() <= 1e-12
    phi, psi, _ = gcdeform.bind_points(x, vq, s.faces, split=s)
    with pytest.raises(gcdeform.GcdeformError, match="split="):
        gcdeform.deform(phi, psi, vq, s.faces, 2 * vq)
