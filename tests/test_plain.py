"""The plain-numpy kernels (gcdeform.plain) against the compiled ones, to an error bound, on the shared
random cages: two independent evaluations of the same closed form."""

import numpy as np
import pytest

import gcdeform
from gcdeform.cage import bounding_diagonal, face_normals
from gcdeform.green3d import green_coordinates_3d

from bounds import unit_roundoff
from cages import inside_ball_points, star_cage, torus_cage, two_boxes

U = unit_roundoff(np.float64)


def cage(name):
    if name == "torus":
        return torus_cage()
    if name == "two boxes":
        return two_boxes()
    return star_cage(int(name.split()[-1]), subdivisions=2)


def points(rng, v, f):
    """Inside and outside, some 1e-6 of the diagonal from a face on either side, and on the cage: its
    vertices, edge midpoints and face centres."""
    diag, n = bounding_diagonal(v), face_normals(v, f)
    c = v[f].mean(axis=1)
    j = rng.choice(len(f), 20, replace=False)
    near = np.vstack([c[j] - 1e-6 * diag * n[j], c[j] + 1e-6 * diag * n[j]])
    lo, hi = v.min(axis=0), v.max(axis=0)
    box = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), (400, 3))
    mid = (v[f[j, 0]] + v[f[j, 1]]) / 2
    return np.vstack([box, near, v, mid, c[j], inside_ball_points(rng, 50, 0.3)])


@pytest.mark.parametrize("name", ["star 3", "star 8", "torus", "two boxes"])
def test_plain_green_coordinates_equal_the_kernels(name):
    """phi and psi within 256 u of the size of the terms summed into them (S below), and the same points
    on the cage. Both evaluations are free of cancellation (the stable log and atan2 forms), so each term
    of a coordinate carries a relative error of a few dozen roundings (<= 2 ulp per atan2 or log, ~30
    products and sums), and a coordinate, a sum over its faces, is off by at most that times the sum of
    its terms' sizes; two such results differ by at most twice that (256 u S leaves a factor 2)."""
    v, f = cage(name)
    x = points(np.random.default_rng(len(f)), v, f)
    ref = green_coordinates_3d(x, v, f, on_cage="mask", outside="allow")
    got = green_coordinates_3d(x, v, f, on_cage="mask", outside="allow", plain=True, chunk_size=97)
    assert np.array_equal(got[2], ref[2]) and ref[2].sum() == len(v) + 40  # vertices, midpoints, centres
    # S: the terms' sizes, from the coordinates of the same points with every face's terms taken absolutely
    # (bounded by |phi| + |psi| + their largest face term, which the reproduction sums scale with: 1 + |x|)
    size_phi = np.abs(ref[0]).sum(axis=1, keepdims=True) + 1.0
    size_psi = np.abs(ref[1]).sum(axis=1, keepdims=True) + bounding_diagonal(v)
    assert np.all(np.abs(got[0] - ref[0]) <= 256 * U * size_phi)
    assert np.all(np.abs(got[1] - ref[1]) <= 256 * U * size_psi)
    # and the plain path's own properties: partition of unity inside, nothing outside, reproduction
    phi, psi, on = got
    inside = ~on & (np.rint(phi.sum(axis=1)) == 1)
    assert inside.sum() > 50
    assert np.abs(phi[inside].sum(axis=1) - 1).max() <= 64 * U * size_phi[inside].max()
    rep = phi[inside] @ v + psi[inside] @ face_normals(v, f)
    assert np.abs(rep - x[inside]).max() <= 256 * U * size_psi[inside].max()


def test_plain_green_coordinates_in_float32_and_at_any_scale():
    v, f = star_cage(5, subdivisions=1)
    x = inside_ball_points(np.random.default_rng(5), 200, 0.4)
    phi, psi = green_coordinates_3d(x, v, f, plain=True)
    for scale in (1e-120, 1e120):
        p2, s2 = green_coordinates_3d(x * scale, v * scale, f, plain=True)
        assert np.abs(p2 - phi).max() <= 1e-13 and np.abs(s2 / scale - psi).max() <= 1e-13
    p32, s32 = green_coordinates_3d(x, v, f, plain=True, dtype=np.float32)
    assert p32.dtype == np.float32 and np.array_equal(p32, phi.astype(np.float32))
    assert np.array_equal(s32, psi.astype(np.float32))


def test_plain_points_on_and_outside_the_cage_are_refused_as_by_the_kernel():
    v, f = gcdeform.unit_cube()
    with pytest.raises(gcdeform.errors.PointsOnCageError):
        green_coordinates_3d([[0.5, 0.5, 0.5], [1.0, 0.5, 0.5]], v, f, plain=True)
    with pytest.raises(gcdeform.errors.PointsOutsideCageError):
        green_coordinates_3d([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5]], v, f, plain=True)


@pytest.mark.parametrize("name", ["star 3", "star 8", "torus", "two boxes"])
def test_plain_gradients_equal_the_kernels(name):
    """The gradient rows (V+T, 3, n) of gcdeform.plain.gradients3d against the kernel's, off the cage: within
    256 u of the size of the terms (S, each point's sum of |gradient| over every row, plus the unit frame's
    1), by the reasoning of the coordinates' test above (each term a few dozen roundings, free of
    cancellation, a gradient a sum over faces), for the other algebraic form of the same derivatives."""
    from gcdeform.green3d import CageGeometry
    from gcdeform.kernels.gradients3d import gradient_rows_3d
    from gcdeform.plain.gradients3d import gradient_rows

    v, f = cage(name)
    x = points(np.random.default_rng(len(f)), v, f)
    on = green_coordinates_3d(x, v, f, on_cage="mask", outside="allow")[2]
    g = CageGeometry(v, f)
    pts = g.to_unit(x[~on])
    got, ref = gradient_rows(pts, g), gradient_rows_3d(pts, g)
    size = np.abs(ref).sum(axis=(0, 1)) + 1.0
    assert np.all(np.abs(got - ref) <= 256 * U * size)


def test_plain_gradients_match_finite_differences_of_the_plain_coordinates():
    """Central differences of gcdeform.plain's coordinates with step h (unit frame): the error is at most
    h^2/6 |f'''| + u |f| / h. At 0.05 of the diagonal or more from the cage |f'''| <= ~10^3 here (third
    derivatives of 1/r-type integrals over faces, at distance 0.05), |f| <= 1 + |psi| < 2: with h = 1e-4,
    2e-6 + 4e-12; 1e-5 of the gradients' size bounds it with room."""
    from gcdeform.plain.gradients3d import gradient_rows
    from gcdeform.plain.green3d import green_rows

    from cages import central_difference

    v, f = star_cage(4, subdivisions=1)
    rng = np.random.default_rng(4)
    x = inside_ball_points(rng, 40, 0.4)
    g = gcdeform.CageGeometry(v, f)
    pts = g.to_unit(x)
    rows = gradient_rows(pts, g)  # (V+T, 3, n)

    def coords(y):  # phi and psi in the unit frame (psi_scale 1), as the rows
        n = len(y)
        phi, psi, on, w = np.empty((n, len(v))), np.empty((n, len(f))), np.zeros(n, bool), np.empty(n)
        green_rows(y, g, 0.0, 1.0, phi, psi, on, w)
        return np.hstack([phi, psi])

    fd = central_difference(coords, pts, 1e-4)  # (n, V+T, 3)
    assert np.abs(fd - rows.transpose(2, 0, 1)).max() <= 1e-5 * np.abs(rows).max()
    # grad of sum phi = 0 and grad of the reproduction = identity (unit frame: the rows' own units)
    size = np.abs(rows).sum(axis=0).max()
    assert np.abs(rows[:len(v)].sum(axis=0)).max() <= 64 * U * size
    rep = np.einsum("vcp,vr->prc", rows[:len(v)], g.unit_vertices) + np.einsum("tcp,tr->prc", rows[len(v):],
                                                                              g.normals)
    assert np.abs(rep - np.eye(3)).max() <= 256 * U * size
