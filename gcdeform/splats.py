r"""The math of deforming 3D Gaussian splats: covariances, rotations and spherical harmonics.

A 3D Gaussian splat (Kerbl et al., "3D Gaussian Splatting", SIGGRAPH 2023) is a
centre, a covariance stored as log scales and a quaternion, an opacity and a
colour as real spherical-harmonic (SH) coefficients. Under a smooth map F with
Jacobian J = DF at the centre, to first order:

- the centre goes to F(x) (not here: that is the point deformation);
- the covariance goes to :math:`\Sigma' = J \Sigma J^T`, refactored into log
  scales and a proper rotation (:func:`deform_gaussians`);
- the view-dependent colour turns with the rotation R of J's polar decomposition
  J = R P (:func:`polar_rotation`, :func:`rotate_sh`): the colour seen from R d
  after the map is the colour seen from d before it.

Conventions are those of the reference implementation (graphdeco-inria
gaussian-splatting) and of the PLY files it writes: quaternions w x y z,
:math:`\Sigma = R S^2 R^T` with S = diag(exp(scale)); the SH basis of its
``eval_sh`` (:func:`eval_sh`), with f_rest channel-major (:func:`f_rest_to_coeffs`).

Arrays in, arrays out, float64, batched over the first axis; no file I/O.
"""

import functools

import numpy as np

# The real SH constants of the reference eval_sh (utils/sh_utils.py).
C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
      1.445305721320277, -0.5900435899266435)

SH_CHUNK = 4096  # splats per block in rotate_sh: its temporaries stay in cache (bench/NOTES.md)


# -- quaternions and rotation matrices ---------------------------------------------------------------------------


def normalize_quats(quats):
    """(N,4) quaternions w x y z scaled to unit length (3DGS files store them unnormalised).

    >>> normalize_quats(np.array([[2.0, 0.0, 0.0, 0.0]])).tolist()
    [[1.0, 0.0, 0.0, 0.0]]
    """
    q = np.asarray(quats, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quats_to_matrices(quats):
    r"""(N,4) quaternions w x y z (any non-zero length) -> (N,3,3) rotation matrices.

    For a unit q = (w, x, y, z), the matrix of v -> q v q*:

    .. math::

        R = \begin{pmatrix} 1-2(y^2+z^2) & 2(xy-wz) & 2(xz+wy) \\
                            2(xy+wz) & 1-2(x^2+z^2) & 2(yz-wx) \\
                            2(xz-wy) & 2(yz+wx) & 1-2(x^2+y^2) \end{pmatrix}

    as the reference ``build_rotation``. A quarter turn about z:

    >>> h = np.sqrt(0.5)
    >>> (quats_to_matrices(np.array([[h, 0, 0, h]])).round(12) + 0.0).tolist()
    [[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]]
    """
    w, x, y, z = np.moveaxis(normalize_quats(quats), -1, 0)
    r = np.empty(w.shape + (3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return r


def matrices_to_quats(rot):
    r"""(N,3,3) proper rotation matrices -> (N,4) unit quaternions w x y z, with w >= 0.

    Shepperd's method: row k of the symmetric 4x4 matrix

    .. math::

        K = \begin{pmatrix} 1+t & R_{21}-R_{12} & R_{02}-R_{20} & R_{10}-R_{01} \\
            \cdot & 1+R_{00}-R_{11}-R_{22} & R_{01}+R_{10} & R_{02}+R_{20} \\
            \cdot & \cdot & 1-R_{00}+R_{11}-R_{22} & R_{12}+R_{21} \\
            \cdot & \cdot & \cdot & 1-R_{00}-R_{11}+R_{22} \end{pmatrix} = 4 q q^T,
        \quad t = \operatorname{tr} R,

    is :math:`4 q_k q`; the row with the largest diagonal (:math:`q_k^2 \ge 1/4`) is
    normalised, so no division is ill-conditioned. q and -q are the same rotation;
    the sign convention is w >= 0, and where w == 0 the first non-zero of x, y, z
    is positive.

    >>> matrices_to_quats(np.diag([-1.0, -1.0, 1.0])[None]).round(12).tolist()   # a half turn about z
    [[0.0, 0.0, 0.0, 1.0]]
    """
    r = np.asarray(rot, dtype=np.float64)
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    k = np.empty((4, 4) + r.shape[:-2])
    k[0, 0], k[1, 1] = 1 + r00 + r11 + r22, 1 + r00 - r11 - r22
    k[2, 2], k[3, 3] = 1 - r00 + r11 - r22, 1 - r00 - r11 + r22
    k[0, 1] = k[1, 0] = r21 - r12
    k[0, 2] = k[2, 0] = r02 - r20
    k[0, 3] = k[3, 0] = r10 - r01
    k[1, 2] = k[2, 1] = r01 + r10
    k[1, 3] = k[3, 1] = r02 + r20
    k[2, 3] = k[3, 2] = r12 + r21
    best = np.argmax(np.diagonal(k), axis=-1)  # (..., 4) diagonal -> the row of the largest q_k^2
    q = np.moveaxis(np.take_along_axis(k, best[None, None], axis=0)[0], 0, -1)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return _canonical_sign(q)


def _canonical_sign(q):
    """q or -q, whichever has its first non-zero component (in the order w, x, y, z) positive."""
    first = np.take_along_axis(q, np.argmax(q != 0, axis=-1)[..., None], axis=-1)
    return np.where(first < 0, -q, q)


# -- 3x3 SVD -------------------------------------------------------------------------------------------------------

SVD_CHUNK = 8192  # matrices per block in svd3: its 18 component vectors stay in cache
SPLAT_CHUNK = 8192  # splats per block in deform_gaussians and polar_rotation (fresh memory is slow to touch)
SVD_TOL = 4.0 * np.finfo(np.float64).eps  # rotate columns while |x.y| > SVD_TOL |x| |y|
SVD_MAX_SWEEPS = 30


def svd3(a):
    r"""(N,3,3) matrices -> (U (N,3,3), sigma (N,3), V (N,3,3)), A = U diag(sigma) V^T, sigma >= 0 not sorted.

    One-sided (Hestenes) Jacobi, the method of :mod:`gcdeform.kernels.svd3`, in
    numpy on blocks of SVD_CHUNK matrices held as component vectors: plane
    rotations on the right make the columns of W = A V mutually orthogonal, then
    sigma_j = |w_j| and u_j = w_j / sigma_j. For columns x, y with
    alpha = x.x, beta = y.y, gamma = x.y,

    .. math::

        t = \frac{2 \gamma \operatorname{sgn}(\beta - \alpha)}
                 {|\beta - \alpha| + \sqrt{(\beta - \alpha)^2 + 4 \gamma^2}},
        \quad c = (1 + t^2)^{-1/2}, \ s = c t, \quad x \leftarrow c x - s y, \ y \leftarrow s x + c y

    zeroes x.y; sweeps over the pairs repeat until no |gamma| exceeds
    SVD_TOL sqrt(alpha beta) (quadratic convergence: 4 to 6 sweeps). Unlike
    LAPACK's bidiagonalisation it is accurate relative to each sigma_j when A is
    a well-conditioned matrix times a diagonal (A = J R S of a flat splat), and
    faster than batched ``np.linalg.svd`` (bench/NOTES.md). Where
    sigma_j is zero (below eps sigma_max), u_j completes U to an orthonormal
    basis (det U = +-1).

    >>> a = np.array([[[0.0, 2.0, 0.0], [-3.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    >>> u, s, v = svd3(a)
    >>> sorted(s[0].round(12).tolist()), bool(np.allclose((u * s[:, None, :]) @ np.swapaxes(v, -1, -2), a))
    ([1.0, 2.0, 3.0], True)
    """
    a = np.asarray(a, dtype=np.float64)
    u, sigma, v = np.empty_like(a), np.empty(a.shape[:-1]), np.empty_like(a)
    for lo in range(0, len(a), SVD_CHUNK):
        hi = min(lo + SVD_CHUNK, len(a))
        w = [[np.ascontiguousarray(a[lo:hi, i, j]) for i in range(3)] for j in range(3)]  # w[column][row]
        vv = [[np.full(hi - lo, float(i == j)) for i in range(3)] for j in range(3)]
        for _ in range(SVD_MAX_SWEEPS):
            if not any([_jacobi_rotate(w, vv, p, q) for p, q in ((0, 1), (0, 2), (1, 2))]):
                break
        norms = [np.sqrt(wj[0] ** 2 + wj[1] ** 2 + wj[2] ** 2) for wj in w]
        sigma[lo:hi] = np.stack(norms, -1)
        v[lo:hi] = np.stack([np.stack(vj, -1) for vj in vv], -1)
        u[lo:hi] = _orthonormal_columns(np.stack([np.stack(wj, -1) for wj in w], -1), sigma[lo:hi])
    return u, sigma, v


def _jacobi_rotate(w, v, p, q):
    """One plane rotation of columns p, q of the component vectors w and v (in place); whether any rotated."""
    wp, wq = w[p], w[q]
    alpha = wp[0] * wp[0] + wp[1] * wp[1] + wp[2] * wp[2]
    beta = wq[0] * wq[0] + wq[1] * wq[1] + wq[2] * wq[2]
    gamma = wp[0] * wq[0] + wp[1] * wq[1] + wp[2] * wq[2]
    rotate = np.abs(gamma) > SVD_TOL * np.sqrt(alpha * beta)
    if not rotate.any():
        return False
    diff = beta - alpha
    t = 2 * gamma * np.where(diff < 0, -1.0, 1.0) / (np.abs(diff) + np.sqrt(diff * diff + 4 * gamma * gamma)
                                                       + np.finfo(np.float64).tiny)
    t = np.where(rotate, t, 0.0)
    c = 1 / np.sqrt(1 + t * t)
    s = c * t
    for cols in (w, v):
        x, y = cols[p], cols[q]
        for i in range(3):
            x[i], y[i] = c * x[i] - s * y[i], s * x[i] + c * y[i]
    return True


def _orthonormal_columns(w, sigma):
    """(n,3,3) mutually orthogonal columns w_j / sigma_j; a column of zero length (below eps sigma_max)
    completes the others to an orthonormal basis."""
    big = sigma.max(axis=-1, keepdims=True)
    zero = sigma <= np.finfo(np.float64).eps * big
    u = w / np.where(zero, 1.0, sigma)[:, None, :]
    if not zero.any():
        return u
    order = np.argsort(-sigma, axis=-1)  # largest first
    cols = np.take_along_axis(u, order[:, None, :], axis=-1)
    z = np.take_along_axis(zero, order, axis=-1)
    first = np.where(z[:, :1], np.array([1.0, 0.0, 0.0]), cols[..., 0])  # A = 0: any basis
    helper = np.eye(3)[np.argmin(np.abs(first), axis=-1)]  # the axis least along the first column
    other = np.cross(first, helper)
    second = np.where(z[:, 1:2], other / np.linalg.norm(other, axis=-1, keepdims=True), cols[..., 1])
    third = np.where(z[:, 2:3], np.cross(first, second), cols[..., 2])
    done = np.stack([first, second, third], -1)
    np.put_along_axis(u, order[:, None, :], done, axis=-1)
    return u


# -- covariances ---------------------------------------------------------------------------------------------------


def covariances(scales_log, quats):
    r"""(N,3) log scales and (N,4) quaternions w x y z -> (N,3,3) covariances.

    .. math::

        \Sigma = R S^2 R^T, \quad S = \operatorname{diag}(e^{s_0}, e^{s_1}, e^{s_2}),
        \quad R = R(q / \lVert q \rVert)

    The quaternions are normalised first, as the reference renderer does.

    >>> covariances(np.log([[1.0, 2.0, 3.0]]), np.array([[1.0, 0, 0, 0]])).round(12).tolist()
    [[[1.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 9.0]]]
    """
    rs = quats_to_matrices(quats) * np.exp(np.asarray(scales_log, dtype=np.float64))[..., None, :]  # R S
    return rs @ np.swapaxes(rs, -1, -2)


def from_covariances(sigma):
    r"""(N,3,3) symmetric positive definite covariances -> ((N,3) log scales, (N,4) unit quaternions w x y z).

    The symmetric eigendecomposition :math:`\Sigma = V \Lambda V^T` (``np.linalg.eigh``,
    eigenvalues ascending) gives S = Λ^½, so the log scales are ½ log λ_i, and
    R = V with its first column negated where det V = -1, so that R is a proper
    rotation (an axis of a Gaussian has no direction). Quaternion signs as
    :func:`matrices_to_quats` (w >= 0). The scales come in ascending order; where
    two are equal the axes within their plane are arbitrary, and so is q, but
    R S² Rᵀ is Σ. An eigenvalue below eps λ_max, where eigh cannot resolve it, is
    raised to eps λ_max (not to a log of zero or of a negative roundoff).

    >>> s, q = from_covariances(np.diag([9.0, 1.0, 4.0])[None])
    >>> np.exp(s).round(12).tolist(), bool(np.allclose(covariances(s, q), np.diag([9.0, 1.0, 4.0])))
    ([[1.0, 2.0, 3.0]], True)
    """
    lam, v = np.linalg.eigh(np.asarray(sigma, dtype=np.float64))
    lam = np.maximum(lam, np.finfo(np.float64).eps * lam[..., -1:])
    v[..., :, 0] *= np.sign(np.linalg.det(v))[..., None]
    return 0.5 * np.log(lam), matrices_to_quats(v)


def deform_gaussians(jac, scales_log, quats):
    r"""Gaussians mapped by (N,3,3) Jacobians J: ((N,3) log scales, (N,4) unit quaternions w x y z) of J Σ Jᵀ.

    With A = J R S, :math:`\Sigma' = J \Sigma J^T = A A^T`. The SVD
    :math:`A = U \operatorname{diag}(\sigma) V^T` (:func:`svd3`) gives
    :math:`\Sigma' = U \operatorname{diag}(\sigma)^2 U^T`: the new scales are log σ and
    the new axes the columns of U. Factoring A by one-sided Jacobi, rather than
    Σ' by an eigensolver, keeps flat splats accurate: each σ_j to about eps times
    the condition number of J, relatively, whatever the ratio of the scales (an
    eigensolver on Σ' gets the smallest only to about eps σ_max²/σ_min², LAPACK's
    SVD of A to eps σ_max/σ_min).

    The axes keep their identity: column k of V holds the input axes that make
    output axis k (U σ_k = A v_k), so input axis i gets output axis perm(i), the
    permutation maximising Σ_i V[i, perm(i)]², with the sign that points it along
    J R e_i. Under a similarity
    J = c Q this gives exactly scales + log c and rotation Q R(q).

    Inverted maps (det J < 0): Σ' is still symmetric positive definite (A Aᵀ,
    A non-singular) and the Gaussian, symmetric under any axis flip, is exactly
    J Σ Jᵀ; only the matched frame is left-handed, and the axis with the weakest
    match is negated to make the rotation proper. A singular J gives a flat
    Gaussian: singular values below eps σ_max are raised to eps σ_max.

    >>> j = np.diag([2.0, 2.0, 2.0])[None]
    >>> s, q = deform_gaussians(j, np.log([[1.0, 2.0, 3.0]]), np.array([[1.0, 0, 0, 0]]))
    >>> np.exp(s).round(12).tolist(), q.round(12).tolist()
    ([[2.0, 4.0, 6.0]], [[1.0, 0.0, 0.0, 0.0]])
    """
    jac = np.asarray(jac, dtype=np.float64)
    scales_log, quats = np.asarray(scales_log, dtype=np.float64), np.asarray(quats, dtype=np.float64)
    out_s, out_q = np.empty(scales_log.shape), np.empty(quats.shape)
    for lo, hi in _blocks(len(jac)):
        out_s[lo:hi], out_q[lo:hi] = _deform_block(jac[lo:hi], scales_log[lo:hi], quats[lo:hi])
    return out_s, out_q


def _blocks(n):
    """(lo, hi) bounds of blocks of SPLAT_CHUNK: the temporaries of a block stay in cache and are reused."""
    return [(lo, min(lo + SPLAT_CHUNK, n)) for lo in range(0, n, SPLAT_CHUNK)]


def _deform_block(jac, scales_log, quats):
    """:func:`deform_gaussians` of one block."""
    a = jac @ quats_to_matrices(quats)
    a *= np.exp(scales_log)[..., None, :]
    u, s, v = svd3(a)
    perm = _match_axes(v)  # perm[..., i]: the output axis of input axis i
    rot = np.take_along_axis(u, perm[..., None, :], axis=-1)
    weight = np.take_along_axis(v, perm[..., None], axis=-1)[..., 0]  # V[i, perm(i)]
    rot *= np.where(weight < 0, -1.0, 1.0)[..., None, :]
    flip = np.argmin(np.abs(weight), axis=-1)
    improper = np.linalg.det(rot) < 0
    col = np.take_along_axis(rot, flip[..., None, None], axis=-1)
    np.put_along_axis(rot, flip[..., None, None], np.where(improper[..., None, None], -col, col), axis=-1)
    s = np.take_along_axis(s, perm, axis=-1)
    s = np.maximum(s, np.finfo(np.float64).eps * s.max(axis=-1, keepdims=True))
    return np.log(s), matrices_to_quats(rot)


# the six permutations of three axes, as rows perm[i] (input axis i -> output axis perm[i])
_PERMUTATIONS = np.array([[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]])


def _match_axes(v):
    """(N,3) permutations perm maximising sum_i v[i, perm[i]]**2 for (N,3,3) orthogonal v.

    >>> _match_axes(np.eye(3)[[2, 0, 1]][None]).tolist()
    [[2, 0, 1]]
    """
    score = (v[..., np.arange(3), _PERMUTATIONS] ** 2).sum(axis=-1)  # (N, 6)
    return _PERMUTATIONS[np.argmax(score, axis=-1)]


def polar_rotation(jac):
    r"""The rotations R of the polar decompositions J = R P of (N,3,3) Jacobians, proper even where det J < 0.

    With the SVD :math:`J = U \operatorname{diag}(\sigma) V^T` (:func:`svd3`), σ_3 the least,

    .. math::

        R = U \operatorname{diag}(1, 1, d) V^T, \quad d = \operatorname{sign}\det(U V^T),

    the rotation closest to J in the Frobenius norm (P = Rᵀ J symmetric). Where
    det J > 0 this is the orthogonal polar factor (P positive definite). Where
    det J < 0 the map is inverted there and no rotation gives a mirror image:
    the reflection is put in P, along the axis of least stretch (σ_3), which is
    continuous as det J crosses 0 through σ_3 = 0. Where σ_3 is repeated (J = -c Q,
    a point inversion) the equally near rotations form a continuum and the one
    returned is arbitrary.

    >>> j = np.array([[[0.0, -2.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])   # a quarter turn after a stretch
    >>> polar_rotation(j).round(12).tolist()
    [[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]]
    """
    jac = np.asarray(jac, dtype=np.float64)
    out = np.empty(jac.shape)
    for lo, hi in _blocks(len(jac)):
        out[lo:hi] = _polar_block(jac[lo:hi])
    return out


def _polar_block(jac):
    """:func:`polar_rotation` of one block."""
    u, s, v = svd3(jac)
    least = np.argmin(s, axis=-1)[..., None, None]
    col = np.take_along_axis(u, least, axis=-1)
    flip = (np.linalg.det(u) * np.linalg.det(v) < 0)[..., None, None]
    np.put_along_axis(u, least, np.where(flip, -col, col), axis=-1)
    return u @ np.swapaxes(v, -1, -2)


# -- spherical harmonics -------------------------------------------------------------------------------------------


def sh_band(dirs, degree):
    r"""(..., 2l+1) real SH basis functions of degree l = ``degree`` (1, 2 or 3) at (..., 3) unit directions.

    The basis and signs of the reference ``eval_sh``, with (x, y, z) = d:

    - l = 1: C1 (-y, z, -x)
    - l = 2: C2 (xy, yz, 2z² - x² - y², xz, x² - y²), each times its own constant
    - l = 3: C3 (y(3x² - y²), xyz, y(4z² - x² - y²), z(2z² - 3x² - 3y²), x(4z² - x² - y²), z(x² - y²),
      x(x² - 3y²))

    >>> (sh_band(np.array([0.0, 0.0, 1.0]), 1) / C1).tolist()
    [-0.0, 1.0, -0.0]
    """
    d = np.asarray(dirs, dtype=np.float64)
    return np.stack(_band_columns(d[..., 0], d[..., 1], d[..., 2], degree), -1)


def _band_columns(x, y, z, degree):
    """The 2l+1 basis functions of :func:`sh_band` at components x, y, z (arrays of one shape), as a list."""
    if degree == 1:
        return [-C1 * y, C1 * z, -C1 * x]
    xx, yy, zz = x * x, y * y, z * z
    if degree == 2:
        return [C2[0] * x * y, C2[1] * y * z, C2[2] * (2 * zz - xx - yy), C2[3] * x * z, C2[4] * (xx - yy)]
    if degree == 3:
        return [C3[0] * y * (3 * xx - yy), C3[1] * x * y * z, C3[2] * y * (4 * zz - xx - yy),
                C3[3] * z * (2 * zz - 3 * xx - 3 * yy), C3[4] * x * (4 * zz - xx - yy), C3[5] * z * (xx - yy),
                C3[6] * x * (xx - 3 * yy)]
    raise ValueError(f"SH degree {degree}: 1, 2 or 3")


def sh_degree(count):
    """The SH degree of ``count`` coefficients per channel: (deg + 1)² with the DC term, or (deg + 1)² - 1
    without it (f_rest).

    >>> [sh_degree(k) for k in (1, 4, 9, 16)], [sh_degree(k) for k in (0, 3, 8, 15)]
    ([0, 1, 2, 3], [0, 1, 2, 3])
    """
    for deg in range(4):
        if count in ((deg + 1) ** 2, (deg + 1) ** 2 - 1):
            return deg
    raise ValueError(f"{count} SH coefficients per channel: (degree + 1)^2 (or minus 1 without DC), degree <= 3")


def eval_sh(coeffs, dirs):
    r"""Colours (..., C) of SH coefficients (..., C, (deg+1)²), DC term first, in (..., 3) unit directions.

    .. math::

        c(d) = C_0 k_0 + \sum_{l=1}^{deg} \sum_{m} k_{l,m} Y_{l,m}(d)

    with the basis of :func:`sh_band`, as the reference ``eval_sh(deg, sh, dirs)``
    (before its renderer adds 0.5 and clamps). Degree from the count: 1, 4, 9 or 16.

    >>> k = np.zeros((1, 4)); k[0, 0], k[0, 2] = 1.0, 2.0
    >>> float(eval_sh(k, np.array([0.0, 0.0, 1.0]))[0]) == C0 + 2 * C1
    True
    """
    k = np.asarray(coeffs, dtype=np.float64)
    deg = sh_degree(k.shape[-1])
    if k.shape[-1] != (deg + 1) ** 2:
        raise ValueError(f"eval_sh needs (deg + 1)^2 coefficients with the DC term, not {k.shape[-1]}")
    d = np.asarray(dirs, dtype=np.float64)[..., None, :]  # broadcast over the channels
    out = C0 * k[..., 0]
    for l in range(1, deg + 1):
        out = out + np.sum(sh_band(d, l) * k[..., l * l:(l + 1) ** 2], axis=-1)
    return out


def f_rest_to_coeffs(f_rest):
    """(N, 3K) f_rest (channel-major: red's K coefficients, then green's, then blue's) -> (N, 3, K).

    >>> f_rest_to_coeffs(np.arange(9.0)[None])[0].tolist()
    [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0], [6.0, 7.0, 8.0]]
    """
    f = np.asarray(f_rest)
    if f.shape[-1] % 3:
        raise ValueError(f"{f.shape[-1]} f_rest values: not three channels")
    return f.reshape(*f.shape[:-1], 3, f.shape[-1] // 3)


def coeffs_to_f_rest(coeffs):
    """(N, 3, K) SH coefficients without DC -> (N, 3K) f_rest, channel-major (the inverse of f_rest_to_coeffs).

    >>> coeffs_to_f_rest(np.arange(6.0).reshape(1, 3, 2)).tolist()
    [[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]]
    """
    c = np.asarray(coeffs)
    return c.reshape(*c.shape[:-2], c.shape[-2] * c.shape[-1])


@functools.lru_cache(maxsize=None)
def _band_samples(degree):
    """Fixed sample directions D (2l+1, 3) of band l and the inverse of their basis matrix Y_l(D).

    D is the best conditioned of 256 sets of 2l+1 random unit vectors (fixed seed);
    the condition numbers of Y_l(D) are 1.3, 2.1 and 3.4 for l = 1, 2, 3.
    """
    m = 2 * degree + 1
    cands = np.random.default_rng(degree).normal(size=(256, m, 3))
    cands /= np.linalg.norm(cands, axis=-1, keepdims=True)
    y = sh_band(cands, degree)
    best = int(np.argmin(np.linalg.cond(y)))
    return cands[best], np.linalg.inv(y[best])


def sh_rotation_matrices(rot, degree):
    r"""(N, 2l+1, 2l+1) matrices D_l(R) of band l that rotate SH coefficients by (N,3,3) rotations R.

    The rotated function is :math:`f'(u) = f(R^T u)`, so that f'(R d) = f(d): the
    colour seen from R d after the rotation is the one seen from d before. With
    k' = D k, :math:`k' \cdot Y(u) = k \cdot Y(R^T u)` for all u; at the fixed
    samples D = (d_1..d_{2l+1}) of :func:`_band_samples`,

    .. math::

        D_l(R) = Y_l(D)^{-1}\, Y_l(R^T D), \quad Y_l(D)_{ij} = Y_{l,j}(d_i)

    exact (band l is closed under rotations, and 2l+1 generic samples determine
    it), with Y_l(D)^{-1} computed once.

    >>> np.allclose(sh_rotation_matrices(np.eye(3)[None], 3), np.eye(7))
    True
    """
    d, inv = _band_samples(degree)
    return inv @ sh_band(d @ np.asarray(rot, dtype=np.float64), degree)  # rows d_k^T R = (R^T d_k)^T


def rotate_sh(coeffs, rot):
    r"""View-dependent SH coefficients rotated by (N,3,3) (or one (3,3)) rotations R.

    ``coeffs``: (N, 3, K) per channel, or the flat (N, 3K) f_rest layout
    (channel-major); K = 3, 8 or 15 (degree 1, 2 or 3; K = 0: nothing to do), no
    DC term (it does not depend on the direction). Returns the same layout, with
    each band l multiplied by :func:`sh_rotation_matrices`, so that the colour of
    the result seen from R d equals the input's seen from d. Rotations compose:
    rotating by R1 then by R2 is rotating by R2 R1. Blocks of SH_CHUNK splats.

    >>> k = np.zeros((1, 3, 3)); k[0, :, 1] = 1.0   # C1 z in each channel: brightest seen from +z
    >>> quarter = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])   # about y: +z -> +x
    >>> (rotate_sh(k, quarter)[0, 0].round(12) + 0.0).tolist()   # -(-C1 x): brightest seen from +x
    [0.0, 0.0, -1.0]
    """
    c = np.asarray(coeffs)  # float32 in files: converted block by block
    flat = c.ndim == 2
    k = f_rest_to_coeffs(c) if flat else c
    deg = sh_degree(k.shape[-1])
    if k.shape[-1] != (deg + 1) ** 2 - 1:
        raise ValueError(f"rotate_sh takes 3, 8 or 15 coefficients per channel (no DC term), not {k.shape[-1]}")
    from threadpoolctl import threadpool_limits

    r = np.broadcast_to(np.asarray(rot, dtype=np.float64), (len(k), 3, 3))
    out = np.empty(k.shape)
    with threadpool_limits(limits=1, user_api="blas"):  # small products: threads would only spin
        for s in range(0, len(k), SH_CHUNK):
            e = min(s + SH_CHUNK, len(k))
            # splats on the last axis: every elementwise loop runs over a whole block
            kt, rt = k[s:e].transpose(1, 2, 0).astype(np.float64), np.ascontiguousarray(r[s:e].transpose(1, 2, 0))
            ot = np.empty(kt.shape)
            for l in range(1, deg + 1):
                band = slice(l * l - 1, (l + 1) ** 2 - 1)
                ot[:, band] = _rotate_band(kt[:, band], rt, l)
            out[s:e] = ot.transpose(2, 0, 1)
    return coeffs_to_f_rest(out) if flat else out


def _rotate_band(kt, rt, degree):
    r"""Band l of SH coefficients kt (C, 2l+1, n) rotated by rotations rt (3, 3, n) (rt[:, :, p] = R_p):
    :func:`sh_rotation_matrices` applied without forming the matrices.

    k' = Y_l(D)^{-1} g with :math:`g_i = k \cdot Y_l(R^T d_i)`, the band's colour in
    the turned sample directions: a matrix product per component of R^T d_i,
    2l+1 multiply-adds for g, and a product by Y_l(D)^{-1}.
    """
    d, inv = _band_samples(degree)
    x, y, z = (d @ rt[:, i] for i in range(3))  # (2l+1, n): components of R^T d_k
    g = np.zeros(kt.shape[:1] + x.shape)
    for j, col in enumerate(_band_columns(x, y, z, degree)):
        g += kt[:, j, None] * col
    return inv @ g
