"""The math of deforming 3D Gaussian splats (gcdeform.splats): covariances, polar rotations, SH rotation."""

import numpy as np
import pytest

from gcdeform import splats
from gcdeform.splats import (
    C0,
    C1,
    coeffs_to_f_rest,
    covariances,
    deform_gaussians,
    eval_sh,
    f_rest_to_coeffs,
    from_covariances,
    matrices_to_quats,
    polar_rotation,
    quats_to_matrices,
    rotate_sh,
)

N = 400


def random_rotations(rng, n):
    """Rotations from Gram-Schmidt (QR) of Gaussian matrices, det +1 -- not through quaternions."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.diagonal(r, axis1=-2, axis2=-1))[..., None, :]
    q[..., :, 0] *= np.sign(np.linalg.det(q))[..., None]
    return q


def random_splats(rng, n, spread=2.0):
    """Log scales around -3 and quaternions of random lengths, as in 3DGS files."""
    scales = -3.0 + spread * rng.normal(size=(n, 3))
    quats = rng.normal(size=(n, 4)) * rng.uniform(0.1, 10.0, size=(n, 1))
    return scales, quats


def hamilton(p, q):
    """Quaternion products p q, w x y z."""
    pw, pv, qw, qv = p[..., :1], p[..., 1:], q[..., :1], q[..., 1:]
    return np.concatenate([pw * qw - np.sum(pv * qv, -1, keepdims=True),
                           pw * qv + qw * pv + np.cross(pv, qv)], -1)


def rotate_by_quats(quats, v):
    """q v q* / |q|^2, by quaternion products (independent of quats_to_matrices)."""
    conj = quats * np.array([1.0, -1.0, -1.0, -1.0])
    pure = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], -1)
    return hamilton(hamilton(quats, pure), conj)[..., 1:] / np.sum(quats**2, -1, keepdims=True)


def covariance_by_axes(scales, quats):
    """Sigma = sum_i exp(2 s_i) a_i a_i^T, a_i the splat's axes q e_i q*."""
    axes = np.stack([rotate_by_quats(quats, np.broadcast_to(e, quats.shape[:-1] + (3,))) for e in np.eye(3)], -1)
    return np.einsum("nij,nkj,nj->nik", axes, axes, np.exp(2 * scales))


def relative(a, b):
    """Per-matrix relative Frobenius distance."""
    return np.linalg.norm(a - b, axis=(-2, -1)) / np.linalg.norm(b, axis=(-2, -1))


# -- 3x3 SVD -------------------------------------------------------------------------------------------------------


def awkward_matrices(rng):
    """General, rank 2, rank 1, zero, diagonal, repeated and graded (a rotation times wild scales) 3x3 matrices."""
    a = rng.normal(size=(600, 3, 3))
    a[:50, :, 2] = a[:50, :, 0] + a[:50, :, 1]  # rank 2
    a[50:100] = rng.normal(size=(50, 3, 1)) * rng.normal(size=(50, 1, 3))  # rank 1
    a[100:110] = 0.0
    a[110:150] = np.eye(3) * rng.normal(size=(40, 1, 3))  # diagonal: no rotation needed
    a[150:200] = random_rotations(rng, 50) * 2.5  # all three singular values equal
    a[200:250] = random_rotations(rng, 50) * np.exp(rng.uniform(-30, 0, size=(50, 1, 3)))
    return a


def test_svd3_factors():
    rng = np.random.default_rng(11)
    a = awkward_matrices(rng)
    u, s, v = splats.svd3(a)
    eye = np.broadcast_to(np.eye(3), a.shape)
    np.testing.assert_allclose(np.swapaxes(u, -1, -2) @ u, eye, atol=1e-14)
    np.testing.assert_allclose(np.swapaxes(v, -1, -2) @ v, eye, atol=1e-14)
    assert np.all(s >= 0)
    scale = np.abs(a).max(axis=(1, 2))[:, None, None]
    assert np.all(np.abs((u * s[:, None, :]) @ np.swapaxes(v, -1, -2) - a) <= 1e-14 * scale)
    ref = np.linalg.svd(a, compute_uv=False)
    assert np.all(np.abs(np.sort(s, axis=1)[:, ::-1] - ref) <= 1e-14 * ref[:, :1])


def test_svd3_is_accurate_relative_to_each_singular_value_of_a_graded_matrix():
    rng = np.random.default_rng(12)
    scales = np.exp(rng.uniform(-35, 0, size=(200, 3)))
    a = random_rotations(rng, 200) * scales[:, None, :]  # a rotation times wild scales: singular values exact
    np.testing.assert_allclose(np.sort(splats.svd3(a)[1], 1), np.sort(scales, 1), rtol=1e-13)


# -- quaternions and covariances -----------------------------------------------------------------------------------


def test_quaternion_matrix_round_trip_in_every_branch():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(N, 4))
    # near half turns (w ~ 0) and rotations dominated by each of x, y, z: all four of Shepperd's rows
    q[:40, 0] *= 1e-9
    for k in range(4):
        q[40 + 20 * k:60 + 20 * k, k] += 20.0
    r = quats_to_matrices(q)
    np.testing.assert_allclose(r, np.stack([rotate_by_quats(q, np.broadcast_to(e, (N, 3))) for e in np.eye(3)], -1),
                               atol=1e-14)
    back = matrices_to_quats(r)
    unit = q / np.linalg.norm(q, axis=1, keepdims=True)
    unit *= np.where(unit[:, :1] < 0, -1.0, 1.0)
    np.testing.assert_allclose(back, unit, atol=1e-12)
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-15)


def test_covariances_normalise_the_quaternions_and_match_the_axes():
    rng = np.random.default_rng(2)
    s, q = random_splats(rng, N)
    sigma = covariances(s, q)
    assert relative(sigma, covariance_by_axes(s, q)).max() < 1e-13
    assert relative(covariances(s, 7.5 * q), sigma).max() < 1e-14


def test_covariance_round_trip():
    rng = np.random.default_rng(3)
    s, q = random_splats(rng, N)
    sigma = covariances(s, q)
    s2, q2 = from_covariances(sigma)
    assert relative(covariances(s2, q2), sigma).max() < 1e-12
    # the scales, as a set, and unit quaternions of proper rotations with w >= 0
    np.testing.assert_allclose(s2, np.sort(s, axis=1), atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(q2, axis=1), 1.0, atol=1e-15)
    assert np.all(q2[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.det(quats_to_matrices(q2)), 1.0, atol=1e-13)


def test_covariance_round_trip_with_tied_scales():
    rng = np.random.default_rng(4)
    s, q = random_splats(rng, N)
    s[:, 1] = s[:, 0]
    s[: N // 2, 2] = s[: N // 2, 0]  # isotropic
    sigma = covariances(s, q)
    assert relative(covariances(*from_covariances(sigma)), sigma).max() < 1e-12


# -- deformed Gaussians --------------------------------------------------------------------------------------------


def test_similarity_adds_log_c_and_composes_the_rotation():
    rng = np.random.default_rng(5)
    s, q = random_splats(rng, N)
    rot, c = random_rotations(rng, N), np.exp(rng.uniform(-2.0, 2.0, N))
    s2, q2 = deform_gaussians(c[:, None, None] * rot, s, q)
    np.testing.assert_allclose(s2, s + np.log(c)[:, None], rtol=0, atol=1e-9)
    np.testing.assert_allclose(quats_to_matrices(q2), rot @ quats_to_matrices(q), rtol=0, atol=1e-9)


def test_general_jacobian_gives_j_sigma_jt():
    rng = np.random.default_rng(6)
    s, q = random_splats(rng, N, spread=3.0)  # flat splats too: scale ratios up to e^15 or so
    jac = np.eye(3) + 0.6 * rng.normal(size=(N, 3, 3))
    assert np.any(np.linalg.det(jac) < 0)  # some inverted
    s2, q2 = deform_gaussians(jac, s, q)
    expect = jac @ covariance_by_axes(s, q) @ np.swapaxes(jac, -1, -2)
    assert relative(covariances(s2, q2), expect).max() < 1e-12
    np.testing.assert_allclose(np.linalg.det(quats_to_matrices(q2)), 1.0, atol=1e-13)
    # the smallest axis of a flat splat is accurate too: det Sigma' = det(J)^2 det Sigma
    np.testing.assert_allclose(s2.sum(1), s.sum(1) + np.log(np.abs(np.linalg.det(jac))), rtol=0, atol=1e-9)


def smooth_map(x):
    """A smooth nonlinear map of space and its Jacobian, DF[i, j] = dF_i / dx_j."""
    b = np.array([[1.0, 0.4, -0.3], [-0.2, 1.3, 0.5], [0.7, -0.6, 0.9]])
    t = x @ b.T + np.array([0.1, -0.4, 0.3])
    f = x + 0.5 * np.sin(t) + 0.2 * x[..., [1, 2, 0]] ** 2
    jac = np.eye(3) + 0.5 * np.cos(t)[..., :, None] * b
    jac[..., [0, 1, 2], [1, 2, 0]] += 0.4 * x[..., [1, 2, 0]]
    return f, jac


def test_deformed_covariance_matches_finite_differences_of_the_map():
    rng = np.random.default_rng(7)
    s, q = random_splats(rng, N)
    x = rng.uniform(-1.0, 1.0, size=(N, 3))
    _, jac = smooth_map(x)
    h = 1e-5
    # the columns of DF R S by central differences of F along the splat's scaled axes
    axes = np.stack([rotate_by_quats(q, np.broadcast_to(e, (N, 3))) for e in np.eye(3)], -1) * np.exp(s)[:, None, :]
    cols = [(smooth_map(x + h * axes[..., i])[0] - smooth_map(x - h * axes[..., i])[0]) / (2 * h) for i in range(3)]
    a = np.stack(cols, -1)
    fd = a @ np.swapaxes(a, -1, -2)
    assert relative(covariances(*deform_gaussians(jac, s, q)), fd).max() < 1e-6
    # and the Jacobian itself, by central differences along the coordinate axes
    jfd = np.stack([(smooth_map(x + h * e)[0] - smooth_map(x - h * e)[0]) / (2 * h) for e in np.eye(3)], -1)
    assert relative(covariances(*deform_gaussians(jfd, s, q)), fd).max() < 1e-6


def test_flat_splats_keep_their_small_scales():
    """Scale ratios up to e^30 (1e13): the smallest scale still to 1e-9 (an eigensolver on J Sigma J^T, or
    LAPACK's SVD of J R S, loses it)."""
    rng = np.random.default_rng(13)
    s, q = random_splats(rng, N)
    s[:, 0] = -1.0
    s[:, 2] = -31.0
    rot, c = random_rotations(rng, N), np.exp(rng.uniform(-1.0, 1.0, N))
    s2, q2 = deform_gaussians(c[:, None, None] * rot, s, q)
    np.testing.assert_allclose(s2, s + np.log(c)[:, None], rtol=0, atol=1e-9)
    jac = np.eye(3) + 0.3 * rng.normal(size=(N, 3, 3))
    s2, _ = deform_gaussians(jac, s, q)
    np.testing.assert_allclose(s2.sum(1), s.sum(1) + np.log(np.abs(np.linalg.det(jac))), rtol=0, atol=1e-9)


def test_singular_jacobian_gives_a_finite_flat_gaussian():
    s, q = np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0, 0.0]])
    s2, q2 = deform_gaussians(np.diag([2.0, 1.0, 0.0])[None], s, q)
    assert np.all(np.isfinite(s2)) and np.all(np.isfinite(q2))
    np.testing.assert_allclose(s2[0, :2], np.log([2.0, 1.0]), atol=1e-15)
    assert s2[0, 2] < np.log(1e-15)


# -- polar rotations -----------------------------------------------------------------------------------------------


def test_polar_rotation_of_rotation_times_spd():
    rng = np.random.default_rng(8)
    rot = random_rotations(rng, N)
    m = rng.normal(size=(N, 3, 3))
    spd = m @ np.swapaxes(m, -1, -2) + 0.1 * np.eye(3)
    np.testing.assert_allclose(polar_rotation(rot @ spd), rot, atol=1e-10)
    np.testing.assert_allclose(polar_rotation(2.5 * rot), rot, atol=1e-14)


def test_polar_rotation_is_proper_where_det_is_negative():
    rng = np.random.default_rng(9)
    jac = rng.normal(size=(N, 3, 3))
    r = polar_rotation(jac)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-13)
    p = np.swapaxes(r, -1, -2) @ jac
    np.testing.assert_allclose(p, np.swapaxes(p, -1, -2), atol=1e-12)  # J = R P, P symmetric
    lam = np.linalg.eigvalsh(p)  # where det J < 0 one eigenvalue is negative: the least stretch
    neg = np.linalg.det(jac) < 0
    assert neg.any() and (~neg).any()
    assert np.all(lam[~neg] > 0)
    assert np.all(lam[neg, 0] < 0) and np.all(lam[neg, 1] > 0)
    np.testing.assert_allclose(-lam[neg, 0], np.linalg.svd(jac[neg], compute_uv=False)[:, -1], rtol=1e-10)
    # singular Jacobians too
    sing = jac[:20].copy()
    sing[:, :, 2] = sing[:, :, 0] - sing[:, :, 1]
    rs = polar_rotation(sing)
    np.testing.assert_allclose(rs @ np.swapaxes(rs, -1, -2), np.broadcast_to(np.eye(3), rs.shape), atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(rs), 1.0, atol=1e-13)
    # the closest rotation: no random rotation is closer to J
    trials = random_rotations(rng, 200)
    best = np.linalg.norm(jac - r, axis=(1, 2))
    for t in trials:
        assert np.all(np.linalg.norm(jac - t, axis=(1, 2)) >= best - 1e-12)


# -- spherical harmonics -------------------------------------------------------------------------------------------


def reference_eval_sh(deg, sh, dirs):
    """A transcription of the reference eval_sh (graphdeco-inria gaussian-splatting, utils/sh_utils.py)."""
    c2 = [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396]
    c3 = [-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
          1.445305721320277, -0.5900435899266435]
    result = 0.28209479177387814 * sh[..., 0]
    if deg > 0:
        x, y, z = dirs[..., 0:1], dirs[..., 1:2], dirs[..., 2:3]
        c1 = 0.4886025119029199
        result = result - c1 * y * sh[..., 1] + c1 * z * sh[..., 2] - c1 * x * sh[..., 3]
        if deg > 1:
            xx, yy, zz = x * x, y * y, z * z
            xy, yz, xz = x * y, y * z, x * z
            result = (result + c2[0] * xy * sh[..., 4] + c2[1] * yz * sh[..., 5]
                      + c2[2] * (2.0 * zz - xx - yy) * sh[..., 6] + c2[3] * xz * sh[..., 7]
                      + c2[4] * (xx - yy) * sh[..., 8])
            if deg > 2:
                result = (result + c3[0] * y * (3 * xx - yy) * sh[..., 9] + c3[1] * xy * z * sh[..., 10]
                          + c3[2] * y * (4 * zz - xx - yy) * sh[..., 11]
                          + c3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[..., 12]
                          + c3[4] * x * (4 * zz - xx - yy) * sh[..., 13] + c3[5] * z * (xx - yy) * sh[..., 14]
                          + c3[6] * x * (xx - 3 * yy) * sh[..., 15])
    return result


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("deg", [0, 1, 2, 3])
def test_eval_sh_is_the_reference(deg):
    rng = np.random.default_rng(10 + deg)
    sh = rng.normal(size=(N, 3, (deg + 1) ** 2))
    d = unit(rng.normal(size=(N, 3)))
    np.testing.assert_allclose(eval_sh(sh, d), reference_eval_sh(deg, sh, d), rtol=1e-14, atol=1e-14)


def test_eval_sh_degree_one_signs():
    d = unit(np.array([0.3, -0.5, 0.8]))
    x, y, z = d
    for j, expect in ((1, -C1 * y), (2, C1 * z), (3, -C1 * x)):
        k = np.zeros((1, 4))
        k[0, 0], k[0, j] = 2.0, 1.0
        assert eval_sh(k, d)[0] == pytest.approx(2.0 * C0 + expect, abs=1e-15)


def test_sh_basis_is_orthonormal():
    """The constants: a product rule (Gauss-Legendre in z, uniform in phi) exact for degree <= 6."""
    z, wz = np.polynomial.legendre.leggauss(8)
    phi = 2 * np.pi * np.arange(16) / 16
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    rho = np.sqrt(1 - zz**2)
    d = np.stack([rho * np.cos(pp), rho * np.sin(pp), zz], -1).reshape(-1, 3)
    w = np.repeat(wz, 16) * (2 * np.pi / 16)
    basis = np.concatenate([np.full((len(d), 1), C0)] + [splats.sh_band(d, deg) for deg in (1, 2, 3)], 1)
    np.testing.assert_allclose(basis.T @ (w[:, None] * basis), np.eye(16), atol=1e-13)


def with_dc(rng, rest):
    return np.concatenate([rng.normal(size=rest.shape[:-1] + (1,)), rest], -1)


@pytest.mark.parametrize("deg", [1, 2, 3])
def test_rotated_colour_seen_from_r_d_is_the_colour_seen_from_d(deg):
    rng = np.random.default_rng(20 + deg)
    n, m = 100, 64
    rest = rng.normal(size=(n, 3, (deg + 1) ** 2 - 1))
    rot = random_rotations(rng, n)
    k = with_dc(rng, rest)
    k2 = np.concatenate([k[..., :1], rotate_sh(rest, rot)], -1)
    d = unit(rng.normal(size=(n, m, 3)))
    rd = np.einsum("nij,nmj->nmi", rot, d)
    before = eval_sh(k[:, None], d)  # (n, m, 3)
    after = eval_sh(k2[:, None], rd)
    np.testing.assert_allclose(after, before, rtol=0, atol=1e-9)
    # and the colour does change: the rotation is not the identity on the coefficients
    assert np.abs(eval_sh(k2[:, None], d) - before).max() > 0.1


def test_rotate_sh_flat_layout_and_one_rotation_for_all():
    rng = np.random.default_rng(30)
    rest = rng.normal(size=(50, 3, 15))
    rot = random_rotations(rng, 1)[0]
    by_one = rotate_sh(rest, rot)
    np.testing.assert_allclose(by_one, rotate_sh(rest, np.broadcast_to(rot, (50, 3, 3))), atol=0)
    flat = rotate_sh(coeffs_to_f_rest(rest), rot)
    assert flat.shape == (50, 45)
    np.testing.assert_array_equal(flat, coeffs_to_f_rest(by_one))
    f32 = coeffs_to_f_rest(rest).astype(np.float32)  # as read from a PLY
    np.testing.assert_array_equal(rotate_sh(f32, rot), rotate_sh(f32.astype(np.float64), rot))


@pytest.mark.parametrize("count", [3, 8, 15])
def test_rotate_sh_identity_and_composition(count):
    rng = np.random.default_rng(40 + count)
    rest = rng.normal(size=(N, 3, count))
    np.testing.assert_allclose(rotate_sh(rest, np.eye(3)), rest, atol=1e-13)
    r1, r2 = random_rotations(rng, N), random_rotations(rng, N)
    np.testing.assert_allclose(rotate_sh(rotate_sh(rest, r1), r2), rotate_sh(rest, r2 @ r1), atol=1e-12)
    # and rotating back undoes it
    np.testing.assert_allclose(rotate_sh(rotate_sh(rest, r1), np.swapaxes(r1, -1, -2)), rest, atol=1e-12)


def test_rotate_sh_blocks(monkeypatch):
    rng = np.random.default_rng(50)
    rest, rot = rng.normal(size=(37, 3, 15)), random_rotations(rng, 37)
    whole = rotate_sh(rest, rot)
    monkeypatch.setattr(splats, "SH_CHUNK", 8)
    np.testing.assert_array_equal(rotate_sh(rest, rot), whole)


def test_rotate_sh_degree_zero_and_bad_counts():
    assert rotate_sh(np.zeros((5, 0)), np.eye(3)).shape == (5, 0)
    assert rotate_sh(np.zeros((5, 3, 0)), np.eye(3)).shape == (5, 3, 0)
    for bad in (np.zeros((5, 3, 16)), np.zeros((5, 3, 4)), np.zeros((5, 3, 5))):
        with pytest.raises(ValueError):
            rotate_sh(bad, np.eye(3))
    with pytest.raises(ValueError):
        f_rest_to_coeffs(np.zeros((5, 44)))
    with pytest.raises(ValueError):
        eval_sh(np.zeros((5, 3, 15)), np.array([0.0, 0.0, 1.0]))


def test_f_rest_layout_is_channel_major():
    rng = np.random.default_rng(60)
    f_rest = rng.normal(size=(10, 45))
    k = f_rest_to_coeffs(f_rest)
    assert k.shape == (10, 3, 15)
    np.testing.assert_array_equal(k[:, 0, 0], f_rest[:, 0])  # red's coefficient 1
    np.testing.assert_array_equal(k[:, 1, 0], f_rest[:, 15])  # green's coefficient 1
    np.testing.assert_array_equal(k[:, 2, 14], f_rest[:, 44])  # blue's coefficient 15
    np.testing.assert_array_equal(coeffs_to_f_rest(k), f_rest)
    # f_rest_15 alone: only green depends on the direction, by -C1 y
    one = np.zeros((1, 45))
    one[0, 15] = 1.0
    k = np.concatenate([np.zeros((1, 3, 1)), f_rest_to_coeffs(one)], -1)
    d = unit(np.array([0.2, 0.6, -0.3]))
    np.testing.assert_allclose(eval_sh(k, d)[0], [0.0, -C1 * d[1], 0.0], atol=1e-16)


def test_blocks_give_the_same_results(monkeypatch):
    rng = np.random.default_rng(70)
    s, q = random_splats(rng, 37)
    jac = np.eye(3) + 0.5 * rng.normal(size=(37, 3, 3))
    whole = deform_gaussians(jac, s, q), polar_rotation(jac)
    monkeypatch.setattr(splats, "SPLAT_CHUNK", 8)
    monkeypatch.setattr(splats, "SVD_CHUNK", 5)
    blocks = deform_gaussians(jac, s, q), polar_rotation(jac)
    for a, b in zip([*whole[0], whole[1]], [*blocks[0], blocks[1]], strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    assert deform_gaussians(jac[:0], s[:0], q[:0])[1].shape == (0, 4)
