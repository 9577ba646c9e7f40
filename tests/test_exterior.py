"""Points outside the cage (exit faces) and on the cage surface (interior limits)."""

import numpy as np
import pytest

import gcdeform
from gcdeform.arrays import bounding_diagonal
from gcdeform.constants import DIRECT_POSES
from gcdeform.coordinates import bind_points
from gcdeform.deformation import edge_normals_2d
from gcdeform.errors import PointsOutsideCageError as ExteriorPointsError
from gcdeform.exterior import assign_exit_faces, exit_face_affine
from gcdeform.green2d import green_coordinates_2d, polygon_edges

from cages import (
    central_difference,
    inside_ball_points,
    inside_polygon,
    random_rotation,
    star_cage,
    star_polygon,
)


def outside_points(rng, n, lo=1.3, hi=2.5):
    d = rng.normal(size=(n, 3))
    return d * rng.uniform(lo, hi, n)[:, None] / np.linalg.norm(d, axis=1, keepdims=True)


def test_exterior_without_exit_faces_is_an_error():
    v, f = star_cage(0)
    rng = np.random.default_rng(0)
    x = np.vstack([inside_ball_points(rng, 20, 0.4), outside_points(rng, 7)])
    with pytest.raises(ExteriorPointsError) as err:
        bind_points(x, v, f)
    assert err.value.count == 7 and set(err.value.indices) == set(range(20, 27))
    assert np.all(np.diff(err.value.distances) <= 0) and err.value.distances[-1] > 0.1
    assert "exit faces" in str(err.value) and "--" not in str(err.value)  # the CLI adds the flag


@pytest.mark.parametrize("exit_faces", ["auto", [3, 17, 18, 40]])
def test_exterior_reproduction_and_similarity(exit_faces):
    v, f = star_cage(1, subdivisions=1)
    rng = np.random.default_rng(1)
    x = np.vstack([inside_ball_points(rng, 50, 0.4), outside_points(rng, 200)])
    phi, psi, info = bind_points(x, v, f, exit_faces=exit_faces)
    assert info["exterior"].sum() == 200 and np.all(info["exit_face"][50:] >= 0)
    assert np.all(np.isin(info["exit_face"][50:], np.arange(len(f)) if exit_faces == "auto" else exit_faces))
    diag = bounding_diagonal(v)
    rep = phi @ v + psi @ gcdeform.face_normals(v, f)
    assert np.abs(rep - x).max() / diag <= 1e-10
    assert np.abs(phi.sum(1) - 1).max() <= 1e-10
    rot, c, t = random_rotation(rng), 0.6, np.array([3.0, -1.0, 2.0])
    y = gcdeform.deform(phi, psi, v, f, c * v @ rot.T + t)
    assert np.abs(y - (c * x @ rot.T + t)).max() / (c * diag) <= 1e-10


def test_continuous_across_the_exit_face():
    v, f = star_cage(2, subdivisions=1)
    rng = np.random.default_rng(2)
    diag = bounding_diagonal(v)
    n = gcdeform.face_normals(v, f)
    j = rng.choice(len(f), 5, replace=False)
    bary = rng.dirichlet([2, 2, 2], 5)
    base = np.einsum("pk,pki->pi", bary, v[f[j]])
    x = np.vstack([base - 1e-7 * diag * n[j], base + 1e-7 * diag * n[j]])
    deformed = v + 0.1 * rng.normal(size=v.shape)
    for k, r in enumerate(j):
        phi, psi, info = bind_points(x[[k, k + 5]], v, f, exit_faces=[r])
        assert list(info["exterior"]) == [False, True] and info["exit_face"][1] == r
        y = gcdeform.deform(phi, psi, v, f, deformed)
        assert np.linalg.norm(y[0] - y[1]) <= 1e-5 * diag
    # and it does jump across a face that is not an exit face
    k = 0
    other = (j[0] + 1) % len(f)
    phi, psi, info = bind_points(x[[k, k + 5]], v, f, exit_faces=[other])
    y = gcdeform.deform(phi, psi, v, f, deformed)
    assert np.linalg.norm(y[0] - y[1]) > 1e-3 * diag


def segment_distance(p, a, b):
    d = b - a
    t = np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0)
    return np.linalg.norm(a + t * d - p)


def reference_exit_faces(points, v, f, candidates, tol=1e-9):
    """The assignment rule computed independently of gcdeform.exterior.

    Per candidate face t_r, solves the spec's 4x4 system [v_r1 v_r2 v_r3 n_r] a = eta,
    a_1 + a_2 + a_3 = 1, and measures the Euclidean point-triangle distance (the
    projection's distance if it falls in the triangle, else the nearest edge's).
    Returns ``ok`` (N, C) bool, the candidates the rule allows (several only on
    ties), ``contained`` (N,) whether the projection rule applies, and ``ambiguous``
    (N,) for points within ``tol`` of the rule's decision boundary (not checked).
    """
    cand = np.asarray(candidates)
    ok = np.zeros((len(points), len(cand)), dtype=bool)
    contained = np.zeros(len(points), dtype=bool)
    ambiguous = np.zeros(len(points), dtype=bool)
    for i, eta in enumerate(points):
        a = np.empty((len(cand), 4))
        dist = np.empty(len(cand))
        for c, r in enumerate(cand):
            x = v[f[r]]
            n = np.cross(x[1] - x[0], x[2] - x[0])
            n /= np.linalg.norm(n)
            m = np.vstack([np.column_stack([x.T, n]), [1.0, 1.0, 1.0, 0.0]])
            a[c] = np.linalg.solve(m, np.append(eta, 1.0))
            inside = np.all(a[c, :3] >= 0)
            dist[c] = abs(a[c, 3]) if inside else min(segment_distance(eta, x[k], x[(k + 1) % 3]) for k in range(3))
        h = a[:, 3]
        strict = (h > tol) & np.all(a[:, :3] > tol, axis=1)
        loose = (h > -tol) & np.all(a[:, :3] >= -tol, axis=1)
        if strict.any():
            contained[i] = True
            ok[i] = loose & (h <= h[strict].min() + tol)
        elif loose.any():
            ambiguous[i] = True
        else:
            ok[i] = dist <= dist.min() + tol
    return ok, contained, ambiguous


def check_assignment(points, v, f, candidates):
    got = assign_exit_faces(points, v, f, candidates)
    cand = np.asarray(candidates)
    assert np.all(np.isin(got, cand))
    ok, contained, ambiguous = reference_exit_faces(points, v, f, cand)
    column = np.searchsorted(np.sort(cand), got)
    order = np.argsort(cand)
    chosen_ok = ok[np.arange(len(points)), order[column]]
    assert np.all(chosen_ok | ambiguous), np.flatnonzero(~chosen_ok & ~ambiguous)
    return ok, contained, ambiguous


def test_assignment_rule_on_the_cube():
    v, f = gcdeform.unit_cube()
    # faces 2 and 3 are the top (z = 1); 0 and 1 the bottom. Above the top, above
    # the top, below the bottom, beside the x = 1 side (projecting into none of the
    # four; a tie between faces 1 and 2, which both reach the edge nearest to it),
    # and beside it off the tie (nearer the top face 2's edge)
    p = np.array([[0.2, 0.3, 1.5], [0.8, 0.7, 1.2], [0.5, 0.4, -0.4], [3.0, 0.5, 0.5], [3.0, 0.5, 0.6]])
    ok, contained, ambiguous = check_assignment(p, v, f, [0, 1, 2, 3])
    assert contained.tolist() == [True, True, True, False, False] and not ambiguous.any()
    assert ok.sum(1).tolist() == [1, 1, 1, 2, 1]
    got = assign_exit_faces(p, v, f, [0, 1, 2, 3])
    a, h = exit_face_affine(p[:3], v, f, got[:3])
    assert np.all(a >= 0) and np.allclose(h, [0.5, 0.2, 0.4])


@pytest.mark.parametrize("seed,every", [(5, 3), pytest.param(4, 1, marks=pytest.mark.slow)])
def test_assignment_rule_on_a_star_cage(seed, every):
    v, f = star_cage(seed, subdivisions=1)
    rng = np.random.default_rng(seed)
    cand = rng.choice(len(f), len(f) // every, replace=False)  # a third of the faces, or all of them
    x = outside_points(rng, 400, lo=1.2, hi=1.8)
    ok, contained, ambiguous = check_assignment(x, v, f, cand)
    # both branches of the rule are exercised, and "the lowest" matters: points
    # whose projection falls into several candidates on their outer side
    assert not ambiguous.any()
    assert contained.sum() >= 40 and (~contained).sum() >= 100
    a, h = exit_face_affine(np.repeat(x, len(cand), 0), v, f, np.tile(cand, len(x)))
    a, h = a.reshape(len(x), len(cand), 3), h.reshape(len(x), len(cand))
    assert (((h > 0) & np.all(a >= 0, axis=2)).sum(1) >= 2).sum() >= 5
    # the fallback allows only the nearest few (ties at shared edges and corners),
    # and the nearest face is often not the one with the nearest plane
    assert np.all(ok[~contained].sum(1) <= 6)
    got = assign_exit_faces(x, v, f, cand)
    _, hg = exit_face_affine(x, v, f, got)
    assert np.sum(np.abs(hg[~contained]) > np.abs(h[~contained]).min(1) + 1e-6) >= 50


def test_surface_points_get_the_interior_limit():
    v, f = star_cage(3, subdivisions=1)
    on = np.vstack([v[f[:5]].mean(1), 0.5 * (v[f[:5, 0]] + v[f[:5, 1]]), v[:5]])
    phi, psi, info = bind_points(on, v, f)
    assert info["on_surface"].all() and not info["exterior"].any()
    assert np.abs(phi.sum(1) - 1).max() <= 1e-12
    assert np.abs(phi @ v + psi @ gcdeform.face_normals(v, f) - on).max() <= 1e-12
    errs = []
    for delta in (1e-6, 1e-8):
        inner = on * (1 - delta / np.linalg.norm(on, axis=1, keepdims=True))
        p2, s2 = gcdeform.green_coordinates(inner, v, f)
        errs.append(max(np.abs(p2 - phi).max(), np.abs(s2 - psi).max()))
    assert errs[1] < 1e-6 and errs[1] < errs[0] / 10  # converges to the limit


# --------------------------------------------------------------------------- Jacobians through exit faces


def bound_map(v, f, cand, pose):
    """x -> F(x): bind (through the exit faces ``cand``) then deform to ``pose`` (V,d)."""
    def fn(y):
        phi, psi, _ = bind_points(y, v, f, exit_faces=cand)
        return gcdeform.deform(phi, psi, v, f, pose)
    return fn


def stencil_keeps_exit_faces(x, v, f, cand, h):
    """(N,) bool: the exit face is the same at every central-difference sample as at x."""
    want = bind_points(x, v, f, exit_faces=cand)[2]["exit_face"]
    keep = np.ones(len(x), dtype=bool)
    for c in range(x.shape[1]):
        for sign in (1, -1):
            y = x.copy()
            y[:, c] += sign * h
            keep &= bind_points(y, v, f, exit_faces=cand)[2]["exit_face"] == want
    return keep


def check_exit_face_jacobians(x, v, f, cand, poses, h):
    _, _, info = bind_points(x, v, f, exit_faces=cand)
    outside = info["exit_face"] >= 0
    assert outside.sum() >= 0.6 * len(x) and (~outside).sum() >= 5
    keep = stencil_keeps_exit_faces(x, v, f, cand, h)
    assert keep.mean() >= 0.9  # a seam between two exit faces is not differentiable
    J = gcdeform.jacobians(x, v, f, poses, exit_face=info["exit_face"])
    assert J.shape == (len(poses), len(x), x.shape[1], x.shape[1])
    for k, pose in enumerate(poses):
        fd = central_difference(bound_map(v, f, cand, pose), x[keep], h)
        assert np.abs(fd - J[k, keep]).max() <= 1e-6 * np.abs(J[k, keep]).max()
    # without the continuation's gradients the exterior Jacobians are far off
    plain = gcdeform.jacobians(x, v, f, poses[0])
    assert np.abs(plain[outside] - J[0, outside]).max() > 0.1 * np.abs(J[0, outside]).max()
    return J


@pytest.mark.parametrize("n_poses", [1, DIRECT_POSES + 1])  # the direct kernel path and the matrix products
def test_exit_face_jacobians_match_finite_differences(n_poses):
    v, f = star_cage(6, subdivisions=1)
    rng = np.random.default_rng(6)
    cand = rng.choice(len(f), len(f) // 2, replace=False)
    x = np.vstack([inside_ball_points(rng, 10, 0.4), outside_points(rng, 40, lo=1.25, hi=2.5)])
    poses = np.stack([0.5 * (w := v + 0.2 * rng.normal(size=v.shape)) @ random_rotation(rng).T
                      + w @ rng.normal(scale=0.3, size=(3, 3)) + rng.normal(size=3) for _ in range(n_poses)])
    J = check_exit_face_jacobians(x, v, f, cand, poses, 1e-5 * bounding_diagonal(v))
    # the pose is general: the exterior Jacobians are not similarities
    sv = np.linalg.svd(J[0, 10:], compute_uv=False)
    assert np.abs(sv[:, 0] / sv[:, 2] - 1).max() > 0.1


def test_exit_edge_jacobians_match_finite_differences_2d():
    v, e = polygon_edges(star_polygon(7, 24))
    rng = np.random.default_rng(7)
    cand = rng.choice(len(e), len(e) // 2, replace=False)
    ang = rng.uniform(0, 2 * np.pi, 40)
    out = rng.uniform(1.35, 2.5, 40)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    x = np.vstack([0.3 * rng.uniform(-1, 1, (10, 2)), out])
    assert not inside_polygon(out, v, e).any() and inside_polygon(x[:10], v, e).all()
    poses = (v + 0.1 * rng.normal(size=v.shape)) @ rng.normal(size=(2, 2))[None] + rng.normal(size=2)
    J = check_exit_face_jacobians(x, v, e, cand, poses, 1e-5 * bounding_diagonal(v))
    # a 2D Green deformation is conformal, and so is the continuation outside (plain
    # coordinates plus the similarity that takes the exit edge to its image)
    conf = np.abs(J[..., 0, 0] - J[..., 1, 1]) + np.abs(J[..., 0, 1] + J[..., 1, 0])
    assert conf.max() <= 1e-9 * np.abs(J).max()


# --------------------------------------------------------------------------- 2D surface limits


def test_surface_points_get_the_interior_limit_2d():
    hole_centre = np.array([0.1, -0.05])
    outer = star_polygon(8, 20, spread=0.3)
    hole = star_polygon(108, 10, spread=0.3, center=hole_centre, radius=0.3)[::-1]
    v, e = polygon_edges([outer, hole])
    diag = bounding_diagonal(v)
    rng = np.random.default_rng(8)
    n = edge_normals_2d(v, e)
    t = np.concatenate([np.full(len(e), 0.5), rng.uniform(0.05, 0.95, len(e))])
    ee = np.concatenate([np.arange(len(e))] * 2)
    on_edges = (1 - t[:, None]) * v[e[ee, 0]] + t[:, None] * v[e[ee, 1]]
    on = np.vstack([on_edges, v])
    # the way in: against the edge's outward normal, or from a vertex towards the
    # outer star's centre (away from the hole's centre for the hole's vertices)
    radial = np.vstack([-v[:len(outer)], v[len(outer):] - hole_centre])
    inward = np.vstack([-n[ee], radial / np.linalg.norm(radial, axis=1, keepdims=True)])
    phi, psi, info = bind_points(on, v, e)
    assert info["on_surface"].all() and not info["exterior"].any()
    assert np.abs(phi.sum(1) - 1).max() <= 1e-14
    assert np.abs(phi @ v + psi @ n - on).max() / diag <= 1e-14
    errs = []
    for delta in (1e-6, 1e-8, 1e-10):
        inner = on + delta * diag * inward
        assert inside_polygon(inner, v, e).all()
        p2, s2 = green_coordinates_2d(inner, v, e)
        errs.append(max(np.abs(p2 - phi).max(), np.abs(s2 - psi).max()))
    # converges to the limit: like delta on the edges, like delta log(delta) at the vertices
    assert errs[2] < 1e-7 and errs[1] < errs[0] / 20 and errs[2] < errs[1] / 20
    # and it is the limit from inside: from outside, phi sums to 0
    p_out, _ = green_coordinates_2d(on - 1e-8 * diag * inward, v, e, outside="allow")
    assert np.abs(p_out.sum(1)).max() <= 1e-9
