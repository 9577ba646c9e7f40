"""Array helpers for cages and points, shared by the kernels, the deformation and the checks: validation
(:func:`as_cage`, :func:`as_points`), the unit frame the kernels work in, face normals, closest points,
chunking.

Pure numpy, no I/O. A 3D cage is ``vertices`` (V,3) float64 and ``faces`` (T,3)
int, counter-clockwise seen from outside, so that ``(b-a) x (c-a)`` points out.
"""

from __future__ import annotations

import numpy as np

from ._typing import ArrayLike, NDArray
from .constants import DEGENERATE_TOL, FLOAT32_DIAGONALS
from .errors import CageError, OptionError, PointsOnCageError

# ---------------------------------------------------------------- the unit frame


def vector_norm(x, axis=-1, keepdims=False):
    """Euclidean norm along ``axis`` without overflow or underflow of the squares.

    The components are divided by the largest one first, so the result is exact
    to rounding for any finite input whose norm is representable (inf otherwise).
    """
    x = np.asarray(x, dtype=np.float64)
    m = np.max(np.abs(x), axis=axis, keepdims=True)
    with np.errstate(over="ignore", invalid="ignore"):
        r = m * np.sqrt(np.sum(np.square(x / np.where(m > 0, m, 1.0)), axis=axis, keepdims=True))
    return r if keepdims else np.squeeze(r, axis=axis)


def unit_frame(vertices):
    """The similarity that puts a cage in its unit frame: ``(center, scale)``.

    ``center`` (d,) is the centre of the axis-aligned bounding box and ``scale``
    the power of two nearest its diagonal, so that ``(x - center) / scale`` has
    a diagonal in [0.7, 1.42] and the scaling itself is exact. Computed without
    overflow for any finite vertices (``scale`` is 1 for a cage of zero size).
    """
    v = np.asarray(vertices, dtype=np.float64)
    v = v.reshape(-1, v.shape[-1])
    lo, hi = v.min(axis=0), v.max(axis=0)
    center = 0.5 * lo + 0.5 * hi  # no overflow, unlike (lo + hi) / 2
    half = 0.5 * hi - 0.5 * lo
    big = float(np.max(half)) if half.size else 0.0
    if not (np.isfinite(big) and big > 0.0):
        return center, 1.0
    # log2 of the half diagonal, from half / big so that its norm cannot overflow (half extents near 1e308)
    log_half_diag = np.log2(big) + np.log2(vector_norm(half / big))
    # 2^e nearest the diagonal 2 * half_diag; e clamped to the normal range of float64
    e = int(np.clip(np.floor(log_half_diag + 1.5), -1022, 1023))
    return center, float(np.ldexp(1.0, e))


#: How many cage sizes away a point may lie (cubes of it stay finite in float64).
FAR = 1e100


def to_unit(points, center, scale):
    """``(points - center) / scale``, a new C-contiguous float64 array (one O(N) pass).

    Raises :class:`OptionError` if a point lies too far from the cage for its
    unit-frame coordinates to be representable: beyond :data:`FAR` cage sizes,
    where the kernels' squares and cubes of them would overflow.
    """
    p = np.asarray(points, dtype=np.float64)
    out = np.empty(p.shape)
    with np.errstate(over="ignore", invalid="ignore"):
        np.subtract(p, center, out=out)
        out /= scale
    if not np.all(np.abs(out) <= FAR):  # NaN fails too
        raise OptionError("points contain NaN or inf, or lie too far from the cage to be represented "
                          f"relative to its size (more than {FAR:.0e} cage sizes away)")
    return out


def normalize(vertices, *points):
    """Vertices and points in the cage's unit frame: ``(center, scale, unit vertices, *unit points)``.

    ``center, scale`` are those of :func:`unit_frame`; back in the caller's units
    a length ``l`` is ``scale * l``. Green Coordinates are similarity invariant:
    phi is the same in both frames, 3D psi and the signed heights of the exit
    faces scale with ``scale``, grad phi with ``1 / scale``, grad psi not at all
    (2D psi: see :class:`UnitFrame`). Every kernel works in the unit frame, so
    no result depends on the units of the input (no overflow of squares or
    cubes of lengths at 1e200, no underflow at 1e-200).

    >>> import numpy as np
    >>> c, s, v, p = normalize(np.array([[0.0, 0.0], [4.0, 3.0]]), [[2.0, 2.0]])
    >>> c.tolist(), s, v.tolist(), p.tolist()
    ([2.0, 1.5], 4.0, [[-0.5, -0.375], [0.5, 0.375]], [[0.0, 0.125]])
    """
    center, scale = unit_frame(vertices)
    return (center, scale) + tuple(to_unit(a, center, scale) for a in (vertices, *points))


class UnitFrame:
    """The unit frame of a validated cage, for the per-cage tables of the kernels.

    ``vertices`` stays in the caller's units; ``unit_vertices``, and every table
    a subclass derives from them, are in the unit frame (:func:`normalize`).
    ``diagonal`` and ``unit_diagonal`` are the bounding-box diagonals in both.
    :meth:`to_unit` maps evaluation points, :meth:`psi_to_real` maps psi back.
    """

    #: 2D only: the per-edge shift of psi between the frames (see :meth:`psi_to_real`)
    psi_shift = None

    def __init__(self, vertices):
        self.vertices = vertices
        self.center, self.scale = unit_frame(vertices)
        self.unit_vertices = to_unit(vertices, self.center, self.scale)
        self.diagonal = bounding_diagonal(vertices)
        self.unit_diagonal = bounding_diagonal(self.unit_vertices)

    def to_unit(self, points):
        """Points (N,d) in the unit frame, a new array."""
        return to_unit(points, self.center, self.scale)

    def psi_to_real(self, psi):
        """Unit-frame psi rows to the caller's units, in place: ``psi * scale (+ psi_shift in 2D)``.

        3D psi is homogeneous of degree 1 in lengths. 2D psi is not: the log
        kernel gives psi_j = scale psi_j^unit - log(scale) |e_j| / 2pi, a shift
        that cancels in ``sum psi_j n_j`` and in the deformation (the edges of a
        closed polygon sum to zero) but is part of the defined values.
        """
        psi *= self.scale
        if self.psi_shift is not None:
            psi += self.psi_shift.astype(psi.dtype, copy=False)
        return psi

    def check_storage(self, dtype):
        """Refuse float32 storage where psi (which scales with the cage) would overflow or underflow it."""
        lo, hi = FLOAT32_DIAGONALS
        if np.dtype(dtype) == np.float32 and not lo <= self.diagonal <= hi:
            raise OptionError(f"float32 storage cannot hold the coordinates of a cage of diagonal "
                              f"{self.diagonal:.3g} (psi scales with the cage; float32 covers diagonals "
                              f"{lo:g} to {hi:g}): use float64")


# ---------------------------------------------------------------- shared by the coordinate functions

OUTSIDE_OPTIONS = ("raise", "allow", "mask")


def coordinate_options(dtype, on_cage, outside="raise"):
    """Check the options every coordinate function takes; returns the storage dtype."""
    if on_cage not in ("raise", "mask"):
        raise OptionError(f"on_cage must be 'raise' or 'mask', got {on_cage!r}")
    if not isinstance(outside, str) or outside not in OUTSIDE_OPTIONS:
        raise OptionError(f"outside must be one of {', '.join(map(repr, OUTSIDE_OPTIONS))}, got {outside!r}")
    dtype = np.dtype(dtype)
    if dtype not in (np.float64, np.float32):
        raise OptionError(f"dtype must be float64 or float32, got {dtype}")
    return dtype


def output_arrays(out, shapes, dtype):
    """The arrays a kernel fills: ``out`` (a caller's reused buffers, checked) or new ones.

    >>> phi, psi = output_arrays(None, [(2, 8), (2, 12)], np.float64)
    >>> phi.shape, psi.shape
    ((2, 8), (2, 12))
    """
    if out is None:
        return [np.empty(s, dtype=dtype) for s in shapes]
    out = list(out)
    for a, s in zip(out, shapes, strict=True):
        if a.shape != tuple(s) or a.dtype != dtype or not a.flags.c_contiguous:
            raise OptionError(f"an output array must be C-contiguous {dtype} of shape {tuple(s)}, "
                              f"got {a.dtype} {a.shape}")
    return out


def as_points(points, dim):
    """Evaluation points as a C-contiguous (N, dim) float64 array of finite numbers."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != dim:
        raise OptionError(f"points must have shape (N, {dim}), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise OptionError("points contain NaN or inf")
    return pts


def in_chunks(n, chunk_size, work, progress=None):
    """Call ``work(start, stop)`` over [0, n) in chunks, reporting ``progress(stop, n)``.

    Chunks bound the time between progress reports and Ctrl-C checks.
    """
    for s in range(0, n, chunk_size):
        e = min(n, s + chunk_size)
        work(s, e)
        if progress is not None:
            progress(e, n)


def outside_mask(winding, on_cage):
    """Points outside the cage: not on it, and winding number ``sum phi`` rounding to 0.

    ``sum phi`` is 1 inside and 0 outside (1/2 on the surface, flagged by
    ``on_cage``); a value that rounds to anything else is a cage that winds
    around the point another number of times (see :func:`gcdeform.bind_points`).
    """
    return ~on_cage & (np.rint(winding) == 0)


def on_cage_result(arrays, mask, on_cage, surface_tol, outside="allow", exterior=None, outside_error=None):
    """Zero the rows of points on the cage; return ``arrays`` (+ the masks) or raise.

    ``exterior`` (N,) marks the points outside (:func:`outside_mask`): with
    ``outside="raise"`` the error ``outside_error(rows)`` returns is raised if
    there are any, with ``"mask"`` the mask is returned after the on-cage one.
    Points on the cage are reported first.
    """
    for a in arrays:
        a[mask] = 0.0
    if on_cage == "raise" and mask.any():
        raise PointsOnCageError(np.flatnonzero(mask), surface_tol)
    out = tuple(arrays) + ((mask,) if on_cage == "mask" else ())
    if outside == "mask":
        out += (exterior,)
    elif outside == "raise" and exterior.any():
        raise outside_error(np.flatnonzero(exterior))
    return out


def as_cells(vertices, cells, dim, least, what):
    """Vertices (V,dim) float64 and cells (faces or edges, (T,dim)) int64, C-contiguous.

    Raises :class:`CageError` unless there are at least ``least`` of each, the
    cells hold integer indices of existing vertices. Shared by the 3D and 2D cages.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    c = np.asarray(cells)
    if v.ndim != 2 or v.shape[1] != dim or v.shape[0] < least:
        raise CageError(f"{dim}D cage vertices must have shape (V>={least}, {dim}), got {v.shape}")
    if c.ndim != 2 or c.shape[1] != dim or c.shape[0] < least:
        raise CageError(f"{dim}D cage {what}s must have shape ({what[0].upper()}>={least}, {dim}), got {c.shape}")
    if not np.issubdtype(c.dtype, np.integer) and not np.all(np.mod(c, 1) == 0):
        raise CageError(f"cage {what}s must hold integer vertex indices")
    c = np.ascontiguousarray(c, dtype=np.int64)
    if c.min() < 0 or c.max() >= v.shape[0]:
        raise CageError(f"cage {what} indices must lie in [0, {v.shape[0]}), got [{c.min()}, {c.max()}]")
    return v, c


def as_cage(vertices, faces, *, least=4):
    """Validate and convert a triangle cage (with ``least=1``: the triangles of a cage with quads too).

    Returns ``(vertices (V,3) float64 C-contiguous, faces (T,3) int64)``.
    Raises :class:`CageError` on wrong shapes, out-of-range indices,
    non-finite coordinates or zero-area faces.
    """
    v, f = as_cells(vertices, faces, 3, least, "face")
    if not np.all(np.isfinite(v)):
        raise CageError("cage vertices contain NaN or inf")
    _, _, unit = normalize(v)  # areas in the caller's units over- or underflow beyond ~1e150
    area2 = np.linalg.norm(face_cross(unit, f), axis=-1)
    diag = bounding_diagonal(unit)
    bad = np.flatnonzero(area2 <= DEGENERATE_TOL * diag * diag)
    if bad.size:
        raise CageError(f"{bad.size} degenerate (zero-area) cage face(s), e.g. face {bad[0]}")
    return v, f


def is_loop_list(vertices):
    """True for a list/tuple of (Vk,2) loops of a 2D cage (as opposed to one (V,d) array of vertices)."""
    return isinstance(vertices, (list, tuple)) and len(vertices) > 0 and all(
        np.ndim(loop) == 2 for loop in vertices)


def bounding_diagonal(points):
    """Length of the diagonal of the axis-aligned bounding box of ``points`` (..., d).

    No overflow of the squares (inf only if the diagonal itself exceeds the float64 range).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, np.shape(points)[-1])
    with np.errstate(over="ignore"):
        return float(vector_norm(p.max(axis=0) - p.min(axis=0)))


def face_cross(vertices, faces):
    """``(b-a) x (c-a)`` per face: twice the area times the unit normal.

    vertices (..., V, 3), faces (T, 3) -> (..., T, 3). Works on a stack of cages.
    """
    v = np.asarray(vertices, dtype=np.float64)
    a = v[..., faces[:, 0], :]
    return np.cross(v[..., faces[:, 1], :] - a, v[..., faces[:, 2], :] - a)


def face_normals(vertices: ArrayLike, faces: ArrayLike) -> NDArray:
    """Unit outward normals of a cage's triangles.

    Each face's edges are divided by their largest component before the cross
    product, so the normals are right at any scale (``face_cross`` is twice the
    area: it overflows beyond ~1e154 and underflows below ~1e-154).

    Parameters
    ----------
    vertices : (V, 3) or (..., V, 3) array_like
        A cage, or a stack of poses.
    faces : (T, 3) array_like of int
        Its triangles, counter-clockwise seen from outside.

    Returns
    -------
    (..., T, 3) ndarray

    Examples
    --------
    >>> v, f = unit_cube()
    >>> face_normals(v, f)[:2].tolist()   # the bottom face's two triangles look down
    [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
    """
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    a = v[..., f[:, 0], :]
    u, w = v[..., f[:, 1], :] - a, v[..., f[:, 2], :] - a
    m = np.maximum(np.abs(u).max(axis=-1), np.abs(w).max(axis=-1))[..., None]
    m = np.where(m > 0, m, 1.0)
    c = np.cross(u / m, w / m)
    return c / vector_norm(c, keepdims=True)


def signed_volume(vertices, faces):
    """Signed volume enclosed by a closed triangle cage (> 0 when outward oriented)."""
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = (v[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def unique_edges(faces):
    """Undirected edges of a triangle mesh and how each face uses them.

    Edge k of a face is the one opposite its corner k, i.e. from corner k+1 to
    corner k+2 (mod 3). Returns

    - ``edges`` (E,2) int64 with ``edges[:,0] < edges[:,1]``,
    - ``face_edges`` (T,3) int64: the edge index of edge k of each face,
    - ``face_edge_sign`` (T,3) float64: +1 where edge k runs from
      ``edges[e,0]`` to ``edges[e,1]``, -1 where it runs the other way.
    """
    f = np.asarray(faces, dtype=np.int64)
    a = f[:, [1, 2, 0]].ravel()
    b = f[:, [2, 0, 1]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    edges, inverse = np.unique(np.stack([lo, hi], axis=1), axis=0, return_inverse=True)
    face_edges = inverse.reshape(-1, 3).astype(np.int64)
    sign = np.where(a < b, 1.0, -1.0).reshape(-1, 3)
    return edges.astype(np.int64), face_edges, sign


def unit_cube(quads: bool = False) -> tuple[NDArray, NDArray]:
    """The unit cube cage of the reference values (``shared/spec/green-coordinates.md``).

    Parameters
    ----------
    quads : bool
        Six quads instead of twelve triangles.

    Returns
    -------
    vertices : (8, 3) ndarray
    faces : (12, 3) or (6, 4) ndarray of int
        Counter-clockwise seen from outside.

    Examples
    --------
    >>> v, f = unit_cube()
    >>> v.shape, f.shape, unit_cube(quads=True)[1].shape
    ((8, 3), (12, 3), (6, 4))"""
    v = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                  (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], dtype=np.float64)
    if quads:  # each the union of two of the triangles below, the same orientation
        return v, np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]],
                           dtype=np.int64)
    f = np.array([[0, 3, 2], [0, 2, 1], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.int64)
    return v, f


def closest_points_on_triangles(p, a, b, c):
    """Closest point to ``p`` on triangle (a, b, c), all broadcastable (..., 3) (Ericson, RTCD 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a

    def dot(x, y):
        return np.einsum("...i,...i->...", x, y)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v = vb * denom
        w = vc * denom
        res = a + ab * v[..., None] + ac * w[..., None]  # interior
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    cases = [  # later entries take precedence, as in the branchy original
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + (c - b) * t_bc[..., None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[..., None]),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[..., None]),
        ((d6 >= 0) & (d5 <= d6), c),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d1 <= 0) & (d2 <= 0), a),
    ]
    for mask, q in cases:
        res = np.where(mask[..., None], q, res)
    return res


def closest_points_on_segments(p, a, b):
    """Closest point to ``p`` on segment (a, b), all broadcastable (..., d)."""
    ab = b - a
    t = np.einsum("...i,...i->...", p - a, ab) / np.einsum("...i,...i->...", ab, ab)
    return a + np.clip(t, 0.0, 1.0)[..., None] * ab
