r"""Cage polygons into the triangles the kernels see: ``split4`` (a centre per polygon) or ``fan``.

Green Coordinates are defined on triangles. A cage face of k > 3 corners
(a quad, an n-gon) must be split, and the split is part of the deformation:

Which split bind takes when none is asked for is :func:`default_split`'s: ``bilinear`` for a cage
of triangles and quads, ``split4`` when a face has more than four corners (and the pipeline takes
``split4`` for mean value coordinates, which have no bilinear form, and with exit faces).

- ``split4``: polygon :math:`(p_0 .. p_{k-1})` gets a virtual centre
  :math:`m = \frac1k \sum_i p_i` and becomes the k triangles :math:`(p_i, p_{i+1}, m)`.
  The rule treats every corner alike, so a mirror-symmetric cage and pose give a
  mirror-symmetric deformation. Since a pose's centre
  :math:`m' = \frac1k \sum_i p'_i` is linear in its corners, the centre's vertex
  coordinate is folded into them: :math:`\phi_{p_i} \mathrel{+}= \phi_m / k`. The
  coordinates keep one column per real cage vertex; the normal coordinates
  :math:`\psi` have one column per triangle of the split.
- ``fan``: the triangles :math:`(p_0, p_i, p_{i+1})` from the first corner
  (:func:`gcdeform.io.triangulate`); the result depends on which corner comes first.
- ``bilinear``: quads are not split: each is a bilinear patch with four normal
  coordinates, one per corner (Thiery & Boubekeur 2022, :mod:`gcdeform.kernels.bilinear`);
  triangles keep the closed form. Faces of more than four corners are refused.

The kernels, the Jacobian and the checks see the split cage: the real vertices,
then the Q centres (:meth:`Centres.points`), and triangles over both. Applying
stored coordinates needs the real vertices only, plus the split triangles'
normals (:func:`gcdeform.deformation.pose_matrix` with ``centres``).

Example
-------
>>> import numpy as np
>>> s = split_cage([[0, 1, 2, 3], [0, 3, 4]], 5, "split4")
>>> s.faces.tolist()
[[0, 1, 5], [1, 2, 5], [2, 3, 5], [3, 0, 5], [0, 3, 4]]
>>> s.face_polygon.tolist()
[0, 0, 0, 0, 1]
>>> v = np.arange(15.0).reshape(5, 3)
>>> s.centres.points(v)[5].tolist()  # the quad's centre
[4.5, 5.5, 6.5]
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._typing import ArrayLike
from .errors import MeshIOError, OptionError

#: The ways to split cage faces of more than three corners (``--quads``).
TRIANGULATION_RULE = "fan from each polygon's first vertex, polygons and triangles in file order"


def flatten_polygons(polygons):
    """Polygons as (flat corner indices, sizes), int64, checked to be integers."""
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        arr = np.asarray(polygons)
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            if not np.all(np.mod(arr, 1) == 0):
                raise MeshIOError("faces must hold integer vertex indices")
        return arr.astype(np.int64).reshape(-1), np.full(len(arr), arr.shape[1], dtype=np.int64)
    polys = list(polygons)
    sizes = np.fromiter((len(q) for q in polys), dtype=np.int64, count=len(polys))
    try:
        flat = np.fromiter(itertools.chain.from_iterable(polys), dtype=np.float64, count=int(sizes.sum()))
    except (TypeError, ValueError):
        raise MeshIOError("faces must be sequences of integer vertex indices") from None
    if flat.size and not np.all(np.mod(flat, 1) == 0):
        raise MeshIOError("faces must hold integer vertex indices")
    return flat.astype(np.int64), sizes


def triangulate(polygons, vertices=None, *, return_index=False):
    """Triangulate polygons by :data:`TRIANGULATION_RULE`.

    Polygon ``(p0, p1, ..., pk-1)`` becomes ``(p0, p1, p2), (p0, p2, p3), ...,
    (p0, pk-2, pk-1)``: a quad ``(a, b, c, d)`` is split along ``a-c`` into
    ``(a, b, c), (a, c, d)``.  Triangles keep the polygon's orientation, come
    in polygon order, and a triangle is left as it is.

    The result depends only on the indices, so the rest cage and any deformed
    cage with the same polygons give identical faces.  ``vertices`` (or a
    vertex count) is used only to check that every index is in range; it never
    changes the result.

    polygons : a (P,k) int array or a sequence of index sequences (k >= 3)
    returns  : faces (T,3) int64; with ``return_index=True`` also (T,) int64,
               the polygon each triangle comes from.
    """
    flat, sizes = flatten_polygons(polygons)
    if sizes.size and sizes.min() < 3:
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise MeshIOError(f"polygon {bad} has {int(sizes[bad])} vertices; a face needs at least 3")
    if flat.size and flat.min() < 0:
        raise MeshIOError(f"polygon vertex index {int(flat.min())} is negative")
    if vertices is not None:
        n = int(vertices) if np.ndim(vertices) == 0 else len(vertices)
        if flat.size and flat.max() >= n:
            raise MeshIOError(f"polygon vertex index {int(flat.max())} is out of range for {n} vertices")
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64) if sizes.size else sizes
    ntri = sizes - 2
    poly = np.repeat(np.arange(len(sizes), dtype=np.int64), ntri)
    # position of each triangle inside its polygon's fan: 1 .. k-2
    first_tri = np.concatenate(([0], np.cumsum(ntri)[:-1])) if ntri.size else ntri
    local = np.arange(len(poly), dtype=np.int64) - np.repeat(first_tri, ntri) + 1
    s = starts[poly]
    faces = np.stack((flat[s], flat[s + local], flat[s + local + 1]), axis=1).astype(np.int64)
    faces = faces.reshape(-1, 3)
    if return_index:
        return faces, poly
    return faces


SPLITS = ("split4", "fan", "bilinear")


@dataclass(frozen=True)
class Centres:
    """Virtual cage vertices V, V+1, ..., V+Q-1: centre q is the mean of the corners of a polygon.

    n_vertices : V, the real cage vertices
    sizes      : (Q,) int64, the corner count k_q of each centre's polygon
    corners    : (sum k_q,) int64, their corners, polygon after polygon
    """

    n_vertices: int
    sizes: np.ndarray
    corners: np.ndarray

    def __len__(self):
        return len(self.sizes)

    @property
    def owner(self):
        """(sum k_q,) int64: the centre each entry of ``corners`` belongs to."""
        return np.repeat(np.arange(len(self.sizes), dtype=np.int64), self.sizes)

    def points(self, vertices):
        """``(..., V, d) -> (..., V+Q, d)``: the vertices, then each centre :math:`\\frac1k \\sum_i p_i`."""
        v = np.asarray(vertices, dtype=np.float64)
        if v.shape[-2] != self.n_vertices:
            raise ValueError(f"centres of a {self.n_vertices}-vertex cage, given {v.shape[-2]} vertices")
        sums = np.zeros(v.shape[:-2] + (len(self.sizes), v.shape[-1]))
        np.add.at(sums, (..., self.owner, slice(None)), v[..., self.corners, :])
        return np.concatenate([v, sums / self.sizes[:, None]], axis=-2)

    def fold(self, phi, out=None):
        r"""``(n, V+Q) -> (n, V)``: :math:`\phi_{p} + \sum_{q \ni p} \phi_{m_q} / k_q`, exact for
        :math:`\sum_i \phi_i v'_i` over the split cage whenever :math:`m'_q` is its corners' mean."""
        nv = self.n_vertices
        out = np.empty((phi.shape[0], nv), dtype=phi.dtype) if out is None else out
        np.add(phi[:, :nv], phi[:, nv:] @ self.matrix, out=out)
        return out

    @property
    def matrix(self):
        """(Q, V) sparse: row q holds 1/k_q at its polygon's corners (centres = matrix @ vertices)."""
        import scipy.sparse

        return scipy.sparse.csr_array((np.repeat(1.0 / self.sizes, self.sizes), (self.owner, self.corners)),
                                      shape=(len(self.sizes), self.n_vertices))


@dataclass(frozen=True)
class CageSplit:
    """How a cage's faces became triangles.

    rule         : ``"split4"`` or ``"fan"``
    polygons     : the cage's faces (index arrays), in file order
    faces        : (T,3) int64 triangles; ``split4`` indexes centres as V+q; ``bilinear``: the
                   cage's triangles only
    face_polygon : (T,) int64, the polygon each triangle comes from
    centres      : :class:`Centres` (``split4`` with polygons of more than 3 corners), else None
    quads        : ``bilinear``: (Q,4) int64, the quads, each a bilinear patch; else None
    quad_polygon : ``bilinear``: (Q,) int64, the polygon each quad is
    n_vertices   : V, the cage's vertex count
    """

    rule: str
    polygons: list
    faces: np.ndarray
    face_polygon: np.ndarray
    centres: Centres | None
    quads: np.ndarray | None = None
    quad_polygon: np.ndarray | None = None
    n_vertices: int = 0

    @functools.cached_property
    def centre_split(self):
        """The same polygons split around their centres (``split4``): the triangle surface that checks,
        distances and messages use for a bilinear cage (its topology; each patch passes through its
        corners and its centre)."""
        return self if self.rule == "split4" else split_cage(self.polygons, self.n_vertices, "split4")

    @property
    def psi_columns(self):
        """Normal coordinates of the split: one per triangle, and four per bilinear quad (after them)."""
        return len(self.faces) + (0 if self.quads is None else 4 * len(self.quads))

    @property
    def n_points(self):
        """Vertices the split triangles index: V plus the centres."""
        return self.centres.n_vertices + len(self.centres) if self.centres is not None else None


def default_split(polygons):
    """The split bind uses when none is asked for: ``"bilinear"`` for a cage of triangles and quads (the
    exact method: no diagonal or centre chosen), ``"split4"`` when a face has more than four corners.

    >>> default_split([[0, 1, 2, 3], [0, 3, 4]]), default_split([[0, 1, 2, 3, 4]])
    ('bilinear', 'split4')
    """
    return "bilinear" if max((len(p) for p in polygons), default=3) <= 4 else "split4"


def check_split(rule):
    """``rule`` if it names a split, else an :class:`OptionError` listing them."""
    if rule not in SPLITS:
        raise OptionError(f"unknown quad split {rule!r}; choose from {', '.join(SPLITS)}", reason="quads")
    return rule


def split_cage(polygons: Sequence[ArrayLike], n_vertices: int, rule: str = "split4") -> CageSplit:
    """Split a cage's faces by ``rule``: a :class:`CageSplit`.

    Triangles keep the polygon's orientation, come polygon after polygon, and a
    triangle is kept as it is. The result depends on the indices only, so every
    pose with the same polygons is split alike.

    Parameters
    ----------
    polygons : sequence of sequences of int
        Index sequences (k >= 3 corners each), counter-clockwise from outside.
    n_vertices : int
        V, the cage's vertex count.
    rule : str
        ``"split4"`` (a centre per polygon of k > 3 corners, k triangles
        around it) or ``"fan"`` (from each polygon's first corner).

    Returns
    -------
    CageSplit
        ``faces`` the triangles, ``centres`` the polygons' centres (split4), ``quads`` the
        bilinear patches (bilinear).

    Examples
    --------
    >>> import gcdeform
    >>> v, q = gcdeform.unit_cube(quads=True)
    >>> s = split_cage(q, len(v), "split4")
    >>> s.faces.shape, s.centres.points(v).shape    # 4 triangles a quad, around 6 centres
    ((24, 3), (14, 3))
    """

    check_split(rule)
    polys = [np.asarray(p, dtype=np.int64) for p in polygons]
    if rule == "bilinear":
        triangulate(polys, n_vertices)  # the same index checks
        too_big = [j for j, p in enumerate(polys) if len(p) > 4]
        twice = [j for j, p in enumerate(polys) if len(p) == 4 and len(set(p.tolist())) < 4]
        if twice:
            from .errors import CageError

            raise CageError(f"face {twice[0]} repeats a corner: a bilinear patch needs four", reason="degenerate")
        if too_big:
            raise OptionError(f"face {too_big[0]} has {len(polys[too_big[0]])} corners: bilinear patches are quads "
                              "(bind such a cage with quads='split4')", reason="quads")
        tri = [j for j, p in enumerate(polys) if len(p) == 3]
        quad = [j for j, p in enumerate(polys) if len(p) == 4]
        faces = np.array([polys[j] for j in tri], dtype=np.int64).reshape(-1, 3)
        quads = np.array([polys[j] for j in quad], dtype=np.int64).reshape(-1, 4)
        return CageSplit("bilinear", polys, faces, np.array(tri, dtype=np.int64), None, quads,
                         np.array(quad, dtype=np.int64), int(n_vertices))
    if rule == "fan":
        fan, fan_owner = triangulate(polys, n_vertices, return_index=True)
        return CageSplit("fan", polys, fan, fan_owner, None, n_vertices=int(n_vertices))
    triangulate(polys, n_vertices)  # the same index checks
    sizes = np.array([len(p) for p in polys], dtype=np.int64)
    big = np.flatnonzero(sizes > 3)
    centre_of = np.full(len(polys), -1, dtype=np.int64)
    centre_of[big] = n_vertices + np.arange(len(big))
    tri_parts, owner_parts = [], []
    for j, p in enumerate(polys):
        if len(p) == 3:
            tri_parts.append(p[None])
        else:
            tri_parts.append(np.column_stack([p, np.roll(p, -1), np.full(len(p), centre_of[j])]))
        owner_parts.append(np.full(len(tri_parts[-1]), j, dtype=np.int64))
    faces = np.concatenate(tri_parts) if tri_parts else np.zeros((0, 3), np.int64)
    owner = np.concatenate(owner_parts) if owner_parts else np.zeros(0, np.int64)
    centres = None
    if len(big):
        centres = Centres(int(n_vertices), sizes[big].astype(np.int64), np.concatenate([polys[j] for j in big]))
    return CageSplit("split4", polys, faces.astype(np.int64), owner, centres, n_vertices=int(n_vertices))
