"""Deformed cages (poses) against the rest cage: topology, collapsed faces, in-betweens.

A pose is new positions for the rest cage's vertices; only positions count.
Its faces, when a file gives them, must be the rest cage's faces, up to the
order of the faces and a cyclic rotation of each face's corners (``b c a`` is
the triangle ``a b c``); a reflected face (``a c b``) or another face set is
refused, naming the face. The rest cage's own faces are always the ones used.
"""

import numpy as np

from .arrays import bounding_diagonal, face_cross
from .constants import DEGENERATE_TOL
from .errors import PoseError


def _canonical(cycles):
    """Each cycle (row) rotated to start at its smallest index: equal rows = same oriented cycle."""
    c = np.asarray(cycles, dtype=np.int64)
    k = c.shape[1]
    start = np.argmin(c, axis=1)
    idx = (start[:, None] + np.arange(k)[None, :]) % k
    return np.take_along_axis(c, idx, axis=1)


def _rows(a):
    """Rows of an int array as hashable keys (one void scalar per row)."""
    a = np.ascontiguousarray(a, dtype=np.int64)
    return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()


def match_pose_faces(rest_faces, pose_faces):
    """Check that a pose's faces are the rest cage's, up to order and rotation.

    rest_faces : (T,k) int, the rest cage's triangles (k = 3) or 2D edges (k = 2)
    pose_faces : the pose file's faces, (T,k) int or a list of polygons (index
                 sequences; a polygon of more than 3 corners must split, by a fan
                 from one of its corners, into rest triangles)

    Raises :class:`PoseError` naming the first face that differs and how.
    2D edges must match exactly in direction (an edge is its own cycle).

    >>> import numpy as np
    >>> rest = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    >>> match_pose_faces(rest, [[3, 1, 0], [2, 0, 1], [1, 3, 2], [3, 0, 2]])  # reordered, rotated
    >>> match_pose_faces(rest, [[0, 2, 1], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    Traceback (most recent call last):
    ...
    gcdeform.errors.PoseError: face 0 (0 2 1) is reflected: the rest cage has it as (0 1 2)
    """
    rest = np.asarray(rest_faces, dtype=np.int64)
    k = rest.shape[1]
    rest_keys = _rows(_canonical(rest) if k == 3 else rest)
    known = set(rest_keys.tolist())
    polys = [np.asarray(p, dtype=np.int64) for p in pose_faces]
    if k == 2 and all(len(p) == 2 for p in polys):
        pose = np.array(polys, dtype=np.int64).reshape(-1, 2)
        if len(pose) == len(rest) and np.array_equal(np.sort(rest_keys), np.sort(_rows(pose))):
            return
        raise PoseError(f"edges differ from the rest cage's ({len(pose)} edges, the rest cage has {len(rest)})")
    used = []
    for j, p in enumerate(polys):
        if len(p) < 3:
            raise PoseError(f"face {j} has {len(p)} corners")
        tris = _fan_in(p, known)
        if tris is None:
            shown = " ".join(map(str, p.tolist()))
            flipped = _fan_in(p[::-1], known)
            if flipped is not None:
                rest_form = " ".join(map(str, _canonical(p[::-1][None])[0].tolist())) if len(p) == 3 else None
                raise PoseError(f"face {j} ({shown}) is reflected: the rest cage has it as ({rest_form})"
                                if rest_form else f"face {j} ({shown}) is reflected against the rest cage's")
            raise PoseError(f"face {j} ({shown}) is not a face of the rest cage")
        used.append(tris)
    got = np.sort(_rows(np.concatenate(used)))
    if len(got) != len(rest_keys) or not np.array_equal(got, np.sort(rest_keys)):
        raise PoseError(f"faces cover {len(got)} rest triangles with repeats or gaps; the rest cage has "
                        f"{len(rest_keys)}")


def match_pose_polygons(rest_polygons, pose_faces):
    """Check that a pose's faces are the rest cage's polygons, up to order and a rotation of each.

    For a cage split around its polygons' centres (``split4``): every pose
    must have the same polygons, since the split depends on them (a triangulated
    pose is refused). Raises :class:`PoseError` naming the first face that differs.

    >>> match_pose_polygons([[0, 1, 2, 3], [3, 2, 4]], [[2, 4, 3], [1, 2, 3, 0]])
    >>> match_pose_polygons([[0, 1, 2, 3], [3, 2, 4]], [[0, 1, 2], [0, 2, 3], [3, 2, 4]])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    gcdeform.errors.PoseError: face 0 (0 1 2) is not a face of the rest cage, ...: a pose needs the same polygons
    """
    def key(p):
        p = np.asarray(p, dtype=np.int64)
        return tuple(np.roll(p, -int(np.argmin(p))).tolist()) if len(p) else ()

    known = {}
    for p in rest_polygons:
        known[key(p)] = known.get(key(p), 0) + 1
    left = dict(known)
    for j, p in enumerate(pose_faces):
        k = key(p)
        if left.get(k, 0) > 0:
            left[k] -= 1
            continue
        shown = " ".join(map(str, np.asarray(p).tolist()))
        if key(np.asarray(p)[::-1]) in known:
            raise PoseError(f"face {j} ({shown}) is reflected against the rest cage's")
        why = "appears more often than in the rest cage" if k in known else "is not a face of the rest cage"
        raise PoseError(f"face {j} ({shown}) {why}, whose faces of more than 3 corners have no fixed diagonal: "
                        "a pose needs the same polygons")
    missing = sum(left.values())
    if missing:
        raise PoseError(f"{missing} of the rest cage's {len(rest_polygons)} faces are missing")


def _fan_in(polygon, known):
    """The canonical fan triangles of ``polygon`` from the first corner whose fan is all ``known``, or None."""
    n = len(polygon)
    for r in range(n if n > 3 else 1):
        p = np.roll(polygon, -r)
        tris = _canonical(np.stack([np.full(n - 2, p[0]), p[1:-1], p[2:]], axis=1))
        if all(key in known for key in _rows(tris).tolist()):
            return tris
    return None


def collapsed_cells(stack, cells):
    """(pose, cell) index pairs of faces (2D: edges) with no normal in a stack of poses.

    stack (K,V,d), cells (T,d) -> (M,2) int: twice a face's area (an edge's
    length) at most :data:`~gcdeform.constants.DEGENERATE_TOL` x the pose's
    bounding diagonal squared (to the first power for edges).
    """
    stack = np.asarray(stack, dtype=np.float64)
    scale = np.array([bounding_diagonal(c) for c in stack])
    stack = stack / np.where(scale > 0, scale, 1.0)[:, None, None]  # unit diagonal: no overflow, no underflow
    if cells.shape[1] == 3:
        size = np.linalg.norm(face_cross(stack, cells), axis=-1)
    else:
        size = np.linalg.norm(stack[:, cells[:, 1]] - stack[:, cells[:, 0]], axis=-1)
    return np.argwhere(size <= DEGENERATE_TOL)


def interpolate_frames(stack, frames):
    """``frames`` cages evenly spaced along the piecewise-linear path through ``stack`` (K,V,d).

    The first and last frames are the first and last cages.

    >>> import numpy as np
    >>> interpolate_frames(np.array([[[0.0, 0.0]], [[2.0, 4.0]]]), 3)[:, 0]
    array([[0., 0.],
           [1., 2.],
           [2., 4.]])
    """
    stack = np.asarray(stack, dtype=np.float64)
    t = np.linspace(0.0, len(stack) - 1, frames)
    i = np.minimum(np.floor(t).astype(int), len(stack) - 2)
    w = (t - i)[:, None, None]
    return (1.0 - w) * stack[i] + w * stack[i + 1]
