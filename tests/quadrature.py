"""Brute-force numerical quadrature of the Green Coordinates integrals.

Independent of the closed form in ``gcdeform``. 3D: the defining integrals are
integrated over each face with a tensor Gauss-Legendre rule on the Duffy map of
the unit square, on an adaptive subdivision of the face that refines until every
piece is small compared with its distance to the evaluated point. 2D: a
Gauss-Legendre rule on the pieces of each edge, bisected by the same criterion.

3D (Lipman et al. 2008):
    psi_j = (1/4pi) \\int_{t_j} 1/|x-eta| dA
    phi_i = sum_{t ni v_i} \\int_t Gamma_i(x) n_t.(x-eta) / (4pi |x-eta|^3) dA
"""

import numpy as np


def _gauss(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _triangle_rule(n):
    """Duffy-mapped product rule: barycentrics (Q,3) and weights (Q,) on the unit triangle (area 1/2)."""
    g, w = _gauss(n)
    u, v = np.meshgrid(g, g, indexing="ij")
    wu, wv = np.meshgrid(w, w, indexing="ij")
    u, v, wt = u.ravel(), v.ravel(), (wu * wv * u).ravel()  # Jacobian of the Duffy map: u
    bary = np.stack([1.0 - u, u * (1.0 - v), u * v], axis=1)
    return bary, wt


def face_integrals(eta, x, n=12, ratio=0.25, max_pieces=200000):
    """Integrals over one triangle ``x`` (3,3) for point ``eta`` (3,).

    Returns (psi, phi3): psi, and the three vertex contributions to phi.
    Pieces are kept in barycentric coordinates of the original face, so the hat
    functions stay exact under subdivision.
    """
    bary_q, w_q = _triangle_rule(n)
    normal = np.cross(x[1] - x[0], x[2] - x[0])
    area2 = np.linalg.norm(normal)
    normal /= area2
    # pieces: (M,3,3) barycentric corners in the original face
    pieces = np.eye(3)[None]
    psi = 0.0
    phi = np.zeros(3)
    total = 0
    while len(pieces):
        total += len(pieces)
        if total > max_pieces:
            raise RuntimeError("quadrature did not converge: point too close to the face")
        corners = pieces @ x  # (M,3,3) positions
        centroid = corners.mean(axis=1)
        size = np.max(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2), axis=1)
        dist = np.linalg.norm(centroid - eta, axis=1) - size
        refine = size > ratio * np.maximum(dist, 0.0)
        done = pieces[~refine]
        if len(done):
            # quadrature points in barycentric coordinates of the face: (M,Q,3)
            b = np.einsum("qk,mkj->mqj", bary_q, done)
            p = b @ x
            r = p - eta
            dist3 = np.linalg.norm(r, axis=2)
            sub_area2 = np.linalg.norm(
                np.cross((done[:, 1] - done[:, 0]) @ x, (done[:, 2] - done[:, 0]) @ x), axis=1
            )
            w = w_q[None, :] * sub_area2[:, None]  # rule weights sum to 1/2 -> times 2A
            psi += np.sum(w / dist3) / (4 * np.pi)
            kern = (r @ normal) / (4 * np.pi * dist3**3)
            phi += np.einsum("mq,mqk->k", w * kern, b)
        split = pieces[refine]
        if len(split):
            a, bb, c = split[:, 0], split[:, 1], split[:, 2]
            ab, bc, ca = 0.5 * (a + bb), 0.5 * (bb + c), 0.5 * (c + a)
            pieces = np.concatenate([
                np.stack([a, ab, ca], 1), np.stack([ab, bb, bc], 1),
                np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)])
        else:
            pieces = pieces[:0]
    return psi, phi


def green_coordinates_quadrature(points, vertices, faces, **kw):
    """phi (N,V), psi (N,T) by quadrature; slow, for tests only."""
    points = np.atleast_2d(points)
    nv, nt = len(vertices), len(faces)
    phi = np.zeros((len(points), nv))
    psi = np.zeros((len(points), nt))
    for i, eta in enumerate(points):
        for j, f in enumerate(faces):
            s, p = face_integrals(eta, vertices[f], **kw)
            psi[i, j] = s
            np.add.at(phi[i], f, p)
    return phi, psi


# --- 2D --------------------------------------------------------------------------------------
#     psi_j = -(1/2pi) \int_{e_j} log|x-eta| ds
#     phi_i = sum_{e ni v_i} \int_e Gamma_i(x) n_e.(x-eta) / (2pi |x-eta|^2) ds


def edge_integrals(eta, x, n=10, ratio=0.5, max_pieces=100000):
    """Integrals over one segment ``x`` (2,2) (from x[0] to x[1]) for point ``eta`` (2,).

    The integrands are evaluated in the edge frame, x - eta = t u + h n: h is
    constant on the edge and t = 0 at the foot of the perpendicular from ``eta``,
    t running from the end point x_k nearer to ``eta`` (t = tk) to the other one
    (t = tk + length). The edge is split at the foot, if inside, and the pieces are
    bisected (adaptive Gauss-Legendre) until each is shorter than ``ratio`` times
    its distance to ``eta``. Pieces are (start, width) pairs, so that the widths add
    up to the length even when |t| >> length (far points); near the edge the nodes
    at the peak of the integrands are small numbers t, and near x_k, x_k - eta is
    exact: full precision everywhere.

    Returns (psi, phi2): psi and the contributions to phi of x[0] and x[1].
    """
    g, w = _gauss(n)
    a = x[1] - x[0]
    length = np.linalg.norm(a)
    u = a / length
    normal = np.array([u[1], -u[0]])
    k = 0 if np.sum((x[0] - eta) ** 2) <= np.sum((x[1] - eta) ** 2) else 1
    r = x[k] - eta
    # t runs from x_k (t = tk) to the other end (t = tk + length)
    tk, h = r @ (u if k == 0 else -u), r @ normal
    if tk < 0.0 < tk + length:  # the foot is inside: split there
        pieces = np.array([[tk, -tk], [0.0, length + tk]])
    else:
        pieces = np.array([[tk, length]])
    psi = 0.0
    phi = np.zeros(2)
    total = 0
    while len(pieces):
        total += len(pieces)
        if total > max_pieces:
            raise RuntimeError("quadrature did not converge: point too close to the edge")
        t0, size = pieces[:, 0], pieces[:, 1]
        tm = t0 + 0.5 * size
        dist = np.sqrt(tm * tm + h * h) - 0.5 * size
        refine = size > ratio * np.maximum(dist, 0.0)
        done = pieces[~refine]
        if len(done):
            t = done[:, :1] + done[:, 1:] * g[None, :]  # (M,Q)
            ww = done[:, 1:] * w[None, :]  # ds weights
            d2 = t * t + h * h  # |x - eta|^2
            psi -= np.sum(ww * 0.5 * np.log(d2)) / (2 * np.pi)
            kern = ww * h / (2 * np.pi * d2)
            hat = 1.0 - (t - tk) / length  # the hat function of x[k]
            phi[k] += np.sum(kern * hat)
            phi[1 - k] += np.sum(kern * (1.0 - hat))
        split = pieces[refine]
        if len(split):
            half = 0.5 * split[:, 1]
            pieces = np.concatenate([np.stack([split[:, 0], half], 1), np.stack([split[:, 0] + half, half], 1)])
        else:
            pieces = pieces[:0]
    return psi, phi


def green_coordinates_quadrature_2d(points, vertices, edges, **kw):
    """phi (N,V), psi (N,E) by quadrature; slow, for tests only."""
    points = np.atleast_2d(points)
    phi = np.zeros((len(points), len(vertices)))
    psi = np.zeros((len(points), len(edges)))
    for i, eta in enumerate(points):
        for j, e in enumerate(edges):
            s, p = edge_integrals(eta, vertices[e], **kw)
            psi[i, j] = s
            np.add.at(phi[i], e, p)
    return phi, psi
