"""Distortion metrics of a map from the singular values of its Jacobians.

2x2 and 3x3 Jacobians go through the compiled kernel of
:mod:`gcdeform.kernels.svd3` (one pass per matrix: singular values, det and
the metrics); a few of them (a small job), and other sizes, through
``np.linalg.svd``.
"""

from __future__ import annotations

import numpy as np

from ._typing import ArrayLike, NDArray


def signed_singular_values(jac):
    """Singular values sigma_1 >= sigma_2 >= |sigma_3| of (..., d, d) Jacobians,
    with the last one negative where det < 0 (the map folds space there).
    Rows holding NaN (points on the cage) give NaN.

    >>> import numpy as np
    >>> signed_singular_values(np.diag([1.0, -4.0, 2.0])).round(12).tolist()
    [4.0, 2.0, -1.0]
    """
    return distortion(jac)["singular_values"]


def distortion(jac: ArrayLike, *, plain: bool | None = None) -> dict[str, NDArray]:
    r"""Per-point distortion metrics of Jacobians, from their signed singular values.

    With :math:`\sigma_1 \ge \dots \ge \sigma_d` the singular values of DF, the last
    negative where det DF < 0:

    - ``singular_values``: (..., d), as :func:`signed_singular_values`;
    - ``conformal``: :math:`K = \sigma_1 / |\sigma_d|` (1 for a similarity);
    - ``det``: det DF (<= 0: inverted);
    - ``isometric``: :math:`\max(\sigma_1, 1/|\sigma_d|)` (1 for a rigid motion);
    - ``symmetric_dirichlet``: :math:`\sum_i \sigma_i^2 + \sigma_i^{-2}` (2d for a rigid motion).

    Parameters
    ----------
    jac : (..., d, d) array_like
        Jacobians, d = 2 or 3.
    plain : bool, optional
        By ``np.linalg.svd`` (nothing compiled); None: for at most
        :data:`~gcdeform.constants.PLAIN_MAX_MATRICES` of them.

    Returns
    -------
    dict of str to ndarray
        Each metric, shape (...), and ``singular_values`` (..., d).

    Notes
    -----
    NaN rows (points on the cage) give NaN metrics; the summaries leave them out.
    Each singular value is within a few ulp of :math:`\sigma_1` of the exact one
    (as LAPACK's); K, a ratio, is then accurate to about eps K relatively.

    Examples
    --------
    >>> import numpy as np
    >>> m = distortion(np.array([[2.0, 0.0], [0.0, -0.5]]))
    >>> [round(float(m[k]), 12) for k in ("conformal", "det", "isometric", "symmetric_dirichlet")]
    [4.0, -1.0, 2.0, 8.5]
    """
    from .constants import PLAIN_MAX_MATRICES
    from .plain import small

    jac = np.asarray(jac, dtype=np.float64)
    if plain is None:
        plain = small(jac.size // max(1, jac.shape[-1] ** 2) if jac.ndim >= 2 else 0, PLAIN_MAX_MATRICES)
    if plain or jac.ndim < 2 or jac.shape[-2:] not in ((2, 2), (3, 3)):
        return _distortion_svd(jac)
    from .kernels.svd3 import singular_value_metrics

    batch = jac.shape[:-2]
    s, det, conf, iso, sd = singular_value_metrics(jac.reshape(-1, *jac.shape[-2:]))
    return {"singular_values": s.reshape(*batch, s.shape[-1]), "conformal": conf.reshape(batch),
            "det": det.reshape(batch), "isometric": iso.reshape(batch), "symmetric_dirichlet": sd.reshape(batch)}


def _svd_and_det(jac):
    """Signed singular values (..., d) and det (...) of (..., d, d) ``jac`` by ``np.linalg.svd``, NaN for
    rows holding NaN or inf.

    As the kernel (:mod:`gcdeform.kernels.svd3`): each matrix is first scaled by a power of two (exact) so
    that its largest entry is in [0.5, 1), and det is sign x sigma_1 ... sigma_d, scaled back (it over- or
    underflows only as the true value does). The sign is that of ``np.linalg.det``, or, where that is 0,
    of the triple product of the columns (3D); both change sign exactly with J -> -J (rounding is
    symmetric). Where both are 0, sigma_d is set to 0 (it is within the SVD's backward error of it)."""
    jac = np.asarray(jac, dtype=np.float64)
    d = jac.shape[-1]
    ok = np.all(np.isfinite(jac), axis=(-2, -1))
    top = np.where(ok, np.abs(np.where(ok[..., None, None], jac, 0.0)).max(axis=(-2, -1)), 1.0)
    e = np.frexp(np.where(top > 0, top, 1.0))[1]
    m = np.ldexp(np.where(ok[..., None, None], jac, 1.0), -e[..., None, None])
    s = np.linalg.svd(m, compute_uv=False)
    sign = np.sign(np.linalg.det(m))
    if d == 3:
        triple = np.einsum("...i,...i->...", m[..., 0], np.cross(m[..., 1], m[..., 2]))
        sign = np.where(sign == 0, np.sign(triple), sign)
    s[..., -1] *= sign
    det = np.ldexp(np.prod(s, axis=-1), d * e)
    s = np.ldexp(s, e[..., None])
    s, det = np.where(ok[..., None], s, np.nan), np.where(ok, det, np.nan)
    return s, det


def _signed_singular_values_svd(jac):
    """:func:`signed_singular_values` by ``np.linalg.svd``, for any d (and as the benchmark's reference)."""
    return _svd_and_det(jac)[0]


def _distortion_svd(jac):
    """:func:`distortion` by ``np.linalg.svd`` and ``np.linalg.det``, for any d."""
    s, det = _svd_and_det(jac)
    a = np.abs(s)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return {
            "singular_values": s,
            "conformal": a[..., 0] / a[..., -1],
            "det": det,
            "isometric": np.maximum(a[..., 0], 1.0 / a[..., -1]),
            "symmetric_dirichlet": np.sum(a**2 + a**-2.0, axis=-1),
        }
