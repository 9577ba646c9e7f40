r"""Applying coordinates to deformed cages.

.. math::

    F(\eta; P') = \sum_i \phi_i(\eta)\, v'_i + \sum_j \psi_j(\eta)\, s_j\, n'_j

with n'_j the unit normal of deformed face j and s_j the scale factor that makes
F reproduce similarities exactly (Lipman et al. 2008):

- 3D: ``s_j = sqrt(|u'|^2 |v|^2 - 2 (u'.v')(u.v) + |v'|^2 |u|^2) / (sqrt(8) area(t_j))``
  for rest edges u, v and deformed edges u', v' of face j.
- 2D: ``s_j = |e'_j| / |e_j|``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ._typing import ArrayLike, NDArray
from .arrays import face_normals, vector_norm
from .errors import OptionError, PoseError

if TYPE_CHECKING:
    from numpy.typing import DTypeLike

    from .polygons import CageSplit


def _cells(faces, what="faces"):
    """Faces (T,3) or edges (E,2) as int64 indices; refuse anything else (such as vertices given in their
    place, which an argument order mixed up would pass)."""
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] not in (2, 3) or not (np.issubdtype(f.dtype, np.integer) or f.size == 0):
        raise OptionError(f"{what} must be (T,3) triangles or (E,2) edges of integer vertex indices, got "
                         f"{f.dtype} {f.shape} (the order is rest_vertices, faces, deformed_vertices)")
    return f.astype(np.int64, copy=False)


def _face_scaled(u, v):
    """Edges u, v (..., T, 3) of each face and their largest component m (..., T, 1), with u / m and v / m.

    The scale factor is homogeneous (degree 1 in the deformed edges, -1 in the
    rest ones), so it is computed from edges of size ~1: the squares of
    squares of lengths it needs over- and underflow beyond ~1e77 and ~1e-77.
    """
    m = np.maximum(np.abs(u).max(axis=-1), np.abs(v).max(axis=-1))[..., None]
    safe = np.where(m > 0, m, 1.0)
    return m, u / safe, v / safe


def scale_factors(rest_vertices: ArrayLike, faces: ArrayLike, deformed_vertices: ArrayLike) -> NDArray:
    """Green Coordinates scale factors s_j of each face (3D) or edge (2D).

    In 3D, with u, v a rest face's edges and u', v' the deformed face's,

    .. math:: s = \\frac{\\sqrt{|u'|^2 |v|^2 - 2 (u' \\cdot v')(u \\cdot v) + |v'|^2 |u|^2}}{\\sqrt{8}\\,A},

    A the rest face's area: the stretch of the map that takes the face to its
    image, the same for every affine map between them (the paper's eq. 6). In 2D,
    the ratio of the edge's lengths.

    Parameters
    ----------
    rest_vertices : (V, d) array_like
        The rest cage, d = 2 or 3.
    faces : (T, 3) or (E, 2) array_like of int
        Triangles (3D) or edges (2D).
    deformed_vertices : (V, d) or (K, V, d) array_like
        The deformed cage, or a stack of them.

    Returns
    -------
    (T,) or (K, T) ndarray
        ``s == 1`` where a face is unchanged; a uniform scale by c gives ``s == c``.

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> bool(np.allclose(gcdeform.scale_factors(v, f, 2.0 * v), 2.0))
    True
    """
    rest = np.asarray(rest_vertices, dtype=np.float64)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    f = _cells(faces)
    if f.shape[1] == 2:
        e = rest[f[:, 1]] - rest[f[:, 0]]
        e2 = new[..., f[:, 1], :] - new[..., f[:, 0], :]
        return vector_norm(e2) / vector_norm(e)
    m, u, v = _face_scaled(rest[f[:, 1]] - rest[f[:, 0]], rest[f[:, 2]] - rest[f[:, 0]])
    m2, u2, v2 = _face_scaled(new[..., f[:, 1], :] - new[..., f[:, 0], :], new[..., f[:, 2], :] - new[..., f[:, 0], :])

    def dot(a, b):
        return np.einsum("...i,...i->...", a, b)

    area = 0.5 * np.linalg.norm(np.cross(u, v), axis=-1)
    num = dot(u2, u2) * dot(v, v) - 2.0 * dot(u2, v2) * dot(u, v) + dot(v2, v2) * dot(u, u)
    return (m2[..., 0] / m[..., 0]) * np.sqrt(np.maximum(num, 0.0)) / (np.sqrt(8.0) * area)


def edge_normals_2d(vertices, edges):
    """Outward unit normals (e_y, -e_x)/|e| of 2D cage edges, (..., E, 2)."""
    v = np.asarray(vertices, dtype=np.float64)
    e = v[..., edges[:, 1], :] - v[..., edges[:, 0], :]
    n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
    return n / np.hypot(e[..., 1], e[..., 0])[..., None]  # no overflow of the squares


def deform_basis(rest_vertices, deformed_vertices, faces, split=None):
    """The rows the coordinates multiply: ``[v'_i ; s_j n'_j]``, (..., V+T, d).

    ``split`` (:class:`gcdeform.polygons.CageSplit`) for a cage with polygons:

    - ``split4``: the faces are triangles over the vertices and the polygons'
      centres; the normals and scale factors are those of the split triangles,
      and the rows hold the V real vertices only (the centres' coordinates are
      folded into them);
    - ``bilinear``: after the triangles' rows, each quad's four
      ``sigma_{q,k} N'_{q,k}`` (corner normals and stretch factors,
      :mod:`gcdeform.kernels.bilinear`): (..., V+T+4Q, d).
    """
    centres = None if split is None else split.centres
    rest = np.asarray(rest_vertices, dtype=np.float64)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    f = np.asarray(faces)
    if new.shape[-2:] != rest.shape:
        raise ValueError(f"deformed cage has shape {new.shape[-2:]}, rest cage {rest.shape}")
    at_rest, moved = (rest, new) if centres is None else (centres.points(rest), centres.points(new))
    normals = edge_normals_2d(moved, f) if f.shape[1] == 2 else face_normals(moved, f)
    s = scale_factors(at_rest, f, moved)
    rows = [new, s[..., None] * normals]
    if split is not None and split.quads is not None and len(split.quads):
        from .kernels.bilinear import corner_normals, stretch_factors

        sigma = stretch_factors(rest, new, split.quads)  # (..., Q, 4)
        rows.append((sigma[..., None] * corner_normals(new, split.quads)).reshape(new.shape[:-2] + (-1, 3)))
    return np.concatenate(rows, axis=-2)


def pose_matrix(rest_vertices, deformed_vertices, faces, dtype=np.float64, split=None):
    r"""The matrix the coordinates multiply for K poses, centred: ``(B, shift)``.

    .. math::

        B = \begin{bmatrix} v'_{k,i} - c_k \\ s_{k,j}\, n'_{k,j} \end{bmatrix}_{k=1..K},
        \qquad F_k(\eta) = \phi(\eta)\, B_{:V} + \psi(\eta)\, B_{V:} + c_k

    with c_k the centre of pose k's bounding box. The last equality holds
    wherever ``sum_i phi_i = 1`` -- every bound point: the partition of unity
    holds inside, on the cage (the limit from inside) and through exit faces,
    and for mean value coordinates. Elsewhere (an outside point bound with
    ``outside="allow"``: the sum is the winding number, 0) the exact value
    adds ``(sum_i phi_i - 1) c_k``; :func:`deform` does.

    Centring keeps the entries of B of the size of the cage, not of its
    distance to the origin, so a float32 product loses nothing to a cage far
    from the origin (the shift is added in float64).

    Parameters
    ----------
    rest_vertices : (V,d) rest cage, d = 2 or 3.
    deformed_vertices : (V,d) one pose or (K,V,d) a stack.
    faces : (T,3) triangles (3D) or (E,2) edges (2D).
    dtype : float64 or float32, the dtype of B (that of the coordinates it
        will multiply, see :func:`apply_rows`).
    split : :class:`gcdeform.polygons.CageSplit` of a cage with polygons (see :func:`deform_basis`), or None.

    Returns
    -------
    B : (V+T, K*d) C-contiguous, pose k in columns ``k*d .. k*d+d-1``.
    shift : (K*d,) float64, ``c_k`` for each pose's columns.

    Example
    -------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> b, shift = pose_matrix(v, np.stack([v, v + 10.0]), f)
    >>> b.shape, shift.tolist()
    ((20, 6), [0.5, 0.5, 0.5, 10.5, 10.5, 10.5])
    """
    new = np.asarray(deformed_vertices, dtype=np.float64)
    stack = new[None] if new.ndim == 2 else new
    basis = deform_basis(rest_vertices, stack, faces, split)  # (K, V+T, d)
    k, nv, d = stack.shape
    centre = 0.5 * (stack.min(axis=1) + stack.max(axis=1))  # (K, d)
    basis[:, :nv] -= centre[:, None, :]
    b = np.ascontiguousarray(basis.transpose(1, 0, 2).reshape(-1, k * d), dtype=dtype)
    return b, centre.reshape(-1)


#: Up to this many output columns (K*d) apply_rows uses the row kernel, above it BLAS: a product with
#: few columns is GEMV-like and BLAS serves it poorly (figures: bench/NOTES.md).
ROW_KERNEL_COLUMNS = 12

#: Rows of one BLAS step in apply_rows: ~64 MB of coordinates (~4,000 rows of 1,922); much smaller steps
#: are slower, as OpenBLAS pays per call (bench/NOTES.md).
_BLAS_BYTES = 64 << 20


def apply_rows(phi, psi, B, shift, out, plain=False):
    r"""``out = phi @ B[:V] + psi @ B[V:] + shift``: deformed positions of a chunk of rows.

    With ``(B, shift) = pose_matrix(...)`` row r of out holds
    ``F_k(eta_r)`` of every pose k in columns ``k*d .. k*d+d-1`` wherever
    ``sum phi = 1`` (see :func:`pose_matrix`).

    Parameters
    ----------
    phi : (c,V), psi : (c,T) coordinates of c points, one dtype, float64 or
        float32; psi may be (c,0) (mean value coordinates).
    B : (V+T, K*d) in the coordinates' dtype (``pose_matrix(..., dtype=phi.dtype)``).
    shift : (K*d,) float64.
    out : (c, K*d) float64 or float32, written (any previous content is ignored).

    float64 coordinates use float64 arithmetic; float32 coordinates float32
    arithmetic (half the bytes to read, twice the SIMD lanes), accurate to
    ~1e-7 of the cage's size thanks to the centring; the shift is added in
    float64. Few columns (``K*d <= ROW_KERNEL_COLUMNS``) go to the compiled
    row kernel (one worker per thread) that reads each row once, more to BLAS.
    :func:`row_applier` prepares B once for chunks applied in a caller's threads.
    ``plain``: numpy's product whatever the columns (a small job: nothing compiled).

    Returns
    -------
    out

    Example
    -------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> phi, psi = gcdeform.green_coordinates([[0.3, 0.4, 0.5]], v, f)
    >>> b, shift = pose_matrix(v, 2 * v + 1e6, f)
    >>> out = apply_rows(phi, psi, b, shift, np.empty((1, 3)))
    >>> bool(np.allclose(out, [[1e6 + 0.6, 1e6 + 0.8, 1e6 + 1.0]], rtol=0, atol=1e-9))
    True
    """
    _apply(phi, psi, B, shift, out, _NO_SUMS, plain)
    return out


def row_applier(B, shift, plain=False):
    """:func:`apply_rows` for B and shift fixed, as a function ``apply(phi, psi, out, checks=None, row0=0,
    rows=1)`` that runs the row kernel in the calling thread without the GIL: for a caller that applies
    chunks in threads of its own (:func:`gcdeform.streaming.positions_read`), with B transposed once rather
    than per chunk. Few columns only (``K*d <= ROW_KERNEL_COLUMNS``); phi and psi C-contiguous, in B's dtype.
    ``checks`` (2, K) uint64: each row's checksum of phi and of psi
    (:func:`gcdeform.bindfile.checksums.row_checksums`, the rows being rows ``row0``.. of the whole) is
    added to its chunk's (of ``rows`` rows) in the product's own pass over them.

    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> phi, psi = gcdeform.green_coordinates([[0.3, 0.4, 0.5]], v, f)
    >>> apply = row_applier(*pose_matrix(v, 2 * v, f))
    >>> bool(np.allclose(apply(phi, psi, np.empty((1, 3))), [[0.6, 0.8, 1.0]]))
    True

    ``plain``: the product by numpy and the checksums by :mod:`gcdeform.plain.checksum` (the same
    bits), nothing compiled: for a small job.
    """
    if plain:
        return _plain_applier(B, shift)
    from .kernels.apply import apply_run

    bt, shift = _row_kernel_matrix(B, shift)
    # psi with no columns (mean value coordinates) uses B's first V rows only, as apply_rows does
    vertex_only = {}

    def apply(phi, psi, out, checks=None, row0=0, rows=1):
        _check_applied(B, phi, psi, out, checks, row0, rows)
        nv, nt = phi.shape[1], psi.shape[1]
        m = bt if nv + nt == B.shape[0] else vertex_only.setdefault(nv, np.ascontiguousarray(bt[:, :nv]))
        checks = _NO_CHECKS if checks is None else checks
        apply_run(phi, psi, m, shift, out, _NO_SUMS, checks, int(row0), int(rows), 0, len(phi))
        return out

    return apply


def _check_applied(B, phi, psi, out, checks, row0, rows):
    """Refuse a chunk that does not fit B (psi with no columns: mean value coordinates, B's first V rows),
    or ``checks`` that are not (2, chunks) uint64 covering its rows."""
    nv, nt = phi.shape[1], psi.shape[1]
    fits = nv + nt == B.shape[0] or (nt == 0 and nv <= B.shape[0])
    if not fits or phi.dtype != B.dtype or psi.dtype != B.dtype or out.shape != (len(phi), B.shape[1]):
        raise ValueError(f"phi {phi.shape} {phi.dtype}, psi {psi.shape} and out {out.shape} do not fit B "
                         f"{B.shape} {B.dtype}")
    if checks is not None and (checks.ndim != 2 or checks.shape[0] != 2 or checks.dtype != np.uint64 or rows < 1
                               or checks.shape[1] * rows < row0 + len(phi)):
        raise ValueError(f"checks must be (2, chunks) uint64 covering rows {row0}..{row0 + len(phi)} in chunks "
                         f"of {rows}, not {checks.shape} {checks.dtype}")


def _plain_applier(B, shift):
    """:func:`row_applier`'s ``apply`` in numpy: ``out = phi @ B[:V] + psi @ B[V:] + shift`` in the
    coordinates' dtype (the shift in float64), each row's ROT64 added to its chunk's in ``checks``."""
    from .plain.checksum import row_checksums

    shift = np.asarray(shift, dtype=np.float64)

    def apply(phi, psi, out, checks=None, row0=0, rows=1):
        _check_applied(B, phi, psi, out, checks, row0, rows)
        nv, nt = phi.shape[1], psi.shape[1]
        _apply(phi, psi, B[: nv + nt], shift, out, _NO_SUMS, plain=True)
        if checks is not None and checks.shape[1]:
            chunk = (int(row0) + np.arange(len(phi))) // int(rows)
            with np.errstate(over="ignore"):
                for m, a in enumerate((phi, psi)):
                    np.add.at(checks[m], chunk, row_checksums(a, int(row0)))
        return out

    return apply


def _row_kernel_matrix(b, shift):
    """``(bt, shift)`` as the row kernel takes them: B.T with rows padded to a multiple of its column
    group, and the shift in float64."""
    from .kernels.apply import COLUMN_GROUP as g

    if b.shape[1] > ROW_KERNEL_COLUMNS:
        raise ValueError(f"the row kernel takes at most {ROW_KERNEL_COLUMNS} columns, not {b.shape[1]}")
    bt = np.zeros((-(-b.shape[1] // g) * g, b.shape[0]), dtype=b.dtype)
    bt[: b.shape[1]] = b.T
    return bt, np.asarray(shift, dtype=np.float64)


_NO_SUMS = np.empty(0)
_NO_CHECKS = np.empty((2, 0), np.uint64)


def _apply(phi, psi, b, shift, out, sums, plain=False):
    """:func:`apply_rows`, and the row sums of phi into ``sums`` unless it is empty; ``plain``: by BLAS."""
    c, nv = phi.shape
    nt = psi.shape[1]
    if phi.dtype not in (np.float64, np.float32) or psi.dtype != phi.dtype or b.dtype != phi.dtype:
        raise ValueError(f"phi {phi.dtype}, psi {psi.dtype} and B {b.dtype} must be one dtype, float64 or float32")
    if psi.shape[0] != c or b.shape[0] < nv + nt or (nt and b.shape[0] != nv + nt) or out.shape != (c, b.shape[1]):
        raise ValueError(f"phi {phi.shape}, psi {psi.shape}, B {b.shape} and out {out.shape} do not match")
    if out.dtype not in (np.float64, np.float32):
        raise ValueError(f"out must be float64 or float32, not {out.dtype}")
    if b.shape[1] <= ROW_KERNEL_COLUMNS and not plain:
        from .kernels.apply import apply_rows_kernel
        from .kernels.jit import run_workers, worker_count

        bt, shift = _row_kernel_matrix(b[: nv + nt], shift)
        run_workers(apply_rows_kernel, worker_count(), np.ascontiguousarray(phi), np.ascontiguousarray(psi), bt, shift,
                    out, sums)
        return
    step = max(1, _BLAS_BYTES // (phi.itemsize * (nv + nt)))
    part = np.empty((min(step, c), b.shape[1]), dtype=phi.dtype)
    ones = np.ones(nv, dtype=phi.dtype)
    # NaN and inf propagate without a warning, as in the row kernel: callers check the positions
    # (gcdeform.streaming.check_positions), which is how a non-finite coefficient is found
    with np.errstate(invalid="ignore", over="ignore"):
        for s in range(0, c, step):
            e = min(c, s + step)
            p = part[: e - s]
            np.matmul(phi[s:e], b[:nv], out=p)
            if nt:
                p += psi[s:e] @ b[nv:]
            np.add(p, shift, out=out[s:e])
            if len(sums):
                sums[s:e] = phi[s:e] @ ones  # BLAS too: a numba call here would race BLAS's spinning threads


def deform(phi: ArrayLike, psi: ArrayLike, rest_vertices: ArrayLike, faces: ArrayLike,
           deformed_vertices: ArrayLike, *, dtype: DTypeLike = np.float64, split: CageSplit | None = None
           ) -> NDArray:
    """Deformed positions from coordinates and a deformed cage.

    .. math:: F(\\eta; P') = \\sum_i \\phi_i(\\eta)\\, v'_i + \\sum_j \\psi_j(\\eta)\\, s_j\\, n'_j,

    :math:`v'_i` the deformed cage's vertices, :math:`n'_j` its unit face
    normals and :math:`s_j` the faces' scale factors (:func:`scale_factors`).

    Parameters
    ----------
    phi : (N, V) array_like
        The vertex coordinates (float64 or float32).
    psi : (N, T) array_like
        The face coordinates; (N, 0) for vertex-only coordinates such as mean value
        coordinates.
    rest_vertices : (V, d) array_like
        The cage the coordinates were computed for.
    faces : (T, 3) or (E, 2) array_like of int
        Cage triangles (3D) or edges (2D).
    deformed_vertices : (V, d) or (K, V, d) array_like
        One deformed cage, or a stack of them.
    dtype : dtype
        The result's dtype: float64 or float32.
    split : CageSplit, optional
        For a cage with polygons (:func:`gcdeform.polygons.split_cage`; ``faces`` is
        ``split.faces``): phi has one column per real vertex, psi one per triangle of the
        split and, for ``bilinear``, four per quad after them. A :class:`Binding` carries it.

    Returns
    -------
    (N, d) or (K, N, d) ndarray
        The positions for one cage, or for a stack.

    Notes
    -----
    All K poses are applied with one product (:func:`pose_matrix`,
    :func:`apply_rows`), so the coordinates are read once whatever K is, in their
    own precision: float32 coordinates in float32 arithmetic. Rows whose phi do
    not sum to 1 (points outside the cage bound with ``outside="allow"``: the sum
    is the winding number) get the exact value too: ``(sum phi - 1) c`` is added
    to them. In float32 a row sum within 1e-4 of 1 is taken as 1 (the error of
    the stored coordinates).

    Examples
    --------
    >>> import numpy as np, gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> x = np.array([[0.3, 0.4, 0.5]])
    >>> phi, psi = gcdeform.green_coordinates(x, v, f)
    >>> bool(np.allclose(gcdeform.deform(phi, psi, v, f, 2 * v + 1), 2 * x + 1))
    True
    """
    phi, psi = np.asarray(phi), np.asarray(psi)
    new = np.asarray(deformed_vertices, dtype=np.float64)
    single = new.ndim == 2
    stack = new[None] if single else new
    if stack.ndim != 3 or stack.shape[1:] != np.shape(rest_vertices):
        raise PoseError(f"deformed cage(s) of shape {new.shape} do not match the rest cage's {np.shape(rest_vertices)} "
                        "(the order is rest_vertices, faces, deformed_vertices)")
    cells = _cells(faces)
    nv = phi.shape[1]
    # psi may have no columns: vertex-only coordinates (mean value) use the same product
    points = stack.shape[1] + (0 if split is None or split.centres is None else len(split.centres))
    if cells.size and cells.max() >= points:
        raise OptionError(f"faces index vertex {int(cells.max())} of a cage of {points} (with a split cage's centres): "
                          "a cage with polygons needs its split=")
    columns = len(cells) if split is None else split.psi_columns
    if psi.shape[0] != phi.shape[0] or nv != stack.shape[1] or psi.shape[1] not in (0, columns):
        raise OptionError(
            f"coordinates phi {phi.shape}, psi {psi.shape} do not match a cage of "
            f"{stack.shape[1]} vertices and {columns} normal coordinates"
        )
    k, _, d = stack.shape
    work = np.float32 if phi.dtype == np.float32 and psi.dtype == np.float32 else np.float64
    phi, psi = np.asarray(phi, dtype=work), np.asarray(psi, dtype=work)
    b, shift = pose_matrix(rest_vertices, stack, cells, dtype=work, split=split)
    out_type = np.float32 if np.dtype(dtype) == np.float32 else np.float64
    out = np.empty((phi.shape[0], k * d), dtype=out_type)
    sums = np.empty(phi.shape[0])
    _apply(phi, psi, b, shift, out, sums)
    off = sums - 1.0
    if work == np.float32:
        off[np.abs(off) <= 1e-4] = 0.0
    rows = np.flatnonzero(off)
    if len(rows):
        out[rows] = out[rows] + off[rows, None] * shift
    res = out.reshape(-1, k, d).transpose(1, 0, 2).astype(out_type, copy=False)
    return res[0] if single else np.ascontiguousarray(res)
