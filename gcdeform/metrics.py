"""Distortion metrics of a map from the singular values of its Jacobians."""

import numpy as np


def signed_singular_values(jac):
    """Singular values sigma_1 >= sigma_2 >= |sigma_3| of (..., d, d) Jacobians,
    with the last one negative where det < 0 (the map folds space there).
    Rows holding NaN (points on the cage) give NaN."""
    jac = np.asarray(jac, dtype=np.float64)
    s = np.full(jac.shape[:-1], np.nan)
    ok = np.all(np.isfinite(jac), axis=(-2, -1))
    s[ok] = np.linalg.svd(jac[ok], compute_uv=False)
    det = np.linalg.det(np.where(ok[..., None, None], jac, 1.0))
    s[..., -1] *= np.where(det < 0, -1.0, 1.0)
    return s


def distortion(jac):
    """Per-point distortion metrics of (..., d, d) Jacobians, as a dict of arrays.

    - ``conformal``: K = sigma_1 / |sigma_d| (1 for a similarity)
    - ``det``: det DF (<= 0: inverted)
    - ``isometric``: max(sigma_1, 1/|sigma_d|) (1 for a rigid motion)
    - ``symmetric_dirichlet``: sum(sigma^2 + sigma^-2) (2d for a rigid motion)

    NaN rows (points on the cage) give NaN metrics; the summaries leave them out.
    """
    s = signed_singular_values(jac)
    a = np.abs(s)
    ok = np.all(np.isfinite(jac), axis=(-2, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return dict(
            singular_values=s,
            conformal=a[..., 0] / a[..., -1],
            det=np.where(ok, np.linalg.det(np.where(ok[..., None, None], jac, 1.0)), np.nan),
            isometric=np.maximum(a[..., 0], 1.0 / a[..., -1]),
            symmetric_dirichlet=np.sum(a**2 + a**-2.0, axis=-1),
        )
