"""The compiled point-to-cage distance against the vectorized numpy closest points."""

import numpy as np
import pytest
import trimesh

from gcdeform.cage import closest_points_on_segments, closest_points_on_triangles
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
