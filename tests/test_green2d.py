"""2D Green Coordinates: the closed form, its gradients and the Jacobian against their defining properties."""

import numpy as np
import pytest

import gcdeform
from gcdeform.arrays import bounding_diagonal
from gcdeform.deformation import edge_normals_2d
from gcdeform.errors import CageError, PointsOnCageError
from gcdeform.green2d import green_coordinates_2d, jacobian_2d, polygon_edges

from cages import (
    central_difference,
    distance_to_edges,
    inside_polygon,
    random_rotation_2d,
    star_polygon,
)
from quadrature import green_coordinates_quadrature_2d

pytestmark = pytest.mark.usefixtures("compiled")  # the kernel (test_plain holds gcdeform.plain to it)


def reproduce(phi, psi, v, e):
    return phi @ v + psi @ edge_normals_2d(v, e)


def holed_polygon(seed, n_outer=32, n_hole=12):
    """A star polygon (CCW) with a star-shaped hole (CW) around (0.1, -0.05)."""
    outer = star_polygon(seed, n_outer, spread=0.3)
    hole = star_polygon(seed + 100, n_hole, spread=0.3, center=(0.1, -0.05), radius=0.3)[::-1]
    return [outer, hole]


def sample(rng, v, e, n, margin, pad=0.3):
    """Random points in the padded bounding box, at least margin x diag from the cage: (inside, outside)."""
    diag = bounding_diagonal(v)
    lo, hi = v.min(0) - pad * diag, v.max(0) + pad * diag
    x = rng.uniform(lo, hi, (n, 2))
    x = x[distance_to_edges(x, v, e) >= margin * diag]
    ins = inside_polygon(x, v, e)
    return x[ins], x[~ins]


def test_unit_square_reference_values():
    # shared/spec/green-coordinates.md, "2D closed form"
    phi, psi = gcdeform.green_coordinates([[0.3, 0.6]], [[0, 0], [1, 0], [1, 1], [0, 1]])
    ref_phi = [0.260890174086086, 0.186775213781019, 0.213652575293367, 0.338682036839528]
    ref_psi = [0.060664641089054, 0.043842665485469, 0.108330028956159, 0.144270454559855]
    np.testing.assert_allclose(phi[0], ref_phi, rtol=0, atol=1e-14)
    np.testing.assert_allclose(psi[0], ref_psi, rtol=0, atol=1e-14)


def quadrature_points(rng, v, e):
    """Interior and exterior points: random ones, ones exactly 1e-3 x diag from edges, far ones."""
    diag = bounding_diagonal(v)
    ins, out = sample(rng, v, e, 60, 1e-3)
    n = edge_normals_2d(v, e)
    j = rng.choice(len(e), 3, replace=False)
    mid = 0.5 * (v[e[j, 0]] + v[e[j, 1]])
    far = rng.normal(size=(2, 2))
    far *= (20.0 * diag / np.linalg.norm(far, axis=1))[:, None]
    ins = np.vstack([ins[:4], mid - 1e-3 * diag * n[j]])
    out = np.vstack([out[:4], mid + 1e-3 * diag * n[j], far])
    return np.vstack([ins, out]), len(ins)


@pytest.mark.parametrize("case", ["star0", "star1", "hole2"])
def test_agrees_with_quadrature(case):
    seed = int(case[-1])
    rng = np.random.default_rng(seed)
    loops = holed_polygon(seed, 12, 6) if case.startswith("hole") else star_polygon(seed, 12)
    v, e = polygon_edges(loops)
    x, n_in = quadrature_points(rng, v, e)
    assert np.all(inside_polygon(x[:n_in], v, e)) and not np.any(inside_polygon(x[n_in:], v, e))
    phi, psi = gcdeform.green_coordinates(x, loops, outside="allow")
    phi_q, psi_q = green_coordinates_quadrature_2d(x, v, e)
    assert np.abs(phi - phi_q).max() <= 1e-12
    assert np.abs(psi - psi_q).max() <= 1e-12
    # the quadrature itself reproduces: the test points are where we think
    assert np.allclose(phi_q[:n_in].sum(1), 1.0, atol=1e-12)
    assert np.allclose(phi_q[n_in:].sum(1), 0.0, atol=1e-12)


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_partition_of_unity_and_linear_reproduction(seed):
    rng = np.random.default_rng(seed)
    v, e = polygon_edges(star_polygon(seed, 64))
    diag = bounding_diagonal(v)
    ins, _ = sample(rng, v, e, 2000, 1e-3, pad=0.0)
    _, out = sample(rng, v, e, 2000, 1e-3, pad=2.0)
    assert len(ins) > 500 and len(out) > 1000
    phi, psi = green_coordinates_2d(ins, v, e)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, e) - ins).max() / diag <= 1e-12
    phi, psi = green_coordinates_2d(out, v, e, outside="allow")
    assert np.abs(phi.sum(1)).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, e)).max() / diag <= 1e-12


def test_far_away_points_keep_their_precision():
    # far from the cage phi and psi are small differences of larger terms (log1p form of Lambda)
    v, e = polygon_edges(star_polygon(6, 256))
    diag = bounding_diagonal(v)
    d = np.random.default_rng(6).normal(size=(20, 2))
    x = d / np.linalg.norm(d, axis=1, keepdims=True) * np.logspace(1, 4, 20)[:, None] * diag
    phi, psi = green_coordinates_2d(x, v, e, outside="allow")
    assert np.abs(phi.sum(1)).max() <= 1e-13
    assert np.abs(reproduce(phi, psi, v, e)).max() / diag <= 1e-12
    phi_q, psi_q = green_coordinates_quadrature_2d(x[::4], v, e)
    assert np.abs(phi[::4] - phi_q).max() <= 1e-14
    assert np.abs(psi[::4] - psi_q).max() <= 1e-14


def test_polygon_with_a_hole():
    rng = np.random.default_rng(7)
    loops = holed_polygon(7)
    v, e = polygon_edges(loops)
    diag = bounding_diagonal(v)
    ins, out = sample(rng, v, e, 3000, 1e-3)
    in_hole = out[np.linalg.norm(out - [0.1, -0.05], axis=1) < 0.3 * 0.7]
    assert len(ins) > 400 and len(in_hole) > 20
    phi, psi = gcdeform.green_coordinates(ins, loops)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, e) - ins).max() / diag <= 1e-12
    for x in (in_hole, out):
        phi, psi = gcdeform.green_coordinates(x, loops, outside="allow")
        assert np.abs(phi.sum(1)).max() <= 1e-12
        assert np.abs(reproduce(phi, psi, v, e)).max() / diag <= 1e-12


def test_explicit_edges_and_relabelling():
    rng = np.random.default_rng(8)
    loops = holed_polygon(8, 16, 8)
    v, e = polygon_edges(loops)
    x, _ = sample(rng, v, e, 200, 1e-3)
    phi, psi = gcdeform.green_coordinates(x, loops)
    phi1, psi1 = gcdeform.green_coordinates(x, v, e)
    assert np.array_equal(phi, phi1) and np.array_equal(psi, psi1)
    pv = rng.permutation(len(v))  # new vertex k is old vertex pv[k]
    pe = rng.permutation(len(e))
    phi2, psi2 = gcdeform.green_coordinates(x, v[pv], np.argsort(pv)[e[pe]])
    assert np.abs(phi2 - phi[:, pv]).max() <= 1e-14
    assert np.abs(psi2 - psi[:, pe]).max() <= 1e-14


@pytest.mark.parametrize("seed", [9, 10])
def test_similarity_invariance(seed):
    rng = np.random.default_rng(seed)
    loops = holed_polygon(seed)
    v, e = polygon_edges(loops)
    x, _ = sample(rng, v, e, 500, 1e-3)
    phi, psi = green_coordinates_2d(x, v, e)
    rot, c, t = random_rotation_2d(rng), rng.uniform(0.2, 5.0), rng.normal(size=2) * 10
    w = c * v @ rot.T + t
    expect = c * x @ rot.T + t
    y = gcdeform.deform(phi, psi, v, e, w)
    assert np.abs(y - expect).max() / (c * bounding_diagonal(v)) <= 1e-12
    # a stack of poses gives the same as one at a time
    ys = gcdeform.deform(phi, psi, v, e, np.stack([w, v]))
    assert ys.shape == (2, len(x), 2)
    assert np.abs(ys[0] - y).max() <= 1e-13 * c and np.abs(ys[1] - x).max() <= 1e-12
    # the coordinates themselves do not change when the cage and the points move together
    phi2, psi2 = green_coordinates_2d(expect, w, e)
    assert np.abs(phi2 - phi).max() <= 1e-12
    # psi scales like a length up to the log: psi(c x; c P) = c (psi - |e_j| log(c) / 2pi), a
    # term that F does not see since sum_j |e_j| n_j = 0 on a closed cage
    length = np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)
    assert np.abs(psi2 / c - (psi - length * np.log(c) / (2 * np.pi))).max() <= 1e-12


def test_not_affine_invariant():
    # by design: a shear of the cage is not reproduced (shape preservation)
    rng = np.random.default_rng(11)
    v, e = polygon_edges(star_polygon(11))
    x, _ = sample(rng, v, e, 100, 1e-2)
    phi, psi = green_coordinates_2d(x, v, e)
    shear = np.array([[1, 0.8], [0, 1]])
    assert np.abs(gcdeform.deform(phi, psi, v, e, v @ shear.T) - x @ shear.T).max() > 1e-3


def near_points(v, e, delta):
    """Points at ~delta x diag from edge midpoints (along the normal), vertices (along the ray
    from the star centre) and vertices along the line of an edge, on both sides."""
    diag = bounding_diagonal(v)
    n = edge_normals_2d(v, e)
    mid = 0.5 * (v[e[:, 0]] + v[e[:, 1]])
    u = v[e[:, 0]] - v[e[:, 1]]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)
    step = delta * diag
    return np.vstack([mid - step * n, mid + step * n, v - step * radial, v + step * radial,
                      v[e[:, 0]] + step * u, v[e[:, 1]] - step * u])


@pytest.mark.parametrize("delta", [1e-6, 1e-9])
@pytest.mark.parametrize("offset", [0.0, 1e3])
def test_near_the_cage(delta, offset):
    # the cage far from the origin too: x - eta is then exact only near x (Sterbenz)
    v0, e = polygon_edges(star_polygon(12, 48))
    diag = bounding_diagonal(v0)
    x = near_points(v0, e, delta) + offset
    v = v0 + offset
    ins = inside_polygon(x - offset, v0, e)
    assert 0.2 < ins.mean() < 0.8
    phi, psi, dphi, dpsi = green_coordinates_2d(x, v, e, gradients=True, outside="allow")
    for a in (phi, psi, dphi, dpsi):
        assert np.all(np.isfinite(a))
    # measured: ~5e-16 at both distances (the brief asked for 1e-7)
    assert np.abs(phi.sum(1) - ins).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, e) - ins[:, None] * x).max() / diag <= 1e-12


def test_points_on_the_cage_are_reported():
    loops = holed_polygon(13, 16, 8)
    v, e = polygon_edges(loops)
    diag = bounding_diagonal(v)
    rng = np.random.default_rng(13)
    good, _ = sample(rng, v, e, 100, 1e-2)
    n = edge_normals_2d(v, e)
    on = np.vstack([v[3], 0.5 * (v[e[5, 0]] + v[e[5, 1]]),
                    0.3 * v[e[7, 0]] + 0.7 * v[e[7, 1]] + 1e-14 * diag * n[7],
                    v[20], 0.5 * (v[e[18, 0]] + v[e[18, 1]])])  # the last two on the hole
    x = np.vstack([good[:4], on, good[4:10]])
    with pytest.raises(PointsOnCageError) as err:
        green_coordinates_2d(x, loops)
    assert list(err.value.indices) == [4, 5, 6, 7, 8]
    phi, psi, dphi, dpsi, mask = green_coordinates_2d(x, loops, on_cage="mask", gradients=True)
    assert list(np.flatnonzero(mask)) == [4, 5, 6, 7, 8]
    for a in (phi, psi, dphi, dpsi):
        assert np.all(a[mask] == 0) and np.all(np.isfinite(a))
    assert np.abs(phi[~mask].sum(1) - 1).max() <= 1e-12


def random_deformation(rng, v, amount=0.08):
    """Every vertex moved independently, then a random similarity (not a similarity overall)."""
    w = v + amount * bounding_diagonal(v) * rng.normal(size=v.shape)
    return rng.uniform(0.5, 2.0) * w @ random_rotation_2d(rng).T + rng.normal(size=2)


@pytest.mark.parametrize("seed", [14, 15, 16])
def test_jacobian_is_conformal(seed):
    rng = np.random.default_rng(seed)
    loops = holed_polygon(seed) if seed == 16 else star_polygon(seed, 40)
    v, e = polygon_edges(loops)
    diag = bounding_diagonal(v)
    ins, out = sample(rng, v, e, 2000, 1e-3)
    x = np.vstack([ins, out[:100]])
    phi, psi, dphi, dpsi = green_coordinates_2d(x, v, e, gradients=True, outside="allow")
    w = random_deformation(rng, v)
    jac = jacobian_2d(dphi, dpsi, v, e, w)
    size = np.linalg.norm(jac, axis=(1, 2))
    # J = [[a, -b], [b, a]]
    assert np.abs(jac[:, 0, 0] - jac[:, 1, 1]).max() <= 1e-9 * size.min()
    assert np.abs(jac[:, 0, 1] + jac[:, 1, 0]).max() <= 1e-9 * size.min()
    sv = np.linalg.svd(jac, compute_uv=False)
    assert np.abs(sv[:, 0] / sv[:, 1] - 1).max() <= 1e-9
    # it is the Jacobian of the deformation (finite differences of deform)
    h = 1e-5 * diag

    def f(y):
        return gcdeform.deform(*green_coordinates_2d(y, v, e), v, e, w)

    far = np.flatnonzero(distance_to_edges(ins, v, e) >= 2e-2 * diag)[:200]
    fd = central_difference(f, ins[far], h)
    assert np.abs(fd - jac[far]).max() <= 1e-6 * size[far].max()
    # the deformation is far from a similarity: the Jacobian varies a lot over the cage
    assert np.ptp(size) > 0.1 * size.mean()
    # the measure can fail: keeping the rest normals (a wrong basis) is visibly not conformal
    wrong = np.concatenate([w, gcdeform.scale_factors(v, e, w)[:, None] * edge_normals_2d(v, e)])
    jw = np.einsum("kd,nke->nde", wrong, np.concatenate([dphi, dpsi], axis=1))
    svw = np.linalg.svd(jw, compute_uv=False)
    assert np.abs(svw[:, 0] / svw[:, 1] - 1).max() > 1e-2


def test_jacobian_of_a_stack_and_of_similarities():
    rng = np.random.default_rng(17)
    v, e = polygon_edges(star_polygon(17, 20))
    x, _ = sample(rng, v, e, 200, 1e-3)
    _, _, dphi, dpsi = green_coordinates_2d(x, v, e, gradients=True)
    rot, c = random_rotation_2d(rng), 1.7
    w = random_deformation(rng, v)
    js = jacobian_2d(dphi, dpsi, v, e, np.stack([w, c * v @ rot.T + 3.0]))
    assert js.shape == (2, len(x), 2, 2)
    assert np.array_equal(js[0], jacobian_2d(dphi, dpsi, v, e, w))
    assert np.abs(js[1] - c * rot).max() <= 1e-12 * c
    assert np.abs(jacobian_2d(dphi, dpsi, v, e, v) - np.eye(2)).max() <= 1e-12


@pytest.mark.parametrize("seed", [18, 19])
def test_gradients_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    loops = holed_polygon(seed, 16, 8)
    v, e = polygon_edges(loops)
    diag = bounding_diagonal(v)
    ins, out = sample(rng, v, e, 400, 2e-2)
    x = np.vstack([ins[:30], out[:20]])
    phi, psi, dphi, dpsi = green_coordinates_2d(x, v, e, gradients=True, outside="allow")
    p0, s0 = green_coordinates_2d(x, v, e, outside="allow")
    assert np.array_equal(phi, p0) and np.array_equal(psi, s0)
    h = 1e-6 * diag
    fd_phi = central_difference(lambda y: green_coordinates_2d(y, v, e, outside="allow")[0], x, h)
    fd_psi = central_difference(lambda y: green_coordinates_2d(y, v, e, outside="allow")[1], x, h)
    for fd, an in ((fd_phi, dphi), (fd_psi, dpsi)):
        scale = np.abs(an).max(axis=(1, 2), keepdims=True)  # per point
        assert np.abs(fd - an).max(axis=(1, 2), keepdims=True).max() <= 1e-6 * scale.min()
        assert np.all(np.abs(fd - an) <= 1e-6 * scale)


def test_float32_storage_is_rounded_float64():
    rng = np.random.default_rng(20)
    v, e = polygon_edges(star_polygon(20))
    x, _ = sample(rng, v, e, 200, 1e-3)
    r64 = green_coordinates_2d(x, v, e, gradients=True)
    r32 = green_coordinates_2d(x, v, e, gradients=True, dtype=np.float32)
    for a, b in zip(r64, r32, strict=True):
        assert b.dtype == np.float32 and np.array_equal(b, a.astype(np.float32))


def test_chunks_and_progress_do_not_change_results():
    rng = np.random.default_rng(21)
    v, e = polygon_edges(star_polygon(21))
    x = rng.uniform(-0.4, 0.4, (1000, 2))
    calls = []
    r = green_coordinates_2d(x, v, e, gradients=True, chunk_size=77,
                             progress=lambda d, t: calls.append((d, t)))
    r1 = green_coordinates_2d(x, v, e, gradients=True)
    assert all(np.array_equal(a, b) for a, b in zip(r, r1, strict=True))
    assert calls[-1] == (1000, 1000) and len(calls) == 13


def test_polygon_edges():
    v, e = polygon_edges([np.zeros((3, 2)) + [[0, 0], [1, 0], [0, 1]], [[5, 5], [6, 5], [6, 6], [5, 6]]])
    assert v.shape == (7, 2) and v[3].tolist() == [5, 5]
    assert e.tolist() == [[0, 1], [1, 2], [2, 0], [3, 4], [4, 5], [5, 6], [6, 3]]
    v1, e1 = polygon_edges([[0, 0], [1, 0], [0, 1]])
    assert e1.tolist() == [[0, 1], [1, 2], [2, 0]]


SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]


@pytest.mark.parametrize("kwargs, match", [
    (dict(points=np.zeros((3, 3))), "points must have shape"),
    (dict(points=np.array([[np.nan, 0.0]])), "NaN"),
    (dict(vertices=[[0, 0], [1, 0], [1, np.inf], [0, 1]]), "NaN or inf"),
    (dict(vertices=SQUARE[::-1]), "counter-clockwise"),
    (dict(vertices=SQUARE + [[0.0, 0.0]]), "zero-length"),
    (dict(vertices=SQUARE, edges=[[0, 1], [1, 2], [2, 3]]), "not closed"),
    (dict(vertices=SQUARE, edges=[[0, 1], [1, 2], [2, 3], [3, 9]]), "indices"),
    (dict(vertices=[SQUARE], edges=[[0, 1], [1, 2], [2, 3], [3, 0]]), "not both"),
    (dict(vertices=[[0, 0], [1, 0]]), "V>=3"),
    (dict(on_cage="ignore"), "on_cage"),
])
def test_bad_input_is_refused(kwargs, match):
    args = dict(points=np.full((1, 2), 0.5), vertices=SQUARE, edges=None)
    args.update(kwargs)
    extra = {"on_cage": args.pop("on_cage")} if "on_cage" in args else {}
    with pytest.raises(ValueError, match=match):
        gcdeform.green_coordinates(args["points"], args["vertices"], args["edges"], **extra)


def test_cage_error_and_exports():
    assert issubclass(CageError, ValueError)
    assert gcdeform.PointsOnCageError is PointsOnCageError
    for name in ("polygon_edges",):
        assert name in gcdeform.__all__ and callable(getattr(gcdeform, name))
    for name in ("green_coordinates_2d", "CageGeometry2D", "jacobian_2d"):  # the top level takes 2D cages
        assert name not in gcdeform.__all__ and callable(getattr(gcdeform.green2d, name))
    # a precomputed cage gives the same
    x = [[0.3, 0.6], [0.9, 0.1]]
    g = gcdeform.green2d.CageGeometry2D(SQUARE)
    a, b = gcdeform.green2d.green_coordinates_2d(x, None, cage=g), gcdeform.green2d.green_coordinates_2d(x, SQUARE)
    assert all(np.array_equal(p, q) for p, q in zip(a, b, strict=True))


@pytest.mark.parametrize("delta", [1e-6, 1e-9])
def test_values_near_the_cage_agree_with_quadrature(delta):
    # the individual coordinates, not only their sums, stay accurate next to edges and vertices
    v, e = polygon_edges(star_polygon(22, 16))
    x = near_points(v, e, delta)[::5]
    phi, psi = green_coordinates_2d(x, v, e, outside="allow")
    phi_q, psi_q = green_coordinates_quadrature_2d(x, v, e)
    assert np.abs(phi - phi_q).max() <= 1e-14  # measured: 2e-16
    assert np.abs(psi - psi_q).max() <= 1e-14


def test_two_components():
    square = np.array(SQUARE)
    loops = [square, square + [2.0, 0.0]]
    v, e = polygon_edges(loops)
    rng = np.random.default_rng(23)
    x = rng.uniform(0.05, 0.95, (100, 2)) + np.where(rng.random(100) < 0.5, 2.0, 0.0)[:, None] * [1, 0]
    phi, psi = gcdeform.green_coordinates(x, loops)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(reproduce(phi, psi, v, e) - x).max() <= 1e-12
    # moving one square leaves the points of the other where they are
    w = v.copy()
    w[4:] += [0.0, 5.0]
    y = gcdeform.deform(phi, psi, v, e, w)
    left = x[:, 0] < 1.5
    assert np.abs(y[left] - x[left]).max() <= 1e-12
    assert np.abs(y[~left] - x[~left] - [0, 5]).max() <= 1e-12
