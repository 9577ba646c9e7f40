"""Gradients, Jacobians and distortion metrics, against finite differences and exact maps."""

import numpy as np
import pytest

import gcdeform
from gcdeform.analysis.report import summarize, vertex_areas, weighted_quantile
from gcdeform.metrics import distortion, signed_singular_values

from cages import central_difference, inside_ball_points, random_rotation, star_cage

pytestmark = pytest.mark.usefixtures("path")  # every test on both paths (conftest)


@pytest.mark.parametrize("seed", [0, 1])
def test_gradients_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=1)
    x = np.vstack([inside_ball_points(rng, 30, 0.5), rng.normal(size=(10, 3)) * 2.5])
    dphi, dpsi = gcdeform.green_gradients_3d(x, v, f)
    h = 1e-5
    fd_phi = central_difference(lambda y: gcdeform.green_coordinates(y, v, f, outside="allow")[0], x, h)
    fd_psi = central_difference(lambda y: gcdeform.green_coordinates(y, v, f, outside="allow")[1], x, h)
    assert np.abs(dphi - fd_phi).max() <= 1e-6 * np.abs(dphi).max()
    assert np.abs(dpsi - fd_psi).max() <= 1e-6 * np.abs(dpsi).max()
    # grad of sum phi = 0 inside and outside; grad of the reproduction = identity inside
    assert np.abs(dphi.sum(axis=1)).max() <= 1e-11
    n = gcdeform.face_normals(v, f)
    rep = np.einsum("pvc,vr->prc", dphi, v) + np.einsum("ptc,tr->prc", dpsi, n)
    assert np.abs(rep[:30] - np.eye(3)).max() <= 1e-11
    assert np.abs(rep[30:]).max() <= 1e-11


def test_rest_cage_gives_identity():
    v, f = star_cage(2, subdivisions=2)
    x = inside_ball_points(np.random.default_rng(2), 200, 0.5)
    J = gcdeform.jacobians(x, v, f, v)
    assert np.abs(J - np.eye(3)).max() <= 1e-9
    m = distortion(J)
    assert np.abs(m["conformal"] - 1).max() <= 1e-9 and np.abs(m["det"] - 1).max() <= 1e-9


def test_similarity_gives_scaled_rotation():
    rng = np.random.default_rng(3)
    v, f = star_cage(3, subdivisions=2)
    x = inside_ball_points(rng, 100, 0.5)
    rot, c = random_rotation(rng), 2.7
    J = gcdeform.jacobians(x, v, f, c * v @ rot.T + [1.0, -2.0, 3.0])
    assert np.abs(J - c * rot).max() <= 1e-9 * c


def test_jacobian_matches_finite_differences_of_the_deformation():
    rng = np.random.default_rng(4)
    v, f = star_cage(4, subdivisions=1)
    x = inside_ball_points(rng, 40, 0.4)
    poses = v[None] + 0.15 * rng.normal(size=(2,) + v.shape)
    J = gcdeform.jacobians(x, v, f, poses)

    def mapped(y, k):
        phi, psi = gcdeform.green_coordinates(y, v, f)
        return gcdeform.deform(phi, psi, v, f, poses[k])

    for k in range(2):
        fd = central_difference(lambda y: mapped(y, k), x, 1e-5)  # noqa: B023 (called here, in this pass)
        assert np.abs(fd - J[k]).max() <= 1e-6 * np.abs(J[k]).max()
        s_fd = signed_singular_values(fd)
        s = signed_singular_values(J[k])
        assert np.abs(s_fd - s).max() <= 1e-6 * np.abs(s).max()


def test_signed_singular_values_and_metrics():
    rng = np.random.default_rng(5)
    rot = random_rotation(rng)
    a = rot @ np.diag([3.0, 2.0, 0.5])
    flip = rot @ np.diag([3.0, 2.0, -0.5])
    m = distortion(np.stack([a, flip]))
    np.testing.assert_allclose(m["singular_values"], [[3, 2, 0.5], [3, 2, -0.5]], atol=1e-12)
    np.testing.assert_allclose(m["conformal"], [6.0, 6.0])
    np.testing.assert_allclose(m["det"], [3.0, -3.0])
    np.testing.assert_allclose(m["isometric"], [3.0, 3.0])
    np.testing.assert_allclose(m["symmetric_dirichlet"], 2 * [9 + 4 + 0.25 + 1 / 9 + 1 / 4 + 4])


def test_weighted_statistics():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    w = np.array([1.0, 1.0, 1.0, 7.0])
    assert weighted_quantile(x, w, 0.5) == 4.0 and weighted_quantile(x, np.ones(4), 0.5) == 2.0
    s = summarize(x, w)
    assert s["mean"] == pytest.approx((1 + 2 + 3 + 28) / 10) and s["min"] == 1 and s["max"] == 4
    # vertex areas: a unit square of two triangles -> each corner gets a third of what touches it
    va = vertex_areas(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    np.testing.assert_allclose(va, [1 / 3, 1 / 6, 1 / 3, 1 / 6])
    assert va.sum() == pytest.approx(1.0)


def test_many_poses_take_the_matrix_product_path_and_agree():
    from gcdeform import constants

    rng = np.random.default_rng(6)
    v, f = star_cage(6, subdivisions=1)
    x = inside_ball_points(rng, 50, 0.5)
    poses = v[None] + 0.1 * rng.normal(size=(constants.DIRECT_POSES + 2,) + v.shape)
    many = gcdeform.jacobians(x, v, f, poses)  # more poses than the direct path takes
    one_by_one = np.stack([gcdeform.jacobians(x, v, f, p) for p in poses])
    assert np.abs(many - one_by_one).max() <= 1e-12 * np.abs(many).max()
