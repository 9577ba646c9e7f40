"""Green Coordinates of bilinear quads: the adaptive kernel against its defining properties
(shared/spec/triquad-green-coordinates.md) and an independent brute-force quadrature."""

import numpy as np
import pytest

import gcdeform
from gcdeform.arrays import bounding_diagonal, face_normals
from gcdeform.green3d import green_coordinates_3d
from gcdeform.kernels.bilinear import (
    QuadGeometry,
    bilinear_coordinates,
    bilinear_gradients,
    corner_normals,
    folded_quads,
    stretch_factors,
)

from cages import (
    central_difference,
    inside_ball_points,
    mirror_pulled_cube,
    mixed_cage,
    quad_signed_volume,
    random_rotation,
    star_cage,
    star_quad_cage,
    twisted_cube,
)

DISTANCES = (1e-3, 1e-6, 1e-9)


def unit_cube():
    return gcdeform.unit_cube(quads=True)


CAGES = {"cube": unit_cube, "twisted": twisted_cube, "star": lambda: star_quad_cage(5)}


# ---------------------------------------------------------------- independent helpers (plain numpy)


def patch(v, quad, u, w):
    """x(u, w), x_u x x_v (M,3) of one quad at parameters (M,), straight from the corners."""
    a, b, c, d = v[quad]
    u, w = u[:, None], w[:, None]
    x = (1 - u) * (1 - w) * a + u * (1 - w) * b + u * w * c + (1 - u) * w * d
    xu = (1 - w) * (b - a) + w * (c - d)
    xv = (1 - u) * (d - a) + u * (c - b)
    return x, np.cross(xu, xv)


def brute_force(points, v, quads, cells=48, order=8):
    """phi (N,V), psi (N,4Q) by a composite order x order Gauss-Legendre rule on a uniform
    cells x cells grid of the unit square: for points well away from the quads."""
    t, s = np.polynomial.legendre.leggauss(order)
    g = (np.arange(cells)[:, None] + 0.5 * (t + 1.0)[None]).ravel() / cells
    gw = np.tile(0.5 * s, cells) / cells
    u, w = np.repeat(g, len(g)), np.tile(g, len(g))
    wt = np.repeat(gw, len(g)) * np.tile(gw, len(g))
    hats = np.stack([(1 - u) * (1 - w), u * (1 - w), u * w, (1 - u) * w], axis=1)
    phi = np.zeros((len(points), len(v)))
    psi = np.zeros((len(points), 4 * len(quads)))
    for qi, quad in enumerate(quads):
        x, n = patch(v, quad, u, w)
        for p, eta in enumerate(points):
            r = x - eta
            dist = np.linalg.norm(r, axis=1)
            kphi = np.einsum("ij,ij->i", r, n) / dist**3 * wt / (4 * np.pi)
            kpsi = wt / dist / (4 * np.pi)
            np.add.at(phi[p], quad, kphi @ hats)
            psi[p, 4 * qi:4 * qi + 4] = kpsi @ hats
    return phi, psi


def normals_of(v, quads):
    return corner_normals(v, quads).reshape(-1, 3)


def reproduction_error(phi, psi, v, quads, pts):
    return np.linalg.norm(phi @ v + psi @ normals_of(v, quads) - pts, axis=1)


def inward_unit_normal(v, quad, u, w):
    _, n = patch(v, quad, np.atleast_1d(u), np.atleast_1d(w))
    return -n[0] / np.linalg.norm(n[0])


def near_points(v, quads, rng, dist, count=4):
    """Points at ``dist`` from a quad's inside (along its normal), from an edge and from a
    corner (towards the centre of the cage: star-shaped cages), ``count`` of each."""
    centre = 0.5 * (v.min(0) + v.max(0))
    out = []
    for _ in range(count):
        qi = rng.integers(len(quads))
        u, w = rng.uniform(0.2, 0.8, 2)
        x, _ = patch(v, quads[qi], np.array([u]), np.array([w]))
        out.append(x[0] + dist * inward_unit_normal(v, quads[qi], u, w))
        # an edge point and a corner
        u, w = rng.uniform(0.1, 0.9), 0.0
        x, _ = patch(v, quads[qi], np.array([u]), np.array([w]))
        for p in (x[0], v[quads[qi, rng.integers(4)]]):
            d = centre - p
            out.append(p + dist * d / np.linalg.norm(d))
    return np.array(out)


def test_test_cages_are_outward():
    for make in CAGES.values():
        v, q = make()
        assert quad_signed_volume(v, q) > 0


# ---------------------------------------------------------------- the tables


def test_corner_normals_are_the_bilinear_normal_field():
    v, q = twisted_cube()
    rng = np.random.default_rng(0)
    u, w = rng.random(50), rng.random(50)
    nk = corner_normals(v, q)
    hats = np.stack([(1 - u) * (1 - w), u * (1 - w), u * w, (1 - u) * w], axis=1)
    for qi in range(len(q)):
        _, n = patch(v, q[qi], u, w)
        np.testing.assert_allclose(hats @ nk[qi], n, rtol=0, atol=1e-14)
    # finite differences of x(u, v): the field is x_u x x_v
    h = 1e-6
    x = lambda a, b: patch(v, q[1], np.array([a]), np.array([b]))[0][0]  # noqa: E731
    fd = np.cross((x(0.3 + h, 0.6) - x(0.3 - h, 0.6)) / (2 * h), (x(0.3, 0.6 + h) - x(0.3, 0.6 - h)) / (2 * h))
    np.testing.assert_allclose(patch(v, q[1], np.array([0.3]), np.array([0.6]))[1][0], fd,
                               atol=1e-8)
    # a stack of cages, and a planar parallelogram: four equal corners
    assert corner_normals(np.stack([v, 2 * v]), q).shape == (2, 6, 4, 3)
    vc, qc = unit_cube()
    nc = corner_normals(vc, qc)
    np.testing.assert_array_equal(nc, np.repeat(nc[:, :1], 4, axis=1))


def test_folded_quads():
    v, q = unit_cube()
    assert folded_quads(v, q).size == 0
    v = v.copy()
    v[6] = [0.2, 0.2, 1.0]  # corner c of the top quad pulled across its diagonal bd
    assert 1 in folded_quads(v, q).tolist()


def test_stretch_factors_identity_and_similarity():
    v, q = star_quad_cage(1)
    np.testing.assert_allclose(stretch_factors(v, v, q), 1.0, rtol=0, atol=1e-13)
    rng = np.random.default_rng(1)
    stack = np.stack([2.7 * v @ random_rotation(rng).T + 1.0, 0.5 * v])
    s = stretch_factors(v, stack, q)
    assert s.shape == (2, len(q), 4)
    np.testing.assert_allclose(s[0], 1 / 2.7, rtol=1e-13)
    np.testing.assert_allclose(s[1], 2.0, rtol=1e-13)
    # a non-similarity stretches corners differently
    assert np.ptp(stretch_factors(v, v * [1.0, 1.0, 2.0], q)) > 0.1


# ---------------------------------------------------------------- the coordinates


@pytest.mark.parametrize("name", ["twisted", pytest.param("star", marks=pytest.mark.slow)])  # star: ~8 s
def test_agrees_with_brute_force(name):
    v, q = CAGES[name]()
    rng = np.random.default_rng(3)
    diag = bounding_diagonal(v)
    pts = inside_ball_points(rng, 3, 0.2 * diag) + 0.5 * (v.min(0) + v.max(0))
    pts = np.vstack([pts, near_points(v, q, rng, 0.1 * diag, count=1)])
    phi, psi, on = bilinear_coordinates(pts, v, q)
    phi_b, psi_b = brute_force(pts, v, q)
    assert not on.any()
    assert np.abs(phi - phi_b).max() <= 1e-11  # the bound, per corner (measured: 5e-14)
    assert np.abs(psi - psi_b).max() <= 1e-11 / diag
    # and the reference itself reproduces: the points are where we think
    assert reproduction_error(phi_b, psi_b, v, q, pts).max() <= 1e-9 * diag


@pytest.mark.parametrize("name", list(CAGES))
def test_partition_of_unity_and_reproduction(name):
    v, q = CAGES[name]()
    rng = np.random.default_rng(7)
    diag = bounding_diagonal(v)
    centre = 0.5 * (v.min(0) + v.max(0))
    pts = [inside_ball_points(rng, 20, 0.15 * diag) + centre]
    pts += [near_points(v, q, rng, d * diag) for d in DISTANCES]
    pts = np.vstack(pts)
    phi, psi, on = bilinear_coordinates(pts, v, q)
    assert not on.any()
    assert np.abs(phi.sum(1) - 1).max() <= 1e-10
    assert reproduction_error(phi, psi, v, q, pts).max() <= 1e-10 * diag
    # outside, both sums vanish
    far = centre + diag * np.array([[1.5, 0.2, 0.1], [0.0, -2.0, 0.3]])
    phi, psi, _ = bilinear_coordinates(far, v, q)
    assert np.abs(phi.sum(1)).max() <= 1e-10
    assert np.abs(phi @ v + psi @ normals_of(v, q)).max() <= 1e-10 * diag


@pytest.mark.parametrize("dist, bound", [(None, 1e-10), (1e-3, 1e-10), (1e-6, 1e-10), (1e-9, 1e-8)])
def test_mixed_cage(dist, bound):
    # at 1e-9 x diag from an edge or corner the triangle kernel's own error is ~3e-9 (measured on
    # all-triangle cages: h = e.n is rounded absolutely), hence the wider bound there
    v, q, t = mixed_cage(4)
    rng = np.random.default_rng(4)
    diag = bounding_diagonal(v)
    pts = inside_ball_points(rng, 20, 0.25 * diag) if dist is None else near_points(v, q, rng, dist * diag, 8)
    phi_q, psi_q, on = bilinear_coordinates(pts, v, q)
    phi_t, psi_t, on_t = green_coordinates_3d(pts, v, t, on_cage="mask", outside="allow")
    assert not on.any() and not on_t.any()
    phi = phi_q + phi_t
    assert np.abs(phi.sum(1) - 1).max() <= bound
    err = phi @ v + psi_q @ normals_of(v, q) + psi_t @ face_normals(v, t) - pts
    assert np.linalg.norm(err, axis=1).max() <= bound * diag
    # the quads alone do not close the surface: their part is not a partition of unity
    assert np.abs(phi_q.sum(1) - 1).max() > 1e-3


def test_degenerate_quad_is_the_triangle():
    v, f = star_cage(2, subdivisions=0)
    quads = f[:, [0, 1, 2, 2]]
    rng = np.random.default_rng(2)
    diag = bounding_diagonal(v)
    nrm = face_normals(v, f)
    c = v[f].mean(1)
    pts = np.vstack([inside_ball_points(rng, 5, 0.3), c[:4] - 1e-3 * diag * nrm[:4], c[4:6] - 1e-8 * diag * nrm[4:6]])
    phi, psi, on = bilinear_coordinates(pts, v, quads)
    phi_t, psi_t = green_coordinates_3d(pts, v, f)
    assert not on.any()
    np.testing.assert_allclose(phi, phi_t, rtol=0, atol=1e-10)
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    psi4 = psi.reshape(len(pts), -1, 4)
    np.testing.assert_allclose((psi4[..., 0] + psi4[..., 1]) * area2, psi_t, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ["twisted", "star"])
def test_similarity_is_exact_with_sigma(name):
    v, q = CAGES[name]()
    rng = np.random.default_rng(11)
    diag = bounding_diagonal(v)
    centre = 0.5 * (v.min(0) + v.max(0))
    pts = np.vstack([inside_ball_points(rng, 10, 0.15 * diag) + centre, near_points(v, q, rng, 1e-6 * diag)])
    phi, psi, _ = bilinear_coordinates(pts, v, q)
    rot, c, shift = random_rotation(rng), 2.7, np.array([0.3, -1.0, 2.0])
    moved = c * v @ rot.T + shift
    sigma = stretch_factors(v, moved, q).reshape(-1)
    n_moved = normals_of(moved, q)
    target = c * pts @ rot.T + shift
    exact = phi @ moved + psi @ (sigma[:, None] * n_moved)
    assert np.linalg.norm(exact - target, axis=1).max() <= 1e-10 * c * diag
    plain = phi @ moved + psi @ n_moved
    assert np.linalg.norm(plain - target, axis=1).max() >= 1e-2 * c * diag


def test_mirror_symmetry():
    v, q, perm = mirror_pulled_cube()
    mirror = lambda x: x * [-1.0, 1.0, 1.0] + [1.0, 0.0, 0.0]  # noqa: E731
    np.testing.assert_array_equal(mirror(v), v[perm])
    # the column of quad corner (q, k) under the mirror: the corner of the mirrored quad at perm[vertex]
    sets = [frozenset(x) for x in q]
    cols = np.empty(4 * len(q), dtype=np.int64)
    for qi, quad in enumerate(q):
        qm = sets.index(frozenset(perm[quad]))
        for k in range(4):
            cols[4 * qi + k] = 4 * qm + list(q[qm]).index(perm[quad[k]])
    rng = np.random.default_rng(5)
    pts = np.vstack([rng.uniform(0.05, 0.95, (10, 3)), near_points(v, q, rng, 1e-6 * bounding_diagonal(v))])
    phi, psi, _ = bilinear_coordinates(pts, v, q)
    phi_m, psi_m, _ = bilinear_coordinates(mirror(pts), v, q)
    np.testing.assert_allclose(phi_m[:, perm], phi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(psi_m[:, cols], psi, rtol=0, atol=1e-12)
    assert np.abs(phi_m - phi).max() > 1e-3  # the test sees the permutation


@pytest.mark.parametrize("name", ["twisted", "star"])
def test_gradients_match_finite_differences(name):
    v, q = CAGES[name]()
    rng = np.random.default_rng(13)
    diag = bounding_diagonal(v)
    centre = 0.5 * (v.min(0) + v.max(0))
    pts = np.vstack([inside_ball_points(rng, 4, 0.15 * diag) + centre, near_points(v, q, rng, 0.05 * diag, 1)])
    g = QuadGeometry(v, q)
    dphi, dpsi = bilinear_gradients(pts, v, q, geometry=g)
    h = 1e-5 * diag
    fd_phi = central_difference(lambda x: bilinear_coordinates(x, v, q, geometry=g)[0], pts, h)
    fd_psi = central_difference(lambda x: bilinear_coordinates(x, v, q, geometry=g)[1], pts, h)
    assert np.abs(dphi - fd_phi).max() <= 1e-6 * np.abs(fd_phi).max()
    assert np.abs(dpsi - fd_psi).max() <= 1e-6 * np.abs(fd_psi).max()
    # the gradients of the identities: sum grad phi = 0, sum grad phi v^T + grad psi N^T = I
    np.testing.assert_allclose(dphi.sum(1), 0.0, atol=1e-9 / diag)
    jac = np.einsum("nvi,vj->nji", dphi, v) + np.einsum("nki,kj->nji", dpsi, normals_of(v, q))
    np.testing.assert_allclose(jac, np.broadcast_to(np.eye(3), jac.shape), atol=1e-9)


def test_gradients_near_the_surface():
    v, q = twisted_cube()
    rng = np.random.default_rng(17)
    pts = np.vstack([near_points(v, q, rng, d, 2) for d in (1e-3, 1e-6)])
    dphi, dpsi = bilinear_gradients(pts, v, q)
    np.testing.assert_allclose(dphi.sum(1), 0.0, atol=1e-9 * np.abs(dphi).max())
    jac = np.einsum("nvi,vj->nji", dphi, v) + np.einsum("nki,kj->nji", dpsi, normals_of(v, q))
    np.testing.assert_allclose(jac, np.broadcast_to(np.eye(3), jac.shape), atol=1e-8 * np.abs(dphi).max())


@pytest.mark.parametrize("name", list(CAGES))
def test_on_surface_inside_limit(name):
    v, q = CAGES[name]()
    rng = np.random.default_rng(19)
    diag = bounding_diagonal(v)
    qi = rng.choice(len(q), 3, replace=False)
    u, w = rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3)
    inner = np.array([patch(v, q[i], u[j:j + 1], w[j:j + 1])[0][0] for j, i in enumerate(qi)])
    edge = np.array([patch(v, q[i], u[j:j + 1], np.zeros(1))[0][0] for j, i in enumerate(qi)])
    corner = v[q[qi, 2]]
    pts = np.vstack([inner, edge, corner])
    phi, psi, on = bilinear_coordinates(pts, v, q)
    assert on.all()
    # 1e-12, not the 1e-10: the pass at the foot splits only the cells near it (2e-12 when it split
    # every cell within the surface tolerance and dropped the smallest, at 50 ms a point)
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert reproduction_error(phi, psi, v, q, pts).max() <= 1e-12 * diag
    # the limit from the inside, per vertex: the value just inside a quad is close
    normal_in = np.array([inward_unit_normal(v, q[i], u[j], w[j]) for j, i in enumerate(qi)])
    phi_in, psi_in, on_in = bilinear_coordinates(inner + 1e-10 * diag * normal_in, v, q)
    assert not on_in.any()
    assert np.abs(phi_in - phi[:3]).max() <= 1e-6
    assert np.abs(psi_in - psi[:3]).max() <= 1e-6 / diag
    # and not from the outside
    phi_out, _, _ = bilinear_coordinates(inner - 1e-10 * diag * normal_in, v, q)
    assert np.abs(phi_out - phi[:3]).max() > 0.1


def test_units():
    v, q = star_quad_cage(3)
    rng = np.random.default_rng(23)
    pts = np.vstack([inside_ball_points(rng, 6, 0.4), near_points(v, q, rng, 1e-6)])
    phi, psi, on = bilinear_coordinates(pts, v, q)
    phi_k, psi_k, on_k = bilinear_coordinates(1e3 * pts, 1e3 * v, q)
    np.testing.assert_array_equal(on, on_k)
    np.testing.assert_allclose(phi_k, phi, rtol=0, atol=1e-13)
    np.testing.assert_allclose(psi_k * 1e3, psi, rtol=1e-12, atol=1e-13)
    dphi, dpsi = bilinear_gradients(pts[:6], v, q)
    dphi_k, dpsi_k = bilinear_gradients(1e3 * pts[:6], 1e3 * v, q)
    np.testing.assert_allclose(dphi_k * 1e3, dphi, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dpsi_k * 1e6, dpsi, rtol=1e-12, atol=1e-12)


def test_surface_tolerance():
    v, q = unit_cube()
    pts = np.array([[0.5, 0.4, 1.0 - 0.5e-12], [0.5, 0.4, 1.0 - 1e-9], [0.0, 0.3, 0.0]])
    _, _, on = bilinear_coordinates(pts, v, q)
    assert on.tolist() == [True, False, True]
    _, _, on = bilinear_coordinates(pts, v, q, surface_tol=1e-8)
    assert on.tolist() == [True, True, True]
    dphi, _ = bilinear_gradients(pts, v, q)
    assert np.isnan(dphi[0]).all() and np.isfinite(dphi[1]).all()


def test_node_counts_add_up_over_quads_and_do_not_depend_on_the_batch():
    """The kernel's node tally (``nodes=True``): per point, the sum of what each quad alone takes; the same
    whatever the other points of the call (threads); more near a face, and none lost to the jump."""
    v, q = twisted_cube()
    rng = np.random.default_rng(11)
    diag = bounding_diagonal(v)
    pts = np.vstack([inside_ball_points(rng, 20, 0.2 * diag) + 0.5 * (v.min(0) + v.max(0)),
                     near_points(v, q, rng, 1e-3 * diag, count=2)])
    *_, nodes = bilinear_coordinates(pts, v, q, nodes=True)
    alone = sum(bilinear_coordinates(pts, v, q[i:i + 1], nodes=True)[3] for i in range(len(q)))
    assert np.array_equal(nodes, alone)
    one_by_one = np.concatenate([bilinear_coordinates(p[None], v, q, nodes=True)[3] for p in pts[::-1]])[::-1]
    assert np.array_equal(nodes, one_by_one)
    assert (nodes == np.rint(nodes)).all() and nodes.min() >= len(q)  # at least one node per quad
    assert nodes[20:].min() > 1.5 * nodes[:20].max()  # 1e-3 x diag from a face against inside the ball
    assert len(bilinear_coordinates(pts, v, q)) == 3  # the tally only when asked for


def test_on_the_cage_of_a_stretched_twisted_cube():
    """The inside limit where quads are long and thin (the twisted cube stretched 30:1): at the corners,
    whose cones are so sharp that the mean normal lies inside one of them (the fan of sectors then sums
    to minus the inner solid angle: sum phi was 0), and at points of a face within the surface tolerance
    of an edge but beyond the face's own snapping distance (the face counted a whole plane: 0.12)."""
    v, q = twisted_cube(35.0)
    v = v * [30.0, 1.0, 1.0]
    diag = bounding_diagonal(v)
    near = np.array([patch(v, q[i], np.array([0.5]), np.array([1 - 1e-11]))[0][0] for i in range(len(q))])
    pts = np.vstack([v, near])
    phi, psi, on = bilinear_coordinates(pts, v, q)
    assert on.all()
    assert np.abs(phi.sum(1) - 1).max() <= 1e-10
    assert reproduction_error(phi, psi, v, q, pts).max() <= 1e-10 * diag
