"""Point-to-cage distance in plain numpy: :func:`gcdeform.distance.distance_to_cage` without a compiler.

The closest point on each face by :func:`gcdeform.cage.closest_points_on_triangles`
(Ericson's Voronoi regions, vectorised; :func:`~gcdeform.cage.closest_points_on_segments`
in 2D) for a chunk of points against every face, then the nearest face (the
lowest index on a tie, as the kernel).
"""

import numpy as np

from ..cage import closest_points_on_segments, closest_points_on_triangles
from ..constants import PLAIN_CHUNK_PAIRS


def nearest_faces(points, corners):
    """``(dist (n,), face (n,))``: unit-frame points (n,d) against face corners (T,k,d) (k = 3 or 2)."""
    n, t = len(points), len(corners)
    dist, near = np.empty(n), np.empty(n, dtype=np.int64)
    step = max(1, PLAIN_CHUNK_PAIRS // max(1, t))
    for s in range(0, n, step):
        p = points[s:s + step, None, :]
        if corners.shape[1] == 3:
            q = closest_points_on_triangles(p, corners[None, :, 0], corners[None, :, 1], corners[None, :, 2])
        else:
            q = closest_points_on_segments(p, corners[None, :, 0], corners[None, :, 1])
        d2 = np.sum((p - q) ** 2, axis=2)
        near[s:s + step] = np.argmin(d2, axis=1)
        dist[s:s + step] = np.sqrt(d2[np.arange(len(d2)), near[s:s + step]])
    return dist, near
