"""Unsigned distance from points to a cage surface (3D triangles or 2D edges), and the error that names
points outside a cage by it.

:func:`distance_to_cage` takes plain numpy (:mod:`gcdeform.plain.distance`) for
small jobs and the compiled brute force (:mod:`gcdeform.kernels.distance`) for
the others; both find the nearest face by Ericson's Voronoi regions.
"""

import numpy as np

from .arrays import normalize
from .constants import OUTSIDE_SAMPLE, PLAIN_MAX_PAIRS
from .errors import PointsOutsideCageError
from .plain import small


def distance_to_cage(points, vertices, faces, *, tie=0.0, plain=None):
    """Unsigned distance of each point to the cage surface, and the nearest face.

    points (N,d) -> (dist (N,), face (N,) int64), for triangle faces (T,3) in 3D
    or edges (E,2) in 2D. Ties go to the lowest face index; with ``tie`` > 0
    (absolute), a face replaces a lower one only if it is closer by more than
    ``tie`` (the distance reported is then the chosen face's). ``plain``: by
    :mod:`gcdeform.plain.distance` (numpy, nothing compiled); None: for at most
    :data:`~gcdeform.constants.PLAIN_MAX_PAIRS` point-face pairs.

    Examples
    --------
    >>> import gcdeform
    >>> from gcdeform.distance import distance_to_cage
    >>> v, f = gcdeform.unit_cube()
    >>> d, face = distance_to_cage([[0.5, 0.5, 2.0]], v, f)
    >>> float(d[0])
    1.0
    """
    # in the cage's unit frame: squared distances neither overflow at 1e200 nor underflow at 1e-200
    _, scale, v, p = normalize(np.asarray(vertices, dtype=np.float64), np.asarray(points, dtype=np.float64))
    p = np.ascontiguousarray(p)
    corners = np.ascontiguousarray(v[np.asarray(faces)])
    if plain is None:
        plain = small(len(p) * len(corners), PLAIN_MAX_PAIRS)
    if not len(p):
        return np.empty(0), np.empty(0, dtype=np.int64)
    if plain:
        from .plain.distance import nearest_faces
    else:
        from .kernels.distance import nearest_faces
    dist, near = nearest_faces(p, corners, float(tie) / scale)
    return dist * scale, near


def outside_points_error(rows, unit_points, cage, cells):
    """The :class:`PointsOutsideCageError` for the points ``rows`` of ``unit_points``.

    ``unit_points`` and ``cage`` (a geometry with a unit frame,
    :class:`gcdeform.arrays.UnitFrame`) are in the cage's unit frame; the error
    names the farthest points first, of an even sample of ``OUTSIDE_SAMPLE``
    when there are more, with their distances in the caller's units.
    """
    rows = np.asarray(rows)
    sample = rows if rows.size <= OUTSIDE_SAMPLE else rows[np.linspace(0, rows.size - 1, OUTSIDE_SAMPLE).astype(int)]
    dist, _ = distance_to_cage(unit_points[sample], cage.unit_vertices, cells)
    order = np.argsort(-dist)
    return PointsOutsideCageError(rows.size, sample[order], dist[order] * cage.scale)
