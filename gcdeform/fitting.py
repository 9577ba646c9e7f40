r"""Fitting: the cage pose whose deformation best produces a target, the inverse of :func:`deform`.

The deformed points are linear in the basis rows of a pose (:func:`gcdeform.deformation.deform_basis`),

.. math::

    X(P') = C\, B(P'), \qquad C = [\phi\;\psi] \in \mathbb{R}^{N \times K},
    \qquad B(P') = \begin{bmatrix} v'_i \\ s_j n'_j \end{bmatrix} \in \mathbb{R}^{K \times d},

and C does not depend on the pose. A fit minimises

.. math::

    E(P') = \frac{1}{\sum_n w_n} \sum_n w_n |X_n(P') - Y_n|^2
          + \frac{\lambda}{|\mathcal{E}|} \sum_{(i,k) \in \mathcal{E}}
            \min_{s_i, R_i} |(v'_i - v'_k) - s_i R_i (v_i - v_k)|^2
          + \frac{\mu}{V} |P' - \hat P'|^2 ,

:math:`\hat P'` a sequence's last two poses extrapolated (a constant velocity costs nothing).

**The data term in K numbers.** With :math:`W^{1/2} C = QR` (Householder, once per
bind and weights: :class:`Projection`) and :math:`Z = Q^T W^{1/2} Y`,
:math:`\sum_n w_n |X_n - Y_n|^2 = \|R B(P') - Z\|^2 + \|(I - QQ^T) W^{1/2} Y\|^2`: each
target costs one projection and every iteration works on the (K, d) system, whatever N
is. The second term is the residual no pose can reach (Y outside the range of C). The
normal equations :math:`C^T C` are never formed: they square the condition number.

**The regulariser** is as-similar-as-possible (ASAP) on each cage vertex's one ring,
the best similarity :math:`s_i R_i` eliminated exactly (an SVD per vertex). It is zero
on every similarity of the rest cage, the invariance Green coordinates have, so it
biases neither scale nor rotation. Cage vertices the data cannot see follow it alone.

**The solver** is Levenberg-Marquardt on the pose (:func:`solve_pose`): the basis's
exact derivative (:func:`face_basis_jacobian`), the similarities held for the step
(their derivative vanishes at the optimum of each), a step accepted only if it lowers
E and keeps every face above :data:`AREA_FLOOR` of its rest area without passing
through zero. Damping falls as steps succeed, so near the solution the steps are
Gauss-Newton's, quadratic for targets a pose reaches.

Everything is computed in the rest cage's unit frame (:func:`gcdeform.arrays.unit_frame`):
nothing depends on the units.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .arrays import unit_frame
from .deformation import deform_basis
from .errors import OptionError, PoseError

#: A step may not take a face below this fraction of its rest area (nor through zero area).
AREA_FLOOR = 0.1
#: Above this condition number of the data's Jacobian a fit warns: the data do not determine the pose.
CONDITION_WARN = 1e6
#: A cage vertex whose columns of the data's Jacobian are below this fraction of the largest is unobserved.
UNOBSERVED = 1e-3
#: The default regularisation weight lambda (measured: bench/NOTES.md, "fit").
DEFAULT_REGULARIZE = 1e-2
#: A surface fit's share of point-to-point beside point-to-plane (:func:`plane_system`).
SURFACE_POINT = 0.1
#: A surface fit's limit of rounds of closest points.
SURFACE_ROUNDS = 100


# ---------------------------------------------------------------------------------------------- the model

def face_basis_jacobian(rest_vertices, faces, deformed_vertices):
    r"""The derivative of each face's basis row :math:`g_j = s_j n'_j` by its corners: (T, 3, 3, 3).

    With u', v' the deformed edges :math:`p_1 - p_0`, :math:`p_2 - p_0`, :math:`c = u' \times v'`,
    :math:`n = c / |c|`, and uu, uv, vv, A the rest edges' Gram entries and the rest area,

    .. math::

        \frac{\partial s}{\partial u'} = \frac{vv\,u' - uv\,v'}{8 A^2 s}, \quad
        \frac{\partial s}{\partial v'} = \frac{uu\,v' - uv\,u'}{8 A^2 s}, \quad
        \frac{\partial n}{\partial u'} = -\frac{(I - nn^T)[v']_\times}{|c|}, \quad
        \frac{\partial n}{\partial v'} = \frac{(I - nn^T)[u']_\times}{|c|},

    and :math:`\partial g = n\, \partial s^T + s\, \partial n`; the corners' derivatives are
    :math:`-\partial_{u'} - \partial_{v'}`, :math:`\partial_{u'}`, :math:`\partial_{v'}`.
    In 2D :math:`g_j = \mathrm{rot}(e'_j) / |e_j|` is linear in the pose (rot(x, y) = (y, -x)).

    Parameters
    ----------
    rest_vertices : (V, d) array_like
    faces : (T, 3) or (E, 2) array_like of int
    deformed_vertices : (V, d) array_like

    Returns
    -------
    (T, d, c, d) ndarray
        ``D[j, a, k, b] = d g_{j,a} / d p_{k,b}`` for corner k of face j (c = 3 corners, 2 in 2D).

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> face_basis_jacobian(v, f, 2 * v).shape
    (12, 3, 3, 3)
    """
    rest = np.asarray(rest_vertices, dtype=np.float64)
    x = np.asarray(deformed_vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if f.shape[1] == 2:
        e = np.linalg.norm(rest[f[:, 1]] - rest[f[:, 0]], axis=1)
        rot = np.array([[0.0, 1.0], [-1.0, 0.0]])
        d = np.zeros((len(f), 2, 2, 2))
        d[:, :, 1, :] = rot / e[:, None, None]
        d[:, :, 0, :] = -d[:, :, 1, :]
        return d
    u0, v0 = rest[f[:, 1]] - rest[f[:, 0]], rest[f[:, 2]] - rest[f[:, 0]]
    uu, uv, vv = (np.einsum("ij,ij->i", a, b) for a, b in ((u0, u0), (u0, v0), (v0, v0)))
    area2 = 0.25 * np.einsum("ij,ij->i", np.cross(u0, v0), np.cross(u0, v0))  # A^2
    u, w = x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]
    c = np.cross(u, w)
    cn = np.linalg.norm(c, axis=1)
    n = c / cn[:, None]
    num = np.einsum("ij,ij->i", u, u) * vv - 2.0 * np.einsum("ij,ij->i", u, w) * uv + np.einsum("ij,ij->i", w, w) * uu
    s = np.sqrt(np.maximum(num, 0.0) / (8.0 * area2))
    ds_u = (vv[:, None] * u - uv[:, None] * w) / (8.0 * area2 * s)[:, None]
    ds_w = (uu[:, None] * w - uv[:, None] * u) / (8.0 * area2 * s)[:, None]
    proj = np.eye(3) - n[:, :, None] * n[:, None, :]
    dn_u = -proj @ _cross_matrix(w) / cn[:, None, None]
    dn_w = proj @ _cross_matrix(u) / cn[:, None, None]
    dg_u = n[:, :, None] * ds_u[:, None, :] + s[:, None, None] * dn_u
    dg_w = n[:, :, None] * ds_w[:, None, :] + s[:, None, None] * dn_w
    return np.stack([-dg_u - dg_w, dg_u, dg_w], axis=2)


def _cross_matrix(a):
    """[a]_x (..., 3, 3): [a]_x b = a x b."""
    z = np.zeros(a.shape[:-1])
    return np.stack([np.stack([z, -a[..., 2], a[..., 1]], -1), np.stack([a[..., 2], z, -a[..., 0]], -1),
                     np.stack([-a[..., 1], a[..., 0], z], -1)], -2)


@dataclass
class PoseModel:
    """The map from a pose to its basis rows, in the rest cage's unit frame, and its derivative.

    rest   : (V, d) unit-frame rest cage
    faces  : (T, 3) triangles (of the split) or (E, 2) edges; None for vertex-only coordinates (MVC)
    split  : :class:`gcdeform.polygons.CageSplit` or None
    edges  : (M, 2) the cage's edges (of its polygons), for the regulariser
    surface: (S, 3) triangles over :meth:`points` for the area barrier (or the 2D edges)
    """

    rest: np.ndarray
    faces: np.ndarray | None
    split: object
    edges: np.ndarray
    surface: np.ndarray
    _rest_size: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self._rest_size = _cell_size(self.surface_points(self.rest), self.surface)
        if self.faces is not None:  # (c, T, V): corner k of face j as a combination of the vertices
            onehot = np.eye(len(self.points(self.rest)))[self.faces.T]  # (c, T, V + centres)
            centres = None if self.split is None else self.split.centres
            nv = len(self.rest)
            fold = onehot[..., :nv] if centres is None else \
                onehot[..., :nv] + onehot[..., nv:] @ np.asarray(centres.matrix.todense())
            self._corners = np.ascontiguousarray(fold)

    @property
    def dim(self):
        return self.rest.shape[1]

    @property
    def columns(self):
        """K, the basis rows (the columns of C)."""
        if self.faces is None:
            return len(self.rest)
        quads = 0 if self.split is None or self.split.quads is None else 4 * len(self.split.quads)
        return len(self.rest) + len(self.faces) + quads

    def points(self, x):
        """The pose's vertices, then a split4 cage's centres."""
        centres = None if self.split is None else self.split.centres
        return x if centres is None else centres.points(x)

    def surface_points(self, x):
        c = self.split.centre_split.centres if self._bilinear else (None if self.split is None else self.split.centres)
        return x if c is None else c.points(x)

    @property
    def _bilinear(self):
        return self.split is not None and self.split.quads is not None and len(self.split.quads) > 0

    def basis(self, x):
        """B(x), (K, d)."""
        if self.faces is None:
            return x.copy()
        return deform_basis(self.rest, x, self.faces, self.split)

    def jacobian(self, x):
        """dB/dx as a dense (K, d, V, d) array."""
        nv, d = self.rest.shape
        jac = np.zeros((self.columns, d, nv, d))
        jac[np.arange(nv), :, np.arange(nv), :] = np.eye(d)
        jac[nv:] = self.face_jacobian(x)
        return jac

    def face_jacobian(self, x):
        """The faces' rows of dB/dx (K - V, d, V, d): the vertices' rows are the identity."""
        nv, d = self.rest.shape
        if self.faces is None:
            return np.zeros((0, d, nv, d))
        dface = face_basis_jacobian(self.points(self.rest), self.faces, self.points(x))  # (T, d, c, d)
        t, c = len(self.faces), self.faces.shape[1]
        # sum over the corners k of D[t, a, k, b] corner_k[t, v]: one batched product per face
        rows = np.matmul(dface.transpose(0, 1, 3, 2).reshape(t, d * d, c), self._corners.transpose(1, 0, 2))
        rows = rows.reshape(t, d, d, nv).transpose(0, 1, 3, 2)
        if self._bilinear:
            rows = np.concatenate([rows, self._quad_jacobian(x)])
        return rows

    def _quad_jacobian(self, x, rel=1e-5):
        """The bilinear rows' derivative (4Q, 3, V, 3) by central differences on each quad's corners.

        Each quad's four rows depend on its own corners only; all quads are perturbed at once in a cage
        of their corners alone. The truncation error is O(h^2) ~ 1e-10 of the rows: it slows Gauss-Newton's
        last step, it does not move the solution (the residual is exact).
        """
        from .kernels.bilinear import corner_normals, stretch_factors

        q = self.split.quads
        nq = len(q)
        local = np.arange(4 * nq).reshape(nq, 4)
        rest = self.rest[q].reshape(-1, 3)

        def rows(corners):
            v = corners.reshape(-1, 3)
            return stretch_factors(rest, v, local)[..., None] * corner_normals(v, local)  # (Q, 4, 3)

        corners = x[q]  # (Q, 4, 3)
        h = rel * np.abs(corners - corners.mean(axis=1, keepdims=True)).max(axis=(1, 2))[:, None]
        out = np.zeros((nq, 4, 3, len(x), 3))
        for k in range(4):
            for b in range(3):
                plus, minus = corners.copy(), corners.copy()
                plus[:, k, b] += h[:, 0]
                minus[:, k, b] -= h[:, 0]
                diff = (rows(plus) - rows(minus)) / (2.0 * h[:, :, None])  # (Q, 4, 3)
                np.add.at(out, (np.arange(nq), slice(None), slice(None), q[:, k], b), diff)
        return out.reshape(4 * nq, 3, len(x), 3)

    def sizes(self, x):
        """Signed sizes of the barrier's cells: areas (3D, with their normals) or lengths (2D)."""
        return _cell_size(self.surface_points(x), self.surface)

    def admissible(self, x_new, x_old):
        """Whether a step keeps every cell above AREA_FLOOR of its rest size (or above its current size
        where it is lower already) without passing through zero (a normal turned over)."""
        new, old = self.sizes(x_new), self.sizes(x_old)
        if self.dim == 2:
            ratio_new, ratio_old = new / self._rest_size, old / self._rest_size
        else:
            ratio_new = np.linalg.norm(new, axis=1) / np.linalg.norm(self._rest_size, axis=1)
            ratio_old = np.linalg.norm(old, axis=1) / np.linalg.norm(self._rest_size, axis=1)
            if np.any(np.einsum("ij,ij->i", new, old) <= 0.0):
                return False
        return bool(np.all(ratio_new >= np.minimum(AREA_FLOOR, ratio_old)))

    def area_ratios(self, x):
        """Each barrier cell's size over its rest size (3D: area; 2D: length)."""
        s = self.sizes(x)
        if self.dim == 2:
            return s / self._rest_size
        return np.linalg.norm(s, axis=1) / np.linalg.norm(self._rest_size, axis=1)


def _cell_size(points, cells):
    if cells.shape[1] == 2:
        return np.linalg.norm(points[cells[:, 1]] - points[cells[:, 0]], axis=1)
    return 0.5 * np.cross(points[cells[:, 1]] - points[cells[:, 0]], points[cells[:, 2]] - points[cells[:, 0]])


def pose_model(rest_vertices, faces, split=None, kind="green"):
    """A :class:`PoseModel` for a bind: the rest cage (in its units), its faces (as bound), split and kind.

    Returns the model and the unit frame ``(center, scale)`` it works in.
    """
    rest = np.asarray(rest_vertices, dtype=np.float64)
    center, scale = unit_frame(rest)
    unit = (rest - center) / scale
    f = np.asarray(faces, dtype=np.int64)
    if f.shape[1] == 2:
        edges, surface = f, f
    else:
        polygons = split.polygons if split is not None else list(f)
        edges = polygon_edges(polygons)
        surface = split.centre_split.faces if split is not None and split.quads is not None and len(split.quads) \
            else f
    return PoseModel(unit, None if kind == "mvc" else f, split, edges, np.asarray(surface, dtype=np.int64)), \
        (center, scale)


def polygon_edges(polygons):
    """The unique undirected edges (M, 2) of polygons (sequences of vertex indices)."""
    pairs = [np.stack([np.asarray(p), np.roll(np.asarray(p), -1)], axis=1) for p in polygons]
    e = np.sort(np.concatenate(pairs), axis=1)
    return np.unique(e, axis=0)


# ---------------------------------------------------------------------------------------------- the data

class Projection:
    """The data term of a fit reduced to K numbers per coordinate: ``W^{1/2} C = Q R`` (Householder).

    Parameters
    ----------
    c : (N, K) ndarray
        The coordinates in the unit frame (:func:`unit_columns`), rows scaled by the square roots of the
        weights. Factored once. Up to :data:`EXPLICIT_Q` entries by numpy, Q formed by its reflectors;
        beyond, with C's columns scaled to unit norm, R by LAPACK's ``geqrf`` (scipy) and
        :math:`Q = C R^{-1}` by one triangular solve, a third of the time of forming Q from the reflectors,
        orthogonal to the scaled R's condition number times the rounding unit (a target projected with a
        second pass where that exceeds 1e4). A target then costs one pass over Q (:meth:`project`), and its
        residuals one more (:meth:`residuals`).

    Attributes
    ----------
    r : (min(N, K), K) ndarray
        The triangular factor.
    q : (N, min(N, K)) ndarray
        The orthogonal factor.
    """

    #: Up to this many entries of C, Q from numpy's Householder reflectors (no scipy to load: a small job).
    EXPLICIT_Q = 4_000_000

    def __init__(self, c):
        c = np.asarray(c, dtype=np.float64)
        self.shape = c.shape
        if c.size <= self.EXPLICIT_Q or c.shape[0] < c.shape[1]:
            with _blas().limit(limits=1, user_api="blas"):  # BLAS threads on a small QR: slower, and much
                self.q, self.r = np.linalg.qr(c, mode="reduced")  # slower beside another busy process
            return
        from scipy.linalg import blas, qr

        norms = np.linalg.norm(c, axis=0)
        norms[norms == 0] = 1.0
        cs = c / norms  # columns of unit norm: C = Cs D, and R = Rs D with Rs better conditioned
        rs = qr(cs, mode="r", check_finite=False, overwrite_a=False)[0][: c.shape[1]]
        diag = np.abs(np.diag(rs))
        if diag.min() <= 1e-10 * diag.max():  # rank deficient (rows weighted to 0): Q from the reflectors
            self.q, self.r = np.linalg.qr(c, mode="reduced")
            return
        self.r = rs * norms
        # Rs^T Q^T = Cs^T, with Cs^T the Fortran view of Cs: Q^T comes out Fortran-ordered, Q C-ordered
        self.q = blas.dtrsm(1.0, rs, cs.T, side=0, lower=0, trans_a=1, overwrite_b=True).T
        # Q^T y errs by cond(Rs) eps |y|: beyond 1e4 (1e-12), a second pass on y - Q Z corrects it
        kappa = float(np.linalg.cond(rs))
        self.refine = kappa > 1e4
        self.accuracy = 16 * np.finfo(np.float64).eps * (1.0 if self.refine else kappa)

    refine = False
    #: The relative error of a projected target (Householder's, or Q = C R^-1's: its condition times eps).
    accuracy = 16 * np.finfo(np.float64).eps

    def project(self, y):
        """``Z = Q^T y`` (k, d) for targets (N, d) already scaled by the weights' roots (with Q = C R^-1 of a
        condition number above 1e3, plus ``Q^T (y - Q Z)``: then as accurate as Householder's)."""
        y = np.asarray(y, dtype=np.float64)
        z = self.q.T @ y
        if self.refine:
            z += self.q.T @ (y - self.q @ z)
        return z

    def residuals(self, y, rb, z):
        """``(fit, outside)``: ``y - Q R B`` (N, d) for a fit's ``rb = R B``, and ``|y - Q Z|^2``, the part of y
        no pose reaches, both from one pass over Q."""
        both = self.q @ np.hstack([rb, z])
        d = y.shape[1]
        return y - both[:, :d], float(np.sum((y - both[:, d:]) ** 2))


def tsqr(chunks, width):
    """R of the QR factorisation of the rows of ``chunks`` (each (n_i, width)), one chunk at a time.

    ``R_{i+1} = qr([R_i; A_i])``: the triangular factor of the whole, as stable as Householder on the whole
    (TSQR), in memory of one chunk. Augmented with targets, ``[C | Y]`` gives ``R``, ``Z = Q^T Y`` and
    the unreachable residual in its last rows: :func:`split_augmented`.
    """
    r = np.zeros((0, width))
    for a in chunks:
        r = np.linalg.qr(np.vstack([r, np.asarray(a, dtype=np.float64)]), mode="r")
    return r


def split_augmented(r, k):
    """``(R, Z, outside (d,))`` from the R factor of ``[C | Y]`` (k columns of C): Z its rows' Y part, and
    each target column's unreachable squared residual."""
    return r[:k, :k], r[:k, k:], np.sum(r[k:, k:] ** 2, axis=0)


# ---------------------------------------------------------------------------------------------- the prior

def best_similarities(rest_edges, edges, owner, n, dim):
    """Per vertex i the best :math:`s_i R_i` taking its rest edges to its posed ones (ASAP), (n, d, d).

    ``rest_edges``, ``edges`` (M, d) the edges of (i, k) pairs, ``owner`` (M,) their i. The rotation is
    the polar factor of :math:`M_i = \\sum_k e'_{ik} e_{ik}^T` (det +1), and
    :math:`s_i = \\mathrm{tr}(R_i^T M_i) / \\sum_k |e_{ik}|^2`, clamped at 0.
    """
    m = np.zeros((n, dim, dim))
    np.add.at(m, owner, edges[:, :, None] * rest_edges[:, None, :])
    norm = np.zeros(n)
    np.add.at(norm, owner, np.einsum("ij,ij->i", rest_edges, rest_edges))
    u, sig, vt = np.linalg.svd(m)
    sign = np.sign(np.linalg.det(u @ vt))
    sign[sign == 0] = 1.0
    u[:, :, -1] *= sign[:, None]
    sig[:, -1] *= sign
    rot = u @ vt
    s = np.maximum(sig.sum(axis=1), 0.0) / np.where(norm > 0, norm, 1.0)
    return s[:, None, None] * rot


@dataclass
class Prior:
    """The ASAP regulariser's fixed parts: the directed one-ring pairs (i, k) and their rest edges."""

    pairs: np.ndarray  # (M, 2)
    rest_edges: np.ndarray  # (M, d)
    n: int

    @classmethod
    def of(cls, model):
        e = model.edges
        pairs = np.concatenate([e, e[:, ::-1]])
        return cls(pairs, model.rest[pairs[:, 0]] - model.rest[pairs[:, 1]], len(model.rest))

    def residual(self, x):
        """The residuals (M, d) with each vertex's best similarity."""
        edges = x[self.pairs[:, 0]] - x[self.pairs[:, 1]]
        sr = best_similarities(self.rest_edges, edges, self.pairs[:, 0], self.n, x.shape[1])
        return edges - np.einsum("mab,mb->ma", sr[self.pairs[:, 0]], self.rest_edges)

    def jacobian(self, dim):
        """d residual / d x with the similarities held (M*d, V*d): exact for the gradient, since each
        similarity minimises its vertex's term."""
        m = len(self.pairs)
        j = np.zeros((m, dim, self.n, dim))
        eye = np.eye(dim)
        j[np.arange(m), :, self.pairs[:, 0], :] += eye
        j[np.arange(m), :, self.pairs[:, 1], :] -= eye
        return j.reshape(m * dim, self.n * dim)


# ---------------------------------------------------------------------------------------------- the solve

@dataclass
class FitReport:
    """How one fit went (the unit frame's lengths; the caller converts them).

    x          : (V, d) the pose in the unit frame
    iterations : accepted steps
    energy     : E at the solution
    data       : the data term's weighted squared residual (with the unreachable part)
    condition  : the condition number of the data's Jacobian at the solution (inf: rank deficient)
    unobserved : cage vertices the data cannot see (their Jacobian columns below UNOBSERVED of the largest)
    converged  : the stopping test passed (not the iteration limit, not the area floor)
    blocked    : the fit ended against the area floor: no step that keeps every face above it lowers E
    rounds     : a surface fit's rounds of closest points (0 for other fits)
    """

    x: np.ndarray
    iterations: int
    energy: float
    data: float
    condition: float
    unobserved: np.ndarray
    converged: bool
    blocked: bool = False
    rounds: int = 0  # a surface fit's rounds of closest points


def similarity_start(points, targets, weights=None):
    """The best similarity ``y ~ s R p + t`` (weighted Umeyama) of points (n, d) to targets: ``(s R, t)``."""
    p = np.asarray(points, dtype=np.float64)
    y = np.asarray(targets, dtype=np.float64)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mp, my = w @ p, w @ y
    a, b = p - mp, y - my
    cov = (b * w[:, None]).T @ a
    u, sig, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(u @ vt)) or 1.0
    u[:, -1] *= sign
    sig[-1] *= sign
    var = float(w @ np.einsum("ij,ij->i", a, a))
    s = max(float(sig.sum()) / var, 0.0) if var > 0 else 1.0
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh((b * w[:, None]).T @ b)[::-1], 0.0))  # the targets' extents
    if spread[-2 if len(spread) > 2 else -1] <= 1e-6 * max(float(spread[0]), 1e-300) or spread[0] == 0:
        s = 0.0  # the targets lie on a line (or a point): no similarity of a solid is near them
    sr = s * (u @ vt)
    return sr, my - sr @ mp


def solve_pose(model, r, z, x0, *, lam=DEFAULT_REGULARIZE, weight_sum=1.0, outside=0.0, fixed=None,
               previous=None, temporal=0.0, max_iterations=100, tol=1e-13, stall=None, noise=0.0):
    r"""Minimise E (the module's) over the pose by Levenberg-Marquardt: a :class:`FitReport`.

    Parameters
    ----------
    model : PoseModel
    r : (k, K) ndarray
        The triangular factor of the (weighted) coordinates, :class:`Projection`.
    z : (k, d) ndarray
        The projected targets.
    x0 : (V, d) ndarray
        The start, in the unit frame.
    lam : float
        lambda, the regulariser's weight.
    weight_sum : float
        :math:`\sum_n w_n`, the data term's normaliser.
    outside : float
        The unreachable squared residual (added to the energy reported).
    fixed : (V,) bool ndarray, optional
        Vertices held where x0 has them.
    previous : (V, d) ndarray, optional
        The previous frame's pose, for ``temporal`` mu.
    max_iterations : int
    tol : float
        The step size (unit frame) below which an undamped step ends the fit.
    stall : float, optional
        Give up (not converged) once a step after the second lowers E by less than this factor: for a
        trial that only a quadratically converging fit passes.
    noise : float
        The RMS rounding of the targets in the unit frame: an energy below its square is fitted.

    A trial step that would take a face below :data:`AREA_FLOOR` of its rest area is halved up to four
    times before the damping rises. A fit that ends against that floor (no admissible step lowers E) is
    ``blocked`` and not ``converged``.
    """
    with _blas().limit(limits=1, user_api="blas"):  # small matrices: BLAS's threads cost more than they give
        return _solve_pose(model, r, z, x0, lam, weight_sum, outside, fixed, previous, temporal, max_iterations,
                           tol, stall, noise)


@functools.cache
def _blas():
    """threadpoolctl's controller, made once (each new one inspects every loaded library)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _solve_pose(model, r, z, x0, lam, weight_sum, outside, fixed, previous, temporal, max_iterations, tol, stall,
                noise):
    nv, d = x0.shape
    free = np.ones(nv, bool) if fixed is None else ~np.asarray(fixed, bool)
    cols = np.repeat(free, d)
    prior = Prior.of(model) if lam > 0 else None
    wr = np.sqrt(lam / len(prior.pairs)) if prior is not None else 0.0
    jr = wr * prior.jacobian(d)[:, cols] if prior is not None else None
    wd = 1.0 / np.sqrt(weight_sum)
    wt = np.sqrt(temporal / nv) if previous is not None and temporal > 0 else 0.0
    coupled = r.shape[1] == model.columns * d and z.ndim == 1  # r acts on B's rows and columns together

    def data_residual(x):
        b = model.basis(x)
        return r @ b.ravel() - z if coupled else (r @ b - z).ravel()

    def residuals(x):
        """The residuals, each vertex's similarity at its optimum."""
        parts = [wd * data_residual(x)]
        if prior is not None:
            parts.append(wr * prior.residual(x).ravel())
        if wt:
            parts.append(wt * (x - previous).ravel())
        return np.concatenate(parts)

    def data_jacobian(x):
        if coupled:
            return (r @ model.jacobian(x).reshape(-1, nv * d))[:, cols] * wd
        jf = model.face_jacobian(x)  # R's vertex columns times the identity rows, then its face columns
        jd = np.zeros((len(r), d, nv, d)) if not len(jf) else (r[:, nv:] @ jf.reshape(len(jf), -1)).reshape(
            len(r), d, nv, d)
        for a in range(d):
            jd[:, a, :, a] += r[:, :nv]
        return jd.reshape(-1, nv * d)[:, cols] * wd

    # the step's normal equations (the pose's unknowns, not N): their rounding slows the last step at worst;
    # the solution is that of the residuals, evaluated exactly. The prior's and the frames' parts are constant.
    n_data = r.shape[0] * (1 if coupled else d)
    h_fixed = np.zeros((int(cols.sum()),) * 2)
    if jr is not None:
        h_fixed += jr.T @ jr
    if wt:
        h_fixed += wt**2 * np.eye(len(h_fixed))

    def normal_equations(jd, res):
        g = jd.T @ res[:n_data]
        rest = res[n_data:]
        if jr is not None:
            g += jr.T @ rest[: len(jr)]
            rest = rest[len(jr):]
        if wt:
            g += wt * rest[cols]
        hd = jd.T @ jd
        return hd, hd + h_fixed, g

    x = x0.copy()
    res = residuals(x)
    energy = float(res @ res)
    # rounding's floor: a residual of 1e-14 of the projected targets' size (they sum sqrt(N) points' worth),
    # or the targets' own rounding
    tiny = max(1e-28 * float(np.sum(z**2)) / weight_sum, noise**2)
    damping, iterations, converged, hd, blocked = 1e-4, 0, False, None, False
    while iterations < max_iterations:
        if energy <= tiny:  # the residual is rounding: nothing left to fit
            converged = True
            break
        jd = data_jacobian(x)
        hd, h, g = normal_equations(jd, res)
        scale = np.maximum(np.diag(h), 1e-300)
        improved = walled = False
        while damping < 1e12 and not improved:
            full = _damped_step(h, g, damping * scale)
            for step in (full * 0.5**j for j in range(5)):  # against the area floor: shorter, same way
                trial = x.copy()
                trial[free] += step.reshape(-1, d)
                if not model.admissible(trial, x):
                    walled = True
                    continue
                res_t = residuals(trial)
                e_t = float(res_t @ res_t)
                improved = bool(np.isfinite(e_t) and e_t < energy)
                break
            if not improved:
                damping *= 10.0
        if not improved:  # no admissible step lowers E, however short: a minimum, or the area floor's wall
            blocked = walled and bool(model.area_ratios(x).min(initial=np.inf) <= 1.5 * AREA_FLOOR)
            converged = not blocked
            break
        size = float(np.abs(step).max())
        gain = energy - e_t
        x, res, energy = trial, res_t, e_t
        iterations += 1
        undamped = damping <= 1e-6
        damping = max(damping / 10.0, 1e-15)
        if undamped and (size <= tol or gain <= 1e-10 * energy):
            converged = True
            break
        if stall is not None and iterations >= 2 and energy > tiny and gain < (1.0 - 1.0 / stall) * (gain + energy):
            break  # lowered by less than the factor stall: not a zero-residual problem converging
    if hd is None:  # no step taken: the data's Jacobian where the fit stands
        jd = data_jacobian(x)
        hd = jd.T @ jd
    # conditioning from the last linearisation (the step from it is below tol): the singular values' squares
    ev = np.linalg.eigvalsh(hd) if hd.size else np.zeros(0)
    rank_full = n_data >= len(hd) and len(ev) and ev[0] > 1e-30 * ev[-1]
    condition = float(np.sqrt(ev[-1] / ev[0])) if rank_full else float("inf")
    unobserved = _unobserved(hd, condition, free, d)
    data = float(wd**2 * np.sum(data_residual(x) ** 2) * weight_sum) + outside
    return FitReport(x, iterations, energy + outside / weight_sum, data, condition, unobserved, converged,
                     blocked)


def _unobserved(hd, condition, free, d):
    """The free vertices the data cannot see, from the data's Gram matrix ``hd`` over their coordinates:
    those whose columns are below :data:`UNOBSERVED` of the largest, or, where the condition number exceeds
    CONDITION_WARN, that carry more than a tenth of the directions the data leave undetermined (eigenvalues
    below the largest over CONDITION_WARN squared)."""
    nv = len(free)
    if not hd.size:
        return np.flatnonzero(free)
    seen = np.zeros(nv)
    seen[free] = np.sqrt(np.diag(hd).reshape(-1, d).sum(axis=1))
    blind = np.zeros(nv)
    if condition > CONDITION_WARN:
        ev, vec = np.linalg.eigh(hd)
        null = ev < ev[-1] / CONDITION_WARN**2
        blind[free] = np.sum(vec[:, null] ** 2, axis=1).reshape(-1, d).sum(axis=1)
    return np.flatnonzero(free & ((seen < UNOBSERVED * seen.max()) | (blind > 0.1)))


def _damped_step(h, g, diag):
    """The Levenberg-Marquardt step: ``(H + diag(diag)) s = -g`` (least squares if singular)."""
    m = h + np.diag(diag)
    try:
        return np.linalg.solve(m, -g)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(m, -g, rcond=None)[0]


def check_regularize(lam):
    if not (np.isfinite(lam) and lam >= 0):
        raise OptionError(f"regularize must be a number >= 0, got {lam}")
    return float(lam)


# ---------------------------------------------------------------------------------------------- a bind's fits

@dataclass
class Fit:
    """One target's fit, in the caller's units.

    pose        : (V, d) the fitted cage
    report      : :class:`FitReport` (unit frame)
    regularize  : the lambda used (``"auto"`` chose 0 or :data:`DEFAULT_REGULARIZE`)
    rms, max    : the residual |X - Y| over the target's points, RMS and largest, as fractions of ``diagonal``
    unreachable : the RMS of the part of the target no pose reaches, a fraction of ``diagonal``
    min_area    : the smallest face area (2D: edge length) over its rest value
    """

    pose: np.ndarray
    report: FitReport
    regularize: float
    rms: float
    max: float
    unreachable: float
    min_area: float


class Fitter:
    """Fits of a bind's points to targets: the model and the data term's factorisation, made once.

    Parameters
    ----------
    model, frame : from :func:`pose_model`
    phi, psi : (N, V), (N, K - V) the coordinates of the points the targets give positions for
    diagonal : float
        The length the residuals are reported as fractions of (the bound mesh's bounding-box diagonal).
    weights : (N,) array_like, optional
        Per-point weights >= 0 of the data term.

    The projection is computed when first needed (:class:`Projection`: LAPACK's Householder QR,
    Q kept as reflectors): then a target costs one product Q^T Y of N x K x d, and each iteration
    works on (K, d) numbers.
    """

    def __init__(self, model, frame, phi, psi, diagonal, weights=None):
        self.model, (self.center, self.scale) = model, frame
        self.sums = np.asarray(phi).sum(axis=1)
        self.c = unit_columns(phi, psi, model, self.scale)
        self.w = None if weights is None else np.asarray(weights, dtype=np.float64)
        self.diagonal = float(diagonal)
        self._projection = None

    @property
    def projection(self):
        if self._projection is None:
            c = self.c if self.w is None else self.c * np.sqrt(self.w)[:, None]
            self._projection = Projection(c)
        return self._projection

    def to_unit(self, y):
        return (np.asarray(y, dtype=np.float64) - self.sums[:, None] * self.center) / self.scale

    def positions(self, x):
        """The points' positions (N, d) for a unit-frame pose x."""
        return self.sums[:, None] * self.center + self.scale * (self.c @ self.model.basis(x))

    def start(self, points, targets):
        """The best similarity of the points to the targets, applied to the rest cage (unit frame); a
        :class:`PoseError` if the targets collapse (the similarity's scale below 1e-6)."""
        sr, t = similarity_start(points, targets, self.w)
        if np.linalg.norm(sr, 2) < 1e-6:
            raise PoseError("the target collapses to a point or a line (its best similarity to the bound points "
                            "has a scale below 1e-6): no cage pose is near it")
        rest = self.center + self.scale * self.model.rest
        return (rest @ sr.T + t - self.center) / self.scale

    def fit(self, y, x0, *, regularize="auto", fixed=None, previous=None, temporal=0.0, max_iterations=100):
        """Fit one target (N, d) from the unit-frame start x0, or from the best of a list of starts (the one
        whose deformation comes closest to the target): a :class:`Fit`."""
        y = np.asarray(y, dtype=np.float64)
        root = None if self.w is None else np.sqrt(self.w)[:, None]
        yu = self.to_unit(y) if root is None else self.to_unit(y) * root
        p = self.projection
        z = p.project(yu)
        if isinstance(x0, list):
            x0 = min(x0, key=lambda x: float(np.sum((p.r @ self.model.basis(x) - z) ** 2)))
        wsum = float(len(yu) if self.w is None else self.w.sum())
        rep, lam = solve_target(self.model, p.r, z, x0, outside=0.0, weight_sum=wsum, regularize=regularize,
                                fixed=fixed, previous=previous, temporal=temporal, max_iterations=max_iterations,
                                beyond=lambda: float(np.sum((yu - p.q @ z) ** 2)),  # one pass, if asked
                                noise=max(target_noise(y, self.center, self.scale),
                                          p.accuracy * float(np.sqrt(np.sum(z**2) / wsum))))
        res, outside = p.residuals(yu, p.r @ self.model.basis(rep.x), z)
        if root is not None:  # the residuals unweighted, where a weight leaves any
            res = self.to_unit(y) - self.c @ self.model.basis(rep.x)
        rep.data += outside
        rep.energy += outside / wsum
        err = self.scale * np.linalg.norm(res, axis=1)
        w = np.ones(len(err)) if self.w is None else self.w
        return Fit(pose=self.center + self.scale * rep.x, report=rep, regularize=lam,
                   rms=float(np.sqrt(np.sum(w * err**2) / wsum)) / self.diagonal,
                   max=float(err[w > 0].max(initial=0.0)) / self.diagonal,  # over the points that count
                   unreachable=float(np.sqrt(outside / wsum)) * self.scale / self.diagonal,
                   min_area=float(self.model.area_ratios(rep.x).min(initial=np.inf)))

    def fit_surface(self, surface, x0, *, regularize=DEFAULT_REGULARIZE, fixed=None, markers=None,
                    anneal=False, point=SURFACE_POINT, iterations=SURFACE_ROUNDS, tol=1e-5, progress=None):
        """Fit the points onto a :class:`Surface` from the unit-frame start x0 by iterated closest points.

        Each iteration takes every point's closest point and normal on the surface, weights the pair
        (:func:`plane_weights`), and refits the pose from the last to the planes through them, with a share
        ``point`` of point-to-point and the ``markers`` (a :class:`Fitter` of their rows, and their targets)
        held (:func:`plane_system`), until no point moves by more than ``tol`` of the diagonal, or the RMS
        distance has fallen by less than 0.1% in 5 iterations (ICP's slow tail). With ``anneal`` (a
        start that knows nothing of the target: the rest pose) the prior starts stiff, lambda = 1, and halves
        each iteration down to ``regularize`` (non-rigid ICP's annealing): the start then moves as a whole
        before it bends. Returns
        ``(Fit, distances)``: the fit, with ``rms``/``max`` the points' distances to the surface.
        """
        lam = DEFAULT_REGULARIZE if regularize == "auto" else check_regularize(regularize)
        x = x0
        positions = self.positions(x)
        held, history, converged, steps = None, [], False, 0
        for i in range(iterations):
            stiff = max(lam, 0.5**i) if anneal else lam
            q, m, dist = surface.closest(positions)
            w = plane_weights(q - positions, m, dist, self.diagonal)
            if self.w is not None:
                w = w * self.w
            wsum = float(w.sum())
            if markers is not None:  # all markers together weigh as much as the surface
                fm, goal = markers
                held = (fm.c, fm.to_unit(goal), np.full(len(goal), wsum / len(goal)))
            r, z, const = plane_system(self.c, m, self.to_unit(q), w, point=point, markers=held)
            rep = solve_pose(self.model, r, z, x, lam=stiff, weight_sum=wsum * (1.0 + point), outside=const,
                             fixed=fixed, max_iterations=5)  # the pairs change: no need to converge on them
            x, steps = rep.x, steps + rep.iterations
            moved = self.positions(x)
            step = float(np.linalg.norm(moved - positions, axis=1).max())
            positions = moved
            if progress is not None:
                progress(i + 1)
            history.append(float(np.sqrt(np.mean(dist**2))))
            stalled = len(history) > 5 and history[-1] >= (1.0 - 1e-3) * history[-6]
            if stiff == lam and (step <= tol * self.diagonal or stalled):
                converged = True
                break
        _, _, dist = surface.closest(positions)
        # the outer loop's account: every inner step, and its own convergence (an inner solve of 5 steps
        # rarely converges, and need not: its pairs change)
        rep.iterations, rep.converged, rep.rounds = steps, converged, len(history)
        fit = Fit(pose=self.center + self.scale * x, report=rep, regularize=lam,
                  rms=float(np.sqrt(np.mean(dist**2))) / self.diagonal,
                  max=float(dist.max(initial=0.0)) / self.diagonal,
                  unreachable=0.0, min_area=float(self.model.area_ratios(x).min(initial=np.inf)))
        return fit, dist


def solve_target(model, r, z, x0, *, outside, weight_sum, regularize="auto", fixed=None, previous=None,
                 temporal=0.0, max_iterations=100, beyond=0.0, noise=0.0):
    """:func:`solve_pose` with ``regularize="auto"``: unregularised where a pose reproduces the target, else
    :data:`DEFAULT_REGULARIZE`. Returns ``(FitReport, lambda)``.

    A pose reproduces the target if an unregularised fit (of at most 8 steps, each after the second lowering
    E tenfold at least: a fit that reaches its target converges quadratically), well determined, leaves
    within reach no more than ``max(1e-9, 10 noise)``, or twice what lies beyond every pose's reach
    (``beyond``, its squared norm, or a function that computes it) up to 1e-6 of the target's size:
    rounding (float32, six decimals), not a deformation the cage could follow (unit frame throughout).
    The trial leaves the frames' smoothness out: a target a pose reproduces is not smoothed.
    """
    args = dict(weight_sum=weight_sum, outside=outside, fixed=fixed, noise=noise)
    smooth = dict(previous=previous, temporal=temporal)
    if regularize != "auto":
        lam = check_regularize(regularize)
        return solve_pose(model, r, z, x0, lam=lam, max_iterations=max_iterations, **args, **smooth), lam
    rep = solve_pose(model, r, z, x0, lam=0.0, max_iterations=8, stall=10.0, **args)
    reach = np.sqrt(max(rep.data - outside, 0.0) / weight_sum)
    size = np.sqrt(float(np.sum(z**2)) / weight_sum)  # the target's RMS size (its part within reach)
    bound = max(1e-9, 10.0 * noise)
    if bound < reach <= 1e-6 * size:  # then what lies beyond reach decides: a pass over Q if it must be made
        out = beyond() if callable(beyond) else beyond
        bound = max(bound, min(2.0 * np.sqrt(max(out, 0.0) / weight_sum), 1e-6 * size))
    if rep.condition < CONDITION_WARN and not len(rep.unobserved) and reach <= bound:
        if not rep.converged:  # stalled near the target: on to the rounding's floor, where it stops
            more = solve_pose(model, r, z, rep.x, lam=0.0, max_iterations=max_iterations, **args)
            more.iterations += rep.iterations
            rep = more
        rep.converged = True
        return rep, 0.0  # reproduced: nothing to smooth
    lam = DEFAULT_REGULARIZE
    return solve_pose(model, r, z, x0, lam=lam, max_iterations=max_iterations, **args, **smooth), lam


def target_noise(y, center, scale):
    """The rounding of float64 targets (N, d) in the unit frame: 4 units of the last place of the largest
    coordinate (of the targets or of the frame's centre), over the scale."""
    big = max(float(np.abs(y).max(initial=0.0)), float(np.abs(center).max(initial=0.0)))
    return 4.0 * np.finfo(np.float64).eps * big / scale


def unit_columns(phi, psi, model, scale):
    """``[phi, psi]`` in the unit frame, (n, K) float64: a face's row s n has no length (its psi is divided
    by the scale), a bilinear corner's sigma N' has the square of one (its psi multiplied by it)."""
    c = np.hstack([np.asarray(phi, dtype=np.float64), np.asarray(psi, dtype=np.float64)])
    nv, nt = np.shape(phi)[1], 0 if model.faces is None else len(model.faces)
    c[:, nv:nv + nt] /= scale
    c[:, nv + nt:] *= scale
    return c


def streamed_projections(chunks, model, frame, targets, weights=None):
    """The data terms of several targets in one pass over the coordinates, chunk by chunk (TSQR of
    ``W^{1/2} [C | Y_1 .. Y_F]``): ``(R (k, K), [(Z_f, outside_f)], sums (N,))``.

    ``chunks`` yields ``(start, stop, phi, psi)``; ``targets`` (F, N, d) in the caller's units.
    """
    center, scale = frame
    f, n, d = targets.shape
    k = model.columns
    sums = np.empty(n)
    r = np.zeros((0, k + f * d))
    for s, e, phi, psi in chunks:
        sums[s:e] = np.asarray(phi).sum(axis=1)
        y = (targets[:, s:e] - sums[None, s:e, None] * center) / scale  # (F, c, d)
        block = np.hstack([unit_columns(phi, psi, model, scale), y.transpose(1, 0, 2).reshape(e - s, f * d)])
        if weights is not None:
            block *= np.sqrt(weights[s:e])[:, None]
        r = np.linalg.qr(np.vstack([r, block]), mode="r")
    r_c, z_all, outside = split_augmented(r, k)
    kk = min(r_c.shape[0], k)
    z = z_all.reshape(len(z_all), f, d)
    return r_c[:kk], [(z[:kk, i], float(outside.reshape(f, d)[i].sum())) for i in range(f)], sums


def streamed_residuals(chunks, model, frame, targets, poses, sums):
    """``|X_f - Y_f|`` per point (F, N) for unit-frame poses (F, V, d), one pass over the coordinates."""
    center, scale = frame
    bases = [model.basis(x) for x in poses]
    err = np.empty(targets.shape[:2])
    for s, e, phi, psi in chunks:
        c = unit_columns(phi, psi, model, scale)
        for i, b in enumerate(bases):
            x = sums[s:e, None] * center + scale * (c @ b)
            err[i, s:e] = np.linalg.norm(x - targets[i, s:e], axis=1)
    return err


# ---------------------------------------------------------------------------------------------- surfaces

class Surface:
    """A target surface for closest-point queries: its triangles and a k-d tree of its vertices.

    A point's closest point is sought on the triangles around its ``k`` nearest vertices (scipy's
    cKDTree), exact wherever the closest triangle has a corner among them (a mesh of fair triangles).
    """

    def __init__(self, vertices, faces, k=8):
        from scipy.spatial import cKDTree

        self.v = np.asarray(vertices, dtype=np.float64)
        self.f = np.asarray(faces, dtype=np.int64)
        self.k = min(k, len(self.v))
        self.tree = cKDTree(self.v)
        order = np.argsort(self.f.ravel(), kind="stable")
        counts = np.bincount(self.f.ravel(), minlength=len(self.v))
        self.start = np.concatenate([[0], np.cumsum(counts)])
        self.ring = order // 3  # faces around each vertex, vertex after vertex
        self.degree = int(counts.max(initial=0))
        cross = np.cross(self.v[self.f[:, 1]] - self.v[self.f[:, 0]], self.v[self.f[:, 2]] - self.v[self.f[:, 0]])
        self.normals = cross / np.maximum(np.linalg.norm(cross, axis=1), 1e-300)[:, None]

    def closest(self, p):
        """``(points (n, 3), unit normals (n, 3), distances (n,))`` of the closest points to p (n, 3)."""
        from .arrays import closest_points_on_triangles

        _, near = self.tree.query(p, k=self.k)
        near = near.reshape(len(p), -1)
        slots = np.arange(self.degree)
        idx = self.start[near][..., None] + slots  # (n, k, degree)
        valid = slots < (self.start[near + 1] - self.start[near])[..., None]
        faces = np.where(valid, self.ring[np.minimum(idx, len(self.ring) - 1)], -1).reshape(len(p), -1)
        safe = np.maximum(faces, 0)
        tri = self.v[self.f[safe]]  # (n, m, 3, 3)
        q = closest_points_on_triangles(p[:, None, :], tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
        dist = np.linalg.norm(q - p[:, None, :], axis=-1)
        dist[faces < 0] = np.inf
        best = np.argmin(dist, axis=1)
        rows = np.arange(len(p))
        return q[rows, best], self.normals[safe[rows, best]], dist[rows, best]


def plane_weights(offset, normals, dist, diagonal):
    """Robust weights of closest-point pairs: 0 where the closest point is not a foot of the normal (it lies
    on an edge or the border of the surface: ``|m . (q - x)| < 0.95 |q - x|``), else Geman-McClure's of
    the distance, of scale 2.5 x the median distance of the pairs kept."""
    along = np.abs(np.einsum("ij,ij->i", offset, normals))
    keep = along >= 0.95 * dist
    if not keep.any():
        return np.ones(len(dist))
    scale = max(2.5 * float(np.median(dist[keep])), 1e-9 * diagonal)
    return keep / (1.0 + (dist / scale) ** 2) ** 2


def plane_system(c, normals, targets, weights, *, point=0.0, markers=None, rows=8192):
    r"""Closest-point data as a square system on the basis: ``(R, z, const)`` with

    .. math::

        \sum_n w_n \left[(m_n \cdot (C_n B - y_n))^2 + \beta |C_n B - y_n|^2\right]
        + \sum_k u_k |C_k B - y_k|^2 = |R\,\mathrm{vec}(B) - z|^2 + \mathrm{const},

    point-to-plane, a share ``point`` = beta of point-to-point (which keeps the points from sliding
    along the surface without end), and ``markers`` ``(C_k, y_k, u_k)`` held point to point.
    With :math:`G_n = C_n \otimes m_n^T` (a row of K d), :math:`H = \sum w_n G_n^T G_n + (\beta C^T W C
    + C_k^T U C_k) \otimes I = R^T R` (Cholesky, with a ridge of 1e-12 of its mean diagonal: sliding
    along a plane leaves H singular without beta) and :math:`z = R^{-T} g`. ``rows`` points at a time.
    """
    n, k = c.shape
    d = normals.shape[1]
    h = np.zeros((k * d, k * d))
    g = np.zeros(k * d)
    gram, cross = np.zeros((k, k)), np.zeros((k, d))
    total = 0.0
    for s in range(0, n, rows):
        e = min(n, s + rows)
        cw = c[s:e] * weights[s:e, None]
        sw = np.sqrt(weights[s:e])
        gm = (c[s:e, :, None] * normals[s:e, None, :]).reshape(e - s, k * d) * sw[:, None]
        rhs = sw * np.einsum("ij,ij->i", normals[s:e], targets[s:e])
        h += gm.T @ gm
        g += gm.T @ rhs
        total += float(rhs @ rhs)
        if point:
            gram += point * (cw.T @ c[s:e])
            cross += point * (cw.T @ targets[s:e])
            total += point * float(np.sum(weights[s:e, None] * targets[s:e] ** 2))
    if markers is not None:
        cm, ym, um = markers
        gram += (cm * um[:, None]).T @ cm
        cross += (cm * um[:, None]).T @ ym
        total += float(np.sum(um[:, None] * ym**2))
    h += np.kron(gram, np.eye(d))
    g += cross.ravel()
    ridge = 1e-12 * max(float(np.mean(np.diag(h))), 1e-300)
    low = np.linalg.cholesky(h + ridge * np.eye(k * d))
    r, z = low.T, np.linalg.solve(low, g)
    return r, z, max(total - float(z @ z), 0.0)
