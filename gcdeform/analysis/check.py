"""Cage validation: what makes a cage usable for Green Coordinates.

Green Coordinates need a closed, edge-manifold, consistently and outward
oriented triangle cage (genus and several components are fine). Each check
returns :class:`Finding` rows; ``errors`` make ``bind`` refuse the cage,
``warnings`` are reported.

The geometric checks (areas, volume, winding, intersections) run on the cage
in its unit frame (:func:`gcdeform.arrays.normalize`): areas and volumes in the
caller's units over- or underflow for cages beyond ~1e100 or below ~1e-100,
and the findings must not depend on the units.
"""

from dataclasses import asdict, dataclass

import numpy as np

from ..arrays import bounding_diagonal, face_cross, normalize, signed_volume
from ..constants import DEGENERATE_TOL, POINT_CHUNK


@dataclass
class Finding:
    level: str  # "error" | "warning" | "ok"
    code: str  # stable identifier, e.g. "open", "inverted"
    message: str
    count: int = 0

    def as_dict(self):
        return asdict(self)


def edge_use(faces):
    """Directed half-edges of ``faces`` grouped by undirected edge.

    Returns (edges (E,2) sorted pairs, count (E,) faces per edge,
    net (E,) sum of +1 for lo->hi and -1 for hi->lo uses).
    """
    f = np.asarray(faces, dtype=np.int64)
    a = f.ravel()
    b = f[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    edges, inverse, count = np.unique(np.stack([lo, hi], 1), axis=0, return_inverse=True, return_counts=True)
    net = np.bincount(inverse.ravel(), weights=np.where(a < b, 1.0, -1.0), minlength=len(edges))
    return edges, count, net.astype(np.int64)


def _unusable(v, cells, dim, least, what):
    """The findings that stop every other check: shapes (at least ``least`` vertices and
    cells of ``dim`` corners), NaN, indices. None if there are none."""
    if (v.ndim != 2 or v.shape[1] != dim or len(v) < least or cells.ndim != 2 or cells.shape[1] != dim
            or len(cells) < least):
        kind = "3D triangle" if dim == 3 else "2D polygon"
        return [Finding("error", "empty", f"not a {kind} cage (vertices {v.shape}, {what}s {cells.shape})")]
    if not np.all(np.isfinite(v)):
        return [Finding("error", "nan", "cage vertices contain NaN or inf")]
    if cells.min() < 0 or cells.max() >= len(v):
        return [Finding("error", "index", f"{what} indices outside [0, {len(v)})")]
    return None


def _prepare(vertices, cells, dim, least, what):
    """``(findings that stop the checks or None, vertices, unit-frame vertices, cells, unit diagonal)``.

    Areas, lengths and volumes are measured in the unit frame: no over- or underflow at any scale.
    """
    raw = np.asarray(vertices, dtype=np.float64)
    c = np.asarray(cells, dtype=np.int64)
    unusable = _unusable(raw, c, dim, least, what)
    if unusable:
        return unusable, raw, raw, c, None
    _, _, v = normalize(raw)
    return None, raw, v, c, bounding_diagonal(v)


def _vertex_warnings(v, cells, what):
    """Unreferenced and duplicate vertices: harmless for the coordinates, but usually a mistake."""
    out = []
    used = np.zeros(len(v), bool)
    used[cells.ravel()] = True
    if not used.all():
        k = int((~used).sum())
        out.append(Finding("warning", "unreferenced", f"{k} vertex(es) used by no {what}", k))
    _, counts = np.unique(v, axis=0, return_counts=True)
    dup = int(np.sum(counts - 1))
    if dup:
        out.append(Finding("warning", "duplicate", f"{dup} duplicate vertex position(s)", dup))
    return out


def check_cage(vertices, faces, *, self_intersections=True, progress=None, cage_vertices=None):
    """All cage checks, cheap ones first. Returns a list of :class:`Finding`.

    Errors: ``empty``, ``degenerate`` faces, ``open`` (boundary edges),
    ``non-manifold`` edges, ``inconsistent`` orientation, ``inverted`` (signed
    volume < 0). Warnings: ``duplicate`` vertices, ``unreferenced`` vertices,
    ``self-intersecting`` faces (:func:`count_self_intersections`, skipped when
    there are degenerate faces; ``progress(done, total)``, if given, is called
    as it goes). ``cage_vertices``: how many of ``vertices`` are the cage's own,
    for the messages (the others: the face centres of a split cage).
    """
    unusable, raw, v, f, diag = _prepare(vertices, faces, 3, 4, "face")
    if unusable:
        return unusable
    out = []
    area2 = np.linalg.norm(face_cross(v, f), axis=1)
    bad = np.flatnonzero(area2 <= DEGENERATE_TOL * diag * diag)
    if bad.size:
        out.append(Finding("error", "degenerate", f"{bad.size} zero-area face(s), e.g. face {bad[0]}", bad.size))
    _, count, net = edge_use(f)
    n_open, n_nonman = int(np.sum(count == 1)), int(np.sum(count > 2))
    if n_open:
        out.append(Finding("error", "open", f"cage is not closed: {n_open} boundary edge(s)", n_open))
    if n_nonman:
        out.append(Finding("error", "non-manifold", f"{n_nonman} edge(s) shared by more than two faces", n_nonman))
    n_incons = int(np.sum((count == 2) & (net != 0)))
    if n_incons:
        out.append(Finding("error", "inconsistent",
                           f"inconsistent orientation: {n_incons} edge(s) used twice in the same direction", n_incons))
    if not (n_open or n_nonman or n_incons or bad.size):
        vol = signed_volume(v, f)
        if vol < 0:
            out.append(Finding("error", "inverted",
                               "cage is inside out (negative signed volume): flip its faces"))
        else:
            out += _winding_findings(v, f, face_cross(v, f))
    out += _vertex_warnings(raw, f, "face")  # exact duplicates: in the caller's coordinates
    if self_intersections and not bad.size:
        k = count_self_intersections(v, f, progress=progress)
        if k:
            out.append(Finding("warning", "self-intersecting", f"{k} self-intersecting face(s)", k))
    if not any(x.level == "error" for x in out):
        out.insert(0, Finding("ok", "closed",
                              f"closed, manifold, outward oriented ({cage_vertices or len(v)} vertices, {len(f)} "
                              f"{'triangles' if cage_vertices else 'faces'})"))
    return out


def connected_components(n, cells):
    """Connected components of ``n`` vertices joined by ``cells`` (T,k): ``(count, label (n,))``.

    Labels are 0..count-1, numbered by their smallest vertex. Min-label
    propagation along the cells with pointer jumping: a few numpy passes, so
    that a check need not import scipy (0.2 s) for it.

    >>> connected_components(5, np.array([[0, 1], [3, 4]]))
    (3, array([0, 0, 1, 2, 2]))
    """
    label = np.arange(n)
    a, b = np.repeat(cells[:, 0], cells.shape[1] - 1), cells[:, 1:].ravel()
    while True:
        m = np.minimum(label[a], label[b])
        new = label.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        new = new[new]  # pointer jumping: labels point at their root's label
        while not np.array_equal(new, new[new]):
            new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    roots, label = np.unique(label, return_inverse=True)
    return len(roots), label


def _winding_findings(v, cells, outward):
    """Each closed component must bound the cage's inside on its inner side.

    Just inside the largest face (edge) of every connected component the
    winding number of the whole cage -- sum phi -- must be 1. It is 2 (or 0)
    where a nested component is oriented like the one around it (an inner shell
    facing out, a hole counter-clockwise), which would bind points twice (or
    not at all) without any other symptom.
    """
    from ..coordinates import green_coordinates_any as green_coordinates

    k = cells.shape[1]
    n, label = connected_components(len(v), cells)
    size = np.linalg.norm(outward, axis=1)
    comp = label[cells[:, 0]]
    probes, which = [], []
    for c in np.unique(comp):
        j = np.flatnonzero(comp == c)[np.argmax(size[comp == c])]
        step = 1e-4 * np.sqrt(size[j]) if k == 3 else 1e-4 * size[j]
        probes.append(v[cells[j]].mean(axis=0) - step * outward[j] / size[j])
        which.append(c)
    from ..constants import PLAIN_MAX_PAIRS
    from ..plain import small

    # a probe per component: numpy's work unless the cage is huge, not worth a compile
    plain = dict(plain=small(len(probes) * len(cells), PLAIN_MAX_PAIRS)) if k == 3 else {}
    w = green_coordinates(np.array(probes), v, cells, on_cage="mask", outside="allow", **plain)[0].sum(axis=1)
    wrong = [(c, int(np.rint(x))) for c, x in zip(which, w, strict=True) if abs(x - 1.0) > 0.25]
    if not wrong:
        return []
    c, x = wrong[0]
    part = "shell" if k == 3 else "loop"
    return [Finding("error", "nested", f"{len(wrong)} of {n} cage {part}s bound the inside on the wrong side "
                                       f"(the winding number just inside {part} {c} is {x}, not 1): a nested "
                                       f"{part} must face the other way (inner shells inward, holes clockwise)",
                    len(wrong))]


def count_self_intersections(vertices, faces, *, progress=None):
    """Number of faces that meet another face in more than what the two share.

    The meaning of MeshLab's per-face self-intersection selection, which this
    replaces, made exact: a face counts when it meets a face with which it
    shares no vertex (touching counts), meets a face with which it shares one
    vertex anywhere else than there, or overlaps a face with which it shares an
    edge (only possible folded flat onto it); a duplicate face always counts.
    Faces touching only at their shared vertex or along their shared edge do not.
    Exact orientation predicates on the vertices decide (no tolerance, the
    same answer at any scale or position); a BVH finds the candidate pairs, so
    the cost stays near T log T even for caps fanned into long slivers
    (:mod:`gcdeform.intersect`). MeshLab, deciding with an epsilon,
    answers the same on generic cages but missed contacts (a vertex on a face),
    coplanar overlaps and folds.

    ``progress(done, total)``, if given, is called after each chunk of work
    (``total`` = vertices + faces).
    """
    from ..intersect import self_intersecting_faces

    return int(self_intersecting_faces(vertices, faces, progress=progress).sum())


def check_polygon_cage(vertices, edges):
    """The checks of :func:`check_cage` for a 2D cage (vertices (V,2), edges (E,2)).

    Errors: ``degenerate`` (zero-length edges, or no area: a signed area within
    the kernel's tolerance of 0), ``open`` (a vertex that starts and
    ends different numbers of edges), ``inverted`` (signed area < 0: the outer
    loop must be counter-clockwise, holes clockwise). Warnings: ``duplicate``,
    ``unreferenced`` vertices, ``self-intersecting`` edges.
    """
    from ..green2d import signed_area_2d

    unusable, raw, v, e, diag = _prepare(vertices, edges, 2, 3, "edge")
    if unusable:
        return unusable
    out = []
    length = np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)
    bad = np.flatnonzero(length <= DEGENERATE_TOL * diag)
    if bad.size:
        out.append(Finding("error", "degenerate", f"{bad.size} zero-length edge(s), e.g. edge {bad[0]}", bad.size))
    unbalanced = np.flatnonzero(np.bincount(e[:, 0], minlength=len(v)) != np.bincount(e[:, 1], minlength=len(v)))
    if unbalanced.size:
        out.append(Finding("error", "open", f"cage is not closed at {unbalanced.size} vertex(es), "
                                            f"e.g. vertex {unbalanced[0]}", unbalanced.size))
    elif abs(area := signed_area_2d(v, e)) <= DEGENERATE_TOL * diag * diag:  # as_polygon_cage's tolerance
        ratio = area / diag ** 2 if diag else 0.0  # diag 0: every vertex at one point
        out.append(Finding("error", "degenerate", f"cage encloses no area (signed area {ratio:.3g} x diagonal^2): "
                                                  "its loops are flat"))
    elif area < 0:
        out.append(Finding("error", "inverted", "cage is clockwise (signed area < 0): the outer loop must be "
                                                "counter-clockwise, holes clockwise"))
    elif not bad.size:
        d = v[e[:, 1]] - v[e[:, 0]]
        out += _winding_findings(v, e, np.stack([d[:, 1], -d[:, 0]], axis=1))
    out += _vertex_warnings(raw, e, "edge")
    k = count_crossing_edges(v, e)
    if k:
        out.append(Finding("warning", "self-intersecting", f"{k} edge(s) cross another edge", k))
    if not any(x.level == "error" for x in out):
        out.insert(0, Finding("ok", "closed", f"closed, counter-clockwise ({len(v)} vertices, {len(e)} edges)"))
    return out


def count_crossing_edges(vertices, edges):
    """Number of edges that properly cross a non-adjacent edge (O(E^2), for cages)."""
    p, q = vertices[edges[:, 0]], vertices[edges[:, 1]]

    def orient(a, b, c):
        return np.sign((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
                       - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))

    P, Q = p[:, None], q[:, None]
    R, S = p[None], q[None]
    cross = (orient(P, Q, R) * orient(P, Q, S) < 0) & (orient(R, S, P) * orient(R, S, Q) < 0)
    share = (edges[:, None, :, None] == edges[None, :, None, :]).any(axis=(2, 3))
    return int(np.any(cross & ~share, axis=1).sum())


def check_enclosure(vertices, cells, points):
    """How a cage encloses ``points``: the fraction inside, those outside, the clearance.

    The winding number (sum phi) tells inside (1) from outside (0), computed in
    chunks so memory stays bounded; distances come from the compiled
    point-to-cage distance. Returns ``(summary dict, [Finding])``: the dict
    holds ``inside_fraction``, ``outside``, ``on_surface``,
    ``max_outside_distance`` and ``min_clearance`` (None when no point is
    strictly inside).
    """
    from ..constants import PLAIN_MAX_PAIRS
    from ..coordinates import green_coordinates_any as green_coordinates
    from ..distance import distance_to_cage
    from ..plain import small

    pts = np.ascontiguousarray(points, dtype=np.float64)
    n = len(pts)
    # a small job in numpy (nothing compiled): gcdeform.plain
    plain = dict(plain=small(n * len(cells), PLAIN_MAX_PAIRS)) if np.shape(cells)[1] == 3 else {}
    winding, on = np.empty(n), np.empty(n, dtype=bool)
    for s in range(0, n, POINT_CHUNK):  # only the winding number is kept: bounded memory
        phi, _, on[s:s + POINT_CHUNK] = green_coordinates(pts[s:s + POINT_CHUNK], vertices, cells, on_cage="mask",
                                                            outside="allow", **plain)
        winding[s:s + POINT_CHUNK] = phi.sum(axis=1)
    inside = ~on & (winding > 0.5)
    dist, _ = distance_to_cage(pts, vertices, cells)
    out = np.flatnonzero(~inside & ~on)
    doc = dict(inside_fraction=float(inside.mean()), outside=int(out.size), on_surface=int(on.sum()),
               max_outside_distance=float(dist[out].max()) if out.size else 0.0,
               min_clearance=float(dist[inside].min()) if inside.any() else None)
    on_msg = f" ({doc['on_surface']} on the cage surface)" if on.any() else ""
    if out.size:
        far = int(out[np.argmax(dist[out])])
        return doc, [Finding("error", "outside", f"{out.size} of {n} mesh vertices lie outside the cage{on_msg} "
                                                 f"(up to {doc['max_outside_distance']:.4g} away, e.g. index {far})",
                             int(out.size))]
    if not inside.any():
        return doc, [Finding("warning", "on-surface", f"every mesh vertex lies on the cage surface ({n} points); "
                                                      "none is strictly inside", n)]
    return doc, [Finding("ok", "inside", f"no mesh vertex outside the cage{on_msg}; "
                                         f"smallest clearance {doc['min_clearance']:.4g}")]
