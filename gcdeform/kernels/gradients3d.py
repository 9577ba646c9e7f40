r"""The 3D gradient kernel: analytic gradients of the Green Coordinates (and the Jacobians of a few poses).

.. math::

    DF(\eta) = \sum_i v'_i\, \nabla\phi_i(\eta)^T + \sum_j s_j n'_j\, \nabla\psi_j(\eta)^T

3D gradients, per face, in the notation of :mod:`gcdeform.kernels.green3d` (the bind
kernel's form phi_{x_k} += omega lambda_k + (h/2A) sum_m G_km C_m and
psi = 2A sum_k lambda_k C_k - omega h, with G_km = d_k.d_m, lambda_k the
barycentric coordinates of eta's projection, grad lambda_k = g_k, grad h = -N):

- grad C_e = (e_a/l_a + e_b/l_b) / (4 pi q_e), q_e = l_a l_b + e_a.e_b, per edge;
- grad omega = -(1/4pi) sum_k J_k (l_a + l_b) / (l_a l_b q_k), J_k = e_b x e_a
  (the Biot-Savart field of the face's boundary);
- grad phi_{x_k} += lambda_k grad omega + omega g_k - (sum_m G_km C_m / 2A) N
  + (h/2A) sum_m G_km grad C_m;
- grad psi = 2A sum_k (C_k g_k + lambda_k grad C_k) + omega N - h grad omega  (= -w).

``tests/test_jacobian.py`` checks all of them against finite differences. The
kernel reuses the bind kernel's vertex stage and workspace layout.

Up to :data:`~gcdeform.constants.DIRECT_POSES` poses, the kernel sums the
Jacobians itself (``direct_jacobians``); otherwise it returns gradient rows and
:mod:`gcdeform.jacobian` multiplies them by the poses' ``[v'; s n']`` rows, chunk
by chunk. For one pose (``gcdeform report``) the face stage forms no gradient
at all: it sums each face's share of the Jacobian from per-face constants of
the pose (``_jacobian_face_stage``), so the twelve gradient slots per face
are neither computed one by one nor written and read back.
"""

import numpy as np
from numba import njit

from ..arrays import in_chunks
from ..constants import INV2PI, INV4PI, LANES
from .green3d import edge_terms, load_block, vertex_stage
from .jit import KERNEL_FMA, run_workers, worker_count
from .simdmath import atan2, log_ratio, prefer_512bit_vectors

_S = LANES  # doubles per slot (see green3d)
_EDGE_SLOTS = 8  # e_a.e_b, C, grad C (3), t_e c_e (3) with c_e = e_a x e_b, t_e = (l_a+l_b)/(4 pi l_a l_b q)
_FACE_SLOTS = 12  # grad phi of the three corners (3 x 3), grad psi (3)


@njit(**KERNEL_FMA)
def _inverse_lengths(vtx, lanes, inv):
    """inv[i] = 1 / l_i: one division per vertex instead of two per edge."""
    prefer_512bit_vectors()
    for i in range(vtx.shape[0]):
        row, out = vtx[i], inv[i]
        for p in range(lanes):
            out[p] = 1.0 / row[3 * _S + p]


@njit(**KERNEL_FMA)
def _gradient_edge_stage(vtx, inv, edges, edge_vec, edge_len, edge_scale, lanes, edg):
    """edg[e] = slots (e_a.e_b, C, grad C, t_e c_e) per edge, c_e = e_a x e_b, t_e = (l_a+l_b)/(4 pi l_a l_b q).

    The faces need c_e only times t_e (their grad omega): the product is taken
    once per edge instead of once per face side.
    """
    prefer_512bit_vectors()
    for e in range(edges.shape[0]):
        va, vb = vtx[edges[e, 0]], vtx[edges[e, 1]]
        ia, ib = inv[edges[e, 0]], inv[edges[e, 1]]
        out = edg[e]
        dx, dy, dz = edge_vec[e, 0], edge_vec[e, 1], edge_vec[e, 2]
        dl = edge_len[e]
        scale = edge_scale[e]
        for p in range(lanes):
            dab, kx, ky, kz, _, num_q, den_q = edge_terms(va, vb, p, dx, dy, dz)
            ax, ay, az, la = va[p], va[_S + p], va[2 * _S + p], va[3 * _S + p]
            bx, by, bz, lb = vb[p], vb[_S + p], vb[2 * _S + p], vb[3 * _S + p]
            ua, ub = ia[p], ib[p]
            r = la + lb + dl
            out[p] = dab
            out[_S + p] = log_ratio(r * r * num_q, 2.0 * den_q) * scale if den_q > 0.0 else 0.0
            s = INV4PI * num_q / den_q  # 1 / (4 pi q)
            out[2 * _S + p] = s * (ax * ua + bx * ub)
            out[3 * _S + p] = s * (ay * ua + by * ub)
            out[4 * _S + p] = s * (az * ua + bz * ub)
            te = s * (ua + ub)
            out[5 * _S + p] = te * kx
            out[6 * _S + p] = te * ky
            out[7 * _S + p] = te * kz


@njit(**KERNEL_FMA)
def _gradient_face_stage(vtx, edg, faces, face_edges, face_sigma, consts, lanes, fac):
    """fac[t] = slots (grad phi of corners 0, 1, 2; grad psi_t), x, y, z each.

    One output row per face keeps the lane loop free of possibly aliasing
    read-modify-writes (the corners are summed per vertex in the store stage).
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
        s0, s1, s2 = face_sigma[t, 0], face_sigma[t, 1], face_sigma[t, 2]
        c = consts[t]
        nx, ny, nz, a2, inv2a = c[0], c[1], c[2], c[3], c[4]
        b1x, b1y, b1z, b2x, b2y, b2z = c[5], c[6], c[7], c[8], c[9], c[10]
        b0x, b0y, b0z = -(b1x + b2x), -(b1y + b2y), -(b1z + b2z)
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
            # grad omega = -sum_k t_k J_k, J_k = sigma_k c_e
            wx = -(s0 * g0[5 * _S + p] + s1 * g1[5 * _S + p] + s2 * g2[5 * _S + p])
            wy = -(s0 * g0[6 * _S + p] + s1 * g1[6 * _S + p] + s2 * g2[6 * _S + p])
            wz = -(s0 * g0[7 * _S + p] + s1 * g1[7 * _S + p] + s2 * g2[7 * _S + p])
            d0x, d0y, d0z = g0[2 * _S + p], g0[3 * _S + p], g0[4 * _S + p]
            d1x, d1y, d1z = g1[2 * _S + p], g1[3 * _S + p], g1[4 * _S + p]
            d2x, d2y, d2z = g2[2 * _S + p], g2[3 * _S + p], g2[4 * _S + p]
            hh = h * inv2a
            sk = (q00 * c0 + q01 * c1 + q02 * c2) * inv2a
            out[p] = lam0 * wx + om * b0x - sk * nx + hh * (q00 * d0x + q01 * d1x + q02 * d2x)
            out[1 * _S + p] = lam0 * wy + om * b0y - sk * ny + hh * (q00 * d0y + q01 * d1y + q02 * d2y)
            out[2 * _S + p] = lam0 * wz + om * b0z - sk * nz + hh * (q00 * d0z + q01 * d1z + q02 * d2z)
            sk = (q01 * c0 + q11 * c1 + q12 * c2) * inv2a
            out[3 * _S + p] = lam1 * wx + om * b1x - sk * nx + hh * (q01 * d0x + q11 * d1x + q12 * d2x)
            out[4 * _S + p] = lam1 * wy + om * b1y - sk * ny + hh * (q01 * d0y + q11 * d1y + q12 * d2y)
            out[5 * _S + p] = lam1 * wz + om * b1z - sk * nz + hh * (q01 * d0z + q11 * d1z + q12 * d2z)
            sk = (q02 * c0 + q12 * c1 + q22 * c2) * inv2a
            out[6 * _S + p] = lam2 * wx + om * b2x - sk * nx + hh * (q02 * d0x + q12 * d1x + q22 * d2x)
            out[7 * _S + p] = lam2 * wy + om * b2y - sk * ny + hh * (q02 * d0y + q12 * d1y + q22 * d2y)
            out[8 * _S + p] = lam2 * wz + om * b2z - sk * nz + hh * (q02 * d0z + q12 * d1z + q22 * d2z)
            # grad psi = 2A sum_k (C_k g_k + lambda_k grad C_k) + omega N - h grad omega
            out[9 * _S + p] = (a2 * (c0 * b0x + c1 * b1x + c2 * b2x + lam0 * d0x + lam1 * d1x + lam2 * d2x)
                               + om * nx - h * wx)
            out[10 * _S + p] = (a2 * (c0 * b0y + c1 * b1y + c2 * b2y + lam0 * d0y + lam1 * d1y + lam2 * d2y)
                                + om * ny - h * wy)
            out[11 * _S + p] = (a2 * (c0 * b0z + c1 * b1z + c2 * b2z + lam0 * d0z + lam1 * d1z + lam2 * d2z)
                                + om * nz - h * wz)


@njit(**KERNEL_FMA)
def _jacobian_face_stage(vtx, edg, faces, face_edges, face_sigma, consts, pose, lanes, jac):
    """jac += sum_t J_t over the faces: the Jacobian of one pose, with no gradient stored.

    With beta_k the pose rows of face t's corners and beta_psi its own, the
    face's share J_t = sum_k beta_k grad phi_k^T + beta_psi grad psi^T is, by the
    formulas of the module docstring,

        J_t = u W^T + omega M + sum_m C_m T_m + sum_m (h P_m + 2A lambda_m beta_psi) grad C_m^T

    with W = grad omega, u = sum_k lambda_k beta_k - h beta_psi and the pose's
    per-face constants (``pose``, see :func:`face_pose_constants`)
    M = sum_k beta_k g_k^T + beta_psi N^T, P_m = sum_k G_km beta_k / 2A and
    T_m = 2A beta_psi g_m^T - P_m N^T: some 110 multiply-adds per point and face
    against 190 for the twelve gradients and their sums, and nothing of size
    faces x points leaves the registers.
    """
    prefer_512bit_vectors()
    for t in range(faces.shape[0]):
        v0 = vtx[faces[t, 0]]
        v1 = vtx[faces[t, 1]]
        v2 = vtx[faces[t, 2]]
        g0 = edg[face_edges[t, 0]]
        g1 = edg[face_edges[t, 1]]
        g2 = edg[face_edges[t, 2]]
        s0, s1, s2 = face_sigma[t, 0], face_sigma[t, 1], face_sigma[t, 2]
        c = consts[t]
        nx, ny, nz, a2 = c[0], c[1], c[2], c[3]
        b1x, b1y, b1z, b2x, b2y, b2z = c[5], c[6], c[7], c[8], c[9], c[10]
        k = pose[t]
        for p in range(lanes):
            ex, ey, ez, l0 = v0[p], v0[_S + p], v0[2 * _S + p], v0[3 * _S + p]
            l1 = v1[3 * _S + p]
            l2 = v2[3 * _S + p]
            h = ex * nx + ey * ny + ez * nz
            den = l0 * l1 * l2 + g2[p] * l2 + g1[p] * l1 + g0[p] * l0
            om = atan2(a2 * h, den) * INV2PI
            lam1 = -(b1x * ex + b1y * ey + b1z * ez)
            lam2 = -(b2x * ex + b2y * ey + b2z * ez)
            lam0 = 1.0 - lam1 - lam2
            c0, c1, c2 = g0[_S + p], g1[_S + p], g2[_S + p]
            wx = -(s0 * g0[5 * _S + p] + s1 * g1[5 * _S + p] + s2 * g2[5 * _S + p])
            wy = -(s0 * g0[6 * _S + p] + s1 * g1[6 * _S + p] + s2 * g2[6 * _S + p])
            wz = -(s0 * g0[7 * _S + p] + s1 * g1[7 * _S + p] + s2 * g2[7 * _S + p])
            # u = beta_0 + lambda_1 (beta_1 - beta_0) + lambda_2 (beta_2 - beta_0) - h beta_psi
            ux = k[0] + lam1 * k[3] + lam2 * k[6] - h * k[9]
            uy = k[1] + lam1 * k[4] + lam2 * k[7] - h * k[10]
            uz = k[2] + lam1 * k[5] + lam2 * k[8] - h * k[11]
            # the coefficients of grad C_m: h P_m + 2A lambda_m beta_psi
            r0x, r0y, r0z = h * k[51] + lam0 * k[12], h * k[52] + lam0 * k[13], h * k[53] + lam0 * k[14]
            r1x, r1y, r1z = h * k[54] + lam1 * k[12], h * k[55] + lam1 * k[13], h * k[56] + lam1 * k[14]
            r2x, r2y, r2z = h * k[57] + lam2 * k[12], h * k[58] + lam2 * k[13], h * k[59] + lam2 * k[14]
            d0x, d0y, d0z = g0[2 * _S + p], g0[3 * _S + p], g0[4 * _S + p]
            d1x, d1y, d1z = g1[2 * _S + p], g1[3 * _S + p], g1[4 * _S + p]
            d2x, d2y, d2z = g2[2 * _S + p], g2[3 * _S + p], g2[4 * _S + p]
            jac[p] += (ux * wx + om * k[15] + c0 * k[24] + c1 * k[33] + c2 * k[42]
                       + r0x * d0x + r1x * d1x + r2x * d2x)
            jac[_S + p] += (ux * wy + om * k[16] + c0 * k[25] + c1 * k[34] + c2 * k[43]
                            + r0x * d0y + r1x * d1y + r2x * d2y)
            jac[2 * _S + p] += (ux * wz + om * k[17] + c0 * k[26] + c1 * k[35] + c2 * k[44]
                                + r0x * d0z + r1x * d1z + r2x * d2z)
            jac[3 * _S + p] += (uy * wx + om * k[18] + c0 * k[27] + c1 * k[36] + c2 * k[45]
                                + r0y * d0x + r1y * d1x + r2y * d2x)
            jac[4 * _S + p] += (uy * wy + om * k[19] + c0 * k[28] + c1 * k[37] + c2 * k[46]
                                + r0y * d0y + r1y * d1y + r2y * d2y)
            jac[5 * _S + p] += (uy * wz + om * k[20] + c0 * k[29] + c1 * k[38] + c2 * k[47]
                                + r0y * d0z + r1y * d1z + r2y * d2z)
            jac[6 * _S + p] += (uz * wx + om * k[21] + c0 * k[30] + c1 * k[39] + c2 * k[48]
                                + r0z * d0x + r1z * d1x + r2z * d2x)
            jac[7 * _S + p] += (uz * wy + om * k[22] + c0 * k[31] + c1 * k[40] + c2 * k[49]
                                + r0z * d0y + r1z * d1y + r2z * d2y)
            jac[8 * _S + p] += (uz * wz + om * k[23] + c0 * k[32] + c1 * k[41] + c2 * k[50]
                                + r0z * d0z + r1z * d1z + r2z * d2z)


def face_pose_constants(g, basis):
    """(T, 60) per-face constants of one pose for :func:`_jacobian_face_stage`, from its rows
    ``basis`` (V+T, 3): beta_0, beta_1 - beta_0, beta_2 - beta_0, beta_psi, 2A beta_psi,
    M (3x3), T_0..T_2 (3x3 each), P_0..P_2, matrices row-major."""
    c = g.face_consts
    n, a2, inv2a = c[:, 0:3], c[:, 3], c[:, 4]
    gk = np.stack([-(c[:, 5:8] + c[:, 8:11]), c[:, 5:8], c[:, 8:11]], axis=1)  # (T, 3, 3): g_k
    q = c[:, [11, 12, 13, 12, 14, 15, 13, 15, 16]].reshape(-1, 3, 3)  # the Gram matrices
    beta = basis[g.faces]  # (T, 3, 3): beta_k
    bpsi = basis[len(g.vertices):]
    m = (np.einsum("tkr,tkc->trc", beta[:, 1:] - beta[:, :1], gk[:, 1:])
         + bpsi[:, :, None] * n[:, None, :])
    pm = np.einsum("tkm,tkr->tmr", q, beta) * inv2a[:, None, None]
    tm = (a2[:, None, None, None] * bpsi[:, None, :, None] * gk[:, :, None, :]
          - pm[:, :, :, None] * n[:, None, None, :])
    return np.ascontiguousarray(np.column_stack([
        beta[:, 0], beta[:, 1] - beta[:, 0], beta[:, 2] - beta[:, 0], bpsi, a2[:, None] * bpsi,
        m.reshape(-1, 9), tm.reshape(-1, 27), pm.reshape(-1, 9)]))


@njit(**KERNEL_FMA)
def _store_jacobians(jac, lanes, p0, n, out_flat):
    """out[k, p0 + p] = the block's Jacobians (K, 9 S) as (K, N, 3, 3)."""
    npose = jac.shape[0]
    out = out_flat.reshape((npose, n, 3, 3))
    m = min(lanes, n - p0)
    for k in range(npose):
        for rc in range(9):
            for p in range(m):
                out[k, p0 + p, rc // 3, rc % 3] = jac[k, rc * _S + p]


@njit(**KERNEL_FMA)
def _store_gradients(fac, corner_ptr, corner_slots, lanes, acc, p0, out):
    """out[i, c, p0:] = sum of the corner gradients at vertex i; out[V+t, c, p0:] = grad psi_t."""
    prefer_512bit_vectors()
    nv = corner_ptr.shape[0] - 1
    m = min(lanes, out.shape[2] - p0)
    flat = fac.reshape(-1)
    width = 3 * lanes  # a run-time trip count (== 3 _S): a constant one is unrolled, not vectorized
    for i in range(nv):
        for p in range(width):
            acc[p] = 0.0
        for c in range(corner_ptr[i], corner_ptr[i + 1]):
            src = flat[corner_slots[c]:]
            for p in range(width):
                acc[p] += src[p]
        for c in range(3):
            o = out[i, c, p0:p0 + m]  # a view indexed from 0: vector stores, not scatters
            for p in range(m):
                o[p] = acc[c * _S + p]
    for t in range(fac.shape[0]):
        g = fac[t]
        for c in range(3):
            o = out[nv + t, c, p0:p0 + m]
            for p in range(m):
                o[p] = g[(9 + c) * _S + p]


@njit(**KERNEL_FMA)
def _accumulate_jacobians(fac, corner_ptr, corner_slots, lanes, acc, basis, jac, p0, n, out_flat):
    """out[k, p0+p] += sum_i B_k[i] grad_i(p)^T over the block's gradient rows, for each pose k.

    ``basis`` (V+T, K, 3) holds the rows [v'; s n'] of the K poses; ``jac`` is a
    (K, 9 S) scratch. For a few poses this beats storing the gradients for a
    matrix product: nothing of size (V+T) x points leaves the cache.
    """
    prefer_512bit_vectors()
    nv = corner_ptr.shape[0] - 1
    npose = basis.shape[1]
    flat = fac.reshape(-1)
    width = 3 * lanes  # a run-time trip count (== 3 _S): a constant one is unrolled, not vectorized
    for p in range(jac.size):
        jac.reshape(-1)[p] = 0.0
    for i in range(nv + fac.shape[0]):
        if i < nv:  # a vertex: the sum of its corners' gradients
            for p in range(width):
                acc[p] = 0.0
            for c in range(corner_ptr[i], corner_ptr[i + 1]):
                src = flat[corner_slots[c]:]
                for p in range(width):
                    acc[p] += src[p]
            g = acc
        else:  # a face: grad psi
            g = fac[i - nv, 9 * _S:]
        for k in range(npose):
            jk = jac[k]
            for r in range(3):
                b = basis[i, k, r]
                for c in range(3):
                    row = jk[(3 * r + c) * _S:]
                    src = g[c * _S:]
                    for p in range(lanes):
                        row[p] += b * src[p]
    _store_jacobians(jac, lanes, p0, n, out_flat)


@njit(**KERNEL_FMA)
def _point_stages(points, p0, cv, edges, edge_vec, edge_len, edge_scale, lanes, pts, dmin, vtx, inv, edg):
    """The block of points from ``p0``: its vertex and edge stages, which every face stage reads."""
    load_block(points, p0, lanes, pts, dmin)
    vertex_stage(pts, cv, lanes, vtx, dmin)
    _inverse_lengths(vtx, lanes, inv)
    _gradient_edge_stage(vtx, inv, edges, edge_vec, edge_len, edge_scale, lanes, edg)


# Two kernels, not one with a branch: a job compiles only the face stage it runs (report's one pose: the
# pose kernel, seconds less to compile than with the gradient stage in the same kernel; bench/NOTES.md).


@njit(**KERNEL_FMA)
def _pose_kernel(worker, nworkers, points, cv, edges, edge_vec, edge_len, edge_scale, faces, face_edges, face_sigma,
                 face_consts, lanes, vtx, inv, edg, small, pose, jac, out):
    """For worker ``worker``'s share of ``points`` (N,3) (of ``nworkers``,
    :func:`~gcdeform.kernels.jit.run_workers`), into the flat buffer ``out``: (1, N, 3, 3) = the Jacobians
    of the pose whose per-face constants (T, 60) ``pose`` holds (:func:`face_pose_constants`), summed
    face by face: no gradient is formed. The workspaces (one per worker along their first axis) come from
    the caller, so that successive chunks reuse memory that is already mapped."""
    n = points.shape[0]
    nblocks = (n + lanes - 1) // lanes
    pts = small[worker, :3 * _S]
    dmin = small[worker, 3 * _S:4 * _S]
    for blk in range(worker * nblocks // nworkers, (worker + 1) * nblocks // nworkers):
        p0 = blk * lanes
        _point_stages(points, p0, cv, edges, edge_vec, edge_len, edge_scale, lanes, pts, dmin, vtx[worker],
                      inv[worker], edg[worker])
        jac[worker, 0] = 0.0
        _jacobian_face_stage(vtx[worker], edg[worker], faces, face_edges, face_sigma, face_consts, pose,
                             lanes, jac[worker, 0])
        _store_jacobians(jac[worker, :1], lanes, p0, n, out)


@njit(**KERNEL_FMA)
def _gradient_kernel(worker, nworkers, points, cv, edges, edge_vec, edge_len, edge_scale, faces, face_edges,
                     face_sigma, face_consts, corner_ptr, corner_slots, lanes, vtx, inv, edg, fac, small, basis, jac,
                     out):
    """For worker ``worker``'s share of ``points`` (N,3), into the flat buffer ``out``: with an empty
    ``basis``, (V+T, 3, N) = grad phi_i (rows 0..V-1) and grad psi_j (rows V..); else (K, N, 3, 3) = the
    Jacobians of the K poses whose rows [v'; s n'] ``basis`` (V+T, K, 3) holds. Workers and workspaces as
    :func:`_pose_kernel`'s."""
    n = points.shape[0]
    nv, nt = cv.shape[0], faces.shape[0]
    nblocks = (n + lanes - 1) // lanes
    pts = small[worker, :3 * _S]
    dmin = small[worker, 3 * _S:4 * _S]
    acc = small[worker, 4 * _S:]
    for blk in range(worker * nblocks // nworkers, (worker + 1) * nblocks // nworkers):
        p0 = blk * lanes
        _point_stages(points, p0, cv, edges, edge_vec, edge_len, edge_scale, lanes, pts, dmin, vtx[worker],
                      inv[worker], edg[worker])
        _gradient_face_stage(vtx[worker], edg[worker], faces, face_edges, face_sigma, face_consts, lanes,
                             fac[worker])
        if basis.shape[1] == 0:
            _store_gradients(fac[worker], corner_ptr, corner_slots, lanes, acc, p0, out.reshape((nv + nt, 3, n)))
        else:
            _accumulate_jacobians(fac[worker], corner_ptr, corner_slots, lanes, acc, basis, jac[worker], p0, n,
                                  out)


class GradientWorkspace:
    """What the gradient kernel needs besides its output, allocated once per cage and reused."""

    def __init__(self, g, poses=0):
        w = worker_count()
        nv, ne, nt = len(g.vertices), len(g.edges), len(g.faces)
        self.vtx = np.empty((w, nv, 4 * _S))
        self.inv = np.empty((w, nv, _S))
        self.edg = np.empty((w, ne, _EDGE_SLOTS * _S))
        self.fac = np.empty((w, nt, _FACE_SLOTS * _S))
        self.small = np.empty((w, 7 * _S))  # points, min distance, accumulator
        self.jac = np.empty((w, max(poses, 1), 9 * _S))
        # the corners at each vertex, as offsets of their slots in the face rows (CSR)
        order = np.argsort(g.faces.ravel(), kind="stable")
        self.slots = (_FACE_SLOTS * (order // 3) + 3 * (order % 3)) * _S
        self.ptr = np.searchsorted(g.faces.ravel()[order], np.arange(nv + 1))


def gradient_rows_3d(pts, g, out=None, work=None):
    """(V+T, 3, N) gradients of phi and psi at ``pts`` (N,3) for a :class:`~gcdeform.green3d.CageGeometry`.

    ``pts`` and the gradients are in the cage's unit frame (grad phi in the
    caller's units is this / ``g.scale``; grad psi is the same in both).

    ``out`` may be a reused buffer of at least that size and ``work`` a reused
    :class:`GradientWorkspace`: fresh memory costs a page fault per page, more
    than the kernel itself on some machines.
    """
    shape = (len(g.vertices) + len(g.faces), 3, len(pts))
    out = np.empty(shape) if out is None else out.reshape(-1)[:np.prod(shape)].reshape(shape)
    if len(pts):
        w = work if work is not None else GradientWorkspace(g)
        run_workers(_gradient_kernel, _workers(len(pts), w), pts, g.unit_vertices, g.edges, g.edge_vec, g.edge_len,
                    g.edge_scale, g.faces, g.face_edges, g.face_edge_sigma, g.face_consts, w.ptr, w.slots, LANES,
                    w.vtx, w.inv, w.edg, w.fac, w.small, _NO_BASIS, w.jac, out.reshape(-1))
    return out


_NO_BASIS = np.empty((0, 0, 3))


def _workers(n, work):
    """Workers for ``n`` points: at most one per block of LANES points, and one per workspace of ``work``."""
    return max(1, min(-(-n // LANES), work.vtx.shape[0]))


def direct_jacobians(pts, g, basis, work, chunk_size, progress):
    """(K, N, 3, 3) Jacobians summed inside the gradient kernel, chunk by chunk.

    ``pts`` in the unit frame of ``g``, ``basis`` (K, V+T, 3) the rows that
    multiply the unit-frame gradients (see :func:`gcdeform.jacobian.jacobians`).
    """
    k = basis.shape[0]
    if k == 1:  # per-face constants of the pose, the gradients never formed
        pose = face_pose_constants(g, basis[0])
    else:
        b = np.ascontiguousarray(basis.transpose(1, 0, 2))  # (V+T, K, 3)
    out = np.empty((k, len(pts), 3, 3))
    buf = np.empty(k * min(chunk_size, len(pts)) * 9) if k > 1 else None

    def work_chunk(s, e):
        if k == 1:  # the chunk's rows of out are contiguous: the kernel writes them in place
            run_workers(_pose_kernel, _workers(e - s, work), pts[s:e], g.unit_vertices, g.edges, g.edge_vec,
                        g.edge_len, g.edge_scale, g.faces, g.face_edges, g.face_edge_sigma, g.face_consts, LANES,
                        work.vtx, work.inv, work.edg, work.small, pose, work.jac, out.reshape(-1)[9 * s:9 * e])
            return
        chunk = buf[:k * (e - s) * 9]
        run_workers(_gradient_kernel, _workers(e - s, work), pts[s:e], g.unit_vertices, g.edges, g.edge_vec,
                    g.edge_len, g.edge_scale, g.faces, g.face_edges, g.face_edge_sigma, g.face_consts, work.ptr,
                    work.slots, LANES, work.vtx, work.inv, work.edg, work.fac, work.small, b, work.jac, chunk)
        out[:, s:e] = chunk.reshape(k, e - s, 3, 3)

    in_chunks(len(pts), chunk_size, work_chunk, progress)
    return out
