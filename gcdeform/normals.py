"""Normals and tangents carried by the deformation: the cofactor rule.

The space map F is smooth inside the cage, so a surface through x with
tangents t1, t2 goes to a surface with tangents J t1, J t2 (J = DF(x)), whose
normal is ``J t1 x J t2 = cof(J) (t1 x t2)``, where ``cof(J) = det(J) J^-T``.
A normal n therefore goes to ``cof(J) n`` normalised and a tangent t to
``J t`` normalised. The cofactor is built from cross products of J's columns,
so no inverse is taken: it stays exact for a nearly singular J, and where J
inverts the map (det J < 0) it flips n with the surface's orientation.
"""

import numpy as np


def cofactor_apply(jac, n):
    r"""``cof(J) n`` without normalising: ``n_0 (b x c) + n_1 (c x a) + n_2 (a x b)``.

    With a, b, c the columns of J, ``cof(J) = [b x c, c x a, a x b]``, which
    equals ``det(J) J^{-T}`` for an invertible J.

    Parameters
    ----------
    jac : (..., 3, 3) or (..., 2, 2) Jacobians (``jac[..., r, c] = dF_r / dx_c``). A 2x2
        Jacobian (a planar map) acts as ``diag(J, 1)`` on 3-vectors.
    n : (..., 3) vectors, broadcast against ``jac``'s leading shape.

    Returns
    -------
    (..., 3) float64

    Examples
    --------
    >>> import numpy as np
    >>> J = np.diag([2.0, 3.0, 4.0])
    >>> cofactor_apply(J, np.array([1.0, 0.0, 0.0])).tolist()
    [12.0, 0.0, 0.0]
    """
    jac = np.asarray(jac, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    if jac.shape[-1] == 2:
        jac = _planar_as_3d(jac)
    a, b, c = jac[..., :, 0], jac[..., :, 1], jac[..., :, 2]
    return (n[..., 0:1] * np.cross(b, c) + n[..., 1:2] * np.cross(c, a) + n[..., 2:3] * np.cross(a, b))


def transform_normals(jac, n):
    r"""Unit normals of the deformed surface: ``cof(J) n / |cof(J) n|``.

    Parameters
    ----------
    jac : (..., 3, 3) (or (..., 2, 2), see :func:`cofactor_apply`) Jacobians at the
        normals' points.
    n : (..., 3) normals (any length; only their direction counts).

    Returns
    -------
    (..., 3) float64 unit vectors; NaN where J or n is not finite or
    ``cof(J) n`` vanishes (a degenerate map there), for the caller to replace.

    Examples
    --------
    >>> import numpy as np
    >>> c, s = np.cos(0.3), np.sin(0.3)
    >>> R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    >>> n = np.array([1.0, 0.0, 0.0])
    >>> bool(np.allclose(transform_normals(5.0 * R, n), R @ n))
    True
    """
    return _unit(cofactor_apply(jac, n))


def transform_tangents(jac, t):
    r"""Unit tangents of the deformed surface: ``J t / |J t|`` (xyz only; a glTF
    tangent's w, its handedness, is the caller's to keep).

    Parameters
    ----------
    jac : (..., 3, 3) Jacobians; t : (..., 3) tangents.

    Returns
    -------
    (..., 3) float64 unit vectors, NaN where ``J t`` vanishes or is not finite.

    Examples
    --------
    >>> import numpy as np
    >>> transform_tangents(np.diag([2.0, 1.0, 1.0]), np.array([1.0, 1.0, 0.0])).round(6).tolist()
    [0.894427, 0.447214, 0.0]
    """
    jac = np.asarray(jac, dtype=np.float64)
    if jac.shape[-1] == 2:
        jac = _planar_as_3d(jac)
    return _unit(np.einsum("...rc,...c->...r", jac, np.asarray(t, dtype=np.float64)))


def _planar_as_3d(jac):
    """(..., 2, 2) -> (..., 3, 3) ``diag(J, 1)``: a planar map leaves z alone."""
    out = np.zeros(jac.shape[:-2] + (3, 3))
    out[..., :2, :2] = jac
    out[..., 2, 2] = 1.0
    return out


def _unit(x):
    """x / |x| by rows, scaled first so that huge or tiny vectors neither overflow nor underflow; NaN for 0."""
    scale = np.max(np.abs(x), axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        y = x / scale
        y /= np.linalg.norm(y, axis=-1, keepdims=True)
    y[~np.isfinite(y).all(axis=-1)] = np.nan
    return y
