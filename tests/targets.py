"""Targets for fit's tests and benchmarks: poses, a deformation no cage pose makes, spread markers."""

import numpy as np


def smooth_pose(v, amount=0.08, seed=0):
    """A pose of a cage: an affine map plus a smooth bend, no face near collapse."""
    rng = np.random.default_rng(seed)
    a = np.eye(v.shape[1]) + amount * rng.standard_normal((v.shape[1], v.shape[1]))
    c = v.mean(axis=0)
    bend = amount * np.sin(2.0 * (v - c)[:, ::-1])
    return (v - c) @ a.T + c + bend + 0.3


def two_bone_bend(p, degrees=60.0, width=0.08):
    """Linear blend skinning of two bones along the principal axis: not a Green-coordinates deformation."""
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    axis, perp = vt[0], vt[1]
    t = (p - c) @ axis
    w = 1.0 / (1.0 + np.exp(-t / (width * np.ptp(t))))
    k = np.cross(axis, perp)
    k /= np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    th = np.radians(degrees)
    rot = np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx
    return (1 - w)[:, None] * p + w[:, None] * ((p - c) @ rot.T + c)


def spread(p, k):
    """k points of p by farthest-point sampling from point 0."""
    idx, d = [0], np.linalg.norm(p - p[0], axis=1)
    for _ in range(k - 1):
        idx.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(p - p[idx[-1]], axis=1))
    return np.array(idx)
