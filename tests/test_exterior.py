"""Points outside the cage (exit faces) and on the cage surface (interior limits)."""

import numpy as np
import pytest

import gcdeform
from gcdeform.cage import bounding_diagonal
from gcdeform.coordinates import bind_points
from gcdeform.errors import PointsOutsideCageError as ExteriorPointsError
from gcdeform.exterior import assign_exit_faces, exit_face_affine

from cages import inside_ball_points, random_rotation, star_cage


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
    y = gcdeform.deform(phi, psi, v, c * v @ rot.T + t, f)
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
        y = gcdeform.deform(phi, psi, v, deformed, f)
        assert np.linalg.norm(y[0] - y[1]) <= 1e-5 * diag
    # and it does jump across a face that is not an exit face
    k = 0
    other = (j[0] + 1) % len(f)
    phi, psi, info = bind_points(x[[k, k + 5]], v, f, exit_faces=[other])
    y = gcdeform.deform(phi, psi, v, deformed, f)
    assert np.linalg.norm(y[0] - y[1]) > 1e-3 * diag


def test_assignment_rule():
    v, f = gcdeform.unit_cube()
    # faces 2 and 3 are the top (z = 1); 0 and 1 the bottom
    p = np.array([[0.2, 0.3, 1.5], [0.8, 0.7, 1.2], [0.5, 0.5, -0.4], [3.0, 0.5, 0.5]])
    got = assign_exit_faces(p, v, f, [0, 1, 2, 3])
    a, h = exit_face_affine(p[:2], v, f, got[:2])
    assert set(got[:2]) <= {2, 3} and np.all(a >= 0) and np.allclose(h, [0.5, 0.2])
    assert got[2] in (0, 1)
    assert got[3] in (0, 1, 2, 3)  # projects into none: the nearest one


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
