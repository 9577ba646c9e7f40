"""The compiled point-to-cage distance against the vectorized numpy closest points."""

import numpy as np
import pytest
import trimesh

from gcdeform.arrays import closest_points_on_segments, closest_points_on_triangles
from gcdeform.distance import distance_to_cage


@pytest.mark.parametrize("plain", [False, True])
def test_distance_3d_matches_numpy_closest_points(plain):
    m = trimesh.creation.icosphere(1)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    rng = np.random.default_rng(0)
    p = np.vstack([rng.normal(size=(300, 3)) * 1.5, v[:5], v[f[:5]].mean(1)])  # also on the cage
    d, near = distance_to_cage(p, v, f, plain=plain)
    q = closest_points_on_triangles(p[:, None], v[f[:, 0]][None], v[f[:, 1]][None], v[f[:, 2]][None])
    ref = np.linalg.norm(q - p[:, None], axis=-1)
    np.testing.assert_allclose(d, ref.min(axis=1), rtol=0, atol=1e-14)
    np.testing.assert_allclose(ref[np.arange(len(p)), near], d, rtol=0, atol=1e-14)
    assert np.all(d[-10:] <= 1e-15)


@pytest.mark.parametrize("plain", [False, True])
def test_distance_2d_matches_numpy_closest_points(plain):
    ang = np.linspace(0, 2 * np.pi, 9, endpoint=False)
    v = np.column_stack([np.cos(ang), np.sin(ang)])
    e = np.column_stack([np.arange(9), (np.arange(9) + 1) % 9])
    p = np.random.default_rng(1).normal(size=(200, 2))
    d, near = distance_to_cage(p, v, e, plain=plain)
    q = closest_points_on_segments(p[:, None], v[e[:, 0]][None], v[e[:, 1]][None])
    ref = np.linalg.norm(q - p[:, None], axis=-1)
    np.testing.assert_allclose(d, ref.min(axis=1), rtol=0, atol=1e-14)
    np.testing.assert_allclose(ref[np.arange(len(p)), near], d, rtol=0, atol=1e-14)


def test_the_tie_rule_on_both_paths():
    """With ``tie`` > 0 a face replaces a lower one only if closer by more than tie: points equidistant
    from two faces (up to a few ulp: within tie) keep the lower index, on the kernel and in numpy alike,
    and points clearly closer to one face get it."""
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # a tetrahedron
    rng = np.random.default_rng(3)
    # on the bisector of faces 0 (z = 0) and 1 (y = 0) below the corner, and clearly nearer one of them
    t = rng.uniform(0.1, 0.4, 50)
    tied = np.column_stack([t, -t * 0.3, -t * 0.3])
    clear = np.column_stack([t, -0.3 * np.ones(50), 0.05 * np.ones(50)])  # 0.3 from face 1, 0.304 from face 0
    p = np.vstack([tied, clear])
    tie = 1e-9
    for plain in (False, True):
        d, near = distance_to_cage(p, v, f, tie=tie, plain=plain)
        assert np.all(near[:50] == 0) and np.all(near[50:] == 1), (plain, near)
    d0, n0 = distance_to_cage(p, v, f, tie=tie, plain=False)
    d1, n1 = distance_to_cage(p, v, f, tie=tie, plain=True)
    assert np.array_equal(n0, n1) and np.all(np.abs(d0 - d1) <= 4 * np.finfo(float).eps * d0)
