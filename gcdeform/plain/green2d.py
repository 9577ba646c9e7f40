r"""2D Green Coordinates in plain numpy: :mod:`gcdeform.kernels.green2d` without a compiler.

The closed form of :mod:`gcdeform.green2d`, per edge from x_0 to x_1 (a = x_1 -
x_0, L = |a|, r_k = x_k - eta, l_k = |r_k|, c = r x a with the shorter r_k),
as (n, E) planes over a chunk of points:

- theta = atan2(c, r_0.r_1), Lambda = +-log1p(|l_1^2 - l_0^2| / min l_k^2) / 2;
- phi_{x_1} += (c Lambda - (r_0.a) theta) / (2 pi L^2), phi_{x_0} += ((r_1.a) theta - c Lambda) / (2 pi L^2);
- psi = -(B - 2 L^2 + 2 c theta) / (4 pi L), B with the log of the farther end;
- grad psi = (u Lambda + n theta) / 2 pi, grad phi_{x_1} = -grad phi_{x_0} += (u theta - n Lambda) / (2 pi L).

Points within ``tol`` of a vertex, or of an edge between its ends, are flagged
as the kernel flags them; their rows are the caller's to mask.
"""

import numpy as np

from ..constants import INV2PI, INV4PI, PLAIN_CHUNK_PAIRS

_TINY = 2.2250738585072014e-308  # the smallest normal float64, as the kernel's floor for log l^2


def rows_per_chunk(edges):
    """Points per call of :func:`green_rows_2d` for a cage of ``edges`` edges (some 20 (n, E) planes)."""
    return max(1, PLAIN_CHUNK_PAIRS // max(1, edges))


def _vertex_sums(to_end, to_start, edges, n_vertices):
    """(n,V): each edge's (n,E) parts summed at its end and start vertices, in a fixed order per row (so a
    row does not depend on the other rows of its chunk)."""
    out = np.zeros((to_end.shape[0], n_vertices))
    np.add.at(out, (slice(None), edges[:, 1]), to_end)
    np.add.at(out, (slice(None), edges[:, 0]), to_start)
    return out


def green_rows_2d(pts, g, tol, psi_scale, psi_shift, grad_scale, gradients, phi_out, psi_out, dphi_out, dpsi_out,
                  on_cage, winding):
    """Fill phi_out (n,V), psi_out (n,E) (stored as psi_scale psi + psi_shift), on_cage (n,), winding (n,) =
    sum phi and, with ``gradients``, dphi_out (n,V,2) (times grad_scale) and dpsi_out (n,E,2), for
    unit-frame ``pts`` (n,2) and a :class:`~gcdeform.green2d.CageGeometry2D` ``g``: the kernel's outputs."""
    cv, e = g.unit_vertices, g.edges
    s, t = e[:, 0], e[:, 1]
    ax, ay = g.edge_vec[None, :, 0], g.edge_vec[None, :, 1]
    dl = g.edge_len[None, :]
    rx, ry = cv[None, :, 0] - pts[:, 0, None], cv[None, :, 1] - pts[:, 1, None]
    r2 = rx * rx + ry * ry
    tol2 = tol * tol
    near_v = r2 <= tol2
    lg = np.log(np.where(near_v, 1.0, np.maximum(r2, _TINY)))  # log l^2 (finite: flagged rows are dropped)
    x0, y0, x1, y1 = rx[:, s], ry[:, s], rx[:, t], ry[:, t]
    r2s, r2t = r2[:, s], r2[:, t]
    near0 = r2s <= r2t
    c = np.where(near0, x0, x1) * ay - np.where(near0, y0, y1) * ax  # r x a with the shorter r: exact near it
    d01 = x0 * x1 + y0 * y1
    theta = np.arctan2(c, d01)
    near_e = (d01 < 0.0) & (c * c <= tol2 * dl * dl)
    delta = ax * (x0 + x1) + ay * (y0 + y1)  # l1^2 - l0^2, without cancellation
    m = np.minimum(r2s, r2t)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(m > tol2, delta / np.where(m > tol2, m, 1.0), 0.0)
    lam = np.copysign(0.5 * np.log1p(np.abs(x)), np.where(x >= 0.0, 1.0, -1.0))
    r0a, r1a = x0 * ax + y0 * ay, x1 * ax + y1 * ay
    kphi = INV2PI / (dl * dl)
    phi = _vertex_sums((c * lam - r0a * theta) * kphi, (r1a * theta - c * lam) * kphi, e, len(cv))
    ll = dl * dl
    b = np.where(r2s >= r2t, 2.0 * r1a * lam + ll * lg[:, s], 2.0 * r0a * lam + ll * lg[:, t])
    psi = (b - 2.0 * ll + 2.0 * c * theta) * (-INV4PI / dl)
    on_cage[:] = near_v.any(axis=1) | near_e.any(axis=1)
    winding[:] = phi.sum(axis=1)
    phi_out[:] = phi
    psi_out[:] = psi * psi_scale + psi_shift[None, :]
    if gradients:
        ux, uy = ax / dl, ay / dl
        nx, ny = uy, -ux
        dpsi_out[:, :, 0] = (ux * lam + nx * theta) * INV2PI
        dpsi_out[:, :, 1] = (uy * lam + ny * theta) * INV2PI
        kg = INV2PI / dl
        gx, gy = (ux * theta - nx * lam) * kg, (uy * theta - ny * lam) * kg
        dphi_out[:, :, 0] = _vertex_sums(gx, -gx, e, len(cv)) * grad_scale
        dphi_out[:, :, 1] = _vertex_sums(gy, -gy, e, len(cv)) * grad_scale
