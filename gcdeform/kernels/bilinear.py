r"""Green Coordinates of bilinear quads (``shared/spec/triquad-green-coordinates.md``).

A quad q = (a, b, c, d), counter-clockwise seen from outside, is the bilinear patch
x(u, v) = sum_k B_k(u, v) p_k on the unit square, with the hats B_a = (1-u)(1-v),
B_b = u(1-v), B_c = uv, B_d = (1-u)v. Its normal field N = x_u x x_v = sum_k B_k N_k
is bilinear too, with the corner cross products N_a = (b-a)x(d-a), N_b = (b-a)x(c-b),
N_c = (c-d)x(c-b), N_d = (c-d)x(d-a) (outward, not normalised). With R = x(u, v) - eta,

.. math::

    \phi_{q,k} = \frac{1}{4\pi}\iint B_k \frac{R\cdot N}{|R|^3}\,du\,dv, \qquad
    \psi_{q,k} = \frac{1}{4\pi}\iint \frac{B_k}{|R|}\,du\,dv,

and inside a closed cage eta = sum_i phi_i v_i + sum_{q,k} psi_{q,k} N_{q,k}, sum_i phi_i = 1.
The gradients in eta integrate -N/|R|^3 + 3 (R.N) R/|R|^5 (phi) and R/|R|^3 (psi).

There is no closed form. The integrals are adaptive tensor Gauss-Legendre on square
cells of the unit square, per point and quad, from an explicit stack:

- A cell's centre x_c and radius r (the largest distance from x_c to the images of its
  corners: the patch over the cell lies in their convex hull, so no point of it is
  farther) bound its distance to eta from below by d - r, d = |x_c - eta|.
- A cell with d <= 1.5 r (+ the surface tolerance, except in the pass at a point's foot on
  the quad, where eta is on it by construction) is split in four.
- Otherwise the order is the smallest n with rho^(2n) >= est / QUAD_TOL, where
  rho = 1 + delta + sqrt(delta (2 + delta)), delta = d/r - 1, is the Bernstein
  ellipse through a singularity at the lower bound of the distance (choosing the
  order from the distance to the centre alone under-resolves cells whose corner is
  near eta), and est = |N_c| h^2 (1/(d-r)^2 + 1/(d-r)) / 4pi is the cell's share of
  phi (x |v| <= 1 in the unit frame) plus psi x |N|. The gradients divide est by
  d - r once more. An order above MAX_ORDER splits the cell instead.
- Per node one 1/|R| serves phi and psi, and the four hats come from four moments
  (1, u, v, uv) of each integrand: B_a = 1 - u - v + uv, B_b = u - uv, B_c = uv,
  B_d = v - uv. The n x n nodes of a cell are one flat loop, which LLVM vectorizes
  (512-bit) with reassociated sums.
- Precision near the surface: R = x(u, v) - eta is formed about a reference (ur, vr)
  near eta's foot (Gauss-Newton; on a 2^-26 grid, snapped to the quad's border within
  2^-16) as e0 + A du + B dv + C du dv, du = u - ur exact for dyadic cells, so R keeps
  its relative precision at any distance; e0 = sum B_k(ur, vr) (p_k - eta) is summed
  exactly from the corner offsets, so that quads (and the triangle kernel) sharing an
  edge or corner integrate for the same point. Points whose cells stay above 2^-6
  (unit frame) skip this and use the corner a as reference.

On the surface: a cell of radius <= tol whose centre is within r + tol of eta marks
the point as on the quad (tol = surface_tol x the unit diagonal). The cell centre,
snapped to the quad's border within tol, is the foot (u0, v0); the quad is integrated
again with eta at x(u0, v0) exactly, where both integrands are only weakly singular
(O(1/|R|)): the direct value, with cells of radius below tol / 1000 left out (their
share is O(r)). To it the inside limit (the side opposite to N) adds B_k(u0, v0)
S_q / 4pi, S_q the solid angle of the quad's tangent sector at x(u0, v0) seen from
just inside: 2pi inside the quad (the 1/2 jump of the double layer), less on its
edges and corners, where the quadrants of the sector are seen along the inward
direction -sum n_q of the quads the point is on (a point on several quads has its feet
moved onto their common edge or corner first, and the sum of the sectors is taken modulo
4pi: at a sharp corner that axis can lie inside the corner's cone, where the fan of
sectors sums to minus the inner solid angle). Then sum phi = 1 on a closed cage;
psi is continuous and needs nothing. Without the jump (``jump=False``): the direct
values alone, for a point that a triangle holds too, whose limit then adds the one
jump of the whole cage (:func:`gcdeform.exterior.surface_limit` with ``other``).

Everything runs in the cage's unit frame (:class:`gcdeform.arrays.UnitFrame`): phi is
unchanged in the caller's units, psi (1/length: du dv is dimensionless, N_k is
length^2) is divided by the scale, grad phi too, grad psi by its square.
"""

import math

import numpy as np
from numba import njit, prange

from ..arrays import UnitFrame, as_points, normalize, vector_norm
from ..constants import INV4PI, SURFACE_TOL
from ..errors import CageError
from .jit import KERNEL, KERNEL_FMA, worker_count
from .simdmath import prefer_512bit_vectors

#: target of the order rule (absolute, unit frame): the estimated quadrature error of a cell
QUAD_TOL = 1e-13
#: the highest Gauss-Legendre order on a cell; beyond it the cell is split
MAX_ORDER = 16
#: a cell is split while eta is within _SPLIT radii of its centre (1.5: fewer cells and nodes than 2,
#: the order rule covers the nearer singularity)
_SPLIT = 1.5
#: the stack of cells per point and quad (the depth reaches ~55 for a point on the surface)
_STACK = 1024
#: the most quads a point can be on (a vertex of that many quads)
_MAX_ON = 32

#: the node loops: reassociation lets LLVM vectorize their sums (2.6x on the star cage, one
#: thread); the accuracy table (reproduction, partition of unity) is the same as with
#: contraction only. No nnan/ninf: nothing here may assume finite values.
_FAST = dict(KERNEL, fastmath={"reassoc", "contract", "nsz", "arcp"})


def _gauss_tables(nmax):
    x = np.zeros((nmax + 1, nmax))
    w = np.zeros((nmax + 1, nmax))
    for n in range(1, nmax + 1):
        t, s = np.polynomial.legendre.leggauss(n)
        x[n, :n] = 0.5 * (t + 1.0)
        w[n, :n] = 0.5 * s
    return x, w


_GX, _GW = _gauss_tables(MAX_ORDER)


def _tensor_tables(nmax):
    """The n x n tensor rules flattened: (u, v, weight) of node k < n^2 in row n, padded to a
    multiple of 8 nodes (one 512-bit vector) with weight-0 nodes at the centre."""
    tu = np.full((nmax + 1, nmax * nmax), 0.5)  # the padding: the cell's centre, weight 0
    tv = np.full((nmax + 1, nmax * nmax), 0.5)
    tw = np.zeros((nmax + 1, nmax * nmax))
    for n in range(1, nmax + 1):
        tu[n, :n * n] = np.repeat(_GX[n, :n], n)
        tv[n, :n * n] = np.tile(_GX[n, :n], n)
        tw[n, :n * n] = np.repeat(_GW[n, :n], n) * np.tile(_GW[n, :n], n)
    return tu, tv, tw


_TU, _TV, _TW = _tensor_tables(MAX_ORDER)


def as_quads(vertices, quads):
    """Vertices (V,3) float64 and quads (Q,4) int64, C-contiguous, indices checked."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    q = np.asarray(quads)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise CageError(f"cage vertices must have shape (V>=3, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise CageError("cage vertices contain NaN or inf")
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] < 1:
        raise CageError(f"quads must have shape (Q>=1, 4), got {q.shape}")
    if not np.issubdtype(q.dtype, np.integer) and not np.all(np.mod(q, 1) == 0):
        raise CageError("quads must hold integer vertex indices")
    q = np.ascontiguousarray(q, dtype=np.int64)
    if q.min() < 0 or q.max() >= v.shape[0]:
        raise CageError(f"quad indices must lie in [0, {v.shape[0]}), got [{q.min()}, {q.max()}]")
    return v, q


def corner_normals(vertices, quads):
    """The corner cross products N_a..N_d of each quad (not normalised): (..., V, 3) -> (..., Q, 4, 3).

    N_a = (b-a)x(d-a), N_b = (b-a)x(c-b), N_c = (c-d)x(c-b), N_d = (c-d)x(d-a); equal
    for a planar parallelogram. Works on a stack of cages.
    """
    v = np.asarray(vertices, dtype=np.float64)
    q = np.asarray(quads, dtype=np.int64)
    a, b, c, d = (v[..., q[:, k], :] for k in range(4))
    ba, cb, cd, da = b - a, c - b, c - d, d - a
    return np.stack([np.cross(ba, da), np.cross(ba, cb), np.cross(cd, cb), np.cross(cd, da)], axis=-2)


def folded_quads(vertices, quads):
    """Indices (M,) of the quads with a corner normal N_k not on the side of their mean (N_k . mean <= 0).

    A sign, the same in any units: computed in the unit frame.
    """
    n = corner_normals(normalize(vertices)[2], quads)
    mean = n.mean(axis=-2, keepdims=True)
    return np.flatnonzero(np.any(np.sum(n * mean, axis=-1) <= 0.0, axis=-1))


def _tangents(v, quads, u, w):
    """x_u, x_v (..., Q, M, 3) of the quads of v (..., V, 3) at the nodes (u, w) (M,)."""
    q = np.asarray(quads, dtype=np.int64)
    a, b, c, d = (v[..., q[:, k], None, :] for k in range(4))
    uu, ww = u[:, None], w[:, None]
    xu = (b - a) * (1.0 - ww) + (c - d) * ww
    xv = (d - a) * (1.0 - uu) + (c - b) * uu
    return xu, xv


def stretch_factors(rest_vertices, deformed, quads, order=16):
    """The corner stretch factors sigma_{q,k}: (Q,4) for deformed (V,3), (K,Q,4) for (K,V,3).

    sigma = int B_k sigma_L w / int B_k sigma_A w (w = 1/|N|, sigma_A = |N'|/|N|, sigma_L
    the stretch of the tangent map), each integral a fixed ``order`` x ``order``
    Gauss-Legendre rule on the unit square. 1/c exactly under a similarity of scale c.
    Computed with the rest and the deformed cages each in its unit frame, then times
    the ratio of their scales (powers of two: exact), so that it does not depend on the units.
    """
    t, s = np.polynomial.legendre.leggauss(order)
    x, wt = 0.5 * (t + 1.0), 0.5 * s
    u, w = np.repeat(x, order), np.tile(x, order)
    weight = np.repeat(wt, order) * np.tile(wt, order)
    hats = np.stack([(1 - u) * (1 - w), u * (1 - w), u * w, (1 - u) * w], axis=-1)  # (M,4)
    # the tables multiply up to four lengths: in the unit frame they cannot overflow or underflow
    _, rest_scale, rest = normalize(rest_vertices)
    _, scale, dv = normalize(deformed)
    xu, xv = _tangents(rest, quads, u, w)
    yu, yv = _tangents(dv, quads, u, w)
    n_rest = vector_norm(np.cross(xu, xv))
    n_def = vector_norm(np.cross(yu, yv))
    dot = lambda p, q: np.sum(p * q, axis=-1)  # noqa: E731
    num = dot(yu, yu) * dot(xv, xv) + dot(xu, xu) * dot(yv, yv) - 2.0 * dot(yu, yv) * dot(xu, xv)
    sigma_l = np.sqrt(np.maximum(num, 0.0) / (2.0 * n_rest**2))
    sigma_a = n_def / n_rest
    ww = weight / n_rest  # (Q,M)
    top = np.einsum("...qm,mk->...qk", sigma_l * ww, hats)
    bottom = np.einsum("...qm,mk->...qk", sigma_a * ww, hats)
    return top / bottom * (rest_scale / scale)  # degree -1 in the deformed lengths, +1 in the rest ones


class QuadGeometry(UnitFrame):
    """The per-cage tables of the bilinear kernels, computed once, in the unit frame.

    The frame is that of all ``vertices`` (the triangle kernel's frame for a mixed
    cage). ``corners`` (Q,4,3) and ``normals`` (Q,4,3, the N_k) are in it; ``coef``
    (Q,24) holds per quad x = p0 + u pu + v pv + uv puv and N = n0 + u nu + v nv + uv nuv
    in the order the kernels read them, ``roots`` (Q,5) the whole square as the first cell
    of the quadrature: centre x(1/2, 1/2), radius, |N(1/2, 1/2)|.
    """

    def __init__(self, vertices, quads):
        v, q = as_quads(vertices, quads)
        super().__init__(v)
        self.quads = q
        uv = self.unit_vertices
        self.corners = np.ascontiguousarray(uv[q])
        self.normals = np.ascontiguousarray(corner_normals(uv, q))
        a, b, c, d = (self.corners[:, k] for k in range(4))
        na, nb, nc, nd = (self.normals[:, k] for k in range(4))
        self.coef = np.ascontiguousarray(np.concatenate(
            [a, b - a, d - a, a - b + c - d, na, nb - na, nd - na, na - nb + nc - nd], axis=1))
        # the whole square as the first cell: centre x(1/2, 1/2), radius, |N| there
        centre = 0.25 * (a + b + c + d)
        radius = np.linalg.norm(self.corners - centre[:, None], axis=2).max(axis=1)
        self.roots = np.ascontiguousarray(np.column_stack(
            [centre, radius, np.linalg.norm(0.25 * (na + nb + nc + nd), axis=1)]))


# ---------------------------------------------------------------- the compiled stages


@njit(**KERNEL_FMA, inline="always")
def _point(cf, u, v):
    """x(u, v) of the quad with tables cf."""
    uv = u * v
    return (cf[0] + u * cf[3] + v * cf[6] + uv * cf[9],
            cf[1] + u * cf[4] + v * cf[7] + uv * cf[10],
            cf[2] + u * cf[5] + v * cf[8] + uv * cf[11])


@njit(**KERNEL_FMA, inline="always")
def _normal(cf, u, v):
    """N(u, v) = x_u x x_v of the quad with tables cf."""
    uv = u * v
    return (cf[12] + u * cf[15] + v * cf[18] + uv * cf[21],
            cf[13] + u * cf[16] + v * cf[19] + uv * cf[22],
            cf[14] + u * cf[17] + v * cf[20] + uv * cf[23])


@njit(**_FAST)
def _cell_values(cf, ur, vr, u0, v0, h, n, tu, tv, tw, acc):
    """acc[0:4] += phi moments (1, u, v, uv), acc[4:8] += psi moments of the n x n rule on the cell.

    cf: the local tables of the pair (:func:`_local`), u0, v0 the cell's corner less (ur, vr);
    tu, tv, tw: the flattened tensor rule (one loop over the n^2 nodes, which vectorizes).
    """
    prefer_512bit_vectors()
    e0x, e0y, e0z, ax, ay, az = cf[0], cf[1], cf[2], cf[3], cf[4], cf[5]
    bx, by, bz, cx, cy, cz = cf[6], cf[7], cf[8], cf[9], cf[10], cf[11]
    n0x, n0y, n0z, nax, nay, naz = cf[12], cf[13], cf[14], cf[15], cf[16], cf[17]
    nbx, nby, nbz = cf[18], cf[19], cf[20]
    m0 = mu = mv = muv = 0.0
    s0 = su = sv = suv = 0.0
    for k in range((n * n + 7) & ~7):
        du = u0 + h * tu[k]
        dv = v0 + h * tv[k]
        dd = du * dv
        rx = e0x + du * ax + dv * bx + dd * cx
        ry = e0y + du * ay + dv * by + dd * cy
        rz = e0z + du * az + dv * bz + dd * cz
        nx = n0x + du * nax + dv * nbx  # N = x_u x x_v has no uv term
        ny = n0y + du * nay + dv * nby
        nz = n0z + du * naz + dv * nbz
        inv = 1.0 / math.sqrt(rx * rx + ry * ry + rz * rz)
        w = tw[k] * inv
        kp = (rx * nx + ry * ny + rz * nz) * inv * inv * w
        u = ur + du
        v = vr + dv
        m0 += kp
        mu += kp * u
        mv += kp * v
        muv += kp * u * v
        s0 += w
        su += w * u
        sv += w * v
        suv += w * u * v
    hh = h * h
    acc[0] += hh * m0
    acc[1] += hh * mu
    acc[2] += hh * mv
    acc[3] += hh * muv
    acc[4] += hh * s0
    acc[5] += hh * su
    acc[6] += hh * sv
    acc[7] += hh * suv


@njit(**_FAST)
def _cell_gradients(cf, ur, vr, u0, v0, h, n, tu, tv, tw, acc):
    """acc[3m + c] += moment m (1, u, v, uv) of component c of grad phi's integrand (m < 4), then
    of grad psi's (acc[12 + 3m + c]), by the n x n rule on the cell (flat loop, as _cell_values)."""
    prefer_512bit_vectors()
    e0x, e0y, e0z, ax, ay, az = cf[0], cf[1], cf[2], cf[3], cf[4], cf[5]
    bx, by, bz, cx, cy, cz = cf[6], cf[7], cf[8], cf[9], cf[10], cf[11]
    n0x, n0y, n0z, nax, nay, naz = cf[12], cf[13], cf[14], cf[15], cf[16], cf[17]
    nbx, nby, nbz = cf[18], cf[19], cf[20]
    p0x = p0y = p0z = pux = puy = puz = pvx = pvy = pvz = pwx = pwy = pwz = 0.0
    s0x = s0y = s0z = sux = suy = suz = svx = svy = svz = swx = swy = swz = 0.0
    for k in range((n * n + 7) & ~7):
        du = u0 + h * tu[k]
        dv = v0 + h * tv[k]
        dd = du * dv
        rx = e0x + du * ax + dv * bx + dd * cx
        ry = e0y + du * ay + dv * by + dd * cy
        rz = e0z + du * az + dv * bz + dd * cz
        nx = n0x + du * nax + dv * nbx
        ny = n0y + du * nay + dv * nby
        nz = n0z + du * naz + dv * nbz
        inv = 1.0 / math.sqrt(rx * rx + ry * ry + rz * rz)
        inv2 = inv * inv
        w3 = tw[k] * inv2 * inv
        rn3 = 3.0 * (rx * nx + ry * ny + rz * nz) * inv2
        gpx = (rn3 * rx - nx) * w3
        gpy = (rn3 * ry - ny) * w3
        gpz = (rn3 * rz - nz) * w3
        gsx = rx * w3
        gsy = ry * w3
        gsz = rz * w3
        u = ur + du
        v = vr + dv
        uv = u * v
        p0x += gpx
        p0y += gpy
        p0z += gpz
        pux += u * gpx
        puy += u * gpy
        puz += u * gpz
        pvx += v * gpx
        pvy += v * gpy
        pvz += v * gpz
        pwx += uv * gpx
        pwy += uv * gpy
        pwz += uv * gpz
        s0x += gsx
        s0y += gsy
        s0z += gsz
        sux += u * gsx
        suy += u * gsy
        suz += u * gsz
        svx += v * gsx
        svy += v * gsy
        svz += v * gsz
        swx += uv * gsx
        swy += uv * gsy
        swz += uv * gsz
    hh = h * h
    acc[0] += hh * p0x
    acc[1] += hh * p0y
    acc[2] += hh * p0z
    acc[3] += hh * pux
    acc[4] += hh * puy
    acc[5] += hh * puz
    acc[6] += hh * pvx
    acc[7] += hh * pvy
    acc[8] += hh * pvz
    acc[9] += hh * pwx
    acc[10] += hh * pwy
    acc[11] += hh * pwz
    acc[12] += hh * s0x
    acc[13] += hh * s0y
    acc[14] += hh * s0z
    acc[15] += hh * sux
    acc[16] += hh * suy
    acc[17] += hh * suz
    acc[18] += hh * svx
    acc[19] += hh * svy
    acc[20] += hh * svz
    acc[21] += hh * swx
    acc[22] += hh * swy
    acc[23] += hh * swz


@njit(**KERNEL_FMA)
def _nearest(cf, ex, ey, ez, u, v):
    """(u, v) of the point of the quad nearest to eta (Gauss-Newton from (u, v), clamped to the square)."""
    for _ in range(12):
        px, py, pz = _point(cf, u, v)
        rx, ry, rz = px - ex, py - ey, pz - ez
        xux, xuy, xuz = cf[3] + v * cf[9], cf[4] + v * cf[10], cf[5] + v * cf[11]
        xvx, xvy, xvz = cf[6] + u * cf[9], cf[7] + u * cf[10], cf[8] + u * cf[11]
        a = xux * xux + xuy * xuy + xuz * xuz
        b = xux * xvx + xuy * xvy + xuz * xvz
        c = xvx * xvx + xvy * xvy + xvz * xvz
        gu = xux * rx + xuy * ry + xuz * rz
        gv = xvx * rx + xvy * ry + xvz * rz
        det = a * c - b * b
        if not det > 0.0:
            break
        u = min(1.0, max(0.0, u - (c * gu - b * gv) / det))
        v = min(1.0, max(0.0, v - (a * gv - b * gu) / det))
    return u, v


@njit(**KERNEL_FMA)
def _local(cf, ex, ey, ez, ur, vr, lc):
    """lc = the pair's tables about (ur, vr): R = e0 + A du + B dv + C du dv, N alike, du = u - ur.

    Every length but e0 = x(ur, vr) - eta (set by :func:`_offset`) is computed from du,
    dv, exact for dyadic cell corners and (ur, vr): near eta, R keeps its relative
    precision however close eta is to the quad.
    """
    for o in (0, 12):
        for c in range(3):
            lc[o + 3 + c] = cf[o + 3 + c] + vr * cf[o + 9 + c]
            lc[o + 6 + c] = cf[o + 6 + c] + ur * cf[o + 9 + c]
            lc[o + 9 + c] = cf[o + 9 + c]
    nx, ny, nz = _normal(cf, ur, vr)
    lc[12], lc[13], lc[14] = nx, ny, nz


@njit(**KERNEL, inline="always")
def _two_product(a, b):
    """a b = p + e exactly (Dekker; compiled without contraction, which would break the split)."""
    p = a * b
    c = 134217729.0 * a
    ah = c - (c - a)
    al = a - ah
    c = 134217729.0 * b
    bh = c - (c - b)
    bl = b - bh
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, e


@njit(**KERNEL)
def _offset(corners, ex, ey, ez, ur, vr, lc):
    """lc[0:3] = e0 = x(ur, vr) - eta = sum_k B_k(ur, vr) e_k from the corner offsets
    e_k = p_k - eta (rounded as the triangle kernel rounds them), the products exact
    (B_k has 52 bits: ur, vr on a 2^-26 grid) and summed with their errors.

    Every quad (and triangle) at a shared corner or edge then integrates for the same
    point: an inconsistency of one rounding, 1e-17, would cost 1e-17 / distance.
    """
    b0 = (1.0 - ur) * (1.0 - vr)
    b1 = ur * (1.0 - vr)
    b2 = ur * vr
    b3 = (1.0 - ur) * vr
    for c in range(3):
        e = ex if c == 0 else (ey if c == 1 else ez)
        hi = 0.0
        lo = 0.0
        for k in range(4):
            bk = b0 if k == 0 else (b1 if k == 1 else (b2 if k == 2 else b3))
            p, err = _two_product(bk, corners[k, c] - e)
            t = hi + p  # two-sum of hi and p
            z = t - hi
            lo += (hi - (t - z)) + (p - z) + err
            hi = t
        lc[c] = hi + lo


#: _integrate's outcomes
_DONE, _ON, _NEAR = 0, 1, 2


@njit(**KERNEL_FMA, inline="always")
def _integrate(lc, ur, vr, tol, rmin, rnear, gradient, root, stack, acc, qtol):
    """Adaptive quadrature of one quad for one point into acc (module docstring); lc: :func:`_local`.

    Returns (outcome, u, v):

    - rnear > 0: a cell smaller than rnear (eta is near the quad) stops the work: _NEAR
      (the caller starts again about a reference near eta);
    - rmin > 0: eta lies on the quad (its foot); cells of radius below rmin are left out;
    - else a cell of radius <= tol within r + tol of eta stops the work and its centre
      (u, v) is returned with _ON (the point is on the quad).

    ``root`` (cx, cy, cz, r, |N_c|) is the whole square's centre x(1/2, 1/2) - eta, radius
    and normal, or r < 0 to compute them. acc's last slot counts the nodes integrated.
    """
    stack[0, 0] = 0.0
    stack[0, 1] = 0.0
    stack[0, 2] = 1.0
    top = 1
    first = root[3] >= 0.0
    # a cell within tol of eta is split down to tol, to find out whether eta is on the quad; at the foot
    # (rmin > 0) eta is on it by construction, and splitting every cell within tol of it (not only those
    # near the singularity) would visit ~(tol / rmin)^2 cells (bench/NOTES.md)
    margin = 0.0 if rmin > 0.0 else tol
    while top > 0:
        top -= 1
        u0 = stack[top, 0] - ur  # exact: dyadic corners, and (ur, vr) on a dyadic grid
        v0 = stack[top, 1] - vr
        h = stack[top, 2]
        uc = u0 + 0.5 * h
        vc = v0 + 0.5 * h
        if first:
            first = False
            cx, cy, cz, r, nc = root[0], root[1], root[2], root[3], root[4]
        else:
            cx, cy, cz = _point(lc, uc, vc)
            r2 = 0.0
            for k in range(4):
                px, py, pz = _point(lc, u0 + h * (k & 1), v0 + h * (k >> 1))
                r2 = max(r2, (px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2)
            r = math.sqrt(r2)
            nx, ny, nz = _normal(lc, uc, vc)
            nc = math.sqrt(nx * nx + ny * ny + nz * nz)
        d = math.sqrt(cx * cx + cy * cy + cz * cz)
        if r < rnear:
            return _NEAR, 0.0, 0.0
        if rmin == 0.0 and r <= tol and d <= r + tol:
            return _ON, uc + ur, vc + vr
        n = MAX_ORDER + 1
        if d > _SPLIT * r + margin and r > 0.0:
            # the smallest n with rho^(2n) >= est / qtol (no logs: a few products)
            low = d - r
            ratio = nc * h * h * (INV4PI / qtol) * (1.0 + low) / (low * low)
            if gradient:
                ratio /= low
            delta = d / r - 1.0
            rho = 1.0 + delta + math.sqrt(delta * (2.0 + delta))
            rho2 = rho * rho
            n = 1
            power = rho2
            while power < ratio and n <= MAX_ORDER:
                power *= rho2
                n += 1
        elif r == 0.0:
            continue  # a degenerate (zero-size) cell
        if n <= MAX_ORDER:
            if gradient:
                _cell_gradients(lc, ur, vr, u0, v0, h, n, _TU[n], _TV[n], _TW[n], acc)
            else:
                _cell_values(lc, ur, vr, u0, v0, h, n, _TU[n], _TV[n], _TW[n], acc)
            acc[acc.shape[0] - 1] += n * n  # the tally of nodes, acc's last slot
        elif rmin > 0.0 and r < rmin:
            continue  # a weakly singular cell at the foot: O(r)
        elif top + 4 > stack.shape[0] or h < 1e-16:
            continue  # cannot happen within float64 resolution of (u, v); guard only
        else:
            hh = 0.5 * h
            for k in range(4):
                stack[top, 0] = u0 + ur + hh * (k & 1)
                stack[top, 1] = v0 + vr + hh * (k >> 1)
                stack[top, 2] = hh
                top += 1
    return _DONE, 0.0, 0.0


#: the grid (ur, vr) is rounded to: cell corners (multiples of 2^-53 at most) less it stay exact
_REF_GRID = 2.0**26
#: (ur, vr) this close to the border is put on it (the same reference for the quads there)
_REF_SNAP = 2.0**-16


#: cells smaller than this (unit frame) mean eta is near the quad: integrate about its foot
_R_NEAR = 2.0**-6


@njit(**KERNEL_FMA, inline="always")
def _pair(cf, corners, root, ex, ey, ez, tol, gradient, stack, acc, lc, rt, qtol):
    """One point and quad into acc: first about the corner a, and if eta turns out near the
    quad, again about the reference (ur, vr) near its foot. Returns :func:`_integrate`'s."""
    for i in range(24):
        lc[i] = cf[i]
    lc[0], lc[1], lc[2] = corners[0, 0] - ex, corners[0, 1] - ey, corners[0, 2] - ez
    rt[0], rt[1], rt[2], rt[3], rt[4] = root[0] - ex, root[1] - ey, root[2] - ez, root[3], root[4]
    out = _integrate(lc, 0.0, 0.0, tol, 0.0, _R_NEAR, gradient, rt, stack, acc, qtol)
    if out[0] != _NEAR:
        return out
    for i in range(acc.shape[0] - 1):  # the moments start again; the node tally (last) keeps the first try
        acc[i] = 0.0
    u, v = _nearest(cf, ex, ey, ez, 0.5, 0.5)
    ur = math.floor(u * _REF_GRID + 0.5) / _REF_GRID
    vr = math.floor(v * _REF_GRID + 0.5) / _REF_GRID
    ur = 0.0 if ur < _REF_SNAP else (1.0 if ur > 1.0 - _REF_SNAP else ur)
    vr = 0.0 if vr < _REF_SNAP else (1.0 if vr > 1.0 - _REF_SNAP else vr)
    _local(cf, ex, ey, ez, ur, vr, lc)
    _offset(corners, ex, ey, ez, ur, vr, lc)
    rt[3] = -1.0
    return _integrate(lc, ur, vr, tol, 0.0, 0.0, gradient, rt, stack, acc, qtol)


@njit(**KERNEL_FMA, inline="always")
def _tangent_lengths(cf, u, v):
    """|x_u|, |x_v| at (u, v): the lengths that one unit of u and of v spans there."""
    xux, xuy, xuz = cf[3] + v * cf[9], cf[4] + v * cf[10], cf[5] + v * cf[11]
    xvx, xvy, xvz = cf[6] + u * cf[9], cf[7] + u * cf[10], cf[8] + u * cf[11]
    return math.sqrt(xux * xux + xuy * xuy + xuz * xuz), math.sqrt(xvx * xvx + xvy * xvy + xvz * xvz)


@njit(**KERNEL_FMA)
def _foot(cf, ex, ey, ez, uc, vc, tol):
    """The foot of eta on the quad, from the centre (uc, vc) of the cell that found eta on it:
    the nearest point (Gauss-Newton) on the 2^-52 grid (so that cell corners less it stay
    exact), snapped to the quad's border where it lies within tol of it."""
    uc, vc = _nearest(cf, ex, ey, ez, uc, vc)
    uc = math.floor(uc * 2.0**52 + 0.5) * 2.0**-52
    vc = math.floor(vc * 2.0**52 + 0.5) * 2.0**-52
    lu, lv = _tangent_lengths(cf, uc, vc)
    u = uc
    v = vc
    if u * lu <= 2.0 * tol:
        u = 0.0
    elif (1.0 - u) * lu <= 2.0 * tol:
        u = 1.0
    if v * lv <= 2.0 * tol:
        v = 0.0
    elif (1.0 - v) * lv <= 2.0 * tol:
        v = 1.0
    return u, v


@njit(**KERNEL_FMA)
def _onto_border(cf, u, v, corner):
    """(u, v) moved onto the quad's nearest border (its nearest corner if ``corner``): for a foot on
    a quad that the point shares with other quads, whatever the tolerances say, since a point on two
    quads is on their common edge (three or more: their common corner)."""
    lu, lv = _tangent_lengths(cf, u, v)
    nu = 0.0 if u < 0.5 else 1.0
    nv = 0.0 if v < 0.5 else 1.0
    if corner:
        return nu, nv
    if abs(u - nu) * lu <= abs(v - nv) * lv:
        return nu, v
    return u, nv


@njit(**KERNEL_FMA)
def _unit(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    if n == 0.0:
        return 0.0, 0.0, 0.0, False
    return x / n, y / n, z / n, True


@njit(**KERNEL_FMA)
def _sector_angle(cf, u, v, ax, ay, az):
    """S_q: the solid angle of the quad's tangent sector at (u, v) seen from the direction -a (a unit)."""
    xux, xuy, xuz = cf[3] + v * cf[9], cf[4] + v * cf[10], cf[5] + v * cf[11]
    xvx, xvy, xvz = cf[6] + u * cf[9], cf[7] + u * cf[10], cf[8] + u * cf[11]
    xux, xuy, xuz, oku = _unit(xux, xuy, xuz)
    xvx, xvy, xvz, okv = _unit(xvx, xvy, xvz)
    if not (oku and okv):
        return 0.0
    total = 0.0
    for su in (-1.0, 1.0):
        if (su > 0 and u >= 1.0) or (su < 0 and u <= 0.0):
            continue
        for sv in (-1.0, 1.0):
            if (sv > 0 and v >= 1.0) or (sv < 0 and v <= 0.0):
                continue
            bx, by, bz = su * xux, su * xuy, su * xuz
            cx, cy, cz = sv * xvx, sv * xvy, sv * xvz
            if su * sv < 0:
                bx, by, bz, cx, cy, cz = cx, cy, cz, bx, by, bz
            trip = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
            den = 1.0 + ax * bx + ay * by + az * bz + bx * cx + by * cy + bz * cz + cx * ax + cy * ay + cz * az
            total += 2.0 * math.atan2(trip, den)
    return total


@njit(**KERNEL_FMA)
def _moments_to_corners(acc, base, scale, out, c0, stride):
    """out[c0 + stride k] (+)= scale x the hat B_k's integral from the moments acc[base + ...]."""
    m0 = acc[base]
    mu = acc[base + stride]
    mv = acc[base + 2 * stride]
    muv = acc[base + 3 * stride]
    out[c0] += scale * (m0 - mu - mv + muv)
    out[c0 + 1] += scale * (mu - muv)
    out[c0 + 2] += scale * muv
    out[c0 + 3] += scale * (mv - muv)


# The two quad kernels keep numba's parfors (prange), unlike the others (jit.run_workers): the adaptive
# quadrature is slower without them, even on one thread (bench/NOTES.md).
@njit(**KERNEL_FMA, parallel=True)
def _values_kernel(points, coef, corners, roots, quads, tol, qtol, psi_scale, threads, phi_out, psi_out, on_out,
                   jump, nodes_out):
    """phi_out (N,V), psi_out (N,4Q) and on_out (N,) for unit-frame ``points`` (N,3); ``jump``: add the
    inside limit's jump to the rows of points on a quad; nodes_out (N,) the quadrature nodes each used."""
    n = points.shape[0]
    nq = coef.shape[0]
    nworkers = max(1, min(n, threads))
    rmin = 1e-3 * tol if tol > 0.0 else 1e-16
    for worker in prange(nworkers):
        stack = np.empty((_STACK, 3))
        acc = np.empty(9)  # the moments (8), then the node tally
        lc = np.empty(24)
        rt = np.empty(5)
        four = np.empty(4)
        on_q = np.empty(_MAX_ON, dtype=np.int64)
        on_uv = np.empty((_MAX_ON, 2))
        on_s = np.empty(_MAX_ON)
        for p in range(worker * n // nworkers, (worker + 1) * n // nworkers):
            ex, ey, ez = points[p, 0], points[p, 1], points[p, 2]
            phi = phi_out[p]
            psi = psi_out[p]
            phi[:] = 0.0
            n_on = 0
            nodes = 0.0
            for q in range(nq):
                cf = coef[q]
                acc[:] = 0.0
                hit, uc, vc = _pair(cf, corners[q], roots[q], ex, ey, ez, tol, False, stack, acc, lc, rt, qtol)
                if hit == _ON:
                    # again with eta at the foot, itself the reference: e0 = 0 exactly
                    u, v = _foot(cf, ex, ey, ez, uc, vc, tol)
                    fx, fy, fz = _point(cf, u, v)
                    _local(cf, fx, fy, fz, u, v, lc)
                    lc[0] = lc[1] = lc[2] = 0.0
                    acc[:8] = 0.0  # the moments; the node tally keeps the pass that found the foot
                    rt[3] = -1.0
                    _integrate(lc, u, v, tol, rmin, 0.0, False, rt, stack, acc, qtol)
                    if n_on < _MAX_ON:
                        on_q[n_on] = q
                        on_uv[n_on, 0] = u
                        on_uv[n_on, 1] = v
                        n_on += 1
                nodes += acc[8]
                four[:] = 0.0
                _moments_to_corners(acc, 0, INV4PI, four, 0, 1)
                for k in range(4):
                    phi[quads[q, k]] += four[k]
                for k in range(4):
                    psi[4 * q + k] = 0.0
                _moments_to_corners(acc, 4, INV4PI * psi_scale, psi, 4 * q, 1)
            on_out[p] = n_on > 0
            nodes_out[p] = nodes
            if n_on > 0 and jump:
                # the inside limit: the jump B_k S_q / 4pi along -sum of the unit normals
                if n_on > 1:  # the feet on the common edge or corner (each quad's own test may miss it)
                    for i in range(n_on):
                        u, v = _onto_border(coef[on_q[i]], on_uv[i, 0], on_uv[i, 1], n_on > 2)
                        on_uv[i, 0] = u
                        on_uv[i, 1] = v
                dx = dy = dz = 0.0
                for i in range(n_on):
                    nx, ny, nz = _normal(coef[on_q[i]], on_uv[i, 0], on_uv[i, 1])
                    nx, ny, nz, _ = _unit(nx, ny, nz)
                    dx += nx
                    dy += ny
                    dz += nz
                ax, ay, az, _ = _unit(dx, dy, dz)
                total = 0.0
                for i in range(n_on):
                    on_s[i] = _sector_angle(coef[on_q[i]], on_uv[i, 0], on_uv[i, 1], ax, ay, az)
                    total += on_s[i]
                # the fan of sectors about a gives the outer solid angle modulo 4 pi: at a sharp corner
                # the mean normal a can lie inside the corner's cone, and the fan then sums to minus the
                # inner angle; every quad at a corner gives its share to the same vertex, so the 4 pi
                # goes to the first
                on_s[0] -= 4.0 * math.pi * math.floor(total / (4.0 * math.pi))
                for i in range(n_on):
                    q = on_q[i]
                    u, v = on_uv[i, 0], on_uv[i, 1]
                    s = on_s[i] * INV4PI
                    phi[quads[q, 0]] += s * (1.0 - u) * (1.0 - v)
                    phi[quads[q, 1]] += s * u * (1.0 - v)
                    phi[quads[q, 2]] += s * u * v
                    phi[quads[q, 3]] += s * (1.0 - u) * v


@njit(**KERNEL_FMA, parallel=True)
def _gradients_kernel(points, coef, corners, roots, quads, tol, qtol, phi_scale, psi_scale, threads,
                      dphi_out, dpsi_out):
    """dphi_out (N,V,3), dpsi_out (N,4Q,3) for unit-frame ``points``; NaN rows for points on a quad."""
    n = points.shape[0]
    nq = coef.shape[0]
    nworkers = max(1, min(n, threads))
    for worker in prange(nworkers):
        stack = np.empty((_STACK, 3))
        acc = np.empty(25)  # the moments (24), then the node tally
        lc = np.empty(24)
        rt = np.empty(5)
        four = np.empty(4)
        for p in range(worker * n // nworkers, (worker + 1) * n // nworkers):
            ex, ey, ez = points[p, 0], points[p, 1], points[p, 2]
            dphi = dphi_out[p]
            dpsi = dpsi_out[p]
            dphi[:, :] = 0.0
            on = False
            for q in range(nq):
                cf = coef[q]
                acc[:] = 0.0
                hit, _, _ = _pair(cf, corners[q], roots[q], ex, ey, ez, tol, True, stack, acc, lc, rt, qtol)
                on |= hit == _ON
                for c in range(3):
                    four[:] = 0.0
                    _moments_to_corners(acc, c, INV4PI * phi_scale, four, 0, 3)
                    for k in range(4):
                        dphi[quads[q, k], c] += four[k]
                    four[:] = 0.0
                    _moments_to_corners(acc, 12 + c, INV4PI * psi_scale, four, 0, 3)
                    for k in range(4):
                        dpsi[4 * q + k, c] = four[k]
            if on:
                dphi[:, :] = np.nan
                dpsi[:, :] = np.nan


# ---------------------------------------------------------------- the functions


def bilinear_coordinates(points, vertices, quads, *, surface_tol=SURFACE_TOL, geometry=None, jump=True,
                         nodes=False):
    """The quads' part of the Green Coordinates of ``points`` (N,3).

    Returns ``phi`` (N,V) (each quad corner's phi_{q,k} added into column quads[q,k]),
    ``psi`` (N,4Q) (column 4q+k = psi_{q,k}, in the caller's units: 1/length) and ``on``
    (N,) bool: the point lies within ``surface_tol`` x the unit diagonal of a quad (to
    within a factor 2); its row is the limit from the inside (module docstring), or with
    ``jump=False`` the direct value alone (for a point on a triangle too).

    A closed all-quad cage reproduces ``eta = phi @ vertices + psi @ N`` with
    ``N = corner_normals(vertices, quads).reshape(-1, 3)``, and ``phi.sum(1) == 1``,
    inside and in the ``on`` rows. A mixed cage adds the triangles' part
    (:func:`gcdeform.green3d.green_coordinates_3d`): nothing here assumes the
    quads are closed.

    ``nodes=True`` returns a fourth array, (N,) float64: the quadrature nodes (the
    n x n of each cell's rule, summed over the cells, quads and passes: a pass that
    ends near the quad and starts again about the foot counts too) each point took,
    the kernel's work (``nodes.sum() / (N * Q)`` nodes per point-quad pair).

    >>> import numpy as np, gcdeform
    >>> v, q = gcdeform.unit_cube(quads=True)
    >>> phi, psi, on, nodes = bilinear_coordinates(np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.01]]), v, q,
    ...                                            nodes=True)
    >>> bool(np.allclose(phi.sum(axis=1), 1.0)), bool(nodes[1] > nodes[0])   # near a face: more nodes
    (True, True)
    """
    g = geometry if geometry is not None else QuadGeometry(vertices, quads)
    pts = g.to_unit(as_points(points, 3))
    n = pts.shape[0]
    phi = np.empty((n, g.vertices.shape[0]))
    psi = np.empty((n, 4 * g.quads.shape[0]))
    on = np.zeros(n, dtype=np.bool_)
    count = np.empty(n)
    tol = surface_tol * g.unit_diagonal
    _values_kernel(pts, g.coef, g.corners, g.roots, g.quads, tol, QUAD_TOL, 1.0 / g.scale, worker_count(), phi, psi, on,
                   bool(jump), count)
    return (phi, psi, on, count) if nodes else (phi, psi, on)


def bilinear_gradients(points, vertices, quads, *, geometry=None):
    """grad_eta of :func:`bilinear_coordinates`: ``dphi`` (N,V,3), ``dpsi`` (N,4Q,3), caller's units.

    For points strictly off the quads; the rows of a point on a quad are NaN.
    """
    g = geometry if geometry is not None else QuadGeometry(vertices, quads)
    pts = g.to_unit(as_points(points, 3))
    n = pts.shape[0]
    dphi = np.empty((n, g.vertices.shape[0], 3))
    dpsi = np.empty((n, 4 * g.quads.shape[0], 3))
    tol = SURFACE_TOL * g.unit_diagonal
    _gradients_kernel(pts, g.coef, g.corners, g.roots, g.quads, tol, QUAD_TOL, 1.0 / g.scale, 1.0 / g.scale**2,
                      worker_count(), dphi, dpsi)
    return dphi, dpsi
