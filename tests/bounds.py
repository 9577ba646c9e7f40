"""Rounding-error bounds for comparing two computations of the same value (Higham, *Accuracy and
Stability of Numerical Algorithms*, 2nd ed., ch. 3). They hold for any summation order, with or
without fused multiply-adds, so a test that uses them passes on every CPU and every BLAS."""

import numpy as np


def unit_roundoff(dtype):
    """u = eps / 2: |fl(x op y) - x op y| <= u |x op y| (round to nearest)."""
    return np.finfo(dtype).eps / 2


def gamma(n, dtype=np.float64):
    """gamma_n = n u / (1 - n u): the relative error bound of n roundings in sequence."""
    nu = n * unit_roundoff(dtype)
    assert nu < 1, "too many terms for a bound"
    return nu / (1 - nu)


def product_bound(a, b, dtype=np.float64):
    """|fl(a @ b) - a @ b| <= gamma_n |a| @ |b| elementwise, n the inner dimension, in ``dtype``'s
    arithmetic, for any order of the n products' sum (a BLAS's blocking, a kernel's vector lanes)."""
    a, b = np.abs(np.asarray(a, np.float64)), np.abs(np.asarray(b, np.float64))
    return gamma(max(a.shape[-1], 1), dtype) * (a @ b)
