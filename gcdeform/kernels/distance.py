"""Unsigned distance from points to a cage surface (3D triangles or 2D edges), compiled.

Brute force over the cage's faces, compiled: cages are small (hundreds to a few
thousand faces) next to meshes, so an acceleration structure would not pay for
itself. The closest point on a triangle follows Ericson, Real-Time Collision
Detection, 5.1.5 (its Voronoi-region tests); on a segment it is the clamped
projection. The front is :func:`gcdeform.distance.distance_to_cage`;
``tests/test_distance.py`` checks both against the vectorized numpy versions
in :mod:`gcdeform.arrays`.
"""

import numpy as np
from numba import njit

from .jit import KERNEL, run_workers, worker_count


@njit(**KERNEL, inline="always")
def _triangle_distance2(px, py, pz, a, b, c):
    """Squared distance from p to triangle (a, b, c) (3-element arrays)."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = a[0], a[1], a[2]
    else:
        bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = b[0], b[1], b[2]
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = c[0], c[1], c[2]
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            t = d1 / (d1 - d3)
            qx, qy, qz = a[0] + t * abx, a[1] + t * aby, a[2] + t * abz
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            t = d2 / (d2 - d6)
            qx, qy, qz = a[0] + t * acx, a[1] + t * acy, a[2] + t * acz
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx, qy, qz = b[0] + t * (c[0] - b[0]), b[1] + t * (c[1] - b[1]), b[2] + t * (c[2] - b[2])
        else:
            s = 1.0 / (va + vb + vc)
            v, w = vb * s, vc * s
            qx, qy, qz = a[0] + abx * v + acx * w, a[1] + aby * v + acy * w, a[2] + abz * v + acz * w
    return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2


@njit(**KERNEL, inline="always")
def _closer(d2, best2, bestd, tie):
    """Whether squared distance d2 beats the best so far (bestd = sqrt(best2)) by more than ``tie``."""
    if tie == 0.0:
        return d2 < best2
    lim = bestd - tie
    return lim > 0.0 and d2 < lim * lim


@njit(**KERNEL)
def _distance_3d(worker, nworkers, points, corners, tie, dist, near):
    n = points.shape[0]
    for i in range(worker * n // nworkers, (worker + 1) * n // nworkers):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best2, bestd, arg = np.inf, np.inf, 0
        for t in range(corners.shape[0]):
            d2 = _triangle_distance2(px, py, pz, corners[t, 0], corners[t, 1], corners[t, 2])
            if _closer(d2, best2, bestd, tie):
                best2, bestd, arg = d2, np.sqrt(d2), t
        dist[i] = np.sqrt(best2)
        near[i] = arg


@njit(**KERNEL)
def _distance_2d(worker, nworkers, points, corners, tie, dist, near):
    n = points.shape[0]
    for i in range(worker * n // nworkers, (worker + 1) * n // nworkers):
        px, py = points[i, 0], points[i, 1]
        best2, bestd, arg = np.inf, np.inf, 0
        for e in range(corners.shape[0]):
            ax, ay = corners[e, 0, 0], corners[e, 0, 1]
            ex, ey = corners[e, 1, 0] - ax, corners[e, 1, 1] - ay
            t = min(1.0, max(0.0, ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)))
            d2 = (px - ax - t * ex) ** 2 + (py - ay - t * ey) ** 2
            if _closer(d2, best2, bestd, tie):
                best2, bestd, arg = d2, np.sqrt(d2), e
        dist[i] = np.sqrt(best2)
        near[i] = arg


def nearest_faces(points, corners, tie=0.0):
    """``(dist (n,), face (n,))``: unit-frame points (n,d) against face corners (T,k,d) (k = 3 or 2), the
    compiled :func:`gcdeform.plain.distance.nearest_faces`, with the ``tie`` rule of
    :func:`gcdeform.distance.distance_to_cage` (in the unit frame)."""
    dist = np.empty(len(points))
    near = np.empty(len(points), dtype=np.int64)
    run_workers(_distance_2d if corners.shape[1] == 2 else _distance_3d, max(1, min(len(points), worker_count())),
                points, corners, float(tie), dist, near)
    return dist, near
