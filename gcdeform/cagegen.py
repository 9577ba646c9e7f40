"""Cage generation: a closed, outward, self-intersection-free cage around any mesh or point set.

Arrays in, arrays out (no files, no command line). The pipeline, one stage
function each:

1. :func:`unit_frame_of` -- every tolerance is relative to the bounding-box
   diagonal: the work happens with the mesh centred and scaled to diagonal 1.
2. :func:`surface_samples` -- dense, even samples of the surface (the points
   themselves for a point set): what the distance field is measured to.
3. :func:`hole_patches` -- the boundary loops of an open mesh, each fanned
   from a point dipped into the hole: a thin wall that keeps the outside from flowing into a
   hole larger than the offset, so the cap follows the hole's rim.
4. :func:`offset_field` -- the unsigned distance to the samples on a grid of
   about 96 cells (a k-d tree), minus the offset; cells not connected to the
   grid's border are filled (inner shells, voids and the insides of capped
   holes go), so the zero level set is the outer boundary only.
5. :func:`offset_surface` -- that level set by marching cubes (scikit-image).
6. :func:`decimate` -- quadric edge collapse to at most N faces with the
   topology preserved (pymeshlab): a torus stays a torus.
7. :func:`push_out` -- bounded rounds that move cage vertices outward along
   their normals until every mesh vertex (and surface sample) is inside with
   a clearance of at least ``offset / 2`` (the winding number decides inside,
   :mod:`gcdeform.kernels.winding`); :func:`tighten` then pulls in what stands
   farther out than the offset and pushes again.
8. :func:`validate` -- the code base's own checks: :func:`check_cage` (closed,
   manifold, outward, no zero-area face), the exact self-intersection test and
   :func:`check_enclosure` (winding number and clearance of every mesh vertex).

:func:`generate_cage` runs them, trying offsets in turn (2%, 2.5%, 1.5%, 3%
of the diagonal by default; at each, the solid as it is and then closed by
half the offset, see :func:`offset_field`) until one validates, and measures
the fit (:func:`fit_distances`). Its result is a :class:`GeneratedCage`.

>>> import trimesh
>>> s = trimesh.creation.icosphere(3)
>>> c = generate_cage(s.vertices, s.faces, max_faces=100)
>>> c.faces.shape[0] <= 100, c.stats["genus"], c.stats["min_clearance"] >= c.stats["offset"] / 2
(True, 0, True)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ._typing import ArrayLike
from .errors import CageError, OptionError

DEFAULT_OFFSET = 0.02  # of the bounding-box diagonal
OFFSET_STEPS = (1.0, 1.25, 0.75, 1.5)  # the offsets tried in turn, times the default
CLOSINGS = (0.0, 0.5)  # at each offset: as it is, then closed by half the offset (small handles and crevices go)
GRID_CELLS = 96  # along the longest side of the padded box
MIN_FACES = 20
PUSH_ROUNDS = 40
RING = 0.0  # how far a pushed vertex's one-ring follows it (0: alone; measured: tighter cages)
_SEED = 20240613  # sampling is deterministic: the same mesh gives the same cage


@dataclass
class GeneratedCage:
    """What :func:`generate_cage` made: ``vertices`` (V,3) float64, ``faces`` (T,3) int64 (outward), ``stats``.

    ``stats``: faces, vertices, genus, components, offset (absolute) and
    offset_fraction (of the diagonal), closing_fraction (the closing radius
    used, of the diagonal; 0 for none), min_clearance and mean_clearance (of
    the mesh vertices, absolute), fit_p95 and fit_max (fractions of the
    diagonal), volume_ratio (cage volume / the mesh's convex hull volume; None
    for a flat input), tries (offset and closing pairs tried), seconds.
    """

    vertices: np.ndarray
    faces: np.ndarray
    stats: dict = field(default_factory=dict)
    polygons: list | None = None  # with ``quads``: the quads and the triangles left (what is written);
    #                               ``faces`` are then the triangles they pair up


# ----------------------------------------------------------------------------- stages


def unit_frame_of(points):
    """``(centre (3,), scale, unit points (N,3))``: centred on the bounding box, diagonal 1.

    >>> c, s, u = unit_frame_of(np.array([[0., 0, 0], [3, 4, 0]]))
    >>> float(s), float(np.linalg.norm(np.ptp(u, axis=0)))
    (5.0, 1.0)
    """
    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    scale = float(np.linalg.norm(hi - lo))
    if not np.isfinite(scale) or scale <= 0:
        raise CageError("the mesh has no extent (all its vertices coincide): a cage needs a volume to enclose")
    centre = (lo + hi) / 2
    return centre, scale, (p - centre) / scale


def surface_samples(vertices, faces, spacing, *, limit=600_000):
    """Points on the surface, about ``spacing`` apart, with the face each lies on.

    vertices (V,3), faces (T,3) or None -> (points (N,3), face (N,) int64, -1 for a vertex).
    Every vertex is a sample; each face adds ``ceil(area / spacing^2)`` points
    at uniform random barycentric positions (a fixed seed), so the distance to
    the samples overestimates the distance to the surface by about ``spacing``.
    ``limit`` caps the total by widening the spacing.

    >>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> p, f = surface_samples(v, np.array([[0, 1, 2]]), 0.1)
    >>> len(p) >= 3 + 50, set(f.tolist()) == {-1, 0}
    (True, True)
    """
    v = np.asarray(vertices, dtype=np.float64)
    if faces is None or len(faces) == 0:
        return v, np.full(len(v), -1, dtype=np.int64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = area.sum() / spacing ** 2
    if total > limit:
        spacing *= np.sqrt(total / limit)
    count = np.ceil(area / spacing ** 2).astype(np.int64)
    count[area <= 0] = 0
    which = np.repeat(np.arange(len(f)), count)
    rng = np.random.default_rng(_SEED)
    r1, r2 = rng.random(len(which)), rng.random(len(which))
    s = np.sqrt(r1)
    w = np.column_stack([1 - s, s * (1 - r2), s * r2])
    pts = w[:, :1] * a[which] + w[:, 1:2] * b[which] + w[:, 2:] * c[which]
    return np.vstack([v, pts]), np.concatenate([np.full(len(v), -1, dtype=np.int64), which])


def boundary_loops(faces):
    """The closed loops of boundary edges (edges used by one face), as vertex index arrays.

    A vertex where the boundary branches ends the walk; loops that do not
    close are dropped (a triangle soup's boundary is every triangle: loops of 3).

    >>> [sorted(x.tolist()) for x in boundary_loops(np.array([[0, 1, 2]]))]
    [[0, 1, 2]]
    """
    f = np.asarray(faces, dtype=np.int64)
    a, b = f.ravel(), f[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * (f.max() + 1) + np.maximum(a, b)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    once = cnt[inv.ravel()] == 1
    nxt = {}
    for s, t in zip(a[once].tolist(), b[once].tolist(), strict=True):
        nxt.setdefault(s, []).append(t)
    loops, seen = [], set()
    for start in nxt:
        if start in seen or len(nxt[start]) != 1:
            continue
        loop, cur = [start], nxt[start][0]
        while cur != start and cur not in seen and len(nxt.get(cur, ())) == 1 and len(loop) <= len(nxt):
            loop.append(cur)
            cur = nxt[cur][0]
        if cur == start and len(loop) >= 3:
            loops.append(np.array(loop))
            seen.update(loop)
    return loops


def hole_patches(vertices, faces, samples=None, *, dip=0.6):
    """Triangles capping each boundary loop of a mesh: a fan from a point near the loop's centroid.

    vertices (V,3), faces (T,3) -> (patch vertices (P,3), patch faces (Q,3)),
    empty for a closed mesh. The patch is never part of the cage: it is a wall
    the outside cannot cross, so a hole wider than the offset gets a cap that
    spans it along its rim instead of the offset surface running into it.
    With ``samples`` (the mesh's surface samples), the fan's apex is moved off
    the centroid by ``dip`` times the rim's smallest radius, along the loop's
    normal to the side where the mesh is clearly nearer (into the hole): a
    cone, so that the cap's middle sits where the walls are closer than across
    the rim. An open sheet (walls on neither side) keeps a flat fan.
    Loops of three edges are left alone (a soup's lone triangles, or a hole the
    offset closes anyway).

    >>> import trimesh
    >>> s = trimesh.creation.icosphere(2)
    >>> pv, pf = hole_patches(s.vertices, s.faces[1:])      # one face removed
    >>> pf.shape
    (0, 3)
    >>> pv, pf = hole_patches(s.vertices, s.faces[4:])      # four: a hole of 6 edges
    >>> pf.shape
    (6, 3)
    """
    v = np.asarray(vertices, dtype=np.float64)
    tree = None
    if samples is not None:
        from scipy.spatial import cKDTree

        tree = cKDTree(samples)
    pv, pf = [], []
    n = 0
    for loop in boundary_loops(faces):
        if len(loop) <= 3:
            continue
        ring = v[loop]
        apex = ring.mean(axis=0)
        if tree is not None:
            normal = np.cross(ring - apex, np.roll(ring, -1, axis=0) - apex).sum(axis=0)
            radius = float(np.linalg.norm(ring - apex, axis=1).min())
            if np.linalg.norm(normal) > 0 and radius > 0:
                normal /= np.linalg.norm(normal)
                probe = [tree.query(apex + sgn * dip * radius * normal)[0] for sgn in (1.0, -1.0)]
                sgn = 1.0 if probe[0] < probe[1] else -1.0
                # only into a hole with walls on one side (not off an open sheet), its tip clear of them
                if min(probe) < 0.8 * max(probe) and min(probe) > 0.5 * radius:
                    apex = apex + sgn * dip * radius * normal
        pv.append(np.vstack([ring, apex]))
        k = len(loop)
        i = np.arange(k)
        pf.append(np.column_stack([i, (i + 1) % k, np.full(k, k)]) + n)
        n += k + 1
    if not pv:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.vstack(pv), np.vstack(pf).astype(np.int64)


@dataclass
class Grid:
    """A regular grid: ``origin`` (3,), cell size ``h`` and ``shape`` (3,); point (i,j,k) is origin + h (i,j,k)."""

    origin: np.ndarray
    h: float
    shape: tuple

    def points(self):
        axes = [self.origin[d] + self.h * np.arange(self.shape[d]) for d in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def make_grid(points, offset, cells=GRID_CELLS):
    """A grid around the points padded by the offset and three cells, ``cells`` cells along its longest side.

    >>> g = make_grid(np.array([[0., 0, 0], [1, 1, 1]]), 0.1, cells=10)
    >>> g.shape
    (11, 11, 11)
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    h = float(np.max(hi - lo) + 2 * offset) / (cells - 6)
    pad = offset + 3 * h
    shape = tuple(int(x) for x in np.ceil((hi - lo + 2 * pad) / h).astype(int) + 1)
    return Grid(origin=lo - pad, h=h, shape=shape)


def _banded_distance(grid, tree, bound, workers=-1, step=4):
    """Distance from every grid point to the nearest point of ``tree``, clipped at ``bound``: (nx*ny*nz,).

    Two passes: the grid points of every ``step``-th row, plane and column
    first; a fine point whose coarse neighbour (at most ``step * h * sqrt(3) / 2``
    away) is farther than ``bound`` plus that is farther than ``bound`` too, and
    is not queried. Most of a grid is far from the surface.
    """
    coarse = Grid(grid.origin, grid.h * step, tuple(-(-n // step) for n in grid.shape))
    dc, _ = tree.query(coarse.points(), distance_upper_bound=bound + grid.h * step, workers=workers)
    near = (dc <= bound + grid.h * step * np.sqrt(3) / 2).reshape(coarse.shape)
    idx = np.indices(grid.shape).reshape(3, -1)
    rounded = np.minimum((idx + step // 2) // step, np.array(coarse.shape)[:, None] - 1)
    ask = near[rounded[0], rounded[1], rounded[2]]
    d = np.full(idx.shape[1], bound)
    q = grid.origin + grid.h * idx[:, ask].T
    d[ask] = np.minimum(tree.query(q, distance_upper_bound=bound, workers=workers)[0], bound)
    return d


def _fill_voids(field, h):
    """Cells with a positive value not connected (face to face) to the grid's border are set to ``-h``."""
    from scipy import ndimage

    labels, _ = ndimage.label(field > 0)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                       labels[:, :, [0, -1]].ravel()]))
    outside = np.isin(labels, border[border > 0])
    field[(field > 0) & ~outside] = -h
    return field


def offset_field(grid, samples, offset, patch_samples=None, closing=0.0, workers=-1):
    """The signed field whose zero level set is the outer offset surface: (nx, ny, nz) float64.

    ``d(x) - offset`` where ``d`` is the distance from grid point ``x`` to the
    nearest sample (a k-d tree, searched only as far as needed). With
    ``patch_samples``, ``min(d - offset, d_patch - h)``: the hole caps are a
    wall one cell thick. The cells with a positive value that are not
    connected (face to face) to the grid's border lie in a void -- inside a
    closed component, or behind a cap -- and are set to ``-h``: the level set
    then has no inner shell, and every component of the solid one outer shell.

    ``closing`` > 0 closes the solid morphologically by that radius: the
    offset surface at ``offset + closing`` is taken (as above, by marching
    cubes), and the field becomes ``closing - `` the distance to it inside,
    ``closing +`` the distance outside. Tunnels and crevices narrower than
    about twice the radius fill; nothing of the solid is lost.
    """
    from scipy.spatial import cKDTree

    h = grid.h
    outer = offset + closing
    bound = outer + 2 * h
    field = _banded_distance(grid, cKDTree(samples), bound, workers) - outer
    if patch_samples is not None and len(patch_samples):
        field = np.minimum(field, _banded_distance(grid, cKDTree(patch_samples), 3 * h, workers) - h)
    field = _fill_voids(field.reshape(grid.shape), h)
    if closing <= 0:
        return field
    sv, sf = offset_surface(grid, field)
    on, _ = surface_samples(sv, sf, h / 3)
    near = closing + 2 * h
    dd = _banded_distance(grid, cKDTree(on), near, workers).reshape(grid.shape)
    return _fill_voids(np.where(field < 0, closing - dd, closing + dd), h)


def offset_surface(grid, field):
    """The zero level set of ``field`` by marching cubes: (vertices (V,3), faces (T,3) int64), outward.

    scikit-image's Lewiner marching cubes gives a closed manifold surface
    (the field is positive on the grid's border); faces are flipped if needed
    so that the signed volume is positive.
    """
    _require_skimage()
    from skimage.measure import marching_cubes

    from .arrays import signed_volume

    if not (field < 0).any():
        raise CageError("the offset surface is empty: the mesh is too thin for the grid")
    v, f, _, _ = marching_cubes(field, level=0.0, spacing=(grid.h,) * 3, allow_degenerate=False)
    v = v.astype(np.float64) + grid.origin
    f = f.astype(np.int64)
    if signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def decimate(vertices, faces, max_faces):
    """Quadric edge collapse (pymeshlab) to at most ``max_faces`` faces, topology preserved.

    Normals are preserved (no face flips) and the quality threshold keeps
    faces well shaped; the new positions are the quadrics' optimal ones.
    Returns (vertices (V,3), faces (T,3) int64); when the topology stops the
    collapse above ``max_faces``, a lower target is tried, then a
    :class:`CageError`.
    """
    import pymeshlab

    target = int(max_faces)
    for _ in range(4):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces.astype(np.int32)))
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=target, qualitythr=0.5, preservenormal=True,
                                                    preservetopology=True, optimalplacement=True,
                                                    planarquadric=True, autoclean=True)
        ms.meshing_remove_unreferenced_vertices()
        m = ms.current_mesh()
        v = np.asarray(m.vertex_matrix(), dtype=np.float64)
        f = np.asarray(m.face_matrix(), dtype=np.int64)
        if len(f) <= max_faces:
            return v, f
        target = max(4, int(target * max_faces / len(f)) - 2)
    raise CageError(f"cannot simplify the offset surface below {len(f)} faces without changing its topology "
                    f"(asked for at most {max_faces}): allow more faces or a larger offset")


def vertex_normals(vertices, faces):
    """Area-weighted unit vertex normals (V,3), and the unit face normals (T,3)."""
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], n)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    fn = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return vn, fn


def push_out(vertices, faces, points, clearance, *, rounds=PUSH_ROUNDS, margin=1.05, ring=RING, state=None):
    """Move cage vertices outward until every point is inside with at least ``clearance``.

    vertices (V,3), faces (T,3), points (N,3) -> new vertices (V,3).
    Each round takes the exact distance of the points to the cage and their
    nearest faces (:func:`gcdeform.distance.distance_to_cage`), signed
    by the winding number. Both are recomputed only where they may have
    changed: no point of a surface whose vertices moved at most ``m`` in all
    moved more than ``m``, so a point that was ``d`` away is still at least
    ``d - m`` away, and on the same side if ``d > m``. A face whose points lack
    ``s`` of ``margin * clearance`` asks its vertices to move out by
    ``s / (n_v . n_f)``; each vertex moves by the largest ask of its faces
    along its normal (its one-ring by ``ring`` times that, if given). Raises
    :class:`CageError` if ``rounds`` are not enough, or as soon as a round makes
    the cage self-intersect. ``state`` (a dict) carries what is known across
    calls: pass the same one with ``state["moved"]`` set to how far the
    vertices moved in between.
    """
    from .analysis.check import count_self_intersections
    from .distance import distance_to_cage
    from .kernels.winding import winding_numbers

    v = np.array(vertices, dtype=np.float64)
    target = margin * clearance
    st = state if state is not None else {}
    if "inside" not in st:  # nothing known yet: every side from scratch
        st.update(inside=winding_numbers(points, v, faces) > 0.5, dist=np.zeros(len(points)),
                  side_at=np.zeros(len(points)), dist_at=np.full(len(points), -np.inf), travel=0.0, moved=0.0)
    st["travel"] += st.pop("moved", 0.0)
    inside, dist = st["inside"], st["dist"]
    near = np.zeros(len(points), dtype=np.int64)
    for r in range(rounds):
        travel = st["travel"]
        stale = dist - (travel - st["dist_at"]) < target  # may be too close now: measure again
        if stale.any():
            dist[stale], near[stale] = distance_to_cage(points[stale], v, faces)
            st["dist_at"][stale] = travel
        redo = stale & (dist <= travel - st["side_at"])
        if redo.any():
            inside[redo] = winding_numbers(points[redo], v, faces) > 0.5
            st["side_at"][redo] = travel
        bad = stale & ((dist < clearance) | ~inside)
        if not bad.any():
            return v
        signed = np.where(inside[bad], dist[bad], -dist[bad])
        ask = np.zeros(len(faces))
        np.maximum.at(ask, near[bad], target - signed)
        vn, fn = vertex_normals(v, faces)
        step = np.zeros(len(v))
        for k in range(3):
            cos = np.maximum(np.einsum("ij,ij->i", vn[faces[:, k]], fn), 0.5)
            np.maximum.at(step, faces[:, k], ask / cos)
        if ring:  # the one-ring follows by that fraction: a patch moves, not a spike
            wide = step.copy()
            for k in range(3):
                for j in (1, 2):
                    np.maximum.at(wide, faces[:, k], ring * step[faces[:, (k + j) % 3]])
            step = wide
        v += step[:, None] * vn
        st["travel"] += float(step.max())
        if count_self_intersections(v, faces):  # a fold: this surface will not do, give up early
            raise CageError(f"pushing the cage out around the mesh made it self-intersect (round {r + 1})")
    raise CageError(f"could not push the cage out around every mesh vertex in {rounds} rounds")


def tighten(vertices, faces, tree, offset, points, clearance, *, rounds=3, rate=0.7, state=None):
    """Pull the cage in where it stands farther than ``offset`` from the mesh, then push it out again.

    Decimation places vertices where the quadrics say and the push moves whole
    one-rings, so parts of the cage end farther out than they need. Each round
    moves every vertex inward along its normal by ``rate`` times its excess
    distance (to the mesh samples in the k-d ``tree``) over ``offset``, then
    :func:`push_out` restores the clearance (``state``: that of the push that
    made ``vertices``, if any). Returns the new vertices, or None when a round
    folds the cage (the caller keeps what it had).
    """
    v = np.array(vertices, dtype=np.float64)
    state = {} if state is None else state
    for _ in range(rounds):
        d, _ = tree.query(v)
        excess = np.maximum(d - offset, 0.0)
        if excess.max() <= 0.1 * offset:
            break
        vn, _ = vertex_normals(v, faces)
        v = v - rate * excess[:, None] * vn
        state["moved"] = state.get("moved", 0.0) + float(rate * excess.max())
        try:
            v = push_out(v, faces, points, clearance, state=state)
        except CageError:
            return None
    return v


def validate(vertices, faces, points, clearance):
    """None if the cage is usable, else the first problem in one line.

    :func:`gcdeform.analysis.check.check_cage` must find no error, the exact
    self-intersection test no face, and
    :func:`gcdeform.analysis.check.check_enclosure` no point outside and a
    smallest clearance of at least ``clearance``.
    """
    from .analysis.check import check_cage, check_enclosure, count_self_intersections

    errors = [x for x in check_cage(vertices, faces, self_intersections=False) if x.level == "error"]
    if errors:
        return errors[0].message
    k = count_self_intersections(vertices, faces)
    if k:
        return f"{k} self-intersecting face(s)"
    doc, _ = check_enclosure(vertices, faces, points)
    if doc["outside"] or doc["on_surface"]:
        return f"{doc['outside'] + doc['on_surface']} mesh vertices not strictly inside"
    if doc["min_clearance"] < clearance * (1 - 1e-9):
        return f"smallest clearance {doc['min_clearance']:.3g} below {clearance:.3g}"
    return None


def fit_distances(cage_vertices, cage_faces, mesh_samples, sample_faces, mesh_vertices, mesh_faces,
                  count=20_000, k=8):
    """Distances from points spread evenly on the cage to the mesh's surface (points for a point set): (n,).

    The cage is sampled like :func:`surface_samples`, about ``count`` points.
    Each point's candidates are the faces of its ``k`` nearest mesh samples,
    whose exact closest points (:func:`gcdeform.arrays.closest_points_on_triangles`)
    decide; for a point set the nearest point does.
    """
    from scipy.spatial import cKDTree

    from .arrays import closest_points_on_triangles

    area = 0.5 * np.linalg.norm(np.cross(cage_vertices[cage_faces[:, 1]] - cage_vertices[cage_faces[:, 0]],
                                         cage_vertices[cage_faces[:, 2]] - cage_vertices[cage_faces[:, 0]]),
                                axis=1).sum()
    q, _ = surface_samples(cage_vertices, cage_faces, np.sqrt(area / count))
    tree = cKDTree(mesh_samples)
    d, idx = tree.query(q, k=k if mesh_faces is not None else 1, workers=-1)
    if mesh_faces is None or len(mesh_faces) == 0:
        return d
    best = d.min(axis=1)
    cand = sample_faces[idx]  # (n,k) faces, -1 for a vertex sample
    for j in range(k):
        ok = cand[:, j] >= 0
        tri = mesh_vertices[mesh_faces[cand[ok, j]]]
        c = closest_points_on_triangles(q[ok], tri[:, 0], tri[:, 1], tri[:, 2])
        best[ok] = np.minimum(best[ok], np.linalg.norm(q[ok] - c, axis=1))
    return best


QUAD_ANGLE = 30.0  # degrees: the largest fold between two triangles paired into a quad
QUAD_CORNER_ANGLE = 60.0  # degrees: the most a quad's corner normal may turn from their mean (its bilinear patch)
QUAD_ROUNDS = 3  # triangle budgets tried for a quad cage of at most max_faces faces
QUAD_FIX_ROUNDS = 6  # rounds of turning the quads that break the clearance back into triangles
QUAD_GOAL = 0.75  # the fraction of triangles paired below which a pushed-out cage is tried too
QUAD_MARGIN = 1.4  # that push: to this many times the clearance (room for the splits' folds)


def pair_quads(vertices, faces, max_angle=QUAD_ANGLE):
    r"""Triangles paired into quads across their shared edges: a list of polygons (quads, the triangles left).

    An edge between triangles (a, b, c) and (c, b, d) -- which meet along b-c --
    makes the quad (a, b, d, c) when the fold between their normals is at most
    ``max_angle`` degrees and the quad is convex in its mean plane (each corner
    turns the same way), so that its split around the centre
    (:mod:`gcdeform.polygons`) stays close to the two triangles, and its bilinear
    patch (``--quads bilinear``) is far from folding: each corner normal within
    :data:`QUAD_CORNER_ANGLE` of their mean (a convex but twisted quad can have
    a corner normal at 90 degrees, where ``bind`` refuses a fold). The pairs are a
    matching of those edges by :func:`match_min_degree`: within one pair of a
    maximum matching on generated cages (10-15% more quads than taking the
    flattest edges first), preferring flat pairs. The orientation is kept.

    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    >>> pair_quads(v, np.array([[0, 1, 2], [0, 2, 3]]))
    [[0, 1, 2, 3]]
    """
    from .analysis.check import edge_use

    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # each directed half-edge (face t, corner k): from f[t, k] to f[t, k+1]
    a, b = f.ravel(), f[:, [1, 2, 0]].ravel()
    key = {(int(x), int(y)): i for i, (x, y) in enumerate(zip(a, b, strict=True))}
    edges, count, _ = edge_use(f)
    cands = []
    for lo, hi in edges[count == 2]:
        i, j = key.get((int(lo), int(hi))), key.get((int(hi), int(lo)))
        if i is None or j is None:
            continue
        t, u = i // 3, j // 3
        if t == u:
            continue
        cos = float(n[t] @ n[u])
        if cos < np.cos(np.radians(max_angle)):
            continue
        # the quad: t's corner opposite the edge, the edge's start in t, u's opposite corner, the edge's end
        p = f[t, (i % 3 + 2) % 3]
        q = f[u, (j % 3 + 2) % 3]
        quad = [int(f[t, i % 3]), int(q), int(f[t, (i % 3 + 1) % 3]), int(p)]
        if _convex(v[quad], n[t] + n[u]) and _flat_patch(v[quad]):
            cands.append((cos, t, u, quad))
    chosen = match_min_degree(len(f), [(t, u) for _, t, u, _ in cands], [c[0] for c in cands])
    used = np.zeros(len(f), dtype=bool)
    polys = []
    for k in sorted(chosen, key=lambda k: min(cands[k][1], cands[k][2])):  # quads in face order
        _, t, u, quad = cands[k]
        used[t] = used[u] = True
        polys.append(quad)
    return polys + [[int(x) for x in tri] for tri in f[~used]]


def match_min_degree(n, edges, weights):
    """A matching of a graph of ``n`` nodes: indices into ``edges`` ((i, j) pairs) of pairs sharing no node.

    Karp and Sipser's rule: a node with the fewest unmatched neighbours goes
    first (a node with one must take it, or lose it), to the neighbour that has
    the fewest itself, the largest weight breaking ties. On the dual graphs of
    generated cages it matches within 0.2% of a maximum matching, in
    milliseconds where the blossom algorithm takes seconds.

    >>> match_min_degree(4, [(0, 1), (1, 2), (2, 3)], [1.0, 5.0, 1.0])  # the path: ends first
    [0, 2]
    """
    import heapq

    adj = [dict() for _ in range(n)]
    for k, (i, j) in enumerate(edges):
        adj[i][j] = adj[j][i] = k
    heap = [(len(a), i) for i, a in enumerate(adj) if a]
    heapq.heapify(heap)
    chosen = []
    while heap:
        d, i = heapq.heappop(heap)
        if d != len(adj[i]) or d == 0:  # stale or matched (emptied)
            continue
        j = min(adj[i], key=lambda x: (len(adj[x]), -weights[adj[i][x]], x))
        chosen.append(adj[i][j])
        for x in (i, j):
            for y in list(adj[x]):
                del adj[y][x]
                if adj[y]:
                    heapq.heappush(heap, (len(adj[y]), y))
            adj[x].clear()
    return sorted(chosen)


def _convex(corners, normal):
    """Whether a quad's corners (4,3) turn the same way about ``normal``, with no near-straight corner."""
    e = np.roll(corners, -1, axis=0) - corners
    turn = np.cross(e, np.roll(e, -1, axis=0)) @ normal
    size = np.linalg.norm(e, axis=1)
    return bool(np.all(turn > 1e-3 * size * np.roll(size, -1) * np.linalg.norm(normal)))


def _flat_patch(corners):
    """Whether a quad's corner normals N_k (:func:`gcdeform.kernels.bilinear.corner_normals`) all lie within
    :data:`QUAD_CORNER_ANGLE` of their mean."""
    from .kernels.bilinear import corner_normals

    n = corner_normals(corners, np.arange(4)[None])[0]
    mean = n.mean(axis=0)
    cos = n @ mean / (np.linalg.norm(n, axis=1) * np.linalg.norm(mean))
    return bool(np.all(cos >= np.cos(np.radians(QUAD_CORNER_ANGLE))))


def genus(faces):
    """Total genus of a closed triangle surface, summed over its components: ``sum (2 - chi_c) / 2``.

    >>> import trimesh
    >>> genus(trimesh.creation.torus(1.0, 0.3).faces)
    1
    """
    from .analysis.check import connected_components, edge_use

    f = np.asarray(faces)
    used = np.unique(f)
    n_comp, _ = connected_components(int(f.max()) + 1, f)
    n_comp -= int(f.max()) + 1 - len(used)  # unreferenced vertices are components of their own
    chi = len(used) - len(edge_use(f)[0]) + len(f)
    return int(round((2 * n_comp - chi) / 2))


# ----------------------------------------------------------------------------- the whole


def _require_skimage():
    from ._optional import require

    require("skimage", extra="cage", what="cage generation", package="scikit-image")


def _check_options(max_faces, offset):
    if not isinstance(max_faces, (int, np.integer)) or max_faces < MIN_FACES:
        raise OptionError(f"a cage needs at least {MIN_FACES} faces, got {max_faces}", reason="faces")
    if offset is not None and not (np.isfinite(offset) and 0 < offset < 0.5):
        raise OptionError(f"the offset is a fraction of the bounding-box diagonal in (0, 0.5), got {offset}",
                          reason="offset")


def _mesh_arrays(vertices, faces):
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise CageError(f"a cage needs at least 4 points in 3D, got an array of shape {v.shape}")
    if not np.isfinite(v).all():
        raise CageError("the mesh's vertices contain NaN or inf")
    if faces is None or len(faces) == 0:
        return v, None
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v):
        raise CageError(f"mesh faces must be (T,3) indices into the {len(v)} vertices")
    return v, f


def _attempt(u, f, samples, tree, patch, frac, closing, max_faces, tell, surfaces=None):
    """One offset: field, surface, decimation, push, validation -> (vertices, faces) or a CageError.
    ``surfaces``: a dict that keeps each offset's surface for another face budget."""
    key = (frac, closing)
    if surfaces is not None and key in surfaces:
        sv, sf = surfaces[key]
        tell(2)
    else:
        grid = make_grid(u, frac + closing)
        field = offset_field(grid, samples, frac, patch, closing=closing)
        tell()
        sv, sf = offset_surface(grid, field)
        tell()
        if surfaces is not None:
            surfaces[key] = (sv, sf)
    cv, cf = decimate(sv, sf, max_faces)
    tell()
    check_pts = samples[len(u)::max(1, (len(samples) - len(u)) // 20_000)]
    pts = np.vstack([u, check_pts]) if f is not None else u
    state = {}
    cv = push_out(cv, cf, pts, frac / 2, state=state)
    tell()
    tight = tighten(cv, cf, tree, frac, pts, frac / 2, state=state)
    if tight is not None and not validate(tight, cf, u, frac / 2):
        cv = tight
    else:
        problem = validate(cv, cf, u, frac / 2)
        if problem:
            raise CageError(problem)
    tell()
    return cv, cf


def generate_cage(vertices: ArrayLike, faces: ArrayLike | None = None, *, max_faces: int = 500,
                  offset: float | None = None, quad_dominant: bool = False,
                  progress: Callable[[int, int], None] | None = None) -> GeneratedCage:
    """A cage around a mesh (V,3) + (T,3) faces, or a point set (``faces=None``): a :class:`GeneratedCage`.

    The mesh may be open, a triangle soup, in several components. Raises
    :class:`CageError` when no offset gives a valid cage, and
    :class:`OptionError` for a bad parameter.

    Parameters
    ----------
    max_faces : int
        At most this many faces (>= 20): triangles, or with ``quad_dominant`` quads and triangles.
    offset : float, optional
        The distance of the offset surface, a fraction of the mesh's
        bounding-box diagonal; default 0.02, and then 0.025, 0.015
        and 0.03 in turn when one does not validate. Every mesh vertex
        ends strictly inside with a clearance of at least offset / 2.
    quad_dominant : bool
        Pair the triangles into quads where they are nearly coplanar (:func:`pair_quads`): a
        quad-dominant cage in ``polygons``, valid and measured as bind splits it (``split4``).
    progress : callable, optional
        ``progress(done, total)`` after each stage (total 7; a retry goes back to 1).

    Returns
    -------
    GeneratedCage
        ``vertices``, ``faces`` (and ``polygons`` when quad-dominant) and ``stats``.

    Examples
    --------
    >>> import trimesh
    >>> ball = trimesh.creation.box()
    >>> c = generate_cage(ball.vertices, ball.faces, max_faces=60)
    >>> len(c.faces) <= 60, c.stats["min_clearance"] >= c.stats["offset"] / 2
    (True, True)
    """
    t0 = time.perf_counter()
    _check_options(max_faces, offset)
    _require_skimage()  # before any work
    v, f = _mesh_arrays(vertices, faces)
    centre, scale, u = unit_frame_of(v)
    fracs = [offset] if offset is not None else [DEFAULT_OFFSET * s for s in OFFSET_STEPS]
    tries = [(x, c * x) for x in fracs for c in CLOSINGS]
    stages = 5 + 2  # sampling, the five stages of a try, the statistics
    done = [0]

    def tell(n=1):
        done[0] += n
        if progress is not None:
            progress(done[0], stages)

    h = (np.max(np.ptp(u, axis=0)) + 2 * max(fracs)) / (GRID_CELLS - 6)
    samples, sample_face = surface_samples(u, f, h / 3)
    patch = None
    if f is not None:
        pv, pf = hole_patches(u, f, samples)
        patch = surface_samples(pv, pf, h / 3)[0] if len(pf) else None
    tell()
    from scipy.spatial import cKDTree

    tree = cKDTree(samples)
    surfaces: dict = {}  # a quad cage tries several face budgets on the same offset surfaces

    def first_valid(budget):
        """The first (offset, closing) try that validates at ``budget`` triangles: (cv, cf, frac, closing, tries)."""
        problems = []
        for frac, closing in tries:
            done[0] = 1  # each try (and each budget of a quad cage) goes through the stages again
            try:
                return (*_attempt(u, f, samples, tree, patch, frac, closing, budget, tell, surfaces), frac,
                        closing, len(problems) + 1)
            except CageError as e:
                problems.append(f"offset {frac:g}" + (f" closed by {closing:g}" if closing else "") + f": {e}")
        tried = ", ".join(f"{x:g}" for x in fracs)
        raise CageError(f"no valid cage in {len(problems)} tries at offsets {tried} (the last: {problems[-1]}); "
                        "allow more faces or try a larger offset", reason="no_cage")

    if not quad_dominant:
        cv, cf, frac, closing, n_tries = first_valid(max_faces)
        polys, sv, sf = None, cv, cf
    else:
        # pairing removes about a third of the faces: decimate to more triangles, then fewer until the
        # quad cage has at most max_faces faces (a budget of max_faces triangles always does)
        budget = int(1.96 * max_faces)  # all paired: a little under max_faces
        for _ in range(QUAD_ROUNDS):
            try:
                cv, cf, frac, closing, n_tries = first_valid(budget)
            except CageError:
                budget = max_faces if budget == max_faces else max(max_faces, int(0.8 * budget))
                continue
            polys, cv, sv, sf = _quad_cage(cv, cf, u, frac / 2)
            if len(polys) <= max_faces or budget == max_faces:
                break
            budget = max(max_faces, int(budget * max_faces / len(polys) * 0.97))
        else:
            cv, cf, frac, closing, n_tries = first_valid(max_faces)
            polys, cv, sv, sf = _quad_cage(cv, cf, u, frac / 2)
    from .analysis.check import connected_components
    from .arrays import signed_volume
    from .distance import distance_to_cage

    clear, _ = distance_to_cage(u, sv, sf)
    fit = fit_distances(sv, sf, samples, sample_face, u, f)
    n_quads = sum(len(p) == 4 for p in polys) if polys is not None else 0
    stats = dict(faces=int(len(polys) if polys is not None else len(cf)), quads=int(n_quads),
                 vertices=int(len(cv)), genus=genus(cf),
                 components=int(connected_components(len(cv), cf)[0]),
                 offset=float(frac * scale), offset_fraction=float(frac), closing_fraction=float(closing),
                 min_clearance=float(clear.min() * scale), mean_clearance=float(clear.mean() * scale),
                 fit_p95=float(np.quantile(fit, 0.95)), fit_max=float(fit.max()),
                 volume_ratio=_volume_ratio(signed_volume(sv, sf), u), tries=n_tries)
    tell()
    stats["seconds"] = time.perf_counter() - t0
    return GeneratedCage(vertices=cv * scale + centre, faces=cf, stats=stats, polygons=polys)


def _quad_cage(cv, cf, u, clearance):
    """(polygons, vertices, split vertices, split faces): the cage's triangles paired into quads (:func:`pair_quads`),
    valid with the quads split by ``split4`` (a centre each).

    Splitting a quad around its centre moves its surface by a fraction of its fold, so where the push
    left the least clearance a quad's split may fall short of it, or touch another face. Those quads --
    the nearest to a mesh vertex closer than the clearance, and the self-intersecting ones -- go back to
    their two triangles, for a few rounds. When fewer than :data:`QUAD_GOAL` of the triangles stay
    paired, the same is tried on the cage pushed out to :data:`QUAD_MARGIN` times the clearance, and
    the result with fewer faces is kept (the triangle cage if neither settles).
    """
    from .distance import distance_to_cage
    from .intersect import self_intersecting_faces
    from .polygons import split_cage

    best = ([[int(x) for x in t] for t in cf], cv, cv, cf)
    for attempt in range(2):  # as it is; then with room for the splits' folds
        v = cv if not attempt else _pushed(cv, cf, u, clearance)
        if v is None:
            continue
        polys = pair_quads(v, cf, QUAD_ANGLE)
        d0, _ = distance_to_cage(u, v, cf)
        for _ in range(QUAD_FIX_ROUNDS):
            s = split_cage(polys, len(v))
            sv = v if s.centres is None else s.centres.points(v)
            # a split moves the surface by at most its centres' distance to their triangles: the mesh
            # vertices farther than that from the clearance decide nothing (the checks see the others)
            near = u[d0 < clearance + _split_deviation(v, polys) * (1 + 1e-9) + 1e-12]
            if validate(sv, s.faces, near, clearance) is None:
                if len(polys) < len(best[0]):
                    best = (polys, v, sv, s.faces)  # v: the pushed cage's own vertices, when it won
                break
            dist, closest = distance_to_cage(near, sv, s.faces)
            bad = set(s.face_polygon[closest[dist < clearance]].tolist())
            bad |= set(s.face_polygon[self_intersecting_faces(sv, s.faces)].tolist())
            bad = {j for j in bad if len(polys[j]) == 4}
            if not bad:
                break
            # a quad (a, b, c, d) of pair_quads came from the triangles (a, b, c), (a, c, d)
            polys = [q for j, p in enumerate(polys)
                     for q in ([[p[0], p[1], p[2]], [p[0], p[2], p[3]]] if j in bad else [p])]
        if len(best[0]) < (1 - 0.5 * QUAD_GOAL) * len(cf):  # quads enough: no second try
            break
    return best


def _split_deviation(v, polys):
    """The largest distance of a quad's centre from either of the two triangles it was paired from."""
    from .arrays import closest_points_on_triangles

    q = np.array([p for p in polys if len(p) == 4], dtype=np.int64).reshape(-1, 4)
    if not len(q):
        return 0.0
    m = v[q].mean(axis=1)
    dev = 0.0
    for tri in (q[:, [0, 1, 2]], q[:, [0, 2, 3]]):
        c = closest_points_on_triangles(m, v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        dev = max(dev, float(np.linalg.norm(m - c, axis=1).max()))
    return dev


def _pushed(v, faces, u, clearance):
    """The cage pushed out to :data:`QUAD_MARGIN` times the clearance and still valid, or None."""
    try:
        v = push_out(v, faces, u, QUAD_MARGIN * clearance)
    except CageError:
        return None
    return v if validate(v, faces, u, clearance) is None else None


def _volume_ratio(cage_volume, u):
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(u).volume
    except QhullError:
        return None
    return float(cage_volume / hull) if hull > 1e-12 else None
