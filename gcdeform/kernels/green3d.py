r"""The 3D Green Coordinates kernel (the front, :func:`gcdeform.green3d.green_coordinates_3d`, chooses it).

For a closed, outward-oriented triangle cage and points eta, the coordinates are

.. math::

    \psi_j(\eta) = \frac{1}{4\pi}\int_{t_j} \frac{dA}{|x-\eta|}, \qquad
    \phi_i(\eta) = \sum_{t \ni v_i} \int_t \Gamma_i(x)\,
                   \frac{n_t\cdot(x-\eta)}{4\pi|x-\eta|^3}\, dA

with Gamma_i the hat function of vertex i. Inside the cage
``sum_i phi_i = 1`` and ``sum_i phi_i v_i + sum_j psi_j n_j = eta``; outside both
sums vanish.

Closed form (``shared/spec/green-coordinates.md``): per face with corners x_k,
e_k = x_k - eta, l_k = |e_k|, unit normal N, doubled area 2A, height h = e_0.N,

- omega = atan2(2A h, l0 l1 l2 + (e0.e1) l2 + (e0.e2) l1 + (e1.e2) l0) / 2pi
  (signed solid angle / 4pi; note e0.(e1 x e2) = 2A h exactly),
- per edge k (from corner a = k+1 to b = k+2), d_k = x_a - x_b, R = l_a + l_b:
  C_k = log((R+|d|)/(R-|d|)) / (4 pi |d|) and J_k = e_b x e_a,
- psi = -omega h - sum_k C_k (J_k.N), w = -omega N + sum_k C_k (N x d_k),
  phi_{x_k} += (w.J_k) / 2A, and grad psi = -w.

The kernel evaluates the same formulas in a form that needs no cross products
per face. All e_k have the same normal component h, so
(N x d_m).J_k = h (d_m.d_k) (Binet-Cauchy), and N.J_k = -2A lambda_k with
lambda_k the barycentric coordinates of eta projected on the face plane,
lambda_k = [k = 0] - g_k.e_0 with g_k = (d_k x N) / 2A. Hence

- phi_{x_k} += omega lambda_k + (h / 2A) sum_m (d_k.d_m) C_m,
- psi = 2A sum_k lambda_k C_k - omega h,

with the Gram matrix d_k.d_m and g_k constants of the cage.

What makes it robust:

- R - |d| cancels near the edge. Since R^2 - |d|^2 = 2 (l_a l_b + e_a.e_b) and
  (l_a l_b)^2 - (e_a.e_b)^2 = |e_a x e_b|^2, the log argument is
  (R+|d|)^2 / (2q) with q = l_a l_b + e_a.e_b when e_a.e_b >= 0 and
  q = |e_a x e_b|^2 / (l_a l_b - e_a.e_b) otherwise: no cancellation anywhere.
  The cross product is taken as d x e_a (d exact from the cage).
- A point within ``surface_tol`` of a vertex, an edge or the inside of a face is
  flagged (the integrals are singular there) and its row is left at zero.

What makes it fast:

- Per point, l_k is computed once per cage vertex, and the log once per
  undirected edge (shared by its two faces), so a face costs one atan2 and, on
  average, 1.5 logs: 3.5 divisions, the scarcest resource (``simdmath``).
- Points go in blocks of ``LANES``. Each stage (vertices, edges, faces, the
  two transposes into the outputs) is its own function whose inner loops run
  over the lanes, branch-free, on rows of a per-thread workspace that hold one
  slot of ``LANES`` doubles per quantity; LLVM vectorizes all of them with
  512-bit vectors and, per row, one runtime alias check. The workspace
  (V x 4 + E x 2 + T x 4 slots, 1.5 MB for a 1,280-face cage) stays in L2.
- Each thread takes a contiguous run of blocks, with its own workspace.
- An edge or face hit is marked with NaN in the edge's log term or the face's
  psi, so the hot loops write no flags; the psi transpose turns NaN into the
  ``on_cage`` flag.
"""

import numpy as np
from numba import njit

from ..constants import INV2PI, LANES
from .jit import KERNEL, KERNEL_FMA, run_workers, worker_count
from .simdmath import atan2, log_ratio, prefer_512bit_vectors

# The workspaces hold one row per vertex, edge or face and in it one slot of
# _S = LANES doubles per quantity: slot offsets are compile-time constants, so
# LLVM checks each row once for aliasing (not once per slot). The lane loops
# themselves run to a run-time ``lanes`` (== LANES): a constant trip count
# would be unrolled instead of vectorized.
_S = LANES
_TILE = 64  # faces per tile of the psi transpose (their slots stay in L1)


@njit(**KERNEL, inline="always")
def load_block(points, p0, lanes, pts, dmin):
    """pts = slots (x, y, z) of the block's points from row p0 on (the last block is
    padded with its last point); dmin = inf."""
    n = points.shape[0]
    for p in range(lanes):
        q = min(p0 + p, n - 1)
        pts[p] = points[q, 0]
        pts[_S + p] = points[q, 1]
        pts[2 * _S + p] = points[q, 2]
        dmin[p] = np.inf


@njit(**KERNEL_FMA)
def vertex_stage(pts, cv, lanes, vtx, dmin):
    """vtx[i] = slots (e_x, e_y, e_z, l) of e = x_i - eta; dmin = min_i l^2."""
    prefer_512bit_vectors()
    for i in range(cv.shape[0]):
        vx, vy, vz = cv[i, 0], cv[i, 1], cv[i, 2]
        row = vtx[i]
        for p in range(lanes):
            dx = vx - pts[p]
            dy = vy - pts[_S + p]
            dz = vz - pts[2 * _S + p]
            l2 = dx * dx + dy * dy + dz * dz
            row[p] = dx
            row[_S + p] = dy
            row[2 * _S + p] = dz
            row[3 * _S + p] = np.sqrt(l2)
            dmin[p] = min(dmin[p], l2)


@njit(**KERNEL_FMA, inline="always")
def edge_terms(va, vb, p, dx, dy, dz):
    """The per-edge quantities of lane p, for the edge (a, b) with d = x_a - x_b.

    Returns e_a.e_b, c = e_a x e_b = d x e_a (d exact from the cage), |c|^2 and
    q = l_a l_b + e_a.e_b as num_q / den_q, written without cancellation:
    q = |c|^2 / (l_a l_b - e_a.e_b) where e_a.e_b < 0 (module docstring).
    """
    ax, ay, az, la = va[p], va[_S + p], va[2 * _S + p], va[3 * _S + p]
    lb = vb[3 * _S + p]
    dab = ax * vb[p] + ay * vb[_S + p] + az * vb[2 * _S + p]
    kx = dy * az - dz * ay
    ky = dz * ax - dx * az
    kz = dx * ay - dy * ax
    k2 = kx * kx + ky * ky + kz * kz
    lalb = la * lb
    acute = dab >= 0.0
    num_q = 1.0 if acute else lalb - dab
    den_q = lalb + dab if acute else k2
    return dab, kx, ky, kz, k2, num_q, den_q


@njit(**KERNEL_FMA)
def _edge_stage(vtx, edges, edge_vec, edge_len, edge_scale, tol2, lanes, edg):
    """edg[e] = slots (e_a.e_b, C) for every undirected edge (a, b).

    C = log((R+|d|)^2 / (2q)) / (4 pi |d|), with q = l_a l_b + e_a.e_b computed
    without cancellation (module docstring). NaN marks a point on the edge.
    """
    prefer_512bit_vectors()
    for e in range(edges.shape[0]):
        va = vtx[edges[e, 0]]
        vb = vtx[edges[e, 1]]
        out = edg[e]
        dx, dy, dz = edge_vec[e, 0], edge_vec[e, 1], edge_vec[e, 2]
        dl = edge_len[e]
        etol2 = tol2 * dl * dl
        scale = edge_scale[e]
        for p in range(lanes):
            dab, _, _, _, k2, num_q, den_q = edge_terms(va, vb, p, dx, dy, dz)
            r = va[3 * _S + p] + vb[3 * _S + p] + dl
            # (R+|d|)^2 / (2q); |e_a x e_b| = |d| (distance to the edge line)
            c = log_ratio(r * r * num_q, 2.0 * den_q) * scale if den_q > 0.0 else 0.0
            out[p] = dab
            out[_S + p] = np.nan if (dab < 0.0 and k2 <= etol2) else c


@njit(**KERNEL_FMA)
def _face_stage(vtx, edg, faces, face_edges, consts, tol, lanes, fac):
    """fac[t] = slots (three corner contributions to phi, psi) for every face.

    phi_k += omega lambda_k + (h / 2A) sum_m (d_k.d_m) C_m and
    psi = 2A sum_k lambda_k C_k - omega h, with lambda_k the barycentric
    coordinates of eta projected on the face. NaN marks a point on the face.
    """
    prefer_512bit_vectors()
    for t in range(faces.shape[0]):
        v0 = vtx[faces[t, 0]]
        v1 = vtx[faces[t, 1]]
        v2 = vtx[faces[t, 2]]
        g0 = edg[face_edges[t, 0]]
        g1 = edg[face_edges[t, 1]]
        g2 = edg[face_edges[t, 2]]
        out = fac[t]
        c = consts[t]
        nx, ny, nz, a2, inv2a = c[0], c[1], c[2], c[3], c[4]
        b1x, b1y, b1z, b2x, b2y, b2z = c[5], c[6], c[7], c[8], c[9], c[10]
        q00, q01, q02, q11, q12, q22 = c[11], c[12], c[13], c[14], c[15], c[16]
        for p in range(lanes):
            ex, ey, ez, l0 = v0[p], v0[_S + p], v0[2 * _S + p], v0[3 * _S + p]
            l1 = v1[3 * _S + p]
            l2 = v2[3 * _S + p]
            c0, c1, c2 = g0[_S + p], g1[_S + p], g2[_S + p]
            h = ex * nx + ey * ny + ez * nz
            den = l0 * l1 * l2 + g2[p] * l2 + g1[p] * l1 + g0[p] * l0
            om = atan2(a2 * h, den) * INV2PI
            lam1 = -(b1x * ex + b1y * ey + b1z * ez)
            lam2 = -(b2x * ex + b2y * ey + b2z * ez)
            lam0 = 1.0 - lam1 - lam2
            hh = h * inv2a
            out[p] = om * lam0 + hh * (q00 * c0 + q01 * c1 + q02 * c2)
            out[_S + p] = om * lam1 + hh * (q01 * c0 + q11 * c1 + q12 * c2)
            out[2 * _S + p] = om * lam2 + hh * (q02 * c0 + q12 * c1 + q22 * c2)
            psi = a2 * (lam0 * c0 + lam1 * c1 + lam2 * c2) - om * h
            out[3 * _S + p] = np.nan if (abs(h) <= tol and den < 0.0) else psi


@njit(**KERNEL_FMA)
def _store_phi(fac, corner_ptr, corner_slots, lanes, acc, tot, p0, phi_out, winding):
    """phi_out[p0 + p, i] = sum of the contributions of the corners at vertex i;
    winding[p0 + p] = sum_i phi_i, in float64 whatever phi_out's dtype."""
    prefer_512bit_vectors()
    m = min(lanes, phi_out.shape[0] - p0)
    flat = fac.reshape(-1)
    for p in range(lanes):
        tot[p] = 0.0
    for i in range(phi_out.shape[1]):
        for p in range(lanes):
            acc[p] = 0.0
        for c in range(corner_ptr[i], corner_ptr[i + 1]):
            src = flat[corner_slots[c]:]
            for p in range(lanes):
                acc[p] += src[p]
        for p in range(lanes):
            tot[p] += acc[p]
        for p in range(m):
            phi_out[p0 + p, i] = acc[p]
    wv = winding[p0:p0 + m]
    for p in range(m):
        wv[p] = tot[p]


@njit(**KERNEL_FMA)
def _store_psi(fac, dmin, tol2, psi_scale, lanes, p0, psi_out, on_cage):
    """psi_out[p0 + p] = psi_scale x the unit-frame psi, and on_cage[p0 + p]: near a
    vertex, or NaN in some psi."""
    prefer_512bit_vectors()
    m = min(lanes, psi_out.shape[0] - p0)
    nt = psi_out.shape[1]
    for p in range(m):
        on_cage[p0 + p] = dmin[p] <= tol2
    # transpose in tiles of faces whose slots stay in L1 across the lanes
    for t0 in range(0, nt, _TILE):
        t1 = min(nt, t0 + _TILE)
        for p in range(m):
            row = psi_out[p0 + p]
            nan = False
            for t in range(t0, t1):
                s = fac[t, 3 * _S + p]
                row[t] = s * psi_scale
                nan |= s != s
            if nan:
                on_cage[p0 + p] = True


@njit(**KERNEL_FMA)
def _kernel(worker, nworkers, points, cv, edges, edge_vec, edge_len, edge_scale, faces, face_edges, face_consts,
            corner_ptr, corner_slots, tol, psi_scale, lanes, phi_out, psi_out, on_cage, winding):
    """Fill phi_out (N,V), psi_out (N,T), on_cage (N,) and winding (N,) = sum phi for worker ``worker``'s
    share of ``points`` (N,3): of ``nworkers`` workers (:func:`~gcdeform.kernels.jit.run_workers`), each
    takes a contiguous run of blocks, so that no two threads fault in the same fresh (huge) page of the
    outputs at once.

    Points, cage tables and ``tol`` are in the cage's unit frame; psi is stored
    times ``psi_scale`` (the frame's scale: psi in the caller's units at no
    extra pass over the output). ``lanes`` is LANES.
    """
    n = points.shape[0]
    nv, ne, nt = cv.shape[0], edges.shape[0], faces.shape[0]
    nblocks = (n + lanes - 1) // lanes
    tol2 = tol * tol
    pts = np.empty(3 * _S)
    dmin = np.empty(_S)
    scratch = np.empty(_S)
    total = np.empty(_S)
    vtx = np.empty((nv, 4 * _S))
    edg = np.empty((ne, 2 * _S))
    fac = np.empty((nt, 4 * _S))
    for blk in range(worker * nblocks // nworkers, (worker + 1) * nblocks // nworkers):
        p0 = blk * lanes
        load_block(points, p0, lanes, pts, dmin)
        vertex_stage(pts, cv, lanes, vtx, dmin)
        _edge_stage(vtx, edges, edge_vec, edge_len, edge_scale, tol2, lanes, edg)
        _face_stage(vtx, edg, faces, face_edges, face_consts, tol, lanes, fac)
        _store_phi(fac, corner_ptr, corner_slots, lanes, scratch, total, p0, phi_out, winding)
        _store_psi(fac, dmin, tol2, psi_scale, lanes, p0, psi_out, on_cage)


def workers_for(n, threads=None):
    """Workers for ``n`` points: one per thread (:func:`~gcdeform.kernels.jit.worker_count`), at most one
    per block of LANES points."""
    return max(1, min(-(-n // LANES), worker_count() if threads is None else threads))


def green_rows(pts, g, tol, psi_scale, phi_out, psi_out, on_cage, winding):
    """Fill phi_out (n,V), psi_out (n,T), on_cage (n,) and winding (n,) = sum phi for unit-frame ``pts``
    (n,3) and a :class:`~gcdeform.green3d.CageGeometry` ``g``: the compiled
    :func:`gcdeform.plain.green3d.green_rows`, on all of numba's threads."""
    run_workers(_kernel, workers_for(len(pts)), pts, g.unit_vertices, g.edges, g.edge_vec, g.edge_len,
                g.edge_scale, g.faces, g.face_edges, g.face_consts, g.corner_ptr, g.corner_slots, tol, psi_scale,
                LANES, phi_out, psi_out, on_cage, winding)
