r"""3D mean value coordinates in plain numpy: :mod:`gcdeform.kernels.mvc` without a compiler.

The same vector form of Ju, Schaefer and Warren's closed form (the definition,
its derivation and the in-plane form are in :mod:`gcdeform.mvc`), one array
expression per stage over a chunk of points (n) and the cage's vertices (V),
undirected edges (E) or faces (T). Per face, with e_k = p_k - x, l_k = |e_k|,
edge k from corner a = k+1 to b = k+2, d_k = p_a - p_b, unit normal N, m_k =
N x d_k, G_jk = d_j.d_k, doubled area 2A and h = e_0.N:

.. math::

    \theta_k = \operatorname{atan2}(|d_k\times e_b|,\ e_a\cdot e_b), \quad
    \kappa_k = \theta_k / |d_k\times e_b|, \quad s_k = e_b\cdot m_k,

    w_{p_k} \mathrel{+}= \frac{s_k\,\Sigma + h\sum_j \kappa_j G_{jk}}{4A}, \qquad
    \Sigma = \frac{1}{h}\sum_j \kappa_j s_j \;\text{ or, near the plane and outside the face, }\; h\,S

and phi = w / sum w. :func:`plane_sum` is S, the in-plane form, by the same
cancellation-free edge integrals as the kernel. Points on the cage follow the
kernel's rules: at a vertex (within ``tol``) phi = delta, on a face its 2D
barycentric coordinates.

The gradients (:func:`gradient_rows`) are central differences of these
coordinates, with a step taken per point from its distance to the cage, so
that no difference reaches across a face; see its docstring for the error.
"""

import numpy as np

from ..constants import MVC_PLANE_TOL as PLANE_TOL
from ..constants import PLAIN_CHUNK_PAIRS
from .green3d import _cross, _dot, _take, vertex_sums

_GL_X, _GL_W = np.polynomial.legendre.leggauss(10)


def rows_per_chunk(faces):
    """Points per call of :func:`mvc_rows` for a cage of ``faces`` faces (some 40 (n, T) planes live)."""
    return max(1, PLAIN_CHUNK_PAIRS // max(1, faces))


def edge_stage(e, l, edges, edge_vec):
    """kappa = theta / |e_a x e_b| (n,E) per undirected edge (a, b), theta = atan2(|d x e_b|, e_a.e_b)
    (d = x_a - x_b exact), with theta / sin(theta) by its series below 1e-3 (no 0/0)."""
    ea, eb = _take(e, edges[:, 0]), _take(e, edges[:, 1])
    k = _cross(tuple(edge_vec[None, :, i] for i in range(3)), eb)
    cn = np.sqrt(_dot(k, k))
    th = np.arctan2(cn, _dot(ea, eb))
    lab = l[:, edges[:, 0]] * l[:, edges[:, 1]]
    t2 = th * th
    with np.errstate(divide="ignore", invalid="ignore"):
        over_sin = np.where(th < 1e-3, 1.0 + t2 * (1.0 / 6.0 + t2 * (7.0 / 360.0)), th * lab / np.where(cn > 0, cn, 1))
        return over_sin / np.where(lab > 0, lab, 1.0)


def _atanc(z):
    """atan(z) / z."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(z) < 1e-8, 1.0 - z * z / 3.0, np.arctan(z) / np.where(z != 0, z, 1.0))


def _edge_b(t, ad, rho, hh):
    """B(t) of the in-plane edge integral (:mod:`gcdeform.mvc`); hh = h^2."""
    den = ad * rho + t * t
    q = (rho + ad) * den
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(q > 0, t * hh / np.where(q > 0, q, 1.0), 0.0)
        return rho * t * _atanc(z) / np.where(den > 0, den, 1.0) + np.arctan2(t, rho)


def plane_edge(delta, h, ta, tb, ln):
    """-sign(delta) |delta| int_ta^tb dt / ((delta^2 + t^2)(delta^2 + h^2 + t^2)): edge k's part of S,
    in closed form, or by 10-point Gauss-Legendre in u = 1/t when both ends lie beyond 2 rho on one side
    (where the closed form's difference would cancel)."""
    hh = h * h
    ad = np.abs(delta)
    rho = np.sqrt(delta * delta + hh)
    r2 = rho * (rho + ad)
    with np.errstate(divide="ignore", invalid="ignore"):
        de = np.where(r2 > 0, (_edge_b(tb, ad, rho, hh) - _edge_b(ta, ad, rho, hh)) / np.where(r2 > 0, r2, 1.0), 0.0)
        tn, tf = np.minimum(np.abs(ta), np.abs(tb)), np.maximum(np.abs(ta), np.abs(tb))
        far = (ta * tb > 0) & (tn >= 2.0 * rho)
        du = ln / np.where(far, tn * tf, 1.0)
        um = 0.5 * (1.0 / np.where(far, tf, 1.0) + 1.0 / np.where(far, tn, 1.0))
        u = um[..., None] + 0.5 * _GL_X * du[..., None]
        u2 = u * u
        gl = ad * (_GL_W * u2 / ((1.0 + (delta * delta)[..., None] * u2) * (1.0 + (rho * rho)[..., None] * u2))).sum(
            axis=-1) * 0.5 * du
    de = np.where(far, gl, de)
    return np.where(delta > 0, -de, de)


def plane_sum(e0, e1, e2, normal, face_d, face_m, face_len):
    """S = sigma / h^2 for pairs (point, face) (one row each) whose plane passes near the point, outside
    the face: e_k (3 arrays (m,)) the corners seen from the point, the face's N (m,3), d_k, m_k (m,3,3)
    and |d_k| (m,3). Per edge k: delta_k = e_b.m_k / |d_k| (the signed distance from x' to its line) and
    tau = -e.d_k / |d_k| at its ends a, b."""
    h = _dot(e0, tuple(normal[:, i] for i in range(3)))
    ends = ((e1, e2), (e2, e0), (e0, e1))  # (corner a, corner b) of edge k
    total = 0.0
    for k, (ea, eb) in enumerate(ends):
        dk = tuple(face_d[:, k, i] for i in range(3))
        mk = tuple(face_m[:, k, i] for i in range(3))
        ln = face_len[:, k]
        total = total + plane_edge(_dot(eb, mk) / ln, h, -_dot(ea, dk) / ln, -_dot(eb, dk) / ln, ln)
    return total


def near_planes(pts, g):
    """(n,T): the faces whose plane passes within ``PLANE_TOL`` x the nearest corner distance of each
    point, where the in-plane form is taken if the point's projection is outside the face."""
    cv, f = g.unit_vertices, g.faces
    e = cv[f[:, 0]][None] - pts[:, None]
    h = np.einsum("ntc,tc->nt", e, g.normals)
    l = np.sqrt(((cv[None] - pts[:, None]) ** 2).sum(axis=2))
    return np.abs(h) < PLANE_TOL * np.minimum(np.minimum(l[:, f[:, 0]], l[:, f[:, 1]]), l[:, f[:, 2]])


def corner_terms(pts, g, near=None):
    """Each face's share of its corners' weights, ``[w_0, w_1, w_2]`` ((n,T) each), and per corner
    ``s_k`` and h ((n,T)), for unit-frame ``pts`` (n,3) and an :class:`~gcdeform.mvc.MVCGeometry` ``g``;
    also l (n,V). ``near``: :func:`near_planes` of other points to use (a difference stencil's centre)."""
    cv, f = g.unit_vertices, g.faces
    e = tuple(cv[None, :, i] - pts[:, i, None] for i in range(3))
    l = np.sqrt(_dot(e, e))
    kap = edge_stage(e, l, g.edges, g.edge_vec)
    ek = [_take(e, f[:, k]) for k in range(3)]
    nrm = tuple(g.normals[None, :, i] for i in range(3))
    h = _dot(ek[0], nrm)
    s = [_dot(ek[(k + 2) % 3], tuple(g.face_m[None, :, k, i] for i in range(3))) for k in range(3)]
    kk = [kap[:, g.face_edges[:, k]] for k in range(3)]
    with np.errstate(divide="ignore", invalid="ignore"):
        sig = (kk[0] * s[0] + kk[1] * s[1] + kk[2] * s[2]) / np.where(h != 0, h, 1e-300)
    inside = (s[0] > 0) & (s[1] > 0) & (s[2] > 0)
    if near is None:
        near = np.abs(h) < PLANE_TOL * np.minimum(np.minimum(l[:, f[:, 0]], l[:, f[:, 1]]), l[:, f[:, 2]])
    need = near & ~inside
    if need.any():
        p, t = np.nonzero(need)
        sub = [tuple(c[p, t] for c in ek[k]) for k in range(3)]
        sig[p, t] = h[p, t] * plane_sum(*sub, g.normals[t], g.face_d[t], g.face_m[t], g.face_len[t])
    inv = 0.5 / g.area2[None, :]
    corner = [(s[k] * sig + h * sum(kk[j] * g.face_g[None, :, j, k] for j in range(3))) * inv for k in range(3)]
    return corner, s, h, l


def mvc_rows(pts, g, tol, phi_out, near=None):
    """Fill phi_out (n,V) with the mean value coordinates of unit-frame ``pts`` (n,3) for a
    :class:`~gcdeform.mvc.MVCGeometry` ``g``, as the kernel's ``_kernel`` does (``near``: see
    :func:`corner_terms`)."""
    cv, f = g.unit_vertices, g.faces
    corner, s, h, l = corner_terms(pts, g, near)
    w = vertex_sums(corner, f, len(cv))
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = w / w.sum(axis=1, keepdims=True)
    # on a face (the last one within tol, as the kernel): its 2D barycentrics, clamped at 0
    onf = (np.abs(h) <= tol) & np.all([s[k] >= -tol * g.face_len[None, :, k] for k in range(3)], axis=0)
    rows = np.flatnonzero(onf.any(axis=1))
    if rows.size:
        t = f.shape[0] - 1 - np.argmax(onf[rows, ::-1], axis=1)
        b = np.stack([np.maximum(s[k][rows, t], 0.0) for k in range(3)], axis=1)
        phi[rows] = 0.0
        phi[rows[:, None], f[t]] = b / b.sum(axis=1, keepdims=True)
    # at a vertex (the last one within tol): delta
    at = l <= tol
    rows = np.flatnonzero(at.any(axis=1))
    if rows.size:
        phi[rows] = 0.0
        phi[rows, len(cv) - 1 - np.argmax(at[rows, ::-1], axis=1)] = 1.0
    phi_out[:] = phi


#: Central differences' step over the distance to the cage: ~u^(1/3), which balances truncation
#: ((h/d)^2) and rounding (u d/h) errors of a function whose k-th derivatives scale as 1/d^k.
FD_RATIO = 2.0**-17


def gradient_rows(pts, g, tol):
    """(V, 3, n) gradients of the mean value coordinates at unit-frame ``pts`` (n,3), in the unit frame
    (grad phi in the caller's units is this / ``g.scale``): the layout of :func:`gcdeform.jacobian.chunked_jacobians`'s
    rows. NaN for points within ``tol`` of the cage (singular there), as the kernel.

    Central differences of :func:`mvc_rows`, each point's step ``FD_RATIO`` d (d its distance to the cage,
    at most the unit diagonal), so that no difference reaches across a face; both points of a stencil take
    the direct or the in-plane form as its centre does (the direct form's error near a plane, up to
    ~1e4 eps, would otherwise enter a difference that straddles the switch). phi is smooth within d of
    the point and its k-th derivatives are O(1/d^k), so the error of each gradient component is about
    (FD_RATIO^2 / 6) |phi'''| d^2 + u |phi| / (FD_RATIO d): some 1e-10 of the gradient's size, against
    rounding level for the kernel's analytic gradients (the tests hold the two to that).
    """
    from .distance import nearest_faces

    n, nv = len(pts), len(g.vertices)
    dist, _ = nearest_faces(pts, np.ascontiguousarray(g.unit_vertices[g.faces]))
    step = FD_RATIO * np.minimum(dist, g.unit_diagonal)
    near = near_planes(pts, g)
    out = np.empty((nv, 3, n))
    phi_p, phi_m = np.empty((n, nv)), np.empty((n, nv))
    for c in range(3):
        shift = np.zeros((n, 3))
        shift[:, c] = step
        # divided by the two points' actual distance, not 2 step: the rounding of pts +- step does not enter
        up, down = pts + shift, pts - shift
        mvc_rows(up, g, 0.0, phi_p, near)
        mvc_rows(down, g, 0.0, phi_m, near)
        with np.errstate(invalid="ignore", divide="ignore"):  # a point on the cage: step 0, its row NaN below
            out[:, c] = ((phi_p - phi_m) / (up[:, c] - down[:, c])[:, None]).T
    out[:, :, dist <= tol] = np.nan
    return out
