r"""Points that are not strictly inside the cage: exit faces and the cage surface.

Outside the cage both sums of the coordinates vanish, so plain Green
Coordinates send exterior points to the origin. Lipman et al. continue the
coordinates analytically through an *exit face* t_r (corners r1, r2, r3, unit
normal n_r): solve

.. math::

    [v_{r1}\; v_{r2}\; v_{r3}\; n_r]\,[a_1\; a_2\; a_3\; a_4]^T = \eta,
    \qquad a_1 + a_2 + a_3 = 1

i.e. a_1..a_3 are the barycentric coordinates of the projection of eta on the
plane of t_r and a_4 its signed height, and add ``phi_rk += a_k``,
``psi_r += a_4``. Linear reproduction and similarity invariance then hold
outside, and the deformation is smooth across t_r (it jumps across every other
face).

**Assignment rule** (one exit face per exterior point): among the exit faces
whose outer side the point is on (a_4 > 0) and whose closed triangle contains
its projection (all a_k >= 0), the lowest one (smallest a_4); if there is none,
the exit face nearest to the point (Euclidean distance to the triangle). Ties
-- heights or distances within ``EXIT_TIE_TOL`` x the cage diagonal, as for
all the faces around the vertex nearest to a point -- go to the lowest face
index, so that rounding (and with it the units) never decides. Seams appear
where the assignment changes.

**On the surface** the integrals are singular; the value reported is the limit
from the interior side, from the jump relation of the double-layer potential:
``phi_i = sum_{t not containing eta} phi_i^t + (1 - sum_{t not containing eta} omega_t) Gamma_i(eta)``
(Gamma_i the hat function at eta), and psi, which is continuous, is the direct
value with the vanishing singular terms dropped.

**Units.** :func:`gcdeform.bind_points` calls these functions in the cage's
unit frame (:func:`gcdeform.arrays.normalize`): the weights are invariant, the
heights a_4 scale with the frame's ``scale`` (``extend_through_exit_faces``
takes it), and :func:`surface_limit` returns unit-frame psi
(``geometry.psi_to_real`` converts it).
"""

import numpy as np

from .arrays import bounding_diagonal, closest_points_on_triangles
from .constants import EXIT_TIE_TOL, INV2PI, INV4PI
from .distance import distance_to_cage


def exit_face_affine(points, vertices, faces, face_ids):
    """The continuation weights of ``points`` through faces (3D) or edges (2D) ``face_ids`` (N,).

    Returns ``a`` (N,3) -- or (N,2) for edges -- the barycentric coordinates of
    the projections on the faces' planes (lines), and ``h`` (N,) the signed
    heights along the outward unit normals.
    """
    p = np.asarray(points, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)[face_ids]
    if f.shape[1] == 2:
        x0 = v[f[:, 0]]
        e = v[f[:, 1]] - x0
        ee = np.einsum("ij,ij->i", e, e)
        t = np.einsum("ij,ij->i", p - x0, e) / ee
        n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.sqrt(ee)[:, None]
        return np.stack([1.0 - t, t], axis=1), np.einsum("ij,ij->i", p - x0, n)
    x0, x1, x2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(x1 - x0, x2 - x0)
    area2sq = np.einsum("ij,ij->i", cross, cross)
    n = cross / np.sqrt(area2sq)[:, None]
    h = np.einsum("ij,ij->i", p - x0, n)
    # barycentrics of the projection: signed sub-areas over the face's area
    a = np.stack([np.einsum("ij,ij->i", np.cross(x2 - x1, p - x1), cross),
                  np.einsum("ij,ij->i", np.cross(x0 - x2, p - x2), cross),
                  np.einsum("ij,ij->i", np.cross(x1 - x0, p - x0), cross)], axis=1) / area2sq[:, None]
    return a, h


def extension_gradients(vertices, faces, face_ids):
    """Gradients of the continuation weights of :func:`exit_face_affine` (constant per face).

    Returns ``da`` (n,k,d) -- k = 3 corners (3D) or 2 (2D) -- and ``dh`` (n,d),
    the outward unit normals. 3D: grad a_k = (C x (x_{k+2} - x_{k+1})) / |C|^2 with
    C = (x_1 - x_0) x (x_2 - x_0); 2D: grad a_1 = -grad a_0 = e / |e|^2.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)[face_ids]
    if f.shape[1] == 2:
        e = v[f[:, 1]] - v[f[:, 0]]
        ee = np.einsum("ij,ij->i", e, e)[:, None]
        n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.sqrt(ee)
        return np.stack([-e / ee, e / ee], axis=1), n
    x = v[f]  # (n,3,3)
    cross = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    c2 = np.einsum("ij,ij->i", cross, cross)[:, None]
    da = np.stack([np.cross(cross, x[:, (k + 2) % 3] - x[:, (k + 1) % 3]) / c2 for k in range(3)], axis=1)
    return da, cross / np.sqrt(c2)


def assign_exit_faces(points, vertices, faces, candidates):
    """The exit face (edge) of each point (see the module's rule), (N,) indices into ``faces``."""
    p = np.asarray(points, dtype=np.float64)
    cand = np.unique(np.asarray(candidates, dtype=np.int64))
    best = np.full(len(p), -1, dtype=np.int64)
    best_h = np.full(len(p), np.inf)
    tie = EXIT_TIE_TOL * bounding_diagonal(vertices)
    for r in cand:  # in increasing order: a tie keeps the lower index
        a, h = exit_face_affine(p, vertices, faces, np.full(len(p), r))
        ok = (h > 0) & np.all(a >= -EXIT_TIE_TOL, axis=1) & (h < best_h - tie)
        best[ok] = r
        best_h[ok] = h[ok]
    rest = best < 0
    if rest.any():
        _, near = distance_to_cage(p[rest], vertices, np.asarray(faces)[cand], tie=tie)
        best[rest] = cand[near]
    return best


def extend_through_exit_faces(phi, psi, points, vertices, faces, exit_face, scale=1.0):
    """Add the exit-face (exit-edge) continuation in place for rows with ``exit_face >= 0``.

    ``points`` and ``vertices`` may be in a frame ``scale`` times smaller than
    ``psi``'s units (a unit frame): the heights are multiplied by ``scale``.
    """
    rows = np.flatnonzero(exit_face >= 0)
    if not len(rows):
        return
    r = exit_face[rows]
    a, h = exit_face_affine(points[rows], vertices, faces, r)
    f = np.asarray(faces)[r]
    for k in range(f.shape[1]):
        phi[rows, f[:, k]] += a[:, k]
    psi[rows, r] += scale * h


def extend_rows(phi, psi, pts, exterior, exit_face, geometry, cells, candidates):
    """Continue the coordinates of the ``exterior`` rows of a chunk through their exit faces, in place.

    Each exterior point is given its exit face among ``candidates`` (written
    into ``exit_face``, :func:`assign_exit_faces`) and its phi and psi become
    the continuation through it (:func:`extend_through_exit_faces`), in the
    cage's unit frame (``geometry``, a :class:`gcdeform.green3d.CageGeometry`
    or its 2D twin). psi's first ``len(cells)`` columns are the flat faces'
    (a bilinear cage's quads' follow and are left as they are).
    """
    g = geometry
    rows = np.flatnonzero(exterior)
    unit = g.to_unit(pts[rows])
    exit_face[rows] = assign_exit_faces(unit, g.unit_vertices, cells, candidates)
    sub_phi, sub_psi = phi[rows].astype(np.float64), psi[rows, :len(cells)].astype(np.float64)
    extend_through_exit_faces(sub_phi, sub_psi, unit, g.unit_vertices, cells, exit_face[rows], g.scale)
    phi[rows], psi[rows, :len(cells)] = sub_phi, sub_psi


def surface_limit(points, geometry, tol, other=None):
    """Interior limits of phi (N,V) and psi (N,T) at points on the cage surface.

    ``geometry`` is a :class:`gcdeform.green3d.CageGeometry`; ``points``,
    ``tol`` (absolute: faces within it of a point contain it) and the returned
    psi are in its unit frame. Vectorized over faces, a loop over points:
    meant for the few points that lie on the cage. ``other`` (N,): the share of
    the solid angle (sum of phi) of the cage's other faces when these triangles
    are only part of it (bilinear quads, :mod:`gcdeform.kernels.bilinear`).
    """
    g = geometry
    v, f = g.unit_vertices, g.faces
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    phi = np.zeros((len(pts), len(v)))
    psi = np.zeros((len(pts), len(f)))
    x = v[f]  # (T,3,3)
    corners_a = f[:, [1, 2, 0]]  # edge k runs from corner k+1 to corner k+2
    corners_b = f[:, [2, 0, 1]]
    for n, eta in enumerate(pts):
        q = closest_points_on_triangles(eta, x[:, 0], x[:, 1], x[:, 2])
        on = np.linalg.norm(q - eta, axis=1) <= tol
        e = v - eta
        dist = np.linalg.norm(e, axis=1)  # l_k of the spec
        ea, eb = e[corners_a], e[corners_b]  # (T,3,3)
        la, lb = dist[corners_a], dist[corners_b]
        d = v[corners_a] - v[corners_b]
        dl = np.linalg.norm(d, axis=2)
        jk = np.cross(eb, ea)  # J_k
        dab = np.einsum("tki,tki->tk", ea, eb)
        cross2 = np.einsum("tki,tki->tk", jk, jk)
        lalb = la * lb
        with np.errstate(divide="ignore", invalid="ignore"):
            qq = np.where(dab >= 0, lalb + dab, cross2 / (lalb - dab))
            c = np.log((la + lb + dl) ** 2 / (2 * qq)) * INV4PI / dl
        jn = np.einsum("tki,ti->tk", jk, g.normals)
        singular = ~np.isfinite(c) | (cross2 <= (tol * dl) ** 2)  # eta on the edge's line segment
        c = np.where(singular, 0.0, c)
        h = np.einsum("ti,ti->t", e[f[:, 0]], g.normals)
        l0, l1, l2 = dist[f[:, 0]], dist[f[:, 1]], dist[f[:, 2]]
        den = l0 * l1 * l2 + dab[:, 2] * l2 + dab[:, 1] * l1 + dab[:, 0] * l0
        om = np.where(on, 0.0, np.arctan2(g.area2 * h, den) * INV2PI)
        psi[n] = np.where(on, 0.0, -om * h) - np.sum(np.where(singular, 0.0, c * jn), axis=1)
        w = -om[:, None] * g.normals + np.einsum("tk,tki->ti", c, g.face_m)
        contrib = np.einsum("ti,tki->tk", w, jk) / g.area2[:, None]
        contrib[on] = 0.0
        np.add.at(phi[n], f.ravel(), contrib.ravel())
        # (1 - sum of the other faces' solid angles) times the hat functions at eta
        t = np.flatnonzero(on)[0]
        bary, _ = exit_face_affine(eta[None], v, f, np.array([t]))
        bary = np.clip(bary[0], 0.0, 1.0)
        phi[n, f[t]] += (1.0 - om.sum() - (0.0 if other is None else other[n])) * bary / bary.sum()
    return phi, psi


def surface_limit_2d(points, geometry, tol):
    """2D analogue of :func:`surface_limit` for a :class:`gcdeform.green2d.CageGeometry2D`.

    Per edge (a = x1 - x0, L = |a|, r_k = x_k - eta, c = r_0 x a, theta =
    atan2(c, r_0.r_1), Lambda = log(l_1/l_0)): phi_1 += (c Lambda - (r_0.a) theta)/(2 pi L^2),
    phi_0 += ((r_1.a) theta - c Lambda)/(2 pi L^2), psi = -(B - 2L^2 + 2 c theta)/(4 pi L)
    with B = (r_1.a) log l_1^2 - (r_0.a) log l_0^2; edges through eta contribute
    no phi and no angle, and terms (r.a) log l^2 with l = 0 vanish. Points, ``tol``
    and psi in the geometry's unit frame, as in :func:`surface_limit`.
    """
    g = geometry
    v, e = g.unit_vertices, g.edges
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    phi = np.zeros((len(pts), len(v)))
    psi = np.zeros((len(pts), len(e)))
    x0, x1 = v[e[:, 0]], v[e[:, 1]]
    a = x1 - x0
    ll = np.einsum("ij,ij->i", a, a)
    length = np.sqrt(ll)
    for n, eta in enumerate(pts):
        r0, r1 = x0 - eta, x1 - eta
        t = np.clip(np.einsum("ij,ij->i", -r0, a) / ll, 0.0, 1.0)
        on = np.linalg.norm(r0 + t[:, None] * a, axis=1) <= tol
        c = r0[:, 0] * a[:, 1] - r0[:, 1] * a[:, 0]
        theta = np.where(on, 0.0, np.arctan2(c, np.einsum("ij,ij->i", r0, r1)))
        l0sq, l1sq = np.einsum("ij,ij->i", r0, r0), np.einsum("ij,ij->i", r1, r1)
        r0a, r1a = np.einsum("ij,ij->i", r0, a), np.einsum("ij,ij->i", r1, a)
        with np.errstate(divide="ignore", invalid="ignore"):
            lg0 = np.where(l0sq > 0, np.log(l0sq), 0.0)
            lg1 = np.where(l1sq > 0, np.log(l1sq), 0.0)
        lam = 0.5 * (lg1 - lg0)
        b = r1a * lg1 - r0a * lg0
        psi[n] = -(b - 2.0 * ll + 2.0 * c * theta) * INV4PI / length
        f1 = np.where(on, 0.0, (c * lam - r0a * theta) * INV2PI / ll)
        f0 = np.where(on, 0.0, (r1a * theta - c * lam) * INV2PI / ll)
        np.add.at(phi[n], e[:, 0], f0)
        np.add.at(phi[n], e[:, 1], f1)
        j = np.flatnonzero(on)[0]
        hat = (1.0 - theta.sum() * INV2PI)
        phi[n, e[j, 0]] += hat * (1.0 - t[j])
        phi[n, e[j, 1]] += hat * t[j]
    return phi, psi
