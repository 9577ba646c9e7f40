r"""Self-intersections of a triangle cage, by exact tests: what counts, and the entry point.

What is counted (MeshLab's per-face test, ``compute_selection_by_self_intersections_per_face``,
made exact). Two faces *clash* when they meet in more than what they share:

- no shared vertex: the closed triangles meet at all (touching counts);
- one shared vertex P: they meet in a point other than P;
- a shared edge: they meet outside it, which happens only when they are
  coplanar and folded onto each other (the third corners on the same side);
- three shared vertices: a duplicate face, always.

The result is the set of faces that clash with at least one other face (so a
pair counts two faces). Sharing means sharing a vertex *index*: two faces that
touch at coincident but distinct vertices clash. MeshLab answers the same on
generic cages; it decides with an epsilon, tests shared-vertex pairs only for a
transversal crossing (it misses coplanar overlaps and boundary contact) and
never tests edge-sharing pairs. Faces of zero area get unspecified (but finite
and quick) answers: :func:`gcdeform.analysis.check.check_cage` reports them as
errors and skips this test.

Exactness. Every decision is the sign of an orientation predicate of cage
vertices -- no intersection point is ever constructed --

.. math::

    o(a, b, c, d) = \det[b - a, c - a, d - a], \qquad
    o_k(a, b, c) = \det[b - a, c - a] \text{ in the coordinate plane normal to axis } k,

evaluated in floating point with Shewchuk's a-priori error bound and, when the
bound does not settle it, exactly: as the 4x4 determinant with a column of ones,
a signed sum of 24 products of three coordinates, each an exact sum of four
doubles (Dekker's two-product), whose sign is that of the largest component of
their nonoverlapping expansion (Shewchuk's Grow-Expansion). The vertices are
first scaled by a power of two (exact) so that the largest coordinate is in
[0.5, 1): the answer depends on neither units nor position, and products stay
far from overflow. Exact down to features of about 1e-90 of the cage size
(below that, products of three coordinate differences would underflow).

The tests, for faces f and g:

- No shared vertex. If all corners of one lie strictly on one side of the
  other's plane, they are apart. If they are coplanar, the 2D test in the
  coordinate plane the face is least foreshortened in: an edge of one meets an
  edge of the other, or a corner of one is in the other. Otherwise they meet
  iff an edge of one meets the other (the intersection is a segment of the
  planes' common line, whose ends lie on edges). A segment uw that meets the
  plane of the triangle abc (o(a,b,c,.) of opposite signs or one zero) meets
  the closed triangle iff o(u,w,a,b), o(u,w,b,c), o(u,w,c,a) all have the sign
  of o(a,b,c,w) - o(a,b,c,u) or are zero, because
  o(u,w,a,b) = (w - u).n o_n(a, b, x) with x the crossing point.
- One shared vertex P, f = (P, A, B), g = (P, C, D). Their intersection is
  convex and contains P, so it reaches beyond P iff the wedges (infinite
  cones) at P do. Non-coplanar: the wedge of g meets the plane of f in one ray
  (through the point x where CD crosses that plane), and the faces clash iff
  that ray is in the wedge of f: o(C,D,P,A) and o(C,D,B,P) have the sign of
  o(P,A,B,D) - o(P,A,B,C) or are zero. Coplanar: two angular sectors narrower
  than pi meet beyond their apex iff one holds a boundary ray of the other.
- A shared edge PQ, third corners R and S: o(P,Q,R,S) = 0 and R, S strictly on
  the same side of PQ.

The compiled path (:mod:`gcdeform.kernels.intersect`) finds the candidate pairs with
bounding-volume hierarchies; small cages take :mod:`gcdeform.plain.intersect`.
"""

import numpy as np

from .constants import INTERSECT_CHUNK, PLAIN_MAX_BOX_PAIRS, PLAIN_MAX_SWEEP
from .plain import small


def normalized(vertices):
    """The vertices scaled by a power of two (exact) so that the largest |coordinate| is in [0.5, 1)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    top = float(np.abs(v).max()) if v.size else 0.0
    if top == 0.0 or not np.isfinite(top):
        return v.copy()
    return np.ldexp(v, -int(np.frexp(top)[1]))



def self_intersecting_faces(vertices, faces, *, progress=None, chunk_size=INTERSECT_CHUNK, plain=None):
    """Boolean (T,) mask of the faces that clash with another face (module docstring).

    ``vertices`` (V,3) finite floats, ``faces`` (T,3) indices into them.
    ``progress(done, total)`` is called after each chunk of ``chunk_size``
    queries: the V vertices (their stars), then the T faces; total = V + T.
    ``plain``: by :mod:`gcdeform.plain.intersect` (every pair of meeting boxes,
    the same exact tests in Python: the same answer, nothing compiled); None:
    when at most :data:`~gcdeform.constants.PLAIN_MAX_BOX_PAIRS` pairs of boxes
    meet (found by a sweep of at most :data:`~gcdeform.constants.PLAIN_MAX_SWEEP`
    pairs, counted before any is formed).
    """
    v = normalized(vertices)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    nv, nt = len(v), len(f)
    hit = np.zeros(nt, np.uint8)
    if nt < 2:
        return hit.astype(bool)
    pairs = None  # the pairs of meeting boxes, when Python tests them
    if plain is not False:
        from .plain import intersect as plain_intersect

        sweep = plain_intersect.box_sweep(v, f)
        if plain or small(plain_intersect.sweep_size(sweep[1]), PLAIN_MAX_SWEEP):
            pairs = plain_intersect.candidate_pairs(v, f, sweep)
            if not plain and not small(len(pairs[0]), PLAIN_MAX_BOX_PAIRS):
                pairs = None  # too many to test in Python: the kernel
    if pairs is not None:
        mask = plain_intersect.self_intersecting_faces(v, f, pairs)
        if progress is not None:
            progress(nv + nt, nv + nt)
        return mask
    from .kernels.intersect import clashing_faces

    clashing_faces(v, f, hit, progress, chunk_size)
    return hit.astype(bool)
