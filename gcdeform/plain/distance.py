"""Point-to-cage distance in plain numpy: :func:`gcdeform.distance.distance_to_cage` without a compiler.

The closest point on each face by :func:`gcdeform.arrays.closest_points_on_triangles`
(Ericson's Voronoi regions, vectorised; :func:`~gcdeform.arrays.closest_points_on_segments`
in 2D) for a chunk of points against every face, then the nearest face (the
lowest index on a tie, as the kernel).
"""

import numpy as np

from ..arrays import closest_points_on_segments, closest_points_on_triangles
from ..constants import PLAIN_CHUNK_PAIRS


def _distances2(points, corners):
    """Squared distances (n, T) of points (n,d) to faces' corners (T,k,d)."""
    p = points[:, None, :]
    if corners.shape[1] == 3:
        q = closest_points_on_triangles(p, corners[None, :, 0], corners[None, :, 1], corners[None, :, 2])
    else:
        q = closest_points_on_segments(p, corners[None, :, 0], corners[None, :, 1])
    return np.sum((p - q) ** 2, axis=2)


def _nearest_with_tie(points, corners, tie):
    """The kernel's rule face by face: a face replaces the best so far only if closer by more than ``tie``."""
    n = len(points)
    best2, bestd, near = np.full(n, np.inf), np.full(n, np.inf), np.zeros(n, dtype=np.int64)
    for t in range(len(corners)):
        d2 = _distances2(points, corners[t:t + 1])[:, 0]
        lim = bestd - tie
        better = (lim > 0) & (d2 < lim * lim)
        best2[better], bestd[better], near[better] = d2[better], np.sqrt(d2[better]), t
    return np.sqrt(best2), near


def nearest_faces(points, corners, tie=0.0):
    """``(dist (n,), face (n,))``: unit-frame points (n,d) against face corners (T,k,d) (k = 3 or 2); with
    ``tie`` > 0 (unit frame), a face replaces a lower one only if closer by more than ``tie`` (as the
    kernel: face by face)."""
    if tie > 0:
        return _nearest_with_tie(points, corners, tie)
    n, t = len(points), len(corners)
    dist, near = np.empty(n), np.empty(n, dtype=np.int64)
    step = max(1, PLAIN_CHUNK_PAIRS // max(1, t))
    for s in range(0, n, step):
        d2 = _distances2(points[s:s + step], corners)
        near[s:s + step] = np.argmin(d2, axis=1)
        dist[s:s + step] = np.sqrt(d2[np.arange(len(d2)), near[s:s + step]])
    return dist, near
