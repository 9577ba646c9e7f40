"""Self-intersections of a small triangle cage in plain Python and numpy, nothing compiled.

:mod:`gcdeform.kernels.intersect` counts the same clashes (:mod:`gcdeform.intersect`
defines them) with the same exact tests behind a BVH. Here the broad phase is
every pair of faces whose closed bounding boxes meet (sort and sweep along one
axis in numpy, then the other two), and the narrow phase the same
decisions in Python, each the sign of an orientation predicate: evaluated in
floating point with Shewchuk's a-priori bound and, when that does not settle
it, exactly in rationals (:class:`fractions.Fraction`: every double is one).
Exact predicates give exact answers, so both paths return the same faces on
every input and every CPU.
"""

from fractions import Fraction

import numpy as np

_EPS = 2.0 ** -53
_O3_BOUND = (7.0 + 56.0 * _EPS) * _EPS  # Shewchuk's o3derrboundA
_O2_BOUND = (3.0 + 16.0 * _EPS) * _EPS  # Shewchuk's ccwerrboundA


def _sign(x):
    return (x > 0) - (x < 0)


def orient3d(v, a, b, c, d):
    """Sign of det[b-a, c-a, d-a] (+1 when d is on the side of (b-a) x (c-a)); ``v`` a list of 3-tuples."""
    (ax, ay, az), (bx, by, bz), (cx, cy, cz), (dx, dy, dz) = v[a], v[b], v[c], v[d]
    ux, uy, uz = bx - ax, by - ay, bz - az
    wx, wy, wz = cx - ax, cy - ay, cz - az
    tx, ty, tz = dx - ax, dy - ay, dz - az
    p1, p2, p3, p4, p5, p6 = wy * tz, wz * ty, wz * tx, wx * tz, wx * ty, wy * tx
    det = ux * (p1 - p2) + uy * (p3 - p4) + uz * (p5 - p6)
    perm = abs(ux) * (abs(p1) + abs(p2)) + abs(uy) * (abs(p3) + abs(p4)) + abs(uz) * (abs(p5) + abs(p6))
    bound = _O3_BOUND * perm
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if perm == 0.0:
        return 0
    q = [tuple(Fraction(x) for x in v[i]) for i in (a, b, c, d)]
    u, w, t = ([q[k][i] - q[0][i] for i in range(3)] for k in (1, 2, 3))
    return _sign(u[0] * (w[1] * t[2] - w[2] * t[1]) + u[1] * (w[2] * t[0] - w[0] * t[2])
                 + u[2] * (w[0] * t[1] - w[1] * t[0]))


def orient2d(v, a, b, c, k):
    """Sign of det[b-a, c-a] in coordinates (k+1, k+2) mod 3 (the plane normal to axis k)."""
    i, j = (k + 1) % 3, (k + 2) % 3
    left = (v[b][i] - v[a][i]) * (v[c][j] - v[a][j])
    right = (v[b][j] - v[a][j]) * (v[c][i] - v[a][i])
    det = left - right
    perm = abs(left) + abs(right)
    if det > _O2_BOUND * perm:
        return 1
    if det < -_O2_BOUND * perm:
        return -1
    if perm == 0.0:
        return 0
    fa, fb, fc = (tuple(Fraction(x) for x in v[n]) for n in (a, b, c))
    return _sign((fb[i] - fa[i]) * (fc[j] - fa[j]) - (fb[j] - fa[j]) * (fc[i] - fa[i]))


def _axis(v, a, b, c):
    """An axis in which triangle abc projects to a non-degenerate one (its largest normal component first)."""
    u = [v[b][i] - v[a][i] for i in range(3)]
    w = [v[c][i] - v[a][i] for i in range(3)]
    n = [abs(u[1] * w[2] - u[2] * w[1]), abs(u[2] * w[0] - u[0] * w[2]), abs(u[0] * w[1] - u[1] * w[0])]
    k0 = 0 if (n[0] >= n[1] and n[0] >= n[2]) else (1 if n[1] >= n[2] else 2)
    for t in range(3):
        if orient2d(v, a, b, c, (k0 + t) % 3) != 0:
            return (k0 + t) % 3
    return k0


def _between(v, p, q, x, k):
    i, j = (k + 1) % 3, (k + 2) % 3
    return (min(v[p][i], v[q][i]) <= v[x][i] <= max(v[p][i], v[q][i])
            and min(v[p][j], v[q][j]) <= v[x][j] <= max(v[p][j], v[q][j]))


def _segments_meet(v, p, q, r, s, k):
    d1, d2 = orient2d(v, r, s, p, k), orient2d(v, r, s, q, k)
    d3, d4 = orient2d(v, p, q, r, k), orient2d(v, p, q, s, k)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return ((d1 == 0 and _between(v, r, s, p, k)) or (d2 == 0 and _between(v, r, s, q, k))
            or (d3 == 0 and _between(v, p, q, r, k)) or (d4 == 0 and _between(v, p, q, s, k)))


def _in_triangle(v, x, a, b, c, k):
    s = (orient2d(v, a, b, x, k), orient2d(v, b, c, x, k), orient2d(v, c, a, x, k))
    return not (min(s) < 0 < max(s))


def _segment_in_triangle(v, u, w, a, b, c, k):
    return (_in_triangle(v, u, a, b, c, k) or _segments_meet(v, u, w, a, b, k)
            or _segments_meet(v, u, w, b, c, k) or _segments_meet(v, u, w, c, a, k))


def _coplanar_triangles(v, a, b, c, d, e, f, k):
    return (_segment_in_triangle(v, a, b, d, e, f, k) or _segment_in_triangle(v, b, c, d, e, f, k)
            or _segment_in_triangle(v, c, a, d, e, f, k) or _in_triangle(v, d, a, b, c, k))


def _in_wedge(v, x, p, a, b, k):
    s = orient2d(v, p, a, b, k)
    return s != 0 and orient2d(v, p, a, x, k) * s >= 0 and orient2d(v, p, x, b, k) * s >= 0


def _segment_meets_triangle(v, u, w, su, sw, a, b, c):
    if su * sw > 0:
        return False
    if su == 0 and sw == 0:
        return _segment_in_triangle(v, u, w, a, b, c, _axis(v, a, b, c))
    sig = sw if sw != 0 else -su
    return (orient3d(v, u, w, a, b) * sig >= 0 and orient3d(v, u, w, b, c) * sig >= 0
            and orient3d(v, u, w, c, a) * sig >= 0)


def triangles_meet(v, p1, q1, r1, p2, q2, r2):
    """The closed triangles p1q1r1 and p2q2r2 (no shared vertex) have a common point."""
    a1, b1, c1 = (orient3d(v, p2, q2, r2, x) for x in (p1, q1, r1))
    if abs(a1 + b1 + c1) == 3:
        return False
    a2, b2, c2 = (orient3d(v, p1, q1, r1, x) for x in (p2, q2, r2))
    if abs(a2 + b2 + c2) == 3:
        return False
    if a1 == b1 == c1 == 0:
        return _coplanar_triangles(v, p1, q1, r1, p2, q2, r2, _axis(v, p2, q2, r2))
    if a2 == b2 == c2 == 0:
        return _coplanar_triangles(v, p1, q1, r1, p2, q2, r2, _axis(v, p1, q1, r1))
    return (_segment_meets_triangle(v, p1, q1, a1, b1, p2, q2, r2)
            or _segment_meets_triangle(v, q1, r1, b1, c1, p2, q2, r2)
            or _segment_meets_triangle(v, r1, p1, c1, a1, p2, q2, r2)
            or _segment_meets_triangle(v, p2, q2, a2, b2, p1, q1, r1)
            or _segment_meets_triangle(v, q2, r2, b2, c2, p1, q1, r1)
            or _segment_meets_triangle(v, r2, p2, c2, a2, p1, q1, r1))


def wedges_meet(v, p, a, b, c, d):
    """Faces pab and pcd (sharing only p) meet in a point other than p."""
    sc, sd = orient3d(v, p, a, b, c), orient3d(v, p, a, b, d)
    if sc * sd > 0:
        return False
    sa, sb = orient3d(v, p, c, d, a), orient3d(v, p, c, d, b)
    if sa * sb > 0:
        return False
    if (sc == 0 and sd == 0) or (sa == 0 and sb == 0):
        k = _axis(v, p, a, b) if (sc == 0 and sd == 0) else _axis(v, p, c, d)
        return (_in_wedge(v, c, p, a, b, k) or _in_wedge(v, d, p, a, b, k)
                or _in_wedge(v, a, p, c, d, k) or _in_wedge(v, b, p, c, d, k))
    sig = sd if sd != 0 else -sc
    return orient3d(v, c, d, p, a) * sig >= 0 and orient3d(v, c, d, b, p) * sig >= 0


def folded(v, p, q, r, s):
    """Faces pqr and pqs (sharing the edge pq) overlap beyond it: coplanar, r and s on one side."""
    if orient3d(v, p, q, r, s) != 0:
        return False
    k = _axis(v, p, q, r)
    return orient2d(v, p, q, r, k) * orient2d(v, p, q, s, k) > 0


def faces_clash(v, f, g):
    """Faces f and g (3-tuples of indices) meet in more than what they share. ``n`` counts f's corners
    that are g's vertices, a repeated index twice, as the kernel does (a face of zero area, which the
    checks refuse first, then takes the kernel's branch too)."""
    n = sum(x in g for x in f)
    if n == 0:
        return triangles_meet(v, *f, *g)
    if n >= 3:
        return True
    # rotate f so that a shared corner comes first (for an edge: the first of the pair in f's order)
    i = next(k for k in range(3) if f[k] in g)
    if n == 2 and i == 0 and f[1] not in g:  # the shared pair wraps around: (s, x, s)
        i = 2
    p, a, b = f[i], f[(i + 1) % 3], f[(i + 2) % 3]
    j = g.index(p)
    c, d = g[(j + 1) % 3], g[(j + 2) % 3]
    if n == 1:
        return wedges_meet(v, p, a, b, c, d)
    return folded(v, p, a, b, d if c == a else c)


def box_sweep(v, faces):
    """The faces' bounding boxes swept along the axis where that leaves fewest pairs: ``(order, end, lo,
    hi)``, ``order`` the faces sorted by their boxes' low end on that axis, ``end[r]`` the end of the run of
    boxes after rank r whose low end is at most its high end. Those runs hold every pair of boxes that
    meet, each once; :func:`sweep_size` counts them before any pair is formed."""
    p = v[faces]
    lo, hi = p.min(axis=1), p.max(axis=1)
    best = None
    for axis in range(3):
        order = np.argsort(lo[:, axis], kind="stable")
        end = np.searchsorted(lo[order, axis], hi[order, axis], side="right")
        if best is None or sweep_size(end) < sweep_size(best[1]):
            best = (order, end)
    return best[0], best[1], lo, hi


def sweep_size(end):
    """How many pairs the sweep's runs (:func:`box_sweep`'s ``end``) hold."""
    return int(np.maximum(end - np.arange(len(end)) - 1, 0).sum())


def candidate_pairs(v, faces, sweep=None):
    """(i, j) face indices, the faces whose closed bounding boxes meet: every pair that can clash (the
    sweep's runs, kept where the boxes meet on every axis)."""
    order, end, lo, hi = box_sweep(v, faces) if sweep is None else sweep
    run = np.maximum(end - np.arange(len(order)) - 1, 0)
    a = np.repeat(np.arange(len(order)), run)
    b = a + 1 + (np.arange(run.sum()) - np.repeat(np.cumsum(run) - run, run))  # a+1 .. end-1 per a
    i, j = order[a], order[b]
    keep = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    return i[keep], j[keep]


def self_intersecting_faces(v, faces, pairs=None):
    """Boolean (T,) mask of the faces that clash with another face; ``v`` the cage's vertices scaled by
    a power of two (:func:`gcdeform.intersect.normalized`), ``faces`` (T,3) int64; ``pairs`` their
    :func:`candidate_pairs` if the caller has them."""
    hit = np.zeros(len(faces), bool)
    points = [tuple(r) for r in v.tolist()]
    rows = [tuple(r) for r in faces.tolist()]
    for i, j in zip(*(candidate_pairs(v, faces) if pairs is None else pairs), strict=True):
        if not (hit[i] and hit[j]) and faces_clash(points, rows[i], rows[j]):
            hit[i] = hit[j] = True
    return hit
