"""3D Green Coordinates: the closed form against its defining properties."""

import numpy as np
import pytest

import gcdeform
from gcdeform.arrays import bounding_diagonal, face_normals
from gcdeform.errors import PointsOnCageError

from cages import inside_ball_points, random_rotation, star_cage, torus_cage, two_boxes
from quadrature import green_coordinates_quadrature

pytestmark = pytest.mark.usefixtures("compiled")  # the kernel (test_plain holds gcdeform.plain to it)


def reproduce(phi, psi, v, f):
    return phi @ v + psi @ face_normals(v, f)


def test_unit_cube_reference_values():
    # shared/spec/green-coordinates.md, "Reference values"
    v, f = gcdeform.unit_cube()
    phi, psi = gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f)
    big, small = 0.142472244000087, 0.107527755999913
    np.testing.assert_allclose(phi[0, [0, 2, 4, 6]], big, rtol=0, atol=1e-14)
    np.testing.assert_allclose(phi[0, [1, 3, 5, 7]], small, rtol=0, atol=1e-14)
    np.testing.assert_allclose(psi[0], 0.0631335129030790, rtol=0, atol=1e-14)


def quadrature_points(v, f, rng):
    """Interior and exterior points, some exactly 1e-3 x diag from a face."""
    diag = bounding_diagonal(v)
    n = face_normals(v, f)
    c = v[f].mean(axis=1)
    j = rng.choice(len(f), 3, replace=False)
    near_in = c[j] - 1e-3 * diag * n[j]
    near_out = c[j] + 1e-3 * diag * n[j]
    inside = inside_ball_points(rng, 3, 0.45)
    outside = rng.normal(size=(3, 3))
    outside *= (1.4 + rng.random(3))[:, None] / np.linalg.norm(outside, axis=1, keepdims=True)
    return np.vstack([inside, near_in, outside, near_out]), 6


@pytest.mark.parametrize("seed", [pytest.param(0, marks=pytest.mark.slow), 1])
def test_agrees_with_quadrature(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=0)
    pts, n_in = quadrature_points(v, f, rng)
    phi, psi = gcdeform.green_coordinates(pts, v, f, outside="allow")
    phi_q, psi_q = green_coordinates_quadrature(pts, v, f)
    assert np.abs(phi - phi_q).max() <= 1e-12
    assert np.abs(psi - psi_q).max() <= 1e-12
    # the quadrature itself is a reproducing formula: the test points are where we think
    assert np.allclose(phi_q[:n_in].sum(1), 1.0, atol=1e-12)
    assert np.allclose(phi_q[n_in:].sum(1), 0.0, atol=1e-12)


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_partition_of_unity_and_linear_reproduction(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=2)
    diag = bounding_diagonal(v)
    inside = inside_ball_points(rng, 500, 0.5)
    outside = rng.normal(size=(500, 3))
    outside *= (1.3 + 3 * rng.random(500))[:, None] / np.linalg.norm(outside, axis=1, keepdims=True)
    phi, psi = gcdeform.green_coordinates(inside, v, f)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, f) - inside).max() / diag <= 1e-12
    assert np.all(psi > 0)
    phi, psi = gcdeform.green_coordinates(outside, v, f, outside="allow")
    assert np.abs(phi.sum(1)).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, f)).max() / diag <= 1e-12


def test_reversed_cage_gives_minus_one():
    # the orientation check of the spec: sum phi = -1 inside a reversed cage
    v, f = star_cage(5)
    phi, _ = gcdeform.green_coordinates(inside_ball_points(np.random.default_rng(5), 50, 0.4), v, f[:, ::-1])
    assert np.abs(phi.sum(1) + 1).max() <= 1e-12


@pytest.mark.parametrize("seed", [6, 7])
def test_similarity_invariance(seed):
    rng = np.random.default_rng(seed)
    v, f = star_cage(seed, subdivisions=2)
    x = inside_ball_points(rng, 300, 0.5)
    phi, psi = gcdeform.green_coordinates(x, v, f)
    rot, c, t = random_rotation(rng), rng.uniform(0.2, 5.0), rng.normal(size=3) * 10
    y = gcdeform.deform(phi, psi, v, f, c * v @ rot.T + t)
    expect = c * x @ rot.T + t
    assert np.abs(y - expect).max() / (c * bounding_diagonal(v)) <= 1e-12
    # and the coordinates themselves do not change when the cage and points move together
    phi2, psi2 = gcdeform.green_coordinates(expect, c * v @ rot.T + t, f)
    assert np.abs(phi2 - phi).max() <= 1e-12
    assert np.abs(psi2 * 1 / c - psi).max() <= 1e-12  # psi scales like a length


def test_not_affine_invariant():
    # by design: a shear of the cage is not reproduced (shape preservation)
    rng = np.random.default_rng(8)
    v, f = star_cage(8)
    x = inside_ball_points(rng, 50, 0.4)
    phi, psi = gcdeform.green_coordinates(x, v, f)
    shear = np.array([[1, 0.8, 0], [0, 1, 0], [0, 0, 1]])
    assert np.abs(gcdeform.deform(phi, psi, v, f, v @ shear.T) - x @ shear.T).max() > 1e-3


def test_relabelling_permutes_the_coordinates():
    rng = np.random.default_rng(9)
    v, f = star_cage(9)
    x = inside_ball_points(rng, 40, 0.5)
    phi, psi = gcdeform.green_coordinates(x, v, f)
    pv = rng.permutation(len(v))  # new vertex k is old vertex pv[k]
    inv = np.argsort(pv)
    pf = rng.permutation(len(f))
    f2 = inv[f[pf]]
    f2 = np.roll(f2, rng.integers(3), axis=1)  # rotate each triangle's corners
    phi2, psi2 = gcdeform.green_coordinates(x, v[pv], f2)
    assert np.abs(phi2 - phi[:, pv]).max() <= 1e-13
    assert np.abs(psi2 - psi[:, pf]).max() <= 1e-13


def near_points(v, f, delta, side):
    """Points at ~delta x diag from face interiors, edge midpoints and vertices of a star cage."""
    diag = bounding_diagonal(v)
    anchors = np.vstack([v[f].mean(1)[:20], 0.5 * (v[f[:20, 0]] + v[f[:20, 1]]), v[:20]])
    r = np.linalg.norm(anchors, axis=1, keepdims=True)
    return anchors * (1 + side * delta * diag / r)  # along the ray from the star centre


@pytest.mark.parametrize("delta", [1e-6, 1e-9])
def test_near_the_cage(delta):
    v, f = star_cage(10, subdivisions=2)
    diag = bounding_diagonal(v)
    x = near_points(v, f, delta, -1)
    phi, psi = gcdeform.green_coordinates(x, v, f)
    assert np.all(np.isfinite(phi)) and np.all(np.isfinite(psi))
    assert np.abs(reproduce(phi, psi, v, f) - x).max() / diag <= 1e-7
    assert np.abs(phi.sum(1) - 1).max() <= 1e-7
    x = near_points(v, f, delta, +1)
    phi, psi = gcdeform.green_coordinates(x, v, f, outside="allow")
    assert np.all(np.isfinite(phi)) and np.all(np.isfinite(psi))
    assert np.abs(reproduce(phi, psi, v, f)).max() / diag <= 1e-7
    assert np.abs(phi.sum(1)).max() <= 1e-7


def test_points_on_the_cage_are_reported():
    v, f = star_cage(11)
    diag = bounding_diagonal(v)
    rng = np.random.default_rng(11)
    good = inside_ball_points(rng, 10, 0.4)
    on = np.vstack([v[3], 0.5 * (v[f[5, 0]] + v[f[5, 2]]), v[f[7]].mean(0),
                    v[f[8]].mean(0) + 1e-14 * diag * face_normals(v, f)[8]])
    x = np.vstack([good[:4], on, good[4:]])
    with pytest.raises(PointsOnCageError) as err:
        gcdeform.green_coordinates(x, v, f)
    assert list(err.value.indices) == [4, 5, 6, 7]
    phi, psi, mask = gcdeform.green3d.green_coordinates_3d(x, v, f, on_cage="mask")
    assert list(np.flatnonzero(mask)) == [4, 5, 6, 7]
    assert np.all(phi[mask] == 0) and np.all(psi[mask] == 0)
    assert np.abs(phi[~mask].sum(1) - 1).max() <= 1e-12


def test_torus_cage():
    v, f = torus_cage()
    rng = np.random.default_rng(12)
    ang = rng.uniform(0, 2 * np.pi, 200)
    rad = 1.0 + rng.uniform(-0.25, 0.25, 200)
    inside = np.stack([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(-0.2, 0.2, 200)], 1)
    hole = np.column_stack([rng.uniform(-0.3, 0.3, (50, 2)), rng.uniform(-0.3, 0.3, 50)])
    phi, psi = gcdeform.green_coordinates(inside, v, f)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, f) - inside).max() <= 1e-12
    phi, psi = gcdeform.green_coordinates(hole, v, f, outside="allow")
    assert np.abs(phi.sum(1)).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, f)).max() <= 1e-12


def test_two_components():
    v, f = two_boxes()
    rng = np.random.default_rng(13)
    x = rng.uniform(0.05, 0.95, (100, 3)) + np.where(rng.random(100) < 0.5, 2.0, 0.0)[:, None] * [1, 0, 0]
    phi, psi = gcdeform.green_coordinates(x, v, f)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, f) - x).max() <= 1e-12
    # moving one box leaves the points of the other where they are
    w = v.copy()
    w[8:] += [0.0, 5.0, 0.0]
    y = gcdeform.deform(phi, psi, v, f, w)
    left = x[:, 0] < 1.5
    assert np.abs(y[left] - x[left]).max() <= 1e-12
    assert np.abs(y[~left] - x[~left] - [0, 5, 0]).max() <= 1e-12


def test_float32_storage_is_rounded_float64():
    v, f = star_cage(14)
    x = inside_ball_points(np.random.default_rng(14), 100, 0.5)
    phi, psi = gcdeform.green_coordinates(x, v, f)
    phi32, psi32 = gcdeform.green_coordinates(x, v, f, dtype=np.float32)
    assert phi32.dtype == np.float32 and psi32.dtype == np.float32
    assert np.array_equal(phi32, phi.astype(np.float32))
    assert np.array_equal(psi32, psi.astype(np.float32))


def test_chunks_and_progress_do_not_change_results():
    v, f = star_cage(15)
    x = inside_ball_points(np.random.default_rng(15), 1000, 0.5)
    calls = []
    phi, psi = gcdeform.green3d.green_coordinates_3d(x, v, f, chunk_size=77, progress=lambda d, t: calls.append((d, t)))
    phi1, psi1 = gcdeform.green_coordinates(x, v, f)
    assert np.array_equal(phi, phi1) and np.array_equal(psi, psi1)
    assert calls[-1] == (1000, 1000) and len(calls) == 13


@pytest.mark.parametrize("bad, match", [
    (dict(points=np.zeros((3, 2))), "points must have shape"),
    (dict(points=np.array([[np.nan, 0, 0]])), "NaN"),
    (dict(faces=np.array([[0, 1, 2]] * 4)), "degenerate"),
    (dict(faces=np.array([[0, 1, 99]] * 4)), "indices"),
])
def test_bad_input_is_refused(bad, match):
    v, f = gcdeform.unit_cube()
    args = dict(points=np.full((1, 3), 0.5), vertices=v, faces=f)
    if "faces" in bad and bad["faces"].max() < 8:
        v2 = v.copy()
        v2[2] = v2[1]  # makes face [0,1,2] degenerate
        args["vertices"] = v2
    args.update(bad)
    with pytest.raises(ValueError, match=match):
        gcdeform.green_coordinates(args["points"], args["vertices"], args["faces"])


def test_import_compiles_nothing():
    import subprocess
    import sys

    code = ("import gcdeform, gcdeform.kernels.green3d as g, gcdeform.kernels.gradients3d as j, "
            "gcdeform.kernels.green2d as h, gcdeform.cli\n"
            "kernels = [g._kernel, g.vertex_stage, j._gradient_kernel, h._kernel]\n"
            "print(sum(len(k.signatures) for k in kernels))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "0"
