r"""Self-intersections of a triangle cage, compiled: the exact tests of :mod:`gcdeform.intersect` (which
defines a clash and its predicates) behind a BVH broad phase.

Broad phase: bounding-volume hierarchies, each the complete binary tree over
boxes sorted by the Morton code of their centres, ``BVH_LEAF`` boxes a leaf
(threads take interleaved queries). Two passes mark the faces of clashing pairs:

- Pairs that share a vertex P (the corner pass, per vertex). Their clash, if
  any, reaches P, so only the directions from P matter: each corner (P, f)
  becomes the arc of the unit sphere around P between the directions of f's
  two edges there, inside the box of its chord grown by its sagitta, and two
  faces can clash at P only if these boxes meet. A star of up to
  ``STAR_DIRECT`` corners compares all its pairs; a larger one builds a BVH of
  its arcs, so a vertex of any valence costs O(k log k): the 10,000 slivers of
  a fanned 10,000-gon cap all contain its first vertex (their face boxes all
  overlap there), but are tiny disjoint arcs around it. Each pair is tested at
  its lowest shared vertex only.
- Pairs that share none (the face pass): a BVH over the face boxes, queried
  by every face. Each pair is tested from the query of its face with the looser
  box (``looseness``: the box's middle extent over the triangle's width, ties
  by index), and nodes carry the least looseness below them, so a compact face
  never wades through the boxes of slivers; a loose query prunes with its
  triangle (a conservative separating-axis test against the node box), not
  only its box. A subtree whose faces all share one vertex (its tag) is
  skipped by the faces that have that vertex: those pairs were the corner
  pass's (a whole fanned cap, for its own faces).
"""

import numpy as np
from numba import njit

from ..constants import ARC_PAD, BOX_MARGIN, BVH_LEAF, INTERSECT_CHUNK, STAR_DIRECT, TRIANGLE_KEY
from .jit import KERNEL, run_workers, worker_count

_EPS = 2.0 ** -53
_O3_BOUND = (7.0 + 56.0 * _EPS) * _EPS  # Shewchuk's o3derrboundA
_O2_BOUND = (3.0 + 16.0 * _EPS) * _EPS  # Shewchuk's ccwerrboundA
_SPLITTER = 2.0 ** 27 + 1.0  # Dekker's split of a double into two 26-bit halves
_STACK = 128  # BVH traversal stack: two entries per level of a tree of < 2^63 leaves

# ----------------------------------------------------------------------------- exact arithmetic


@njit(**KERNEL)
def _two_sum(a, b):
    """(x, y) with x = fl(a + b) and x + y = a + b exactly (Knuth)."""
    x = a + b
    bv = x - a
    av = x - bv
    return x, (a - av) + (b - bv)


@njit(**KERNEL)
def _two_prod(a, b):
    """(x, y) with x = fl(a b) and x + y = a b exactly (Dekker)."""
    x = a * b
    c = _SPLITTER * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLITTER * b
    bh = c - (c - b)
    bl = b - bh
    return x, al * bl - (((x - ah * bh) - al * bh) - ah * bl)


@njit(**KERNEL)
def _push3(buf, n, s, x, y, z):
    """Append s x y z (s = +-1) to buf[n:] as four doubles of exact sum; returns the new n."""
    h, lo = _two_prod(x, y)
    h1, l1 = _two_prod(h, z)
    h2, l2 = _two_prod(lo, z)
    buf[n] = s * h1
    buf[n + 1] = s * l1
    buf[n + 2] = s * h2
    buf[n + 3] = s * l2
    return n + 4


@njit(**KERNEL)
def _push2(buf, n, s, x, y):
    """Append s x y to buf[n:] as two doubles of exact sum."""
    h, lo = _two_prod(x, y)
    buf[n] = s * h
    buf[n + 1] = s * lo
    return n + 2


@njit(**KERNEL)
def _sign_of_sum(buf, n):
    """The sign of the exact sum of buf[:n], overwritten.

    Grow-Expansion with zero elimination, in place (the expansion, increasing
    and nonoverlapping, is never longer than the number of terms read): the
    sign of the sum is that of its last component.
    """
    m = 0
    for i in range(n):
        q = buf[i]
        k = 0
        for j in range(m):
            q, err = _two_sum(q, buf[j])
            if err != 0.0:
                buf[k] = err
                k += 1
        if q != 0.0:
            buf[k] = q
            k += 1
        m = k
    if m == 0:
        return 0
    return 1 if buf[m - 1] > 0.0 else -1


@njit(**KERNEL)
def _push_det3(buf, n, s, v, p, q, r):
    """Append s det[v_p; v_q; v_r] (six products)."""
    n = _push3(buf, n, s, v[p, 0], v[q, 1], v[r, 2])
    n = _push3(buf, n, -s, v[p, 0], v[q, 2], v[r, 1])
    n = _push3(buf, n, s, v[p, 1], v[q, 2], v[r, 0])
    n = _push3(buf, n, -s, v[p, 1], v[q, 0], v[r, 2])
    n = _push3(buf, n, s, v[p, 2], v[q, 0], v[r, 1])
    return _push3(buf, n, -s, v[p, 2], v[q, 1], v[r, 0])


@njit(**KERNEL)
def _orient3d_exact(v, a, b, c, d):
    """det[b-a, c-a, d-a] = det[[1, a], [1, b], [1, c], [1, d]], exactly."""
    buf = np.empty(96)
    n = np.int64(0)  # not the literal 0: one compiled version of the _push functions
    n = _push_det3(buf, n, 1.0, v, b, c, d)
    n = _push_det3(buf, n, -1.0, v, a, c, d)
    n = _push_det3(buf, n, 1.0, v, a, b, d)
    n = _push_det3(buf, n, -1.0, v, a, b, c)
    return _sign_of_sum(buf, n)


@njit(**KERNEL)
def orient3d(v, a, b, c, d):
    """Sign of det[b-a, c-a, d-a]: +1 when d is on the side of (b-a) x (c-a)."""
    ux, uy, uz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
    wx, wy, wz = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
    tx, ty, tz = v[d, 0] - v[a, 0], v[d, 1] - v[a, 1], v[d, 2] - v[a, 2]
    p1, p2 = wy * tz, wz * ty
    p3, p4 = wz * tx, wx * tz
    p5, p6 = wx * ty, wy * tx
    det = ux * (p1 - p2) + uy * (p3 - p4) + uz * (p5 - p6)
    perm = abs(ux) * (abs(p1) + abs(p2)) + abs(uy) * (abs(p3) + abs(p4)) + abs(uz) * (abs(p5) + abs(p6))
    bound = _O3_BOUND * perm
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if perm == 0.0:  # every product has an exactly zero difference in it
        return 0
    return _orient3d_exact(v, a, b, c, d)


@njit(**KERNEL)
def orient2d(v, a, b, c, k):
    """Sign of det[b-a, c-a] in coordinates (k+1, k+2) mod 3 (the plane normal to axis k)."""
    i, j = (k + 1) % 3, (k + 2) % 3
    left = (v[b, i] - v[a, i]) * (v[c, j] - v[a, j])
    right = (v[b, j] - v[a, j]) * (v[c, i] - v[a, i])
    det = left - right
    perm = abs(left) + abs(right)
    bound = _O2_BOUND * perm
    if det > bound:
        return 1
    if det < -bound:
        return -1
    if perm == 0.0:
        return 0
    buf = np.empty(12)
    n = np.int64(0)
    n = _push2(buf, n, 1.0, v[a, i], v[b, j])
    n = _push2(buf, n, -1.0, v[a, j], v[b, i])
    n = _push2(buf, n, 1.0, v[b, i], v[c, j])
    n = _push2(buf, n, -1.0, v[b, j], v[c, i])
    n = _push2(buf, n, 1.0, v[c, i], v[a, j])
    n = _push2(buf, n, -1.0, v[c, j], v[a, i])
    return _sign_of_sum(buf, n)


# ----------------------------------------------------------------------------- 2D tests (coplanar cases)


@njit(**KERNEL)
def _axis(v, a, b, c):
    """An axis k in which triangle abc projects to a non-degenerate one (its largest
    normal component first); that of the largest component if there is none."""
    ux, uy, uz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
    wx, wy, wz = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
    n0 = abs(uy * wz - uz * wy)
    n1 = abs(uz * wx - ux * wz)
    n2 = abs(ux * wy - uy * wx)
    k0 = 0 if (n0 >= n1 and n0 >= n2) else (1 if n1 >= n2 else 2)
    for t in range(3):
        k = (k0 + t) % 3
        if orient2d(v, a, b, c, k) != 0:
            return k
    return k0


@njit(**KERNEL)
def _between(v, p, q, x, k):
    """x (collinear with p, q in the plane normal to k) lies on the closed segment pq."""
    i, j = (k + 1) % 3, (k + 2) % 3
    return (min(v[p, i], v[q, i]) <= v[x, i] <= max(v[p, i], v[q, i])
            and min(v[p, j], v[q, j]) <= v[x, j] <= max(v[p, j], v[q, j]))


@njit(**KERNEL)
def _segments_meet(v, p, q, r, s, k):
    """The closed segments pq and rs meet (plane normal to k)."""
    d1 = orient2d(v, r, s, p, k)
    d2 = orient2d(v, r, s, q, k)
    d3 = orient2d(v, p, q, r, k)
    d4 = orient2d(v, p, q, s, k)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return ((d1 == 0 and _between(v, r, s, p, k)) or (d2 == 0 and _between(v, r, s, q, k))
            or (d3 == 0 and _between(v, p, q, r, k)) or (d4 == 0 and _between(v, p, q, s, k)))


@njit(**KERNEL)
def _in_triangle(v, x, a, b, c, k):
    """x lies in the closed triangle abc (plane normal to k; either orientation)."""
    s1 = orient2d(v, a, b, x, k)
    s2 = orient2d(v, b, c, x, k)
    s3 = orient2d(v, c, a, x, k)
    return not ((s1 < 0 or s2 < 0 or s3 < 0) and (s1 > 0 or s2 > 0 or s3 > 0))


@njit(**KERNEL)
def _segment_in_triangle(v, u, w, a, b, c, k):
    """The closed segment uw meets the closed triangle abc, all in one plane."""
    return (_in_triangle(v, u, a, b, c, k) or _segments_meet(v, u, w, a, b, k)
            or _segments_meet(v, u, w, b, c, k) or _segments_meet(v, u, w, c, a, k))


@njit(**KERNEL)
def _coplanar_triangles(v, a, b, c, d, e, f, k):
    """The closed coplanar triangles abc and def meet: edges cross, or one holds a corner of the other."""
    return (_segment_in_triangle(v, a, b, d, e, f, k) or _segment_in_triangle(v, b, c, d, e, f, k)
            or _segment_in_triangle(v, c, a, d, e, f, k) or _in_triangle(v, d, a, b, c, k))


@njit(**KERNEL)
def _in_wedge(v, x, p, a, b, k):
    """x lies in the closed sector at p spanned by pa and pb (narrower than pi; plane normal to k)."""
    s = orient2d(v, p, a, b, k)
    return s != 0 and orient2d(v, p, a, x, k) * s >= 0 and orient2d(v, p, x, b, k) * s >= 0


# ----------------------------------------------------------------------------- 3D pair tests


@njit(**KERNEL)
def _segment_meets_triangle(v, u, w, su, sw, a, b, c):
    """The closed segment uw meets the closed triangle abc; su, sw = o(a,b,c,u), o(a,b,c,w)."""
    if su * sw > 0:
        return False
    if su == 0 and sw == 0:
        return _segment_in_triangle(v, u, w, a, b, c, _axis(v, a, b, c))
    sig = sw if sw != 0 else -su  # sign(sw - su): the side the segment goes to
    return (orient3d(v, u, w, a, b) * sig >= 0 and orient3d(v, u, w, b, c) * sig >= 0
            and orient3d(v, u, w, c, a) * sig >= 0)


@njit(**KERNEL)
def triangles_meet(v, p1, q1, r1, p2, q2, r2):
    """The closed triangles p1q1r1 and p2q2r2 (no shared vertex) have a common point."""
    a1 = orient3d(v, p2, q2, r2, p1)
    b1 = orient3d(v, p2, q2, r2, q1)
    c1 = orient3d(v, p2, q2, r2, r1)
    if (a1 > 0 and b1 > 0 and c1 > 0) or (a1 < 0 and b1 < 0 and c1 < 0):
        return False
    a2 = orient3d(v, p1, q1, r1, p2)
    b2 = orient3d(v, p1, q1, r1, q2)
    c2 = orient3d(v, p1, q1, r1, r2)
    if (a2 > 0 and b2 > 0 and c2 > 0) or (a2 < 0 and b2 < 0 and c2 < 0):
        return False
    if a1 == 0 and b1 == 0 and c1 == 0:
        return _coplanar_triangles(v, p1, q1, r1, p2, q2, r2, _axis(v, p2, q2, r2))
    if a2 == 0 and b2 == 0 and c2 == 0:
        return _coplanar_triangles(v, p1, q1, r1, p2, q2, r2, _axis(v, p1, q1, r1))
    return (_segment_meets_triangle(v, p1, q1, a1, b1, p2, q2, r2)
            or _segment_meets_triangle(v, q1, r1, b1, c1, p2, q2, r2)
            or _segment_meets_triangle(v, r1, p1, c1, a1, p2, q2, r2)
            or _segment_meets_triangle(v, p2, q2, a2, b2, p1, q1, r1)
            or _segment_meets_triangle(v, q2, r2, b2, c2, p1, q1, r1)
            or _segment_meets_triangle(v, r2, p2, c2, a2, p1, q1, r1))


@njit(**KERNEL)
def wedges_meet(v, p, a, b, c, d):
    """Faces pab and pcd (sharing only p) meet in a point other than p."""
    sc = orient3d(v, p, a, b, c)
    sd = orient3d(v, p, a, b, d)
    if sc * sd > 0:
        return False
    sa = orient3d(v, p, c, d, a)
    sb = orient3d(v, p, c, d, b)
    if sa * sb > 0:
        return False
    if (sc == 0 and sd == 0) or (sa == 0 and sb == 0):
        k = _axis(v, p, a, b) if (sc == 0 and sd == 0) else _axis(v, p, c, d)
        return (_in_wedge(v, c, p, a, b, k) or _in_wedge(v, d, p, a, b, k)
                or _in_wedge(v, a, p, c, d, k) or _in_wedge(v, b, p, c, d, k))
    sig = sd if sd != 0 else -sc
    return orient3d(v, c, d, p, a) * sig >= 0 and orient3d(v, c, d, b, p) * sig >= 0


@njit(**KERNEL)
def folded(v, p, q, r, s):
    """Faces pqr and pqs (sharing the edge pq) overlap beyond it: coplanar, r and s on one side."""
    if orient3d(v, p, q, r, s) != 0:
        return False
    k = _axis(v, p, q, r)
    return orient2d(v, p, q, r, k) * orient2d(v, p, q, s, k) > 0


@njit(**KERNEL)
def shared_count(faces, f, g):
    """How many corners of face f are vertices of face g."""
    n = 0
    for i in range(3):
        x = faces[f, i]
        if x == faces[g, 0] or x == faces[g, 1] or x == faces[g, 2]:
            n += 1
    return n


@njit(**KERNEL)
def faces_clash(v, faces, f, g):
    """Faces f and g meet in more than what they share (module docstring)."""
    n = shared_count(faces, f, g)
    if n == 0:
        return triangles_meet(v, faces[f, 0], faces[f, 1], faces[f, 2], faces[g, 0], faces[g, 1], faces[g, 2])
    if n >= 3:
        return True
    # rotate both faces so that their shared corners come first
    i = 0
    while faces[f, i] != faces[g, 0] and faces[f, i] != faces[g, 1] and faces[f, i] != faces[g, 2]:
        i += 1
    if n == 2 and i == 0:  # the shared pair may wrap around: (x, s, s) or (s, x, s)
        nxt = faces[f, 1]
        if nxt != faces[g, 0] and nxt != faces[g, 1] and nxt != faces[g, 2]:
            i = 2
    p, a, b = faces[f, i], faces[f, (i + 1) % 3], faces[f, (i + 2) % 3]
    j = 0
    while faces[g, j] != p:
        j += 1
    c, d = faces[g, (j + 1) % 3], faces[g, (j + 2) % 3]
    if n == 1:
        return wedges_meet(v, p, a, b, c, d)
    # shared edge p-a (in f's order); g's third corner is the one that is not a
    s = d if c == a else c
    return folded(v, p, a, b, s)


# ----------------------------------------------------------------------------- BVH


@njit(**KERNEL)
def _spread10(x):
    """The 10 low bits of x spread to every third bit."""
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    return (x | (x << 2)) & 0x09249249


@njit(**KERNEL)
def morton_order(lo, hi, group):
    """Indices sorting the boxes (lo, hi) by ``group`` (if not empty), then by the Morton
    code of their centres (10 bits an axis)."""
    n = lo.shape[0]
    cmin = np.full(3, np.inf)
    cmax = np.full(3, -np.inf)
    for i in range(n):
        for k in range(3):
            c = lo[i, k] + hi[i, k]
            cmin[k] = min(cmin[k], c)
            cmax[k] = max(cmax[k], c)
    scale = np.empty(3)
    for k in range(3):
        span = cmax[k] - cmin[k]
        scale[k] = 1023.0 / span if span > 0.0 else 0.0
    code = np.empty(n, np.int64)
    for i in range(n):
        m = 0
        for k in range(3):
            q = int((lo[i, k] + hi[i, k] - cmin[k]) * scale[k])
            m |= _spread10(min(1023, max(0, q))) << (2 - k)
        code[i] = m | (group[i] << 30) if group.shape[0] > 0 else m
    return np.argsort(code, kind="mergesort")


@njit(**KERNEL)
def build_tree(lo, hi, leaf, faces, valence, key, group):
    """A BVH over the boxes (lo, hi): the complete binary tree (heap layout, leaves
    from ``width - 1`` on) over the boxes sorted by ``group``, then Morton code,
    ``leaf`` boxes a leaf.

    Returns (order, width, node_lo, node_hi, node_tag, node_key). With ``faces``
    (a row per box; else an empty array) a node's tag is a vertex that all its
    faces share (the one of highest ``valence``), else -1; -2 marks an empty
    node. node_key is the least ``key`` of the node's boxes (with ``key`` empty: -inf).
    """
    order = morton_order(lo, hi, group)
    n = order.shape[0]
    leaves = max(1, (n + leaf - 1) // leaf)
    width = 1
    while width < leaves:
        width *= 2
    m = 2 * width - 1
    node_lo = np.empty((m, 3))
    node_hi = np.empty((m, 3))
    node_tag = np.empty(m, np.int64)
    node_key = np.empty(m)
    tagged = faces.shape[0] > 0
    keyed = key.shape[0] > 0
    for j in range(width):
        nd = width - 1 + j
        s0, s1 = j * leaf, min(n, (j + 1) * leaf)
        for k in range(3):
            node_lo[nd, k] = np.inf
            node_hi[nd, k] = -np.inf
        node_tag[nd] = -2 if s0 >= n else -1
        node_key[nd] = np.inf if keyed else -np.inf
        for s in range(s0, s1):
            t = order[s]
            for k in range(3):
                node_lo[nd, k] = min(node_lo[nd, k], lo[t, k])
                node_hi[nd, k] = max(node_hi[nd, k], hi[t, k])
            if keyed:
                node_key[nd] = min(node_key[nd], key[t])
        if tagged and s0 < n:
            best = -1
            for c in range(3):
                x = faces[order[s0], c]
                ok = True
                for s in range(s0 + 1, s1):
                    t = order[s]
                    if x != faces[t, 0] and x != faces[t, 1] and x != faces[t, 2]:
                        ok = False
                        break
                if ok and (best < 0 or valence[x] > valence[best]):
                    best = x
            node_tag[nd] = best
    for nd in range(width - 2, -1, -1):
        a, b = 2 * nd + 1, 2 * nd + 2
        for k in range(3):
            node_lo[nd, k] = min(node_lo[a, k], node_lo[b, k])
            node_hi[nd, k] = max(node_hi[a, k], node_hi[b, k])
        node_key[nd] = min(node_key[a], node_key[b])
        ta, tb = node_tag[a], node_tag[b]
        node_tag[nd] = tb if ta == -2 else (ta if (tb == -2 or ta == tb) else -1)
    return order, width, node_lo, node_hi, node_tag, node_key


@njit(**KERNEL)
def _apart_on(ax, ay, az, x0, y0, z0, x1, y1, z1, x2, y2, z2, hx, hy, hz):
    """The triangle (box-centred corners) and the box of half-sizes h are apart along
    the axis a, by more than rounding (BOX_MARGIN, module docstring)."""
    p0 = ax * x0 + ay * y0 + az * z0
    p1 = ax * x1 + ay * y1 + az * z1
    p2 = ax * x2 + ay * y2 + az * z2
    r = hx * abs(ax) + hy * abs(ay) + hz * abs(az) + BOX_MARGIN * (abs(ax) + abs(ay) + abs(az))
    return min(p0, p1, p2) > r or max(p0, p1, p2) < -r


@njit(**KERNEL)
def _triangle_misses_box(v, a, b, c, node_lo, node_hi, nd):
    """Triangle abc and the box of node nd are apart (separating axes, Akenine-Moller):
    the box's normals are its caller's box test; here the triangle's normal and the
    nine edge x box-axis directions. Conservative: never True for a touching pair."""
    cx = 0.5 * (node_lo[nd, 0] + node_hi[nd, 0])
    cy = 0.5 * (node_lo[nd, 1] + node_hi[nd, 1])
    cz = 0.5 * (node_lo[nd, 2] + node_hi[nd, 2])
    hx = 0.5 * (node_hi[nd, 0] - node_lo[nd, 0])
    hy = 0.5 * (node_hi[nd, 1] - node_lo[nd, 1])
    hz = 0.5 * (node_hi[nd, 2] - node_lo[nd, 2])
    x0, y0, z0 = v[a, 0] - cx, v[a, 1] - cy, v[a, 2] - cz
    x1, y1, z1 = v[b, 0] - cx, v[b, 1] - cy, v[b, 2] - cz
    x2, y2, z2 = v[c, 0] - cx, v[c, 1] - cy, v[c, 2] - cz
    ux, uy, uz = x1 - x0, y1 - y0, z1 - z0
    wx, wy, wz = x2 - x1, y2 - y1, z2 - z1
    tx, ty, tz = x0 - x2, y0 - y2, z0 - z2
    if _apart_on(uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx,
                 x0, y0, z0, x1, y1, z1, x2, y2, z2, hx, hy, hz):
        return True
    for e in range(3):
        if e == 0:
            ex, ey, ez = ux, uy, uz
        elif e == 1:
            ex, ey, ez = wx, wy, wz
        else:
            ex, ey, ez = tx, ty, tz
        if (_apart_on(0.0, -ez, ey, x0, y0, z0, x1, y1, z1, x2, y2, z2, hx, hy, hz)
                or _apart_on(ez, 0.0, -ex, x0, y0, z0, x1, y1, z1, x2, y2, z2, hx, hy, hz)
                or _apart_on(-ey, ex, 0.0, x0, y0, z0, x1, y1, z1, x2, y2, z2, hx, hy, hz)):
            return True
    return False


@njit(**KERNEL)
def _query(order, width, node_lo, node_hi, node_tag, node_key, leaf, qlo, qhi, v, a, b, c, qkey, stack, out):
    """The boxes of the leaves met by the query into out; returns how many.

    A node is met when its box meets [qlo, qhi]; with a >= 0, when neither is it
    tagged with a, b or c nor is its key above qkey, and (for a loose query box,
    qkey > TRIANGLE_KEY) when it meets the triangle abc too.
    """
    n = order.shape[0]
    cnt = 0
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        nd = stack[top]
        if (node_lo[nd, 0] > qhi[0] or node_hi[nd, 0] < qlo[0] or node_lo[nd, 1] > qhi[1]
                or node_hi[nd, 1] < qlo[1] or node_lo[nd, 2] > qhi[2] or node_hi[nd, 2] < qlo[2]):
            continue
        if a >= 0:
            t = node_tag[nd]
            if (t >= 0 and (t == a or t == b or t == c)) or node_key[nd] > qkey:
                continue
            if qkey > TRIANGLE_KEY and _triangle_misses_box(v, a, b, c, node_lo, node_hi, nd):
                continue
        if nd >= width - 1:
            s0 = (nd - width + 1) * leaf
            for s in range(s0, min(n, s0 + leaf)):
                out[cnt] = order[s]
                cnt += 1
        else:
            stack[top] = 2 * nd + 2
            stack[top + 1] = 2 * nd + 1
            top += 2
    return cnt


@njit(**KERNEL)
def _boxes_meet(lo, hi, a, b):
    return (lo[a, 0] <= hi[b, 0] and lo[b, 0] <= hi[a, 0] and lo[a, 1] <= hi[b, 1] and lo[b, 1] <= hi[a, 1]
            and lo[a, 2] <= hi[b, 2] and lo[b, 2] <= hi[a, 2])


# ----------------------------------------------------------------------------- the two passes


@njit(**KERNEL)
def _corner_pair(v, faces, alo, ahi, p, i, j, hit):
    """Test the faces of corners i and j (both at vertex p) if their arcs' boxes meet
    and p is their lowest shared vertex (each pair is tested once)."""
    f, g = i // 3, j // 3
    if f == g or (hit[f] and hit[g]) or not _boxes_meet(alo, ahi, i, j):
        return
    for c in range(3):
        x = faces[f, c]
        if x < p and (x == faces[g, 0] or x == faces[g, 1] or x == faces[g, 2]):
            return
    if faces_clash(v, faces, f, g):
        hit[f] = 1
        hit[g] = 1


@njit(**KERNEL)
def _corner_pass(w, threads, v, faces, alo, ahi, ptr, corners, v0, v1, hit):
    """Pairs of faces that share a vertex, for the vertices v0 <= p < v1.

    corners[ptr[p]:ptr[p+1]] are the corners (3 face + corner) at p. Stars of up
    to STAR_DIRECT corners test all their pairs' arc boxes; larger ones query a
    BVH of their arcs.
    """
    # the types of build_tree's and _query's other call (no literal ints, C layouts):
    # one compiled version each
    empty_faces = np.empty((0, 3), np.int64)
    empty = np.empty(0)
    none = np.empty(0, np.int64)
    leaf = np.int64(BVH_LEAF)
    untagged = np.int64(-1)
    stack = np.empty(_STACK, np.int64)
    for p in range(v0 + w, v1, threads):
        s0, s1 = ptr[p], ptr[p + 1]
        k = s1 - s0
        if k <= STAR_DIRECT:
            for x in range(s0, s1):
                for y in range(x + 1, s1):
                    _corner_pair(v, faces, alo, ahi, p, corners[x], corners[y], hit)
            continue
        lo = np.empty((k, 3))
        hi = np.empty((k, 3))
        for x in range(k):
            lo[x] = alo[corners[s0 + x]]
            hi[x] = ahi[corners[s0 + x]]
        order, width, nlo, nhi, ntag, nkey = build_tree(lo, hi, leaf, empty_faces, none, empty, none)
        out = np.empty(k, np.int64)
        for x in range(k):
            cnt = _query(order, width, nlo, nhi, ntag, nkey, leaf, lo[x], hi[x], v, untagged, untagged,
                         untagged, 0.0, stack, out)
            for t in range(cnt):
                y = out[t]
                if y > x:
                    _corner_pair(v, faces, alo, ahi, p, corners[s0 + x], corners[s0 + y], hit)


@njit(**KERNEL)
def _face_pass(w, threads, v, faces, lo, hi, key, order, width, node_lo, node_hi, node_tag, node_key, q0, q1, hit):
    """Pairs of faces that share no vertex, for the faces (queries) order[q0:q1].

    A pair is tested from the query of its face of larger key (the looser box;
    ties: the larger index), whose triangle prunes the tree.
    """
    n = order.shape[0]
    leaf = np.int64(BVH_LEAF)  # as in _corner_pass: one compiled _query
    stack = np.empty(_STACK, np.int64)
    out = np.empty(n, np.int64)
    for s in range(q0 + w, q1, threads):
        f = order[s]
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        kf = key[f]
        cnt = _query(order, width, node_lo, node_hi, node_tag, node_key, leaf, lo[f], hi[f], v, a, b, c,
                     kf, stack, out)
        for t in range(cnt):
            g = out[t]
            if key[g] > kf or (key[g] == kf and g >= f) or (hit[f] and hit[g]) or not _boxes_meet(lo, hi, f, g):
                continue
            d, e, h = faces[g, 0], faces[g, 1], faces[g, 2]
            if a == d or a == e or a == h or b == d or b == e or b == h or c == d or c == e or c == h:
                continue
            if triangles_meet(v, a, b, c, d, e, h):
                hit[f] = 1
                hit[g] = 1


def corner_arcs(v, faces):
    """Boxes (3T,3) lo/hi of the arcs of the corners (corner c of face f is row 3 f + c).

    The arc of the unit sphere around the corner's vertex between the directions
    of its two edges lies within its chord's box grown by the sagitta
    1 - cos(theta/2) = (c^2/4) / (1 + sqrt(1 - c^2/4)), c the chord's length;
    ARC_PAD covers rounding. A corner with an edge of length 0 gets [-2, 2]^3.
    """
    p = v[faces]  # (T,3,3)
    a = p[:, [1, 2, 0]] - p
    b = p[:, [2, 0, 1]] - p
    with np.errstate(invalid="ignore", divide="ignore"):
        a = a / np.linalg.norm(a, axis=2, keepdims=True)
        b = b / np.linalg.norm(b, axis=2, keepdims=True)
        c2 = np.sum((a - b) ** 2, axis=2, keepdims=True)
        sag = (c2 / 4) / (1 + np.sqrt(np.maximum(0.0, 1 - c2 / 4)))
    lo = (np.minimum(a, b) - sag - ARC_PAD).reshape(-1, 3)
    hi = (np.maximum(a, b) + sag + ARC_PAD).reshape(-1, 3)
    bad = ~(np.all(np.isfinite(lo), axis=1) & np.all(np.isfinite(hi), axis=1))
    lo[bad], hi[bad] = -2.0, 2.0
    return lo, hi


def looseness(v, faces, lo, hi):
    """Per face: the middle extent of its box over the triangle's width (2 area / longest
    edge). About 1 for a box that fits its triangle, large for a sliver at an angle
    to the axes; inf for a face of zero area."""
    p = v[faces]
    e = p[:, [1, 2, 0]] - p
    longest = np.linalg.norm(e, axis=2).max(axis=1)
    area2 = np.linalg.norm(np.cross(e[:, 0], e[:, 1]), axis=1)
    middle = np.sort(hi - lo, axis=1)[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        k = middle * longest / area2
    k[~np.isfinite(k)] = np.inf
    return k


def fan_groups(faces, valence):
    """Per face: 1 + the rank of its vertex of highest valence if that exceeds
    STAR_DIRECT, else 0. Sorting the faces by it first makes each fan a run of
    leaves, whose subtrees all share the fan's centre (and are skipped whole)."""
    top = faces[np.arange(len(faces)), np.argmax(valence[faces], axis=1)]
    big = valence[top] > STAR_DIRECT
    rank = np.zeros(len(valence), np.int64)
    hubs = np.unique(top[big])
    rank[hubs] = np.arange(1, len(hubs) + 1)
    return np.where(big, rank[top], 0)


def clashing_faces(v, f, hit, progress=None, chunk_size=INTERSECT_CHUNK):
    """Set ``hit[t] = 1`` (T,) uint8 for each face of ``f`` (T,3) int64 that clashes with another, ``v``
    the vertices scaled by a power of two (:func:`gcdeform.intersect.normalized`): the corner pass over the
    vertices' stars, then the BVH pass over the faces, ``chunk_size`` queries at a time, each chunk
    reported to ``progress(done, V + T)``."""
    nv, nt = len(v), len(f)
    threads = worker_count()
    total = nv + nt
    done = 0

    def report(step):
        nonlocal done
        done += step
        if progress is not None:
            progress(done, total)

    alo, ahi = corner_arcs(v, f)
    corners = np.argsort(f.ravel(), kind="stable")
    ptr = np.searchsorted(f.ravel()[corners], np.arange(nv + 1))
    for s in range(0, nv, chunk_size):
        e = min(nv, s + chunk_size)
        run_workers(_corner_pass, threads, v, f, alo, ahi, ptr, corners, s, e, hit)
        report(e - s)
    p = v[f]
    lo, hi = np.ascontiguousarray(p.min(axis=1)), np.ascontiguousarray(p.max(axis=1))
    key = looseness(v, f, lo, hi)
    valence = np.diff(ptr)
    tree = build_tree(lo, hi, BVH_LEAF, f, valence, key, fan_groups(f, valence))
    for s in range(0, nt, chunk_size):
        e = min(nt, s + chunk_size)
        run_workers(_face_pass, threads, v, f, lo, hi, key, *tree, s, e, hit)
        report(e - s)
