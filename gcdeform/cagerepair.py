"""Repairing the cages people have: duplicates, unreferenced vertices, small holes, orientation.

Arrays in, arrays out. :func:`repair_cage` runs the stages in order, each a
function that returns what it changed:

1. :func:`drop_degenerate_faces` -- faces that use a vertex twice (``a a b``).
2. :func:`drop_duplicate_faces` -- a face that repeats an earlier one, in the
   same or the opposite order, up to the starting corner.
3. :func:`orient_faces` -- every face turned to agree with its neighbours.
4. :func:`close_holes` -- holes of at most ``max_hole`` boundary edges, filled
   by pymeshlab's hole closing (triangles over the hole's own vertices; no
   vertex is added). A larger hole is refused: closing it would invent shape;
   so is a boundary along which vertices coincide (an unwelded seam).
5. :func:`orient_faces` again, now closed: each component outward (positive
   volume), or inward when it lies inside an odd number of others (a void).
6. unreferenced vertices are removed; the others keep their order.

A cage that needs what these cannot do (an edge shared by three faces, a
non-orientable surface, a face of zero area with distinct corners, faces
that cross) is refused with the reason. Faces are index sequences, so quads
and n-gons stay as they are.

>>> import numpy as np, gcdeform
>>> v, f = gcdeform.unit_cube()
>>> r = repair_cage(v, [f[0], f[0][::-1]] + [q[::-1] for q in f[1:5]] + list(f[5:]))
>>> [c.kind for c in r.changes]
['duplicate_faces', 'orientation']
>>> len(r.polygons), bool(gcdeform.arrays.signed_volume(r.vertices, np.array(r.polygons)) > 0)
(12, True)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ._typing import ArrayLike
from .errors import CageError

#: Holes of at most this many boundary edges are closed (a missing quad or two triangles: 4; the
#: public cages that needed it had 4 and 8); a larger one is refused.
MAX_HOLE_EDGES = 8


@dataclass
class Change:
    """One kind of repair: ``faces`` are indices into the faces as they were before that stage
    (``added``: into the faces after it)."""

    kind: str
    message: str
    faces: list = field(default_factory=list)

    def as_dict(self):
        return dict(kind=self.kind, message=self.message, faces=[int(x) for x in self.faces])


@dataclass
class RepairedCage:
    """What :func:`repair_cage` made: ``vertices`` (V',3), ``polygons`` (index arrays), ``changes``,
    and ``kept`` (V',) -- the input vertex each output vertex is."""

    vertices: np.ndarray
    polygons: list
    changes: list
    kept: np.ndarray


def _cycle_key(p):
    """A polygon's corners rotated to start at the smallest: equal keys, the same oriented face."""
    p = [int(x) for x in p]
    k = p.index(min(p))
    return tuple(p[k:] + p[:k])


def drop_degenerate_faces(polygons):
    """(polygons, indices removed): faces with a corner repeated, which bound nothing."""
    bad = [j for j, p in enumerate(polygons) if len(set(int(x) for x in p)) < len(p)]
    return [p for j, p in enumerate(polygons) if j not in set(bad)], bad


def drop_duplicate_faces(polygons):
    """(polygons, indices removed): faces that repeat an earlier face, in either orientation."""
    seen, bad = set(), []
    for j, p in enumerate(polygons):
        key, rev = _cycle_key(p), _cycle_key(list(p)[::-1])
        if key in seen or rev in seen:
            bad.append(j)
        seen.add(key)
    drop = set(bad)
    return [p for j, p in enumerate(polygons) if j not in drop], bad


def _edge_uses(polygons):
    """undirected edge -> [(face, +1 if the face runs it low -> high else -1), ...]."""
    uses = {}
    for j, p in enumerate(polygons):
        p = [int(x) for x in p]
        for a, b in zip(p, p[1:] + p[:1], strict=True):
            uses.setdefault((min(a, b), max(a, b)), []).append((j, 1 if a < b else -1))
    return uses


def _check_manifold(polygons):
    bad = {e: u for e, u in _edge_uses(polygons).items() if len(u) > 2}
    if bad:
        (a, b), u = next(iter(bad.items()))
        raise CageError(f"{len(bad)} edge(s) are shared by more than two faces (e.g. edge {a}-{b}, faces "
                        f"{', '.join(str(j) for j, _ in u)}); a repair cannot choose between them",
                        reason="non_manifold")


def _holes(polygons):
    """The boundary edges (used by one face) grouped into holes (joined at their vertices): [(M,2) array]."""
    from .analysis.check import connected_components

    edges = np.array([e for e, u in _edge_uses(polygons).items() if len(u) == 1], dtype=np.int64).reshape(-1, 2)
    if not len(edges):
        return []
    n, label = connected_components(int(edges.max()) + 1, edges)
    lab = label[edges[:, 0]]
    return [edges[lab == c] for c in np.unique(lab)]


def close_holes(vertices, polygons, max_hole=MAX_HOLE_EDGES):
    """(polygons + the new triangles, indices of the new triangles): fill the holes of at most ``max_hole``
    boundary edges with pymeshlab (``meshing_close_holes``: triangles over the hole's vertices, none added).

    The faces must be consistently oriented (:func:`orient_faces`). Raises
    :class:`CageError` naming a larger hole (its size and some of its
    vertices), or a boundary where two vertices coincide: an unwelded seam,
    which pymeshlab would bridge with zero-area triangles.
    """
    from .polygons import triangulate

    holes = _holes(polygons)
    if not holes:
        return polygons, []
    big = [h for h in holes if len(h) > max_hole]
    if big:
        h = max(big, key=len)
        at = " ".join(map(str, np.unique(h)[:6].tolist()))
        raise CageError(f"a hole of {len(h)} edges (at vertices {at} ...) is larger than {max_hole}: closing it "
                        "would change the cage's shape; close it in a modeller", reason="large_hole")
    rim = np.unique(np.concatenate(holes))
    _, first, count = np.unique(np.asarray(vertices)[rim], axis=0, return_index=True, return_counts=True)
    if (count > 1).any():
        p = np.asarray(vertices)[rim][first[count > 1][0]]
        same = rim[np.all(np.asarray(vertices)[rim] == p, axis=1)]
        raise CageError(f"vertices {' and '.join(map(str, same[:2].tolist()))} coincide on the edge of a hole: an "
                        "unwelded seam; weld them in a modeller (a repair keeps every vertex)", reason="seam")
    tri = triangulate(polygons)
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(vertices, dtype=np.float64), face_matrix=tri))
    ms.meshing_close_holes(maxholesize=max_hole + 1, selfintersection=False)
    out = ms.current_mesh()
    fm = np.asarray(out.face_matrix(), dtype=np.int64)
    if out.vertex_number() != len(vertices) or not np.array_equal(fm[:len(tri)], tri):
        raise CageError("closing the holes changed the cage's other faces or vertices", reason="hole_filling")
    new = [row for row in fm[len(tri):]]
    left = _holes(list(polygons) + new)
    if left:
        raise CageError(f"{len(left)} hole(s) could not be closed (e.g. at vertices "
                        f"{' '.join(map(str, np.unique(left[0])[:6].tolist()))})", reason="hole_filling")
    return list(polygons) + new, list(range(len(polygons), len(polygons) + len(new)))


def orient_faces(vertices, polygons, outward=True):
    """(polygons, indices flipped): each face turned to run every shared edge opposite its neighbour,
    then (``outward``, for a closed cage) each component outward -- positive volume, or negative for a
    component inside an odd number of others (a void in a solid; a solid in that void is outward again).

    Raises :class:`CageError` for a surface that cannot be oriented (a Moebius strip).
    """
    from .arrays import signed_volume
    from .kernels.winding import winding_numbers
    from .polygons import triangulate

    uses = _edge_uses(polygons)
    flip = [None] * len(polygons)
    comp = [-1] * len(polygons)
    neighbours = [[] for _ in polygons]
    for u in uses.values():
        if len(u) == 2:
            (j, dj), (k, dk) = u
            neighbours[j].append((k, dj == dk))  # running it the same way: one of them must turn
            neighbours[k].append((j, dj == dk))
    n_comp = 0
    for start in range(len(polygons)):
        if flip[start] is not None:
            continue
        flip[start], comp[start], stack = False, n_comp, [start]
        while stack:
            j = stack.pop()
            for k, same in neighbours[j]:
                want = flip[j] ^ same
                if flip[k] is None:
                    flip[k], comp[k] = want, n_comp
                    stack.append(k)
                elif flip[k] != want:
                    raise CageError(f"the cage cannot be oriented (faces {j} and {k} disagree around a loop): "
                                    "it is not the boundary of a solid", reason="non_orientable")
        n_comp += 1
    out = [np.asarray(p)[::-1] if f else np.asarray(p) for p, f in zip(polygons, flip, strict=True)]
    if not outward:
        return out, [j for j, f in enumerate(flip) if f]
    comp = np.array(comp)
    v = np.asarray(vertices, dtype=np.float64)
    tri, owner = triangulate(out, return_index=True)
    parts = [tri[comp[owner] == c] for c in range(n_comp)]
    for c in range(n_comp):
        probe = v[parts[c][:1, 0]]
        depth = sum(abs(winding_numbers(probe, v, parts[o])[0]) > 0.5 for o in range(n_comp) if o != c)
        if (signed_volume(v, parts[c]) < 0) != bool(depth % 2):  # outward, or inward for a void
            for j in np.flatnonzero(comp == c):
                out[j] = out[j][::-1]
                flip[j] = not flip[j]
    return out, [j for j, f in enumerate(flip) if f]


def repair_cage(vertices: ArrayLike, polygons: Sequence[ArrayLike], *, max_hole: int = MAX_HOLE_EDGES
                ) -> RepairedCage:
    """Repair a cage, or say why it cannot be repaired without changing its shape.

    The stages are those of the module docstring. The output keeps the input
    vertices' order (minus the unreferenced ones; ``kept`` maps them) and the
    faces' order (minus those removed, plus the hole patches at the end).
    Each :class:`Change` names the faces it touched. The result passes
    :func:`gcdeform.analysis.check.check_cage` (as ``bind`` splits its
    polygons), or the call raises.

    Parameters
    ----------
    vertices : (V, 3) array_like
    polygons : sequence of sequences of int
        The faces, 3 or more corners each.
    max_hole : int
        Close holes of at most this many edges.

    Returns
    -------
    RepairedCage
        ``vertices``, ``polygons``, ``changes`` and ``kept``.

    Raises
    ------
    CageError
        With the reason, for what cannot be fixed.

    Examples
    --------
    >>> import gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> r = repair_cage(v, list(f[:, ::-1]) + [f[0]])    # inside out, and a face twice
    >>> [c.kind for c in r.changes], len(r.polygons)
    (['duplicate_faces', 'orientation'], 12)
    """
    from .analysis.check import check_cage
    from .polygons import split_cage

    v = np.asarray(vertices, dtype=np.float64)
    polys = [np.asarray(p, dtype=np.int64) for p in polygons]
    changes = []
    polys, bad = drop_degenerate_faces(polys)
    if bad:
        changes.append(Change("degenerate_faces", f"removed {len(bad)} face(s) that use a vertex twice", bad))
    polys, bad = drop_duplicate_faces(polys)
    if bad:
        changes.append(Change("duplicate_faces", f"removed {len(bad)} duplicate face(s)", bad))
    _check_manifold(polys)
    polys, flipped_first = orient_faces(v, polys, outward=False)  # holes are closed along a consistent rim
    polys, added = close_holes(v, polys, max_hole)
    if added:
        changes.append(Change("holes", f"closed holes with {len(added)} new triangle(s), added at the end",
                              added))
    polys, flipped = orient_faces(v, polys)
    flipped = sorted((set(flipped) ^ set(flipped_first)) - set(added))  # turned, against the input
    if flipped:
        changes.append(Change("orientation", f"turned {len(flipped)} face(s) to a consistent, outward "
                              "orientation", flipped))
    used = np.unique(np.concatenate(polys)) if polys else np.zeros(0, np.int64)
    if len(used) < len(v):
        gone = np.setdiff1d(np.arange(len(v)), used)
        changes.append(Change("unreferenced_vertices",
                              f"removed {len(gone)} unreferenced vertex(es): {' '.join(map(str, gone[:12].tolist()))}"
                              + (" ..." if len(gone) > 12 else "") + "; the others keep their order"))
        new_index = np.full(len(v), -1, dtype=np.int64)
        new_index[used] = np.arange(len(used))
        polys = [new_index[p] for p in polys]
    s = split_cage(polys, len(used))
    sv = v[used] if s.centres is None else s.centres.points(v[used])
    errors = [x for x in check_cage(sv, s.faces) if x.level == "error"]
    if errors:
        raise CageError(f"after the repairs the cage is still unusable: {errors[0].message}",
                        reason=errors[0].code)
    return RepairedCage(vertices=v[used], polygons=[[int(x) for x in p] for p in polys], changes=changes,
                        kept=used)
