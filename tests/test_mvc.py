"""3D mean value coordinates: the closed form against its definition, its defining properties
and the shape-preservation contrast with Green Coordinates."""

import numpy as np
import pytest
import trimesh

import gcdeform
from gcdeform.arrays import bounding_diagonal, face_normals
from gcdeform.metrics import distortion
from gcdeform.mvc import (
    MVCGeometry,
    mean_value_coordinates,
    mvc_gradients,
    mvc_jacobians,
)

from bounds import gamma
from cages import (
    central_difference,
    inside_ball_points,
    random_rotation,
    star_cage,
    torus_cage,
    two_boxes,
)
from mvc_quadrature import mvc_quadrature

pytestmark = pytest.mark.usefixtures("compiled")  # the kernels (test_plain holds gcdeform.plain.mvc to them)


def icosphere(subdivisions):
    m = trimesh.creation.icosphere(subdivisions)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def outside_points(rng, n, r0=1.3, spread=3.0):
    d = rng.normal(size=(n, 3))
    return d * ((r0 + spread * rng.random(n)) / np.linalg.norm(d, axis=1))[:, None]


def in_plane_points(v, f, faces):
    """For each face index: a point in the face's plane, outside the face (across its edge 0-1)."""
    a, b, c = (v[f[faces, k]] for k in range(3))
    mid = 0.5 * (a + b)
    return mid + 0.6 * (mid - c)


def richardson_difference(fn, x, h):
    """Richardson-extrapolated central differences: O(h^4) instead of O(h^2)."""
    return (4 * central_difference(fn, x, h / 2) - central_difference(fn, x, h)) / 3


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_partition_of_unity_and_linear_reproduction(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=2)  # non-convex
    diag = bounding_diagonal(v)
    x = inside_ball_points(rng, 500, 0.5)
    phi = mean_value_coordinates(x, v, f)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(phi @ v - x).max() / diag <= 1e-12
    # MVC are defined outside too (sum w < 0 there), with the same two properties
    y = outside_points(rng, 500)
    phi = mean_value_coordinates(y, v, f)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(phi @ v - y).max() / diag <= 1e-12


def test_positive_inside_a_convex_cage():
    v, f = icosphere(2)
    rng = np.random.default_rng(5)
    n, c = face_normals(v, f), v[f].mean(1)
    x = np.vstack([inside_ball_points(rng, 1000, 0.95), c - 1e-6 * n])
    phi = mean_value_coordinates(x, v, f)
    assert phi.min() > 0
    # and not outside: a point beyond a face sees that face from behind
    phi = mean_value_coordinates(c[:50] + 0.3 * n[:50], v, f)
    assert (phi.min(axis=1) < 0).all()


@pytest.mark.parametrize("seed", [6, 7])
def test_affine_maps_are_reproduced(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=2)
    x = inside_ball_points(rng, 300, 0.5)
    phi = mean_value_coordinates(x, v, f)
    a = random_rotation(rng) @ np.diag(rng.uniform(0.4, 2.5, 3)) @ random_rotation(rng)
    b = rng.normal(size=3) * 10
    w = v @ a.T + b
    scale = bounding_diagonal(w)
    assert np.abs(phi @ w - (x @ a.T + b)).max() / scale <= 1e-12
    # ... which is exactly what Green Coordinates do not do
    gphi, gpsi = gcdeform.green_coordinates(x, v, f)
    assert np.abs(gcdeform.deform(gphi, gpsi, v, f, w) - (x @ a.T + b)).max() / scale > 1e-3
    # the coordinates themselves are invariant under similarities only
    rot, c, t = random_rotation(rng), rng.uniform(0.2, 5.0), rng.normal(size=3) * 10
    assert np.abs(mean_value_coordinates(c * x @ rot.T + t, c * v @ rot.T + t, f) - phi).max() <= 1e-12
    assert np.abs(mean_value_coordinates(x @ a.T + b, w, f) - phi).max() > 1e-4


@pytest.mark.parametrize("seed", [pytest.param(0, marks=pytest.mark.slow), 1])
def test_agrees_with_quadrature_of_the_definition(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=0)
    diag = bounding_diagonal(v)
    n, c = face_normals(v, f), v[f].mean(1)
    j = rng.choice(len(f), 3, replace=False)
    p = in_plane_points(v, f, j)
    # near the line of a face's edge 0-1, one edge length beyond its end, and near the face's plane
    a, b = v[f[j, 1]], v[f[j, 2]]
    side = np.cross(n[j], b - a)
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    tube = 2 * b - a
    x = np.vstack([
        inside_ball_points(rng, 3, 0.45), outside_points(rng, 3, 1.4, 1.0),
        c[j] - 1e-3 * diag * n[j], c[j] + 1e-3 * diag * n[j],  # near faces, both sides
        p, p - 1e-8 * diag * n[j], p + 1e-12 * diag * n[j],  # in / near the plane of a face, outside it
        tube + diag * (1e-9 * side + 1e-6 * n[j]), tube + diag * (1e-6 * side - 1e-9 * n[j]),
    ])
    phi = mean_value_coordinates(x, v, f)
    phi_q = mvc_quadrature(x, v, f)
    err = np.abs(phi - phi_q).max(axis=1) / np.abs(phi_q).max(axis=1)
    assert err.max() <= 2e-13  # measured <= 4e-14 (the quadrature itself agrees with a finer one to ~1e-14)


@pytest.mark.parametrize("eta", [1e-5, 1e-9, 1e-13, 0.0])
def test_in_plane_points_are_accurate_and_continuous(eta):
    # where the textbook formula divides O(h^2) noise by h (relative errors ~eps/eta)
    v, f = star_cage(3, subdivisions=1)
    diag = bounding_diagonal(v)
    j = np.random.default_rng(3).choice(len(f), 8, replace=False)
    n = face_normals(v, f)[j]
    p = in_plane_points(v, f, j)
    x = p + eta * diag * n
    phi = mean_value_coordinates(x, v, f)
    assert np.all(np.isfinite(phi))
    assert np.abs(phi @ v - x).max() / diag <= 1e-13
    # the coordinates are smooth across the plane: one step to either side changes them by O(step)
    step = 1e-8 * diag
    lo, hi = mean_value_coordinates(x - step * n, v, f), mean_value_coordinates(x + step * n, v, f)
    assert np.abs(0.5 * (lo + hi) - phi).max() <= 1e-13  # measured 1e-14 (the curvature term)
    assert np.abs(hi - lo).max() <= 1e-6  # measured 1.1e-7


def near_points(v, f, delta, side):
    """Points at ~delta x diag from face interiors, edge midpoints and vertices of a star cage,
    and the cage points they approach."""
    diag = bounding_diagonal(v)
    anchors = np.vstack([v[f].mean(1)[:20], 0.5 * (v[f[:20, 0]] + v[f[:20, 1]]), v[:20]])
    r = np.linalg.norm(anchors, axis=1, keepdims=True)
    return anchors * (1 + side * delta * diag / r), anchors


@pytest.mark.parametrize("delta", [1e-6, 1e-9])
@pytest.mark.parametrize("side", [-1, 1])
def test_near_the_cage(delta, side):
    v, f = star_cage(10, subdivisions=2)
    diag = bounding_diagonal(v)
    x, anchors = near_points(v, f, delta, side)
    phi = mean_value_coordinates(x, v, f)
    assert np.all(np.isfinite(phi))
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(phi @ v - x).max() / diag <= 1e-7
    # continuous up to the cage: the values there are the cage's piecewise-linear interpolant
    limit = mean_value_coordinates(anchors, v, f)
    assert np.abs(phi - limit).max() <= 1e3 * delta
    # gradients stay finite; their identities lose ~eps / delta to the w / sum w cancellation
    dphi = mvc_gradients(x, v, f)
    assert np.all(np.isfinite(dphi))
    # measured 3e-9 (1e-6) and 2.5e-6 (1e-9); differencing x itself in the in-plane term gave 9e-4 at 1e-9
    assert np.abs(np.einsum("pvc,vr->prc", dphi, v) - np.eye(3)).max() <= 2e-14 / delta
    assert np.abs(dphi.sum(axis=1)).max() <= 2e-14 / delta


def test_points_on_the_cage():
    v, f = star_cage(11)
    rng = np.random.default_rng(11)
    # at a vertex: delta
    phi = mean_value_coordinates(v[:10], v, f)
    assert np.array_equal(phi, np.eye(len(v))[:10])
    # on a face: its barycentric coordinates; on an edge: the edge's linear interpolation
    b = rng.dirichlet(np.ones(3), 10)
    b[5:, 2] = 0.0
    b[5:] /= b[5:].sum(1, keepdims=True)
    tri = rng.choice(len(f), 10, replace=False)
    x = np.einsum("pk,pkc->pc", b, v[f[tri]])
    phi = mean_value_coordinates(x, v, f)
    expect = np.zeros_like(phi)
    for i in range(10):
        expect[i, f[tri[i]]] = b[i]
    assert np.abs(phi - expect).max() <= 1e-12
    # gradients do not exist there: NaN rows, the other rows untouched
    dphi = mvc_gradients(np.vstack([x[:2], [[0.1, 0.2, 0.1]], v[:1]]), v, f)
    assert np.isnan(dphi[[0, 1, 3]]).all() and np.isfinite(dphi[2]).all()


@pytest.mark.parametrize("cage", ["cube", "icosphere2"])
def test_points_on_the_cage_do_not_leak_into_their_block(cage):
    # Regression: the kernels work on blocks of LANES points. A point on a face's edge
    # (here the cube's face diagonals, where x' is exactly on the boundary of two
    # triangles) made the in-plane gradient divide by a zero step; with numba's Python
    # error model that raised inside the parallel loop, which abandoned the block: the
    # interior points sharing it got garbage (up to 1e277) or the call failed.
    # Each row must depend on its own point only; on-cage rows of the gradients and
    # Jacobians are NaN (the gradient is singular there).
    if cage == "cube":
        v, f = gcdeform.unit_cube()
        rng = np.random.default_rng(5)
        inner = rng.uniform(0.1, 0.9, (45, 3))
    else:
        v, f = icosphere(2)
        rng = np.random.default_rng(5)
        d = rng.normal(size=(45, 3))
        inner = d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.05, 0.8, (45, 1))
    a, b, c = (v[f[:, k]] for k in range(3))
    on = np.vstack([
        v[:3],                                    # vertices
        0.5 * (a[:3] + b[:3]),                    # edge midpoints (the cube's include face diagonals)
        0.3 * a[3:6] + 0.7 * c[3:6],              # other edge points
        (a[6:9] + b[6:9] + c[6:9]) / 3.0,         # face centroids
        0.6 * a[9:11] + 0.3 * b[9:11] + 0.1 * c[9:11],
    ])
    if cage == "cube":
        on = np.vstack([on, [[0.5, 0.5, 0.0], [0.25, 0.25, 1.0], [1.0, 0.7, 0.7], [0.5, 0.0, 0.0]]])
    # interleave: every block of 16 mixes both kinds, as does the padded last block
    n = len(inner) + len(on)
    is_on = np.zeros(n, bool)
    is_on[np.linspace(0, n - 1, len(on)).astype(int)] = True
    assert is_on.sum() == len(on)
    x = np.empty((n, 3))
    x[is_on], x[~is_on] = on, inner
    new = np.array([[1.0, 0.5, 0.0], [0.0, 2.0, 0.0], [0.3, 0.0, 1.0]])
    deformed = v @ new.T + [0.1, 0.0, 0.0]

    phi, phi0 = mean_value_coordinates(x, v, f), mean_value_coordinates(inner, v, f)
    assert np.abs(phi[~is_on] - phi0).max() <= 1e-12
    assert np.abs(phi[is_on] @ v - on).max() <= 1e-12  # on the cage: the continuous limits
    dphi, dphi0 = mvc_gradients(x, v, f), mvc_gradients(inner, v, f)
    assert np.all(np.isfinite(dphi0))
    assert np.abs(dphi[~is_on] - dphi0).max() <= 1e-12
    assert np.isnan(dphi[is_on]).all()
    for chunk in (2048, 7):  # chunks that split the blocks differently
        jac = mvc_jacobians(x, v, f, deformed, chunk_size=chunk)
        jac0 = mvc_jacobians(inner, v, f, deformed, chunk_size=chunk)
        assert np.abs(jac[~is_on] - jac0).max() <= 1e-12
        assert np.abs(jac0 - new).max() <= 1e-11  # an affine map: its linear part everywhere inside
        assert np.isnan(jac[is_on]).all()


@pytest.mark.parametrize("h", [1e-3, 1e-7, -1e-7, -1e-3])
def test_points_exactly_over_triangle_edges(h):
    # Over the unit cube's face diagonals and edges x' lies exactly on a triangle's edge
    # (s_k == 0 in floating point): the in-plane form must take that edge's limit from outside.
    v, f = gcdeform.unit_cube()
    x = np.array([[0.5, 0.5, 1 + h], [0.3, 0.3, -h], [0.5, 1 + h, 0.5], [0.5, 0.4, 1 + h], [1 + h, 0.5, 1 + h]])
    phi = mean_value_coordinates(x, v, f)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(phi @ v - x).max() <= 1e-12
    # continuous: a lateral shift by 1e-9 moves x' off the edge, into a triangle or out of it
    for d in ([1e-9, -1e-9, 0], [-1e-9, 1e-9, 0]):
        assert np.abs(mean_value_coordinates(x[:1] + d, v, f) - phi[:1]).max() <= 1e-8
    assert np.all(np.isfinite(mvc_gradients(x, v, f)))


@pytest.mark.parametrize("seed", [0, 1])
def test_gradients_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=1)
    x = np.vstack([inside_ball_points(rng, 30, 0.5), outside_points(rng, 10, 1.4, 1.5)])
    dphi = mvc_gradients(x, v, f)
    fd = richardson_difference(lambda y: mean_value_coordinates(y, v, f), x, 1e-4)
    assert np.abs(dphi - fd).max() <= 1e-7 * np.abs(dphi).max()  # measured <= 3.6e-9 (the differences)
    # grad of sum phi = 0 and grad of sum phi_i v_i = I, inside and outside
    assert np.abs(dphi.sum(axis=1)).max() <= 1e-12 * np.abs(dphi).max()
    assert np.abs(np.einsum("pvc,vr->prc", dphi, v) - np.eye(3)).max() <= 1e-11


@pytest.mark.parametrize("eta", [1e-4, 1e-8, 1e-12, 0.0])
def test_gradients_near_face_planes(eta):
    # the textbook formula's gradient is O(1) wrong at eta = 1e-9 (error ~ eps / eta^2)
    v, f = star_cage(3, subdivisions=1)
    diag = bounding_diagonal(v)
    j = np.random.default_rng(4).choice(len(f), 6, replace=False)
    x = in_plane_points(v, f, j) - eta * diag * face_normals(v, f)[j]
    dphi = mvc_gradients(x, v, f)
    fd = richardson_difference(lambda y: mean_value_coordinates(y, v, f), x, 1e-4)
    assert np.abs(dphi - fd).max() <= 1e-9 * np.abs(dphi).max()  # measured <= 3.4e-11


def test_jacobians():
    rng = np.random.default_rng(12)
    v, f = star_cage(12, subdivisions=1)
    x = inside_ball_points(rng, 200, 0.5)
    assert np.abs(mvc_jacobians(x, v, f, v) - np.eye(3)).max() <= 1e-13
    a = random_rotation(rng) @ np.diag([2.0, 0.7, 1.3])
    assert np.abs(mvc_jacobians(x, v, f, v @ a.T + 1.0) - a).max() <= 1e-13
    poses = v[None] + 0.15 * rng.normal(size=(3,) + v.shape)
    calls = []
    jac = mvc_jacobians(x, v, f, poses, chunk_size=64, progress=lambda d, t: calls.append((d, t)))
    assert jac.shape == (3, 200, 3, 3) and calls[-1] == (200, 200) and len(calls) == 4
    # chunks change nothing (each point's gradients are its own), but one pose or three is another
    # BLAS product: both within gamma_V sum_i |v'_i| |grad phi_i| of the exact one (+2 for the scalings)
    bound = gamma(len(v) + 2) * np.einsum("vr,pvc->prc", np.abs(poses[1]), np.abs(mvc_gradients(x, v, f)))
    assert np.all(np.abs(jac[1] - mvc_jacobians(x, v, f, poses[1])) <= 2 * bound)
    fd = richardson_difference(lambda y: mean_value_coordinates(y, v, f) @ poses[2], x[:40], 1e-4)
    assert np.abs(fd - jac[2, :40]).max() <= 1e-6 * np.abs(jac[2]).max()


@pytest.mark.parametrize("cage, bounds", [
    ("icosphere3", (1.32, 1.38)),   # measured: GC K median 1.348, p95 1.350, max 1.351
    ("cube", (1.28, 1.66)),         # measured: GC K median 1.439, p95 1.526, max 1.605
])
def test_stretch_contrast_with_green_coordinates(cage, bounds):
    # Stretch the cage by 2 along x. MVC reproduce the affine map: conformal distortion
    # K = sigma_1 / sigma_3 = 2 at every interior point. Green Coordinates stay much closer to 1.
    rng = np.random.default_rng(13)
    if cage == "icosphere3":
        v, f = icosphere(3)
        x = inside_ball_points(rng, 2000, 0.8)
    else:
        box = trimesh.creation.box(extents=(2, 2, 2)).subdivide().subdivide()
        v, f = np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces, dtype=np.int64)
        x = rng.uniform(-0.8, 0.8, (2000, 3))
    stretched = v * [2.0, 1.0, 1.0]
    k_mvc = distortion(mvc_jacobians(x, v, f, stretched))["conformal"]
    k_gc = distortion(gcdeform.jacobians(x, v, f, stretched))["conformal"]
    assert np.abs(k_mvc - 2.0).max() <= 1e-10
    lo, hi = bounds
    assert lo <= k_gc.min() and k_gc.max() <= hi
    assert np.median(k_gc) - 1.0 <= 0.5 * (np.median(k_mvc) - 1.0)


def test_torus_and_two_components():
    v, f = torus_cage()
    rng = np.random.default_rng(14)
    ang = rng.uniform(0, 2 * np.pi, 200)
    rad = 1.0 + rng.uniform(-0.25, 0.25, 200)
    x = np.stack([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(-0.2, 0.2, 200)], 1)
    hole = rng.uniform(-0.3, 0.3, (50, 3))
    for y in (x, hole):
        phi = mean_value_coordinates(y, v, f)
        assert np.abs(phi.sum(1) - 1).max() <= 1e-12 and np.abs(phi @ v - y).max() <= 1e-12
    v, f = two_boxes()
    y = rng.uniform(0.05, 0.95, (100, 3)) + np.where(rng.random(100) < 0.5, 2.0, 0.0)[:, None] * [1, 0, 0]
    phi = mean_value_coordinates(y, v, f)
    assert np.abs(phi @ v - y).max() <= 1e-12
    # unlike GC, the other box's vertices get weights: moving it moves these points
    left = y[:, 0] < 1.5
    assert np.abs(phi[left][:, 8:]).max() > 1e-3


def test_orientation_and_labels_do_not_matter():
    rng = np.random.default_rng(15)
    v, f = star_cage(15)
    x = inside_ball_points(rng, 40, 0.5)
    phi = mean_value_coordinates(x, v, f)
    # reversing every face flips every weight, and the normalization undoes it
    assert np.abs(mean_value_coordinates(x, v, f[:, ::-1]) - phi).max() <= 1e-13
    pv = rng.permutation(len(v))
    f2 = np.roll(np.argsort(pv)[f[rng.permutation(len(f))]], rng.integers(3), axis=1)
    assert np.abs(mean_value_coordinates(x, v[pv], f2) - phi[:, pv]).max() <= 1e-13


def test_float32_chunks_progress_and_exports():
    v, f = star_cage(16)
    x = inside_ball_points(np.random.default_rng(16), 1000, 0.5)
    calls = []
    phi = mean_value_coordinates(x, v, f, chunk_size=77, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (1000, 1000) and len(calls) == 13
    assert np.array_equal(phi, mean_value_coordinates(x, v, f, cage=MVCGeometry(v, f)))
    phi32 = mean_value_coordinates(x, v, f, dtype=np.float32)
    assert phi32.dtype == np.float32 and np.array_equal(phi32, phi.astype(np.float32))
    assert gcdeform.mean_value_coordinates is mean_value_coordinates
    assert gcdeform.mvc_gradients is mvc_gradients and gcdeform.mvc_jacobians is mvc_jacobians


@pytest.mark.parametrize("call, match", [
    (lambda v, f: mean_value_coordinates(np.zeros((3, 2)), v, f), "points must have shape"),
    (lambda v, f: mean_value_coordinates([[np.nan, 0, 0]], v, f), "NaN"),
    (lambda v, f: mean_value_coordinates([[0.5, 0.5, 0.5]], v, f, dtype=np.int32), "dtype"),
    (lambda v, f: mean_value_coordinates([[0.5, 0.5, 0.5]], v, np.array([[0, 1, 99]] * 4)), "indices"),
    (lambda v, f: mvc_jacobians([[0.5, 0.5, 0.5]], v, f, v[:5]), "deformed cage"),
])
def test_bad_input_is_refused(call, match):
    v, f = gcdeform.unit_cube()
    with pytest.raises(ValueError, match=match):
        call(v, f)
