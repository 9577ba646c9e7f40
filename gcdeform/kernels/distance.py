"""Unsigned distance from points to a cage surface (3D triangles or 2D edges).

Brute force over the cage's faces, compiled: cages are small (hundreds to a few
thousand faces) next to meshes, so an acceleration structure would not pay for
itself. The closest point on a triangle follows Ericson, Real-Time Collision
Detection, 5.1.5 (its Voronoi-region tests); on a segment it is the clamped
projection. ``tests/test_distance.py`` checks both against the vectorized numpy
versions in :mod:`gcdeform.cage`.
"""

import numpy as np
from numba import njit, prange

from ..cage import normalize
from ..constants import OUTSIDE_SAMPLE, PLAIN_MAX_PAIRS
from ..errors import PointsOutsideCageError
from ..plain import small
from .jit import KERNEL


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


@njit(**KERNEL, parallel=True)
def _distance_3d(points, corners, tie, dist, near):
    for i in prange(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best2, bestd, arg = np.inf, np.inf, 0
        for t in range(corners.shape[0]):
            d2 = _triangle_distance2(px, py, pz, corners[t, 0], corners[t, 1], corners[t, 2])
            if _closer(d2, best2, bestd, tie):
                best2, bestd, arg = d2, np.sqrt(d2), t
        dist[i] = np.sqrt(best2)
        near[i] = arg


@njit(**KERNEL, parallel=True)
def _distance_2d(points, corners, tie, dist, near):
    for i in prange(points.shape[0]):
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


def distance_to_cage(points, vertices, faces, *, tie=0.0, plain=None):
    """Unsigned distance of each point to the cage surface, and the nearest face.

    points (N,d) -> (dist (N,), face (N,) int64), for triangle faces (T,3) in 3D
    or edges (E,2) in 2D. Ties go to the lowest face index; with ``tie`` > 0
    (absolute), a face replaces a lower one only if it is closer by more than
    ``tie`` (the distance reported is then the chosen face's). ``plain``: by
    :mod:`gcdeform.plain.distance` (numpy, nothing compiled; ``tie`` 0 only); None: for
    at most :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face pairs with ``tie`` 0.

    Example
    -------
    >>> import gcdeform
    >>> from gcdeform.kernels.distance import distance_to_cage
    >>> v, f = gcdeform.unit_cube()
    >>> d, face = distance_to_cage([[0.5, 0.5, 2.0]], v, f)
    >>> float(d[0])
    1.0
    """
    # in the cage's unit frame: squared distances neither overflow at 1e200 nor underflow at 1e-200
    _, scale, v, p = normalize(np.asarray(vertices, dtype=np.float64), np.asarray(points, dtype=np.float64))
    p = np.ascontiguousarray(p)
    corners = np.ascontiguousarray(v[np.asarray(faces)])
    dist = np.empty(len(p))
    near = np.empty(len(p), dtype=np.int64)
    if plain is None:
        plain = tie == 0.0 and small(len(p) * len(corners), PLAIN_MAX_PAIRS)
    if plain and len(p):
        from ..plain.distance import nearest_faces

        if tie != 0.0:
            raise ValueError("the plain distance has no tie rule: use the kernel (plain=False)")
        dist, near = nearest_faces(p, corners)
    elif len(p):
        (_distance_2d if corners.shape[1] == 2 else _distance_3d)(p, corners, float(tie) / scale, dist, near)
    return dist * scale, near


def outside_points_error(rows, unit_points, cage, cells):
    """The :class:`PointsOutsideCageError` for the points ``rows`` of ``unit_points``.

    ``unit_points`` and ``cage`` (a geometry with a unit frame,
    :class:`gcdeform.cage.UnitFrame`) are in the cage's unit frame; the error
    names the farthest points first, of an even sample of ``OUTSIDE_SAMPLE``
    when there are more, with their distances in the caller's units.
    """
    rows = np.asarray(rows)
    sample = rows if rows.size <= OUTSIDE_SAMPLE else rows[np.linspace(0, rows.size - 1, OUTSIDE_SAMPLE).astype(int)]
    dist, _ = distance_to_cage(unit_points[sample], cage.unit_vertices, cells)
    order = np.argsort(-dist)
    return PointsOutsideCageError(rows.size, sample[order], dist[order] * cage.scale)
