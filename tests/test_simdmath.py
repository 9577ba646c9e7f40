"""The branch-free logs and atan2 of gcdeform._simdmath against long-double references."""

import numpy as np
import pytest
from numba import njit

from gcdeform.kernels.simdmath import atan2, log_inplace, log_ratio

LD = np.longdouble
pytestmark = pytest.mark.skipif(np.finfo(LD).nmant < 60, reason="needs an 80-bit long double reference")


@njit(error_model="numpy", fastmath={"contract"})
def _log_ratio_array(a, b):
    out = np.empty_like(a)
    for j in range(a.size):
        out[j] = log_ratio(a[j], b[j])
    return out


@njit(error_model="numpy", fastmath={"contract"})
def _log_array(x):
    out = x.copy()
    log_inplace(out, np.empty(x.size, dtype=np.int64), np.empty(x.size))
    return out


@njit(error_model="numpy", fastmath={"contract"})
def _atan2_array(y, x):
    out = np.empty_like(y)
    for j in range(y.size):
        out[j] = atan2(y[j], x[j])
    return out


def ulps(got, ref):
    """|got - ref| in units of the last place of ref rounded to float64."""
    ref64 = ref.astype(np.float64)
    unit = np.spacing(np.maximum(np.abs(ref64), np.finfo(np.float64).tiny))
    return (np.abs(got.astype(LD) - ref) / unit.astype(LD)).astype(np.float64)


def log_ratio_reference(a, b):
    """log(a/b) to long-double precision; log1p of the exact (a-b) near a = b."""
    a, b = a.astype(LD), b.astype(LD)
    near = np.abs(a - b) < 0.5 * b
    with np.errstate(all="ignore"):
        far = np.log(a) - np.log(b)  # exact inputs, so only 2^-64 relative rounding
        close = np.log1p((a - b) / b)  # a - b is exact here (Sterbenz)
    return np.where(near, close, far)


def log_uniform(rng, n, lo, hi):
    return 10.0 ** rng.uniform(lo, hi, n)


def test_log_ratio_over_many_decades():
    rng = np.random.default_rng(0)
    a = log_uniform(rng, 200_000, -300, 300)
    b = log_uniform(rng, 200_000, -300, 300)
    assert ulps(_log_ratio_array(a, b), log_ratio_reference(a, b)).max() <= 2.0


def test_log_ratio_near_one_and_at_the_reduction_boundaries():
    rng = np.random.default_rng(1)
    b = log_uniform(rng, 100_000, -20, 20)
    rel = np.concatenate([
        np.sign(rng.standard_normal(25_000)) * log_uniform(rng, 25_000, -16, -1),  # a close to b
        np.sqrt(2.0) * (1 + rng.uniform(-1e-12, 1e-12, 25_000)) - 1,  # ma/mb near sqrt(2)
        np.sqrt(0.5) * (1 + rng.uniform(-1e-12, 1e-12, 25_000)) - 1,  # ma/mb near sqrt(1/2)
        rng.uniform(-0.9, 9.0, 25_000),
    ])
    a = b * (1.0 + rel)
    assert ulps(_log_ratio_array(a, b), log_ratio_reference(a, b)).max() <= 2.0


def test_log_ratio_of_one_and_of_huge_and_tiny_arguments():
    x = np.array([1.0, 2.0, 0.5, np.e, 1e300, 1e-300, 1.7e308, 2.3e-308])
    one = np.ones_like(x)
    assert ulps(_log_ratio_array(x, one), np.log(x.astype(LD))).max() <= 1.0
    assert _log_ratio_array(one, one)[0] == 0.0
    # the kernel's log arguments (R+|d|)^2 / 2q reach 1e40 near an edge; the
    # ratio itself may even lie outside the float64 range
    a = np.array([1e300, 1e-300, 1e200, 3.0])
    b = np.array([1e-300, 1e300, 1e-160, 1e-300])
    ref = np.log(a.astype(LD)) - np.log(b.astype(LD))
    assert ulps(_log_ratio_array(a, b), ref).max() <= 1.0


def test_log_inplace_over_the_whole_normal_range():
    rng = np.random.default_rng(4)
    x = np.concatenate([log_uniform(rng, 200_000, -307, 308), 1 + rng.uniform(-0.3, 0.5, 50_000),
                        [1.0, 2.0, 0.5, np.sqrt(2.0), np.finfo(np.float64).tiny, np.finfo(np.float64).max]])
    assert ulps(_log_array(x), np.log(x.astype(LD))).max() <= 1.0


def test_atan2_all_quadrants_over_many_decades():
    rng = np.random.default_rng(2)
    n = 200_000
    y = np.sign(rng.standard_normal(n)) * log_uniform(rng, n, -30, 30)
    x = np.sign(rng.standard_normal(n)) * log_uniform(rng, n, -30, 30)
    assert ulps(_atan2_array(y, x), np.arctan2(y.astype(LD), x.astype(LD))).max() <= 2.0


def test_atan2_around_the_reduction_boundaries_and_the_axes():
    rng = np.random.default_rng(3)
    n = 50_000
    hi = np.sign(rng.standard_normal(n)) * log_uniform(rng, n, -10, 10)
    ratio = np.concatenate([
        0.66 * (1 + rng.uniform(-1e-9, 1e-9, n // 5)),  # the switch to (t-1)/(t+1)
        1 + rng.uniform(-1e-9, 1e-9, n // 5),  # |y| = |x|
        rng.uniform(0.0, 1.0, n // 5),
        log_uniform(rng, n // 5, -300, -1),  # near the axes
        np.zeros(n // 5),
    ]) * np.sign(rng.standard_normal(n))
    lo = ratio * np.abs(hi) + 0.0  # + 0.0: no negative zeros, where atan2 is documented to differ
    for y, x in [(lo, hi), (hi, lo)]:
        assert ulps(_atan2_array(y, x), np.arctan2(y.astype(LD), x.astype(LD))).max() <= 2.0


def test_atan2_special_values():
    y = np.array([0.0, 0.0, 0.0, 1.0, -1.0, 1.0, -1.0, 1e-300, 3.0])
    x = np.array([0.0, 1.0, -1.0, 0.0, 0.0, -1.0, -1.0, 1e300, 3.0])
    expect = np.array([0.0, 0.0, np.pi, np.pi / 2, -np.pi / 2, 3 * np.pi / 4, -3 * np.pi / 4, 0.0, np.pi / 4])
    np.testing.assert_array_equal(_atan2_array(y, x), expect)
