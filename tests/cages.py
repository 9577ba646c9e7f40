"""Test cages and points, all built from seeded randomness (no stored results)."""

import numpy as np
import trimesh

import gcdeform


def star_cage(seed, subdivisions=1, spread=0.35):
    """A non-convex, star-shaped cage: an icosphere with random radii in [1-spread, 1+spread/2]."""
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions)
    v = np.asarray(m.vertices, dtype=np.float64)
    r = rng.uniform(1.0 - spread, 1.0 + 0.5 * spread, len(v))
    return v * r[:, None], np.asarray(m.faces, dtype=np.int64)


def torus_cage(major=1.0, minor=0.4, sections=(12, 8)):
    """A genus-1 cage, outward oriented."""
    m = trimesh.creation.torus(major, minor, major_sections=sections[0], minor_sections=sections[1])
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    if gcdeform.cage.signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def two_boxes():
    """Two disjoint unit cubes: a cage of two closed components."""
    v, f = gcdeform.unit_cube()
    return np.vstack([v, v + [2.0, 0.0, 0.0]]), np.vstack([f, f + 8])


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def inside_ball_points(rng, n, radius):
    """Uniform points in a ball around the origin."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * radius * rng.random(n)[:, None] ** (1 / 3)
