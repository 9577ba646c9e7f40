"""The bind in memory: :class:`Bind`, made from a mesh by :func:`from_mesh`, and its PLY records decoded.

What each member means is :mod:`gcdeform.bindfile.schema`'s; ``phi`` and
``psi`` are arrays, or row readers (:class:`gcdeform.bindfile.rows.RowReader`)
of a lazily loaded file.
"""

import functools
import json
from dataclasses import dataclass, field

import numpy as np

from ..errors import BindFileError
from .checksums import array_hash


@dataclass
class Bind:
    """The contents of a bind file."""

    phi: np.ndarray
    psi: np.ndarray
    mesh_vertices: np.ndarray
    mesh_faces: np.ndarray
    cage_vertices: np.ndarray
    cage_faces: np.ndarray
    kind: str = "green"
    mesh_source: str = ""
    cage_source: str = ""
    version: str = ""
    extra: dict = field(default_factory=dict)
    path: str = ""  # the file it was read from, for messages

    @property
    def dim(self):
        return self.cage_vertices.shape[1]

    @functools.cached_property
    def split(self):
        """How the cage's polygons became ``cage_faces`` (:class:`gcdeform.polygons.CageSplit`), or None."""
        from ..polygons import split_cage

        rule = self.extra.get("cage_split")
        if rule is None:
            return None
        sizes, corners = self.extra["cage_polygon_sizes"], self.extra["cage_polygon_corners"]
        return split_cage(np.split(corners, np.cumsum(sizes)[:-1]), len(self.cage_vertices), str(rule))

    @property
    def centres(self):
        """The polygons' centres of a ``split4`` cage (:class:`gcdeform.polygons.Centres`), or None."""
        return None if self.split is None else self.split.centres

    @property
    def format_version(self):
        """1, or 2 for a cage split around centres (``cage_faces`` then index them) or with bilinear quads
        (``psi`` then has four columns per quad after the triangles')."""
        s = self.split
        return 2 if s is not None and (s.centres is not None or (s.quads is not None and len(s.quads))) else 1

    @property
    def points(self):
        return int(self.phi.shape[0])

    def rows(self, start, stop, out=None, *, finite=True, verify=True):
        """``(phi, psi)`` rows ``start:stop`` (into the arrays ``out`` if given), checked finite
        (:meth:`check_finite`) unless ``finite=False``.

        ``verify=False`` (:attr:`rot64_checked` binds, whole chunks) reads them
        unchecked, for a caller that computes their row checksums as it uses
        them and gives them to :meth:`check_rot64` before its results are used.

        Works alike for coordinates in memory and for those a lazy :func:`~gcdeform.bindfile.load`
        reads from disk chunk by chunk. ``finite=False`` is for a caller that
        checks what it computes from them instead (deformed positions: NaN and
        inf coefficients give NaN or inf products, and the check then reads
        K*d numbers per row, not V+T; :func:`gcdeform.streaming.check_positions`).
        """
        got = []
        for i, a in enumerate((self.phi, self.psi)):
            if isinstance(a, np.ndarray):
                got.append(a[start:stop])
            else:  # a RowReader
                got.append(a.read(start, stop, out=None if out is None else out[i], verify=verify))
        if finite:
            self.check_finite(start, *got)
        return tuple(got)

    @property
    def readers(self):
        """``(phi, psi)`` when both are read by rows from a file (:class:`~gcdeform.bindfile.rows.RowReader`),
        else None (in memory)."""
        if isinstance(self.phi, np.ndarray) or isinstance(self.psi, np.ndarray):
            return None
        return self.phi, self.psi

    @property
    def span_rows(self):
        """Rows per read that several threads may make at once (:func:`gcdeform.streaming.positions_read`):
        phi's and psi's :attr:`~gcdeform.bindfile.rows.RowReader.span_rows` when both are read by rows and
        agree, else None (in memory, a Zarr store)."""
        spans = {None} if self.readers is None else {a.span_rows for a in self.readers}
        return spans.pop() if len(spans) == 1 else None

    @property
    def rot64_checked(self):
        """Whether phi and psi are read by chunks from a file with ROT64s (:meth:`check_rot64`)."""
        return self.readers is not None and all(a.rot64_checked for a in self.readers)

    def whole_chunks(self, rows):
        """Rows per read, about ``rows``, that keep reads of phi and psi to whole chunks: one stored chunk
        when that is smaller (none decoded twice), else ``rows`` rounded down to whole checksummed chunks
        (none checked twice); ``rows`` in memory."""
        if self.readers is None:
            return rows
        a = self.phi
        if a.chunk_rows and a.chunk_rows <= rows:
            rows = a.chunk_rows
        if a.checksum_rows and a.checksum_rows <= rows:
            rows -= rows % a.checksum_rows
        return rows

    def check_rot64(self, sums, start, stop):
        """Compare the ROT64s of the chunks of rows ``start..stop`` with the file's: ``sums`` (2, K) uint64,
        each chunk's sum of row checksums of phi, then of psi; :class:`BindFileError` naming the rows if not."""
        self.phi.check_rot64(sums[0], start, stop)
        self.psi.check_rot64(sums[1], start, stop)

    def check_finite(self, start, phi, psi):
        """Raise :class:`BindFileError` naming the rows if ``phi`` or ``psi`` (rows from ``start``) hold NaN or inf."""
        for name, block in (("phi", phi), ("psi", psi)):
            if not np.isfinite(block).all():
                bad = start + np.flatnonzero(~np.isfinite(block).all(axis=1))
                raise BindFileError(f"{self.path}: {name} rows {start}..{start + len(block) - 1} hold NaN or inf "
                                    f"(first: row {bad[0]}; file corrupted?)")

    @property
    def mesh_sha256(self):
        return array_hash(self.mesh_vertices, self.mesh_faces)

    @property
    def cage_sha256(self):
        return array_hash(self.cage_vertices, self.cage_faces)

    def arrays(self):
        """The dict of arrays written to the .npz."""
        from .. import __version__

        out = dict(
            format_version=np.int64(self.format_version), kind=np.str_(self.kind), dim=np.int64(self.dim),
            phi=self.phi, psi=self.psi,
            mesh_vertices=np.asarray(self.mesh_vertices, dtype=np.float64),
            mesh_faces=np.asarray(self.mesh_faces, dtype=np.int64).reshape(-1, 3),
            cage_vertices=np.asarray(self.cage_vertices, dtype=np.float64),
            cage_faces=np.asarray(self.cage_faces, dtype=np.int64),
            mesh_sha256=np.str_(self.mesh_sha256), cage_sha256=np.str_(self.cage_sha256),
            mesh_source=np.str_(self.mesh_source), cage_source=np.str_(self.cage_source),
            version=np.str_(self.version or __version__),
        )
        out.update(self.extra)
        return out


def from_mesh(phi, psi, where, mesh, cage_vertices, cage_faces, *, kind="green", cage_flipped=False,
              mesh_source="", cage_source="", cage_split=None):
    """A :class:`Bind` of a :class:`gcdeform.io.Mesh`: the coordinates, where each point lies
    (``where`` as returned by :func:`gcdeform.coordinates.bind_points`), the
    mesh attributes the outputs carry (its polygons, UVs, colours), and how a
    cage with polygons was split (``cage_split``, a :class:`gcdeform.polygons.CageSplit`)."""
    extra = dict(exterior=where["exterior"], exit_face=where["exit_face"], on_surface=where["on_surface"],
                 cage_flipped=np.bool_(cage_flipped))
    if cage_split is not None:
        extra["cage_split"] = np.str_(cage_split.rule)
        extra["cage_polygon_sizes"] = np.array([len(q) for q in cage_split.polygons], dtype=np.int64)
        extra["cage_polygon_corners"] = np.concatenate(cage_split.polygons).astype(np.int64)
    if mesh.polygons is not None:  # quads etc.: written back as they are
        extra["mesh_polygon_sizes"] = np.array([len(q) for q in mesh.polygons], dtype=np.int64)
        extra["mesh_polygon_corners"] = np.concatenate([np.asarray(q, dtype=np.int64) for q in mesh.polygons])
    if mesh.uv is not None:
        extra["mesh_uv"] = np.asarray(mesh.uv, dtype=np.float64)
    if mesh.colors is not None:
        extra["mesh_colors"] = np.asarray(mesh.colors, dtype=np.uint8)
    c = mesh.corners
    if c is not None and c.corner_vt is not None:
        extra["mesh_vt_text"] = np.frombuffer(c.vt_text.encode("utf-8"), dtype=np.uint8)
        extra["mesh_corner_vt"] = np.asarray(c.corner_vt, dtype=np.int64)
    if c is not None and c.corner_vn is not None:
        extra["mesh_vn"] = np.asarray(c.vn, dtype=np.float64).reshape(-1, 3)
        extra["mesh_corner_vn"] = np.asarray(c.corner_vn, dtype=np.int64)
    elif mesh.normals is not None:
        extra["mesh_normals"] = np.asarray(mesh.normals, dtype=np.float64)
    if mesh.gltf is not None:
        extra["mesh_gltf"] = np.frombuffer(mesh.gltf, dtype=np.uint8)
    if mesh.vertex_record is not None:
        rec = np.ascontiguousarray(mesh.vertex_record)
        extra["mesh_ply_vertex"] = rec.view(np.uint8).reshape(len(rec), rec.dtype.itemsize)
        extra["mesh_ply_vertex_dtype"] = np.str_(json.dumps([[n, rec.dtype[n].str] for n in rec.dtype.names]))
    if mesh.face_record is not None:
        rec, order = mesh.face_record
        rec = np.ascontiguousarray(rec)
        extra["mesh_ply_face"] = rec.view(np.uint8).reshape(len(rec), rec.dtype.itemsize)
        extra["mesh_ply_face_dtype"] = np.str_(json.dumps([list(x) for x in order]))
    if mesh.obj_lines is not None:
        extra["mesh_obj_lines"] = np.frombuffer("".join(ln + "\n" for ln in mesh.obj_lines[0]).encode("utf-8"),
                                                dtype=np.uint8)
        extra["mesh_obj_lines_before"] = np.asarray(mesh.obj_lines[1], dtype=np.int64)
    return Bind(phi=phi, psi=psi, mesh_vertices=mesh.vertices, mesh_faces=mesh.faces, kind=kind,
                cage_vertices=cage_vertices, cage_faces=cage_faces, mesh_source=mesh_source,
                cage_source=cage_source, extra=extra)


def vertex_record(b):
    """The bound PLY's vertex element (N,) structured, from ``mesh_ply_vertex`` and its dtype; or None."""
    raw = b.extra.get("mesh_ply_vertex")
    if raw is None:
        return None
    try:
        fields = json.loads(str(b.extra["mesh_ply_vertex_dtype"]))
        dtype = np.dtype([(str(n), np.dtype(str(t))) for n, t in fields])
        ok = dtype.kind == "V" and {"x", "y", "z"} <= set(dtype.names) and all(
            dtype[n].kind in "biuf" and dtype[n].shape == () for n in dtype.names)
    except (ValueError, TypeError, KeyError):
        ok = False
    if not ok or raw.dtype != np.uint8 or raw.shape != (len(b.mesh_vertices), dtype.itemsize):
        raise BindFileError(f"{b.path}: mesh_ply_vertex / mesh_ply_vertex_dtype are inconsistent")
    return np.ascontiguousarray(raw).view(dtype).reshape(-1)


def face_record(b):
    """The bound PLY's face properties ``(record (F,), order)`` (see :attr:`gcdeform.io.Mesh.face_record`), or None."""
    raw = b.extra.get("mesh_ply_face")
    if raw is None:
        return None
    sizes = b.extra.get("mesh_polygon_sizes")
    faces = len(sizes) if sizes is not None else len(b.mesh_faces)
    try:
        order = [(str(n), str(t)) for n, t in json.loads(str(b.extra["mesh_ply_face_dtype"]))]
        dtype = np.dtype([(n, np.dtype(t)) for n, t in order if t != "list"])
        ok = sum(t == "list" for _, t in order) == 1 and all(dtype[n].kind in "biuf" for n in dtype.names)
    except (ValueError, TypeError, KeyError):
        ok = False
    if not ok or raw.dtype != np.uint8 or raw.shape != (faces, dtype.itemsize):
        raise BindFileError(f"{b.path}: mesh_ply_face / mesh_ply_face_dtype are inconsistent")
    return np.ascontiguousarray(raw).view(dtype).reshape(-1), order
