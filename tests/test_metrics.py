"""Singular values and distortion metrics (gcdeform.kernels.svd3), and the report's statistics.

References: LAPACK's svd and det, an exact (rational / 80-digit) computation of
the singular values, and the statistics' previous implementation (three sorts).
"""

import itertools
from decimal import Decimal, getcontext
from fractions import Fraction

import numpy as np
import pytest

from gcdeform.analysis.report import summarize, weighted_quantile, weighted_quantiles
from gcdeform.metrics import _distortion_svd, distortion, signed_singular_values

pytestmark = pytest.mark.usefixtures("path")  # every test on both paths (conftest): the kernel and np.linalg.svd

EPS = np.finfo(np.float64).eps


def random_rotations(rng, n, d):
    q, r = np.linalg.qr(rng.normal(size=(n, d, d)))
    q *= np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1  # proper rotations
    return q


def with_singular_values(rng, s):
    """R1 diag(s) R2 for random rotations: (N, d, d) with singular values |s| and det sign prod(sign s)."""
    n, d = s.shape
    return random_rotations(rng, n, d) * s[:, None, :] @ random_rotations(rng, n, d)


def families(rng, d, n=4000):
    """(name, Jacobians) of the hard and easy cases, each (n, d, d)."""
    one = np.ones(n)

    def lu(lo):  # log-uniform in [10^lo, 1]
        return 10.0 ** rng.uniform(lo, 0, n)

    if d == 3:
        cases = {
            "well conditioned": np.column_stack([one, rng.uniform(0.3, 1, n), rng.uniform(0.1, 0.3, n)]),
            "cond up to 1e12": np.column_stack([one, lu(-12), lu(-12)]),
            "nearly rank 1": np.column_stack([one, lu(-8), 1e-4 * lu(-8)]),
            "exactly singular": np.column_stack([one, rng.uniform(0, 1, n), np.zeros(n)]),
            "rank 1": np.column_stack([one, np.zeros(n), np.zeros(n)]),
            "rotations": np.column_stack([one, one, one]),
            "negative det": np.column_stack([one, rng.uniform(0.1, 1, n), -rng.uniform(0, 0.1, n)]),
            "repeated top": np.column_stack([one, one, rng.uniform(0, 1, n)]),
            "repeated bottom": np.column_stack([one, 0.3 * one, -0.3 * one]),
            "repeated tiny": np.column_stack([one, 1e-9 * one, 1e-9 * one]),
        }
    else:
        cases = {
            "well conditioned": np.column_stack([one, rng.uniform(0.1, 1, n)]),
            "cond up to 1e12": np.column_stack([one, lu(-12)]),
            "exactly singular": np.column_stack([one, np.zeros(n)]),
            "rotations": np.column_stack([one, one]),
            "negative det": np.column_stack([one, -rng.uniform(0, 1, n)]),
            "reflections": np.column_stack([one, -one]),
        }
    out = [(k, with_singular_values(rng, s)) for k, s in cases.items()]
    out.append(("gaussian", rng.normal(size=(n, d, d))))
    out.append(("near identity", np.eye(d) + 0.2 * rng.normal(size=(n, d, d))))
    return out


SCALES = (1e-150, 1e-7, 1.0, 3e5, 1e150)


@pytest.mark.parametrize("d", [2, 3])
def test_singular_values_match_svd(d):
    rng = np.random.default_rng(d)
    for name, unit in families(rng, d):
        for c in SCALES:
            j = c * unit
            ref = np.linalg.svd(j, compute_uv=False)
            s = signed_singular_values(j)
            err = np.abs(np.abs(s) - ref).max(axis=1) / ref[:, 0]
            assert err.max() <= 1e-13, (name, c, err.max())
            assert np.all(np.diff(np.abs(s), axis=1) <= 0), (name, c)
            # the sign of the last one is det's wherever det is clearly not zero
            det = np.linalg.det(unit)
            clear = ref[:, -1] > 1e-10 * ref[:, 0]
            assert np.array_equal(np.sign(s[clear, -1]), np.sign(det[clear])), (name, c)


@pytest.mark.parametrize("d", [2, 3])
def test_metrics_match_the_svd_implementation(d):
    rng = np.random.default_rng(10 + d)
    for name, unit in families(rng, d):
        for c in (1e-50, 1.0, 1e50):  # det = c^d det(unit) stays a normal number
            j = c * unit
            m, ref = distortion(j), _distortion_svd(j)
            assert set(m) == set(ref)
            s = np.abs(ref["singular_values"])
            s1, sd_ = s[:, 0], s[:, -1]
            # det: both backward stable, each the det of J + E with |E| <= e s1 (e = 5e-14, some 200 ulp),
            # so each is off the exact one by <= d e s1 * s1 s2 (the first-order term, ||cof J|| = s1 s2)
            # + the rest of the expansion, 3 s1 (e s1)^2 + (e s1)^3 in 3D (a rank-1 J has s2 ~ 0: these
            # then dominate); the two differ by at most twice that: the bound below, with 2e = 1e-13
            e = 1e-13
            if d == 3:
                bound = 3 * e * s1 * s1 * s[:, 1] + 3 * s1 * (e * s1) ** 2 + (e * s1) ** 3
            else:
                bound = 2 * e * s1 * s1 + (e * s1) ** 2
            assert np.all(np.abs(m["det"] - ref["det"]) <= bound), name
            # K = s1 / sd: both are within a few ulp of s1 of the exact sd, so K to about eps K^2 relatively
            k_ref = s1 / sd_
            ok = sd_ > 1e-6 * s1
            rel = np.abs(m["conformal"][ok] / k_ref[ok] - 1)
            assert np.all(rel <= 20 * EPS * k_ref[ok]), (name, rel.max())
            for key in ("isometric", "symmetric_dirichlet"):
                rel = np.abs(m[key][ok] / ref[key][ok] - 1)
                assert np.all(rel <= 20 * EPS * k_ref[ok] ** 2), (name, key, rel.max())


def exact_singular_values(j):
    """Singular values of a 3x3 float matrix to ~1e-30: J^T J and its characteristic
    polynomial in exact rationals, its roots by bisection in 80 digits (simple roots only)."""
    getcontext().prec = 80
    f = [[Fraction(float(x)) for x in row] for row in j]
    b = [[sum(f[k][r] * f[k][c] for k in range(3)) for c in range(3)] for r in range(3)]
    c2 = b[0][0] + b[1][1] + b[2][2]
    c1 = (b[0][0] * b[1][1] - b[0][1] ** 2 + b[0][0] * b[2][2] - b[0][2] ** 2 + b[1][1] * b[2][2] - b[1][2] ** 2)
    c0 = (b[0][0] * (b[1][1] * b[2][2] - b[1][2] ** 2) - b[0][1] * (b[0][1] * b[2][2] - b[1][2] * b[0][2])
          + b[0][2] * (b[0][1] * b[1][2] - b[1][1] * b[0][2]))
    c2, c1, c0 = (Decimal(q.numerator) / Decimal(q.denominator) for q in (c2, c1, c0))

    def p(x):
        return ((x - c2) * x + c1) * x - c0

    root = (c2 * c2 - 3 * c1).sqrt()  # p' = 0 at (c2 -+ root) / 3: the three roots lie between
    cuts = [Decimal(0), (c2 - root) / 3, (c2 + root) / 3, c2]
    out = []
    for lo, hi in itertools.pairwise(cuts):
        neg = p(lo) < 0
        for _ in range(280):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if (p(mid) < 0) == neg else (lo, mid)
        out.append(float(max(lo, Decimal(0)).sqrt()))
    return np.array(out[::-1])


def test_conformal_distortion_against_exact_singular_values():
    # With cond K, each sigma within eps sigma_1 makes K accurate to ~eps K relatively, no better:
    # LAPACK's svd too. The kernel must be as accurate as svd is.
    rng = np.random.default_rng(20)
    for log_k in (0.5, 3, 6, 9):
        s = np.column_stack([np.ones(40), 10 ** (-log_k * rng.uniform(0.1, 0.9, 40)), np.full(40, 10.0**-log_k)])
        j = with_singular_values(rng, s)
        exact = np.array([exact_singular_values(x) for x in j])
        k_exact = exact[:, 0] / exact[:, 2]
        svd = np.linalg.svd(j, compute_uv=False)
        err_svd = np.abs(svd[:, 0] / svd[:, 2] / k_exact - 1).max()
        err = np.abs(distortion(j)["conformal"] / k_exact - 1).max()
        assert np.abs(np.abs(signed_singular_values(j)) - exact).max() <= 4 * EPS
        assert err <= max(2 * err_svd, 4 * EPS * 10**log_k), (log_k, err, err_svd)


@pytest.mark.parametrize("d", [2, 3])
def test_rotation_and_scale_invariance(d):
    rng = np.random.default_rng(30 + d)
    for name, j in families(rng, d, n=1000):
        s = signed_singular_values(j)
        r1, r2 = random_rotations(rng, len(j), d), random_rotations(rng, len(j), d)
        rotated = signed_singular_values(r1 @ j @ r2)
        assert np.abs(np.abs(rotated) - np.abs(s)).max(axis=1).max() <= 1e-13 * np.abs(s).max(), name
        for k in (-500, -3, 1, 480):  # a power of two scales exactly
            assert np.array_equal(signed_singular_values(2.0**k * j), 2.0**k * s), (name, k)
        c = 7.3
        assert np.all(np.abs(signed_singular_values(c * j) - c * s) <= 8 * EPS * c * np.abs(s[:, :1])), name
        # J -> -J flips the orientation in 3D (det -> -det), not in 2D
        flipped = signed_singular_values(-j)
        assert np.array_equal(np.sign(flipped[:, -1]) * np.sign(s[:, -1]), np.sign(s[:, -1]) ** 2 * (-1) ** d)


@pytest.mark.parametrize("d", [2, 3])
def test_non_finite_rows_give_nan_and_shapes_are_kept(d):
    rng = np.random.default_rng(40 + d)
    j = rng.normal(size=(2, 5, d, d))
    j[0, 1, 0, 0] = np.nan
    j[1, 3, d - 1, 1] = np.inf
    bad = np.zeros((2, 5), dtype=bool)
    bad[0, 1] = bad[1, 3] = True
    m = distortion(j)
    assert m["singular_values"].shape == (2, 5, d)
    for key, v in m.items():
        expected = bad if v.ndim == 2 else np.repeat(bad[..., None], d, axis=-1)
        assert np.array_equal(np.isnan(v), expected), key
    ref = _distortion_svd(j)
    np.testing.assert_allclose(m["conformal"], ref["conformal"], rtol=1e-12)
    one = signed_singular_values(j[0, 0])
    assert one.shape == (d,) and np.allclose(one, m["singular_values"][0, 0], rtol=1e-15, atol=0)


@pytest.mark.parametrize("d", [2, 3])
def test_zero_and_identity(d):
    m = distortion(np.stack([np.zeros((d, d)), np.eye(d), -np.eye(d)]))
    ref = _distortion_svd(np.stack([np.zeros((d, d)), np.eye(d), -np.eye(d)]))
    for key in m:
        np.testing.assert_array_equal(np.nan_to_num(m[key], nan=-7), np.nan_to_num(ref[key], nan=-7), err_msg=key)


def test_other_sizes_use_svd():
    rng = np.random.default_rng(50)
    for d in (1, 4):
        j = rng.normal(size=(20, d, d))
        m = distortion(j)
        np.testing.assert_allclose(np.abs(m["singular_values"]), np.linalg.svd(j, compute_uv=False), rtol=1e-14)
        np.testing.assert_allclose(m["det"], np.linalg.det(j), rtol=1e-12)


def old_weighted_quantile(values, weights, q):
    order = np.argsort(values, kind="stable")
    cw = np.cumsum(weights[order])
    k = np.searchsorted(cw, q * cw[-1], side="left")
    return float(values[order][min(k, len(values) - 1)])


def old_summarize(values, weights=None):
    """The statistics before one sort served them all: three sorts."""
    x = np.asarray(values, dtype=np.float64)
    w = np.ones_like(x) if weights is None else np.asarray(weights, dtype=np.float64)
    keep = np.isfinite(x) & (w > 0)
    x, w = x[keep], w[keep]
    if not len(x):
        return {s: None for s in ("min", "mean", "median", "p95", "p99", "max")}
    return {"min": float(x.min()), "mean": float(np.sum(w * x) / np.sum(w)),
            "median": old_weighted_quantile(x, w, 0.5), "p95": old_weighted_quantile(x, w, 0.95),
            "p99": old_weighted_quantile(x, w, 0.99), "max": float(x.max())}


def test_summarize_matches_the_three_sort_version_exactly():
    rng = np.random.default_rng(60)
    for trial in range(300):
        n = int(rng.choice([1, 2, 3, 7, 20, 101, 1000, 5000]))
        x = rng.normal(size=n)
        if trial % 3 == 0:
            x = np.round(x, 1)  # many ties
        if trial % 4 == 1:
            x[rng.random(n) < 0.2] = np.nan
        if trial % 7 == 2:
            x[rng.random(n) < 0.1] = np.inf
        w = rng.random(n)
        if trial % 2:
            w[rng.random(n) < 0.3] = 0.0
        if trial % 5 == 3:
            w = rng.integers(0, 4, n).astype(np.float64)  # cumulative weights hit q W exactly
        for weights in (w, None):
            assert summarize(x, weights) == old_summarize(x, weights), (trial, weights is None)


def test_summarize_edge_cases():
    for x, w in [([2.5], None), ([2.5], [3.0]), ([np.nan, 1.0], [1.0, 0.0]), ([np.nan], None), ([], None),
                 ([1.0, 1.0, 1.0], [0.0, 2.0, 0.0]), ([-0.0, 0.0, 5.0], None)]:
        a, b = summarize(np.array(x), None if w is None else np.array(w)), old_summarize(np.array(x), w and np.array(w))
        assert a == b, (x, w)


def test_weighted_quantiles_match_one_at_a_time():
    rng = np.random.default_rng(61)
    qs = [0.0, 1e-9, 0.1, 0.25, 0.5, 0.95, 0.99, 1.0 - 1e-12, 1.0]
    for n in (1, 2, 5, 64, 999):
        x = np.round(rng.normal(size=n), 1)
        for w in (rng.random(n), rng.integers(1, 3, n).astype(np.float64), np.ones(n)):
            old = [old_weighted_quantile(x, w, q) for q in qs]
            assert weighted_quantiles(x, w, qs) == old
            assert [weighted_quantile(x, w, q) for q in qs] == old
        assert weighted_quantiles(x, None, qs) == [old_weighted_quantile(x, np.ones(n), q) for q in qs]
