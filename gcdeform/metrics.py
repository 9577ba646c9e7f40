"""Distortion metrics of a map from the singular values of its Jacobians.

2x2 and 3x3 Jacobians go through the compiled kernel of
:mod:`gcdeform.kernels.svd3` (one pass per matrix: singular values, det and
the metrics); other sizes through ``np.linalg.svd``.
"""

import numpy as np


def signed_singular_values(jac):
    """Singular values sigma_1 >= sigma_2 >= |sigma_3| of (..., d, d) Jacobians,
    with the last one negative where det < 0 (the map folds space there).
    Rows holding NaN (points on the cage) give NaN.

    >>> import numpy as np
    >>> signed_singular_values(np.diag([1.0, -4.0, 2.0])).round(12).tolist()
    [4.0, 2.0, -1.0]
    """
    return distortion(jac)["singular_values"]


def distortion(jac):
    """Per-point distortion metrics of (..., d, d) Jacobians, as a dict of arrays.

    - ``singular_values``: (..., d), as :func:`signed_singular_values`
    - ``conformal``: K = sigma_1 / |sigma_d| (1 for a similarity)
    - ``det``: det DF (<= 0: inverted)
    - ``isometric``: max(sigma_1, 1/|sigma_d|) (1 for a rigid motion)
    - ``symmetric_dirichlet``: sum(sigma^2 + sigma^-2) (2d for a rigid motion)

    NaN rows (points on the cage) give NaN metrics; the summaries leave them out.
    Each singular value is within a few ulp of sigma_1 of the exact one (as
    LAPACK's); K, a ratio, is then accurate to about eps K relatively.

    >>> import numpy as np
    >>> m = distortion(np.array([[2.0, 0.0], [0.0, -0.5]]))
    >>> [round(float(m[k]), 12) for k in ("conformal", "det", "isometric", "symmetric_dirichlet")]
    [4.0, -1.0, 2.0, 8.5]
    """
    jac = np.asarray(jac, dtype=np.float64)
    if jac.ndim < 2 or jac.shape[-2:] not in ((2, 2), (3, 3)):
        return _distortion_svd(jac)
    from .kernels.svd3 import singular_value_metrics

    batch = jac.shape[:-2]
    s, det, conf, iso, sd = singular_value_metrics(jac.reshape(-1, *jac.shape[-2:]))
    return {"singular_values": s.reshape(*batch, s.shape[-1]), "conformal": conf.reshape(batch),
            "det": det.reshape(batch), "isometric": iso.reshape(batch), "symmetric_dirichlet": sd.reshape(batch)}


def _signed_singular_values_svd(jac):
    """:func:`signed_singular_values` by ``np.linalg.svd``, for any d (and as the benchmark's reference)."""
    jac = np.asarray(jac, dtype=np.float64)
    s = np.full(jac.shape[:-1], np.nan)
    ok = np.all(np.isfinite(jac), axis=(-2, -1))
    s[ok] = np.linalg.svd(jac[ok], compute_uv=False)
    det = np.linalg.det(np.where(ok[..., None, None], jac, 1.0))
    s[..., -1] *= np.where(det < 0, -1.0, 1.0)
    return s


def _distortion_svd(jac):
    """:func:`distortion` by ``np.linalg.svd`` and ``np.linalg.det``, for any d."""
    s = _signed_singular_values_svd(jac)
    a = np.abs(s)
    ok = np.all(np.isfinite(jac), axis=(-2, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return {
            "singular_values": s,
            "conformal": a[..., 0] / a[..., -1],
            "det": np.where(ok, np.linalg.det(np.where(ok[..., None, None], jac, 1.0)), np.nan),
            "isometric": np.maximum(a[..., 0], 1.0 / a[..., -1]),
            "symmetric_dirichlet": np.sum(a**2 + a**-2.0, axis=-1),
        }
