r"""Brute-force quadrature of the definition of 3D mean value coordinates.

Independent of the closed form in ``gcdeform.mvc`` (no arc lengths, no mean
vectors): for a point x and a face with corners p_k, the face's weights are the
integral over its spherical triangle (the face projected on the unit sphere
around x) of the hat functions at the surface point seen along u, over its
distance:

.. math::

    w_k = \int_{ST} \Gamma_k(x + r(u)\,u)\,\frac{du}{r(u)}

Parametrize the spherical triangle by the flat triangle of the unit vectors
u_k = (p_k - x)/l_k: q(beta) = sum_k beta_k u_k, u = q/|q|, with
du = det[u_0 u_1 u_2] / |q|^3 d(beta) (negative for a face seen from its outer
side, which is the sign of the definition). Along u the surface point is
x + lambda q with sum_k (lambda beta_k / l_k) = 1, so Gamma_k = (beta_k/l_k) / sum_m (beta_m/l_m)
and r = |q| / sum_m (beta_m / l_m). The integrand is smooth for x off the face;
sub-triangles (midpoint subdivision in beta) are refined until their spherical
chords are below ``max_chord``, then a Duffy-mapped Gauss-Legendre product rule
is applied. phi = w / sum w.
"""

import numpy as np


def _triangle_rule(n):
    x, w = np.polynomial.legendre.leggauss(n)
    g, w = 0.5 * (x + 1.0), 0.5 * w
    u, v = np.meshgrid(g, g, indexing="ij")
    wu, wv = np.meshgrid(w, w, indexing="ij")
    u, v, wt = u.ravel(), v.ravel(), (wu * wv * u).ravel()
    return np.stack([1.0 - u, u * (1.0 - v), u * v], axis=1), wt  # weights sum to 1/2


def face_weights(x, corners, n=14, max_chord=0.25):
    """The three MVC weights of one face (3,3) at point x (3,), by quadrature."""
    e = corners - x
    lengths = np.linalg.norm(e, axis=1)
    u = e / lengths[:, None]
    det_u = np.linalg.det(u)
    bary_q, w_q = _triangle_rule(n)
    pieces = np.eye(3)[None]  # sub-triangles as barycentric corners in beta
    out = np.zeros(3)
    while len(pieces):
        cn = pieces @ u
        cn /= np.linalg.norm(cn, axis=2, keepdims=True)
        chord = np.max(np.linalg.norm(cn - np.roll(cn, 1, axis=1), axis=2), axis=1)
        refine = chord > max_chord
        done = pieces[~refine]
        if len(done):
            beta = np.einsum("qk,mkj->mqj", bary_q, done)  # (M,Q,3)
            q = beta @ u
            qn = np.linalg.norm(q, axis=2)
            ratio = np.abs(np.linalg.det(done))  # the piece's area / the unit triangle's
            g = beta / lengths
            gs = g.sum(axis=2)
            r = qn / gs
            jac = det_u / qn**3
            out += np.einsum("mq,mqk->k", w_q[None] * ratio[:, None] * jac / r, g / gs[..., None])
        split = pieces[refine]
        if len(split):
            a, b, c = split[:, 0], split[:, 1], split[:, 2]
            ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
            pieces = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
                                     np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)])
        else:
            pieces = pieces[:0]
    return out


def mvc_quadrature(points, vertices, faces, **kw):
    """phi (N,V) by quadrature of the definition; slow, for tests only."""
    points = np.atleast_2d(points)
    phi = np.zeros((len(points), len(vertices)))
    for i, x in enumerate(points):
        for f in faces:
            phi[i, f] += face_weights(x, vertices[f], **kw)
    return phi / phi.sum(axis=1, keepdims=True)
