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
    if gcdeform.arrays.signed_volume(v, f) < 0:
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


# --- 2D cages --------------------------------------------------------------------------------


def star_polygon(seed, n=24, spread=0.5, center=(0.0, 0.0), radius=1.0):
    """A non-convex, star-shaped polygon (counter-clockwise) around ``center``.

    Jittered angles, radii in radius * [1-spread, 1+spread/2].
    """
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    r = radius * rng.uniform(1.0 - spread, 1.0 + 0.5 * spread, n)
    return np.asarray(center) + np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)


def random_rotation_2d(rng):
    a = rng.uniform(0, 2 * np.pi)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def inside_polygon(points, vertices, edges):
    """Even-odd crossing test (independent of the Green Coordinates): (N,) bool."""
    p = np.asarray(points, dtype=np.float64)[:, None, :]
    a, b = vertices[edges[:, 0]][None], vertices[edges[:, 1]][None]
    straddle = (a[..., 1] > p[..., 1]) != (b[..., 1] > p[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[..., 0] + (p[..., 1] - a[..., 1]) * (b[..., 0] - a[..., 0]) / (b[..., 1] - a[..., 1])
    return (np.sum(straddle & (xc > p[..., 0]), axis=1) % 2) == 1


def distance_to_edges(points, vertices, edges):
    """Distance from each point to the nearest cage edge (segment), (N,)."""
    p = np.asarray(points, dtype=np.float64)[:, None, :]
    a, b = vertices[edges[:, 0]][None], vertices[edges[:, 1]][None]
    d = b - a
    t = np.clip(np.sum((p - a) * d, axis=-1) / np.sum(d * d, axis=-1), 0.0, 1.0)
    return np.min(np.linalg.norm(a + t[..., None] * d - p, axis=-1), axis=1)


def central_difference(fn, x, h):
    """d fn / d x by central differences at points x (N,d): fn (N,d) -> (N,...), result (N,...,d)."""
    cols = []
    for c in range(x.shape[1]):
        d = np.zeros(x.shape[1])
        d[c] = h
        cols.append((fn(x + d) - fn(x - d)) / (2 * h))
    return np.stack(cols, axis=-1)


# --- quad cages (bilinear Green Coordinates) ----------------------------------------------------


def quad_signed_volume(v, quads):
    """Signed volume of a closed quad cage, each quad split along a diagonal (outward > 0)."""
    tris = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return gcdeform.arrays.signed_volume(v, tris)


def twisted_cube(degrees=35.0):
    """The unit cube as 6 quads, its top face turned about its centre: 4 non-planar side quads."""
    v, q = gcdeform.unit_cube(quads=True)
    v = v.copy()
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    top = v[4:] - [0.5, 0.5, 0.0]
    v[4:, 0] = 0.5 + c * top[:, 0] - s * top[:, 1]
    v[4:, 1] = 0.5 + s * top[:, 0] + c * top[:, 1]
    return v, q


def subdivided_cube(n):
    """The cube [-1,1]^3 with each face an n x n grid of quads, outward: (V,3), (6 n^2, 4)."""
    t = np.linspace(-1.0, 1.0, n + 1)
    verts, quads, index = [], [], {}

    def vid(p):
        key = tuple(np.round(p, 9))
        if key not in index:
            index[key] = len(verts)
            verts.append(p)
        return index[key]

    for axis in range(3):
        for side in (-1.0, 1.0):
            i1, i2 = [a for a in range(3) if a != axis]
            for a in range(n):
                for b in range(n):
                    corners = []
                    for da, db in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        p = np.zeros(3)
                        p[axis] = side
                        p[i1], p[i2] = t[a + da], t[b + db]
                        corners.append(vid(p))
                    quads.append(corners)
    v, q = np.array(verts), np.array(quads, dtype=np.int64)
    a, b, d = v[q[:, 0]], v[q[:, 1]], v[q[:, 3]]
    out = np.einsum("ij,ij->i", np.cross(b - a, d - a), a) < 0
    q[out] = q[out][:, ::-1]
    return v, q


def star_quad_cage(seed, n=4, spread=0.35):
    """A star-shaped quad cage: the subdivided cube on the sphere, random radii in [1-spread, 1+spread/2]."""
    rng = np.random.default_rng(seed)
    v, q = subdivided_cube(n)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    return v * rng.uniform(1.0 - spread, 1.0 + 0.5 * spread, len(v))[:, None], q


def mixed_cage(seed, n=2, split=3, jitter=0.05):
    """A perturbed subdivided cube with ``split`` of its quads cut into two triangles each:
    (V,3), quads (6 n^2 - split, 4), triangles (2 split, 3)."""
    rng = np.random.default_rng(seed)
    v, q = subdivided_cube(n)
    v = v + rng.uniform(-jitter, jitter, v.shape)
    cut = rng.choice(len(q), split, replace=False)
    keep = np.setdiff1d(np.arange(len(q)), cut)
    tris = np.vstack([q[cut][:, [0, 1, 2]], q[cut][:, [0, 2, 3]]])
    return v, q[keep], tris


def mirror_pulled_cube(lift=0.3):
    """The unit cube as 6 quads with the top edge at y = 0 lifted: symmetric under x -> 1 - x,
    two side quads non-planar. Returns v, quads and the vertex permutation of the mirror."""
    v, q = gcdeform.unit_cube(quads=True)
    v = v.copy()
    v[[4, 5], 2] += lift
    return v, q, np.array([1, 0, 3, 2, 5, 4, 7, 6])
