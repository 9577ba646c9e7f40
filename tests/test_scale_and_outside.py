"""Nothing depends on units (the kernels work in the cage's unit frame), and points outside the cage are reported.

Green Coordinates are similarity invariant: at scale s, phi is the same, 3D psi is s times larger, grad phi
1/s times, grad psi the same, and the deformation by a scaled pose is the scaled deformation. Every test here
runs with RuntimeWarnings as errors: an overflow or underflow warning at 1e150 is a failure too.
"""

import pathlib

import numpy as np
import pytest

import gcdeform
from gcdeform.analysis.check import check_cage, check_polygon_cage
from gcdeform.arrays import as_cage, bounding_diagonal, normalize, unit_frame
from gcdeform.deformation import edge_normals_2d
from gcdeform.errors import OptionError, PointsOnCageError, PointsOutsideCageError
from gcdeform.green2d import as_polygon_cage, polygon_edges
from gcdeform.io import read_cage, read_mesh

from cages import (
    inside_ball_points,
    inside_polygon,
    random_rotation,
    random_rotation_2d,
    star_cage,
    star_polygon,
    torus_cage,
)

pytestmark = [pytest.mark.filterwarnings("error::RuntimeWarning"), pytest.mark.usefixtures("path")]  # both paths

ARM = pathlib.Path(__file__).resolve().parent.parent / "fixtures" / "arm"
SCALES = [1e-150, 1e-100, 1e100, 1e150]
EXTREME = [1e-300, 1e-150, 1e150, 1e300]


@pytest.fixture(scope="module")
def arm():
    """Mesh vertices, rest cage, faces, a posed cage, and the bind at scale 1."""
    x = read_mesh(ARM / "arm.obj").vertices
    v, f, _ = read_cage(ARM / "arm_cage.obj")
    pose, _, _ = read_cage(ARM / "arm_cage_pose1.obj")
    phi, psi, info = gcdeform.bind_points(x, v, f)
    assert not info["exterior"].any() and not info["on_surface"].any()
    return x, v, f, pose, phi, psi


# ------------------------------------------------------------------------------------------------ scale


@pytest.mark.parametrize("s", SCALES)
def test_arm_bind_and_deform_reproduce_at_any_scale(arm, s):
    x, v, f, _, phi1, psi1 = arm
    diag = s * bounding_diagonal(v)
    phi, psi, info = gcdeform.bind_points(x * s, v * s, f)
    assert not info["exterior"].any() and not info["on_surface"].any()
    y = gcdeform.deform(phi, psi, v * s, f, v * s)
    assert np.abs(y - x * s).max() / diag <= 1e-12  # measured: ~3e-15
    # phi is invariant, psi scales with the cage (up to the rounding of x * s, v * s)
    assert np.abs(phi - phi1).max() <= 1e-12
    assert np.abs(psi / s - psi1).max() <= 1e-12 * np.abs(psi1).max()


@pytest.mark.parametrize("s", SCALES)
def test_arm_pose_deformation_scales(arm, s):
    x, v, f, pose, phi1, psi1 = arm
    y1 = gcdeform.deform(phi1, psi1, v, f, pose)
    phi, psi, _ = gcdeform.bind_points(x * s, v * s, f)
    y = gcdeform.deform(phi, psi, v * s, f, pose * s)
    assert np.abs(y - s * y1).max() / (s * bounding_diagonal(v)) <= 1e-12  # measured: ~3e-15


@pytest.mark.parametrize("s", SCALES)
def test_jacobians_of_a_similarity_at_any_scale(arm, s):
    x, v, f, _, _, _ = arm
    rot, c = random_rotation(np.random.default_rng(0)), 0.7
    pose = c * (v * s) @ rot.T + s * np.array([3.0, -1.0, 2.0])
    jac = gcdeform.jacobians(x[::5] * s, v * s, f, pose)
    assert np.abs(jac - c * rot).max() <= 1e-10  # measured: ~1.5e-14
    # the matrix-product path (more poses than the kernel sums itself) too
    many = gcdeform.jacobians(x[::50] * s, v * s, f, np.stack([pose] * 8))
    assert np.abs(many - c * rot).max() <= 1e-10


@pytest.mark.parametrize("s", SCALES)
def test_3d_gradients_and_mean_value_coordinates_at_any_scale(s, path):
    v, f = star_cage(4, subdivisions=1)
    rng = np.random.default_rng(4)
    x = np.vstack([inside_ball_points(rng, 60, 0.4), [[3.0, 0.2, -0.1]]])  # MVC are defined outside too
    dphi1, dpsi1 = gcdeform.green_gradients_3d(x[:-1], v, f)
    dphi, dpsi = gcdeform.green_gradients_3d(x[:-1] * s, v * s, f)
    assert np.abs(dphi * s - dphi1).max() <= 1e-12 * np.abs(dphi1).max()  # grad phi scales as 1 / length
    assert np.abs(dpsi - dpsi1).max() <= 1e-12 * np.abs(dpsi1).max()  # grad psi is dimensionless
    m1 = gcdeform.mean_value_coordinates(x, v, f)
    m = gcdeform.mean_value_coordinates(x * s, v * s, f)
    assert np.abs(m - m1).max() <= 1e-12 * np.abs(m1).max()
    g1 = gcdeform.mvc_gradients(x[:-1], v, f)
    g = gcdeform.mvc_gradients(x[:-1] * s, v * s, f)
    # the plain gradients are central differences: ~(r^2 + u / r) of their size (test_plain), r = FD_RATIO
    from gcdeform.plain.mvc import FD_RATIO

    fd = 64 * (FD_RATIO**2 + np.finfo(float).eps / FD_RATIO) if path == "plain" else 1e-10
    assert np.abs(g * s - g1).max() <= max(1e-10, fd) * np.abs(g1).max()
    a = np.array([[1.0, 0.5, 0.0], [0.0, 2.0, 0.0], [0.3, 0.0, 1.0]])  # MVC reproduce any affine map
    jac = gcdeform.mvc_jacobians(x[:-1] * s, v * s, f, (v * s) @ a.T + s)
    size = np.abs(g1).sum(axis=1).max() * np.abs(v @ a.T + 1).max()  # sum_i |v'_i| |grad phi_i|, unit scale
    assert np.abs(jac - a).max() <= (1e-10 if path == "compiled" else fd * size)


@pytest.mark.parametrize("s", SCALES)
def test_exterior_and_surface_points_at_any_scale(s):
    v, f = star_cage(5, subdivisions=1)
    rng = np.random.default_rng(5)
    d = rng.normal(size=(30, 3))
    out = 2.0 * d / np.linalg.norm(d, axis=1, keepdims=True)
    on = np.vstack([v[f[:4]].mean(1), 0.5 * (v[f[4:8, 0]] + v[f[4:8, 1]]), v[:4]])
    x = np.vstack([inside_ball_points(rng, 40, 0.4), out, on])
    phi1, psi1, info1 = gcdeform.bind_points(x, v, f, exit_faces="auto")
    phi, psi, info = gcdeform.bind_points(x * s, v * s, f, exit_faces="auto")
    assert np.array_equal(info["exterior"], info1["exterior"]) and info["exterior"].sum() == 30
    assert np.array_equal(info["on_surface"], info1["on_surface"]) and info["on_surface"].sum() == 12
    y = gcdeform.deform(phi, psi, v * s, f, v * s)
    assert np.abs(y - x * s).max() / (s * bounding_diagonal(v)) <= 1e-12
    # the same exit faces: many of these points are nearest to a cage vertex or edge, equally far from the
    # faces around it; such ties go to the lowest index, rounding (which depends on s) does not decide them
    assert np.array_equal(info["exit_face"], info1["exit_face"])
    assert np.abs(phi - phi1).max() <= 1e-12 * np.abs(phi1).max()
    assert np.abs(psi / s - psi1).max() <= 1e-12 * np.abs(psi1).max()
    # without exit faces the error names the points, with distances in the caller's units
    with pytest.raises(PointsOutsideCageError) as err1:
        gcdeform.bind_points(x, v, f)
    with pytest.raises(PointsOutsideCageError) as err:
        gcdeform.bind_points(x * s, v * s, f)
    assert err.value.count == 30 and np.array_equal(err.value.indices, err1.value.indices)
    assert np.allclose(err.value.distances / s, err1.value.distances, rtol=1e-12, atol=0)


def test_exit_face_ties_go_to_the_lowest_index_at_any_scale():
    # (2, 2, 2) is nearest to the cube's corner 6 = (1, 1, 1): equally far from faces 2, 3, 6, 7, 9 around it,
    # (2, 0.5, 2) from faces 2 and 3 (the top) and 6 and 7 (x = 1) along their shared edge
    # (rotated, so that the distances carry rounding errors)
    v, f = gcdeform.unit_cube()
    rot = random_rotation(np.random.default_rng(2))
    p = np.array([[2.0, 2.0, 2.0], [2.0, 0.5, 2.0]]) @ rot.T
    v = v @ rot.T
    got = set()
    for s in (1.0, 0.1, 3.3, 1e-120, 7e45, 1e150):
        for t in (0.0, 0.37, 1e3):
            _, _, info = gcdeform.bind_points((p + t) * s, (v + t) * s, f, exit_faces="auto")
            got.add(tuple(info["exit_face"]))
    assert got == {(2, 2)}


@pytest.mark.parametrize("s", [2.0 ** -500, 2.0 ** -400, 2.0 ** 400, 2.0 ** 500])
def test_power_of_two_scales_give_the_same_bits(arm, s):
    # x * s and the normalization are exact: the kernels see the same numbers, so phi is bit for bit the
    # same and psi exactly s times psi (3D) -- inside, outside through exit faces, on the cage
    x, v, f, _, _, _ = arm
    y = np.vstack([x, 1.3 * (x - x.mean(0)) + x.mean(0), v[f[:5]].mean(1)])
    phi1, psi1, info1 = gcdeform.bind_points(y, v, f, exit_faces="auto")
    phi, psi, info = gcdeform.bind_points(y * s, v * s, f, exit_faces="auto")
    assert info1["exterior"].sum() > 100 and info1["on_surface"].sum() == 5
    for key in info:
        assert np.array_equal(info[key], info1[key]), key
    assert np.array_equal(phi, phi1) and np.array_equal(psi, s * psi1)
    dphi1, dpsi1 = gcdeform.green_gradients_3d(x[:50], v, f)
    dphi, dpsi = gcdeform.green_gradients_3d(x[:50] * s, v * s, f)
    assert np.array_equal(dphi, dphi1 / s) and np.array_equal(dpsi, dpsi1)


def square_ring(s):
    """A star polygon with a square hole, scaled by s; points inside it."""
    loops = [star_polygon(3, 24), np.array([[-0.1, -0.1], [-0.1, 0.1], [0.1, 0.1], [0.1, -0.1]])]
    v, e = polygon_edges(loops)
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.45, 0.45, (400, 2))
    x = x[inside_polygon(x, v, e)][:150]
    return v * s, e, x * s


@pytest.mark.parametrize("s", SCALES)
def test_2d_at_any_scale(s):
    v1, e, x1 = square_ring(1.0)
    v, _, x = square_ring(s)
    phi1, psi1, dphi1, dpsi1 = gcdeform.green2d.green_coordinates_2d(x1, v1, e, gradients=True)
    phi, psi, dphi, dpsi = gcdeform.green2d.green_coordinates_2d(x, v, e, gradients=True)
    assert np.abs(phi - phi1).max() <= 1e-12
    # psi_j = -(1/2pi) int log|x - eta| ds is not homogeneous: psi(s) = s psi(1) - s log(s) |e_j| / 2pi
    length = np.linalg.norm(v1[e[:, 1]] - v1[e[:, 0]], axis=1)
    expect = s * psi1 - s * np.log(s) / (2 * np.pi) * length
    assert np.abs(psi - expect).max() <= 1e-12 * np.abs(expect).max()
    assert np.abs(dphi * s - dphi1).max() <= 1e-12 * np.abs(dphi1).max()
    assert np.abs(dpsi - dpsi1).max() <= 1e-12 * np.abs(dpsi1).max()
    # reproduction, through bind_points and deform; the log term cancels to ~|log s| eps
    p, q, _ = gcdeform.bind_points(x, v, e)
    assert np.abs(gcdeform.deform(p, q, v, e, v) - x).max() / bounding_diagonal(v) <= 1e-12  # measured: 4e-14
    rot, c = random_rotation_2d(np.random.default_rng(8)), 1.7
    jac = gcdeform.jacobians(x, v, e, c * v @ rot.T + s)
    assert np.abs(jac - c * rot).max() <= 1e-10


@pytest.mark.parametrize("s", EXTREME)
def test_cage_checks_and_geometry_at_extreme_scales(arm, s):
    _, v, f, _, _, _ = arm
    codes = [x.code for x in check_cage(v, f)]
    assert [x.code for x in check_cage(v * s, f)] == codes == ["closed"]
    assert "inverted" in [x.code for x in check_cage(v * s, f[:, ::-1])]
    cube, cf = gcdeform.unit_cube()
    cube[5] = 0.5 * (cube[4] + cube[6])  # face 2, [4, 5, 6], collapses to a segment; no other face does
    found = {x.code: x for x in check_cage(cube * s, cf)}
    assert found["degenerate"].count == 1 and "e.g. face 2" in found["degenerate"].message
    w, e = polygon_edges(star_polygon(9, 20))
    assert [x.code for x in check_polygon_cage(w * s, e)] == [x.code for x in check_polygon_cage(w, e)] == ["closed"]
    assert "inverted" in [x.code for x in check_polygon_cage(w * s, e[:, ::-1])]
    # validation accepts the cage, geometry keeps its precision
    assert np.array_equal(as_cage(v * s, f)[0], v * s)
    assert np.array_equal(as_polygon_cage(w * s, e)[0], w * s)
    assert bounding_diagonal(v * s) == pytest.approx(s * bounding_diagonal(v), rel=1e-15)
    assert np.abs(gcdeform.face_normals(v * s, f) - gcdeform.face_normals(v, f)).max() <= 1e-14
    assert np.abs(edge_normals_2d(w * s, e) - edge_normals_2d(w, e)).max() <= 1e-15
    rot, c = random_rotation(np.random.default_rng(1)), 0.3
    assert np.abs(gcdeform.scale_factors(v * s, f, c * (v * s) @ rot.T) - c).max() <= 1e-14
    assert np.abs(gcdeform.scale_factors(w * s, e, c * w * s) - c).max() <= 1e-14


@pytest.mark.parametrize("s", EXTREME)
def test_arm_binds_at_the_ends_of_the_float64_range(arm, s):
    x, v, f, _, _, _ = arm
    phi, psi, _ = gcdeform.bind_points(x * s, v * s, f)
    assert np.abs(gcdeform.deform(phi, psi, v * s, f, v * s) - x * s).max() / (s * bounding_diagonal(v)) <= 1e-12


def test_unit_frame():
    v, f = gcdeform.unit_cube()
    for s in (1e-300, 1.0, 3.7e150, 1e300):
        center, scale, unit = normalize(v * s)
        assert np.allclose(center, 0.5 * s, rtol=1e-15)
        assert np.log2(scale) == int(np.log2(scale))  # a power of two: the scaling is exact
        assert 0.7 <= bounding_diagonal(unit) <= 1.42
    # the whole float64 range: no overflow of the centre, the half extents or the diagonal
    big = np.array([[-1.7e308, -1e308, 0.0], [1.7e308, 1e308, 1.0]])
    center, scale = unit_frame(big)
    assert np.all(np.isfinite(center)) and scale == 2.0 ** 1023  # the diagonal's power of two, clamped
    for k in (4, 20, 600):  # the same box 2^k smaller: its diagonal in [0.7, 1.42] scales, as for any cage
        diag = 2 * np.hypot(1.7e308 / 2.0 ** k, 1e308 / 2.0 ** k)
        assert 0.7 <= diag / unit_frame(big / 2.0 ** k)[1] <= 1.42
    assert np.all(np.isfinite(normalize(big)[2]))
    assert unit_frame(np.zeros((4, 3)))[1] == 1.0  # zero size: left alone (validation reports it)


def test_float32_storage_is_refused_where_psi_would_not_fit():
    v, f = gcdeform.unit_cube()
    x = [[0.3, 0.4, 0.5]]
    with pytest.raises(OptionError, match="float32"):
        gcdeform.green_coordinates(np.multiply(x, 1e150), v * 1e150, f, dtype=np.float32)
    with pytest.raises(OptionError, match="float32"):
        gcdeform.green_coordinates([[0.3, 0.6]], np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) * 1e-100,
                                   dtype=np.float32)
    phi64, psi64 = gcdeform.green_coordinates(np.multiply(x, 1e20), v * 1e20, f)
    phi32, psi32 = gcdeform.green_coordinates(np.multiply(x, 1e20), v * 1e20, f, dtype=np.float32)
    assert np.array_equal(phi32, phi64.astype(np.float32)) and np.array_equal(psi32, psi64.astype(np.float32))


# ------------------------------------------------------------------------------------------------ outside


def test_a_point_outside_raises():
    v, f = gcdeform.unit_cube()
    with pytest.raises(PointsOutsideCageError) as err:
        gcdeform.green_coordinates([[2, 0.5, 0.5]], v, f)
    assert err.value.count == 1 and err.value.indices.tolist() == [0] and err.value.distances.tolist() == [1.0]
    assert "--" not in str(err.value)  # the CLI adds its own advice
    # several: all named, the farthest first
    x = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.2, 0.3, 0.4], [0.5, -3.0, 0.5], [0.5, 0.5, 1.1]])
    with pytest.raises(PointsOutsideCageError) as err:
        gcdeform.green_coordinates(x, v, f)
    assert err.value.count == 3 and err.value.indices.tolist() == [3, 1, 4]
    assert np.allclose(err.value.distances, [3.0, 0.5, 0.1])


def test_outside_allow_returns_the_raw_integrals():
    v, f = star_cage(6, subdivisions=1)
    rng = np.random.default_rng(6)
    d = rng.normal(size=(20, 3))
    out = d * rng.uniform(1.6, 4.0, (20, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
    ins = inside_ball_points(rng, 20, 0.4)
    phi, psi = gcdeform.green_coordinates(np.vstack([ins, out]), v, f, outside="allow")
    assert np.abs(phi[20:].sum(1)).max() <= 1e-12  # the winding number: 0 outside
    assert np.abs(gcdeform.deform(phi[20:], psi[20:], v, f, v)).max() <= 1e-12  # both sums vanish
    p_in, s_in = gcdeform.green_coordinates(ins, v, f)
    assert np.array_equal(phi[:20], p_in) and np.array_equal(psi[:20], s_in)


def test_masks_and_their_order():
    from gcdeform.coordinates import green_coordinates_any

    v, f = gcdeform.unit_cube()
    x = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 1.0], [2.0, 0.5, 0.5], [0.2, 0.8, 0.1], [0.5, 0.5, -1.0]])
    phi, psi = gcdeform.green_coordinates(x[[0, 3]], v, f)
    raw = gcdeform.green_coordinates(x[[2, 4]], v, f, outside="allow")
    # outside="mask" alone: phi, psi, outside
    p, s, out = green_coordinates_any(x[[0, 2, 3, 4]], v, f, outside="mask")
    assert out.dtype == bool and out.tolist() == [False, True, False, True]
    assert np.array_equal(p[~out], phi) and np.array_equal(p[out], raw[0]) and np.array_equal(s[out], raw[1])
    # both: phi, psi, on_cage, outside; a point on the cage is never outside, and its row is zero
    p, s, on, out = green_coordinates_any(x, v, f, on_cage="mask", outside="mask")
    assert on.tolist() == [False, True, False, False, False] and out.tolist() == [False, False, True, False, True]
    assert np.all(p[on] == 0) and np.all(s[on] == 0) and np.array_equal(p[out], raw[0])
    # on the cage is reported first when both raise
    with pytest.raises(PointsOnCageError):
        gcdeform.green_coordinates(x, v, f)
    with pytest.raises(PointsOutsideCageError) as err:
        gcdeform.green_coordinates(x, v, f, on_cage="zero")
    assert sorted(err.value.indices.tolist()) == [2, 4]
    # the public function always returns (phi, psi): "zero" and "allow" are the "mask" rows without the masks
    z = gcdeform.green_coordinates(x, v, f, on_cage="zero", outside="allow")
    assert len(z) == 2 and np.array_equal(z[0], p) and np.array_equal(z[1], s)
    for bad in (dict(on_cage="mask"), dict(outside="mask"), dict(gradients=True)):
        with pytest.raises((OptionError, TypeError)):
            gcdeform.green_coordinates(x, v, f, **bad)
    # 2D with gradients: phi, psi, dphi, dpsi, on_cage, outside
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    y = np.array([[0.3, 0.6], [1.0, 0.5], [1.5, 0.5]])
    res = green_coordinates_any(y, square, gradients=True, on_cage="mask", outside="mask")
    assert len(res) == 6 and res[4].tolist() == [False, True, False] and res[5].tolist() == [False, False, True]
    assert res[2].shape == (3, 4, 2) and res[3].shape == (3, 4, 2)


def test_2d_points_outside_and_in_a_hole_raise():
    v, e, x = square_ring(1.0)
    y = np.vstack([x[:5], [[0.0, 0.0], [3.0, 0.0]], x[5:10]])  # the centre of the hole, and far away
    with pytest.raises(PointsOutsideCageError) as err:
        gcdeform.green2d.green_coordinates_2d(y, v, e)
    assert err.value.count == 2 and err.value.indices.tolist() == [6, 5]
    phi, psi, out = gcdeform.green2d.green_coordinates_2d(y, v, e, outside="mask")
    assert np.flatnonzero(out).tolist() == [5, 6] and np.abs(phi[out].sum(1)).max() <= 1e-12


def test_3d_torus_hole_is_outside():
    v, f = torus_cage()
    x = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.1]])  # in the tube, in the hole, in the tube
    with pytest.raises(PointsOutsideCageError) as err:
        gcdeform.green_coordinates(x, v, f)
    assert err.value.indices.tolist() == [1]
    # float32 storage: the winding number is taken in float64 all the same
    _, _, out = gcdeform.green3d.green_coordinates_3d(x, v, f, outside="mask", dtype=np.float32)
    assert out.tolist() == [False, True, False]


@pytest.mark.parametrize("value", ["ignore", "Raise", True, None, ("mask",)])
def test_outside_option_is_validated(value):
    v, f = gcdeform.unit_cube()
    with pytest.raises(OptionError, match="outside"):
        gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f, outside=value)
    with pytest.raises(OptionError, match="outside"):
        gcdeform.green2d.green_coordinates_2d([[0.3, 0.6]], [[0, 0], [1, 0], [1, 1], [0, 1]], outside=value)


def test_bind_points_and_mvc_still_take_outside_points():
    v, f = star_cage(7, subdivisions=1)
    x = np.array([[0.1, 0.0, 0.0], [2.5, 0.0, 0.0]])
    phi, psi, info = gcdeform.bind_points(x, v, f, exit_faces="auto")
    assert info["exterior"].tolist() == [False, True]
    assert np.abs(gcdeform.deform(phi, psi, v, f, v) - x).max() <= 1e-12
    with pytest.raises(PointsOutsideCageError) as err:
        gcdeform.bind_points(x, v, f)
    assert err.value.indices.tolist() == [1]
    m = gcdeform.mean_value_coordinates(x, v, f)  # defined outside: no option, no error
    assert np.abs(m @ v - x).max() <= 1e-12
