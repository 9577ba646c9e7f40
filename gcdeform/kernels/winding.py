"""Generalised winding numbers of points w.r.t. a triangle surface, compiled.

The winding number is the sum of the signed solid angles of the faces seen from
the point, over 4 pi (Van Oosterom and Strackee, IEEE Trans. Biomed. Eng. 1983):
1 inside a closed, outward surface, 0 outside, and a smooth inside-ness in
between for an open one. Brute force over the faces (cages are small), one
point per parallel lane.
"""

import numpy as np
from numba import njit

from .jit import KERNEL, run_workers, worker_count


@njit(**KERNEL)
def _winding(worker, nworkers, points, corners, out):
    n = points.shape[0]
    for i in range(worker * n // nworkers, (worker + 1) * n // nworkers):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        total = 0.0
        for t in range(corners.shape[0]):
            ax, ay, az = corners[t, 0, 0] - px, corners[t, 0, 1] - py, corners[t, 0, 2] - pz
            bx, by, bz = corners[t, 1, 0] - px, corners[t, 1, 1] - py, corners[t, 1, 2] - pz
            cx, cy, cz = corners[t, 2, 0] - px, corners[t, 2, 1] - py, corners[t, 2, 2] - pz
            la = np.sqrt(ax * ax + ay * ay + az * az)
            lb = np.sqrt(bx * bx + by * by + bz * bz)
            lc = np.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
            den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la
                   + (cx * ax + cy * ay + cz * az) * lb)
            total += np.arctan2(det, den)
        out[i] = total / (2.0 * np.pi)


def winding_numbers(points, vertices, faces):
    """Winding number of each point (N,3) w.r.t. the triangles ``vertices[faces]``: (N,).

    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> winding_numbers(np.array([[0.5, 0.5, 0.5], [2.0, 0.0, 0.0]]), v, f).round(12).tolist()
    [1.0, 0.0]
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    corners = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)])
    out = np.empty(len(p))
    if len(p):
        run_workers(_winding, max(1, min(len(p), worker_count())), p, corners, out)
    return out
