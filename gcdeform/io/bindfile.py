"""The bind file: a versioned ``.npz`` holding coordinates and what applying them needs.

Format version 1, or 2 for a cage split around its faces' centres. Arrays
(rows of ``phi``/``psi`` are mesh vertices in file order, columns are cage
vertices / cage faces in cage file order):

============== ============ =====================================================
key            shape, dtype meaning
============== ============ =====================================================
format_version ()  int64    1 or 2 (see *Version rule*); readers refuse newer versions
kind           ()  str      ``"green"``, or ``"mvc"`` (mean value coordinates; psi (N,0))
dim            ()  int64    3, or 2 for a polygon cage
phi            (N,V) f8/f4  vertex coordinates
psi            (N,T) f8/f4  face (normal) coordinates; T = cage edges in 2D
mesh_vertices  (N,3) f8     rest positions of the bound points ((N,2) allowed in 2D;
                            a planar (N,3) mesh keeps its z)
mesh_faces     (F,3) i8     the mesh's faces; (0,3) for a point set
cage_vertices  (V,d) f8     rest cage
cage_faces     (T,3) i8     rest cage triangles (after splitting polygons);
                            in 2D (E,2) edges, edge j from cage_faces[j,0] to [j,1];
                            format 2: V, V+1, ... index the polygons' centres
mesh_sha256    ()  str      sha256 of mesh_vertices and mesh_faces bytes
cage_sha256    ()  str      sha256 of cage_vertices and cage_faces bytes
mesh_source    ()  str      the mesh file as given to ``bind``
cage_source    ()  str      the cage file as given to ``bind``
version        ()  str      gcdeform version that wrote the file
============== ============ =====================================================

Optional: ``mesh_uv`` (N,2) f8 and ``mesh_colors`` (N,3|4) u1, carried to the
outputs of ``apply``; ``exterior`` (N,) bool, ``exit_face`` (N,) i8 (-1 for
points inside) and ``on_surface`` (N,) bool, where each point lies (see
:mod:`gcdeform.exterior`); ``cage_flipped`` () bool, the rest cage's faces were
flipped at bind time (``fix_orientation``; deformed cages are flipped alike);
``mesh_polygon_sizes`` (P,) i8 and ``mesh_polygon_corners`` (sum of sizes,) i8,
the mesh's own polygons when it had faces of more than three corners
(``mesh_faces`` is their fan triangulation), so that outputs keep them.

A cage file with faces of more than three corners: ``cage_split`` () str,
the rule (``split4``, ``fan`` or ``bilinear``, :mod:`gcdeform.polygons`), with
``cage_polygon_sizes`` (P,) i8 and ``cage_polygon_corners`` (sum,) i8, the
file's faces. ``cage_faces`` must be exactly their split (reversed, face by
face, when ``cage_flipped``). A flipped ``bilinear`` cage stores its polygons
reversed instead (a patch turns with the order of its corners), and
``cage_faces`` is their split as it is. With ``split4`` the faces index the centres
of the polygons of more than three corners as V, V+1, ... in polygon order;
``phi`` keeps one column per real vertex (the centres' folded in) and
``psi`` one per split triangle.

Per face corner (an OBJ's ``f v/vt/vn``; corners in the order of
``mesh_polygon_corners``, or of ``mesh_faces`` flattened when there are no
polygons): ``mesh_vt_text`` (B,) u1, the file's ``vt`` lines as UTF-8 bytes,
written back verbatim, with ``mesh_corner_vt`` (C,) i8, each corner's ``vt``
line; ``mesh_vn`` (Q,3) f8, the file's normals, with ``mesh_corner_vn`` (C,)
i8. Per vertex: ``mesh_normals`` (N,3) f8 (a PLY's ``nx ny nz``). ``apply``
moves the normals by the deformation (``cof(J) n``). An OBJ's other
statements (``o g s usemtl mtllib l p``): ``mesh_obj_lines`` (B,) u1, the
lines as UTF-8 bytes, newline-terminated, and ``mesh_obj_lines_before`` (D,)
i8, the face (polygon) each precedes (the face count for trailing ones).
A PLY whose vertex element has properties gcdeform does not map (a 3D
Gaussian splat's scales, rotations, opacity, SH; any other): the whole
element, ``mesh_ply_vertex`` (N, B) u1, its records' bytes, and
``mesh_ply_vertex_dtype`` () str, their layout as JSON ``[[name, type], ...]``
(:func:`vertex_record`). A PLY face element's scalar properties: ``mesh_ply_face``
(F, B) u1 and ``mesh_ply_face_dtype`` () str, the element's ``[[name, type], ...]``
with the index list as ``[name, "list"]`` (:func:`face_record`). A glTF scene: ``mesh_gltf`` (B,) u1, the file as GLB
bytes (a .gltf with its buffers and images embedded), into which ``apply``
writes each pose; the bound points are its primitives' world positions.

*Version rule.* Members added without changing what the required ones mean
are optional and keep ``format_version`` 1 (the per-corner members above came
so); a reader ignores optional members it does not know, so an older gcdeform
applies such a file without them. A change to a required member's meaning
raises the version, and readers refuse versions newer than their own.
Version 2 came so: a ``split4`` bind's ``cage_faces`` index centres that are
no cage vertex. A file is written with the lowest version that holds it
(:attr:`Bind.format_version`), so other binds stay version 1.

Files are read with ``allow_pickle=False``: an object array is refused, never
unpickled.

*Streaming.* ``phi`` and ``psi`` never have to fit in memory. A bind is
written row chunk by row chunk (:class:`BindWriter`; the ``.npz`` by
:mod:`gcdeform.io.npzstream`, uncompressed zip64 members) and read the same
way: :func:`load` with ``lazy=True`` gives ``phi``/``psi`` as row arrays
(``.shape``, ``.dtype``, ``.read(start, stop, out)``) and :meth:`Bind.rows`
reads a chunk of both, checked finite.

*Zarr.* A path or fsspec URL ending in ``.zarr`` is a Zarr v3 store
(:mod:`gcdeform.io.zarrstore`) with the same keys: ``phi`` and ``psi`` chunked
by rows, the other arrays whole, and the 0-d values (format_version, kind,
dim, the hashes, sources, version, cage_flipped) as attributes of the root
group. The format version and the rules are the same as the ``.npz``'s.

*Hostile files.* A bind file is input like any other: :func:`load` checks
every member against :data:`SCHEMA` (dtype kind, number of dimensions, each
axis against the others', value range; 0-d values must be 0-d), then the
relations the table cannot say (the split, the per-corner counts, the hashes),
and every exception of the zip, npy or Zarr layers on a damaged file becomes
one :class:`BindFileError` naming the file and the member. Members it does
not know are ignored (*Version rule*).

*Checksums.* Every stored array is checked as it is read. In an ``.npz`` the
members read whole carry the zip's CRC-32 (``zipfile`` compares it); ``phi``
and ``psi``, read by rows, carry a CRC-32C per chunk of ``crc32c_rows`` rows
(``phi_crc32c``, ``psi_crc32c``, :mod:`gcdeform.io.npzstream`), each checked
before a row of it is used. ``phi_rot64`` and ``psi_rot64`` hold each chunk's
ROT64 (:mod:`gcdeform.checksum`), which ``apply`` computes in the
product's own pass and compares instead (:meth:`Bind.rows` with
``verify=False``, :meth:`Bind.check_rot64`): a second check of the same
chunks, at ~3% of an apply's time where the CRC-32C pass costs ~25%. They are
optional members, so the format version stays and older readers apply such
files; a file without them (written before them) is read with the zip's
CRC-32 of the whole member compared after its last row
(:attr:`Bind.chunk_checksums` is then False), one without ROT64s with its
CRC-32Cs. In a store
every chunk of every array carries Zarr's crc32c codec; an array without it
is refused.
"""

import contextlib
import functools
import hashlib
import json
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import BindFileError, MeshIOError

#: The newest format this gcdeform reads and writes (see *Version rule*); a bind is written with
#: the oldest version that holds it.
FORMAT_VERSION = 2
REQUIRED = ("format_version", "kind", "dim", "phi", "psi", "mesh_vertices", "mesh_faces",
            "cage_vertices", "cage_faces", "mesh_sha256", "cage_sha256")
LOCATION = ("exterior", "exit_face", "on_surface", "cage_flipped", "mesh_polygon_sizes", "mesh_polygon_corners")
CORNERS = ("mesh_vt_text", "mesh_corner_vt", "mesh_vn", "mesh_corner_vn")
ATTRIBUTES = ("mesh_uv", "mesh_colors", "mesh_normals", "mesh_obj_lines", "mesh_obj_lines_before",
              "mesh_ply_vertex", "mesh_ply_vertex_dtype", "mesh_ply_face", "mesh_ply_face_dtype",
              "mesh_gltf") + CORNERS
CAGE = ("cage_split", "cage_polygon_sizes", "cage_polygon_corners")
CHECKSUMS = ("crc32c_rows", "phi_crc32c", "psi_crc32c")  # an .npz's (checked by npzstream)
ROT64 = ("phi_rot64", "psi_rot64")  # an .npz's, with CHECKSUMS (checked by the apply kernel's pass)
OPTIONAL = ("mesh_source", "cage_source", "version") + ATTRIBUTES + LOCATION + CAGE + CHECKSUMS + ROT64 + (
    "attributes_crc32c",)  # a store's (checked by zarrstore)


@dataclass(frozen=True)
class Member:
    """What one member of a bind file must be (a row of :data:`SCHEMA`).

    dtype : kinds (``"f"``, ``"i"``, ``"iu"``, ``"b"``, ``"U"``) or an exact dtype (``"u1"``, ``"u4"``)
    shape : one entry per axis (``()`` for a 0-d value): an int, a tuple of allowed ints, None (any),
            or a name (``"N"`` points, ``"V"`` cage vertices, ``"T"`` cage faces, ``"d"`` dimension,
            ``"K"`` checksummed chunks): the first member that has it sets it, the others must agree
    low, high : values in ``[low, high)``; ``high`` may be a name; None: no bound
    finite : no NaN or inf
    """

    dtype: str
    shape: tuple
    low: object = None
    high: object = None
    finite: bool = False


#: Every member :func:`load` reads, in the order it checks them (names are set before they are used).
SCHEMA = {
    "format_version": Member("i", (), 1), "kind": Member("U", ()), "dim": Member("i", (), 2, 4),
    "mesh_sha256": Member("U", ()), "cage_sha256": Member("U", ()), "mesh_source": Member("U", ()),
    "cage_source": Member("U", ()), "version": Member("U", ()), "cage_flipped": Member("b", ()),
    "cage_split": Member("U", ()), "mesh_ply_vertex_dtype": Member("U", ()), "mesh_ply_face_dtype": Member("U", ()),
    "crc32c_rows": Member("i", (), 1), "attributes_crc32c": Member("i", (), 0, 2**32),
    "cage_vertices": Member("f", ("V", "d"), finite=True),
    "mesh_vertices": Member("f", ("N", (2, 3)), finite=True),
    "cage_faces": Member("iu", ("T", "d"), 0),
    "mesh_faces": Member("iu", (None, 3), 0, "N"),
    "phi": Member("f", ("N", "V"), finite=True),
    "psi": Member("f", ("N", None), finite=True),
    "phi_crc32c": Member("u4", ("K",)), "psi_crc32c": Member("u4", ("K",)),
    "phi_rot64": Member("u8", ("K",)), "psi_rot64": Member("u8", ("K",)),
    "exterior": Member("b", ("N",)), "on_surface": Member("b", ("N",)), "exit_face": Member("i", ("N",), -1, "T"),
    "mesh_polygon_sizes": Member("i", (None,), 3), "mesh_polygon_corners": Member("i", (None,), 0, "N"),
    "cage_polygon_sizes": Member("i", (None,), 3), "cage_polygon_corners": Member("i", (None,), 0, "V"),
    "mesh_uv": Member("f", ("N", 2), finite=True), "mesh_colors": Member("u1", ("N", (3, 4))),
    "mesh_normals": Member("f", ("N", 3), finite=True),
    "mesh_vt_text": Member("u1", (None,)), "mesh_corner_vt": Member("i", (None,), 0),
    "mesh_vn": Member("f", (None, 3), finite=True), "mesh_corner_vn": Member("i", (None,), 0),
    "mesh_obj_lines": Member("u1", (None,)), "mesh_obj_lines_before": Member("i", (None,), 0),
    "mesh_ply_vertex": Member("u1", ("N", None)), "mesh_ply_face": Member("u1", (None, None)),
    "mesh_gltf": Member("u1", (None,)),
}
assert set(SCHEMA) == set(REQUIRED + OPTIONAL)

#: At least this many points and cage vertices (cage_faces may be empty: a cage of bilinear quads alone).
_AT_LEAST = {"N": 1, "V": 3}


def _describe(spec, sizes):
    kinds = {"f": "floating-point", "i": "integer", "iu": "integer", "b": "bool", "U": "string"}
    what = kinds.get(spec.dtype) or str(np.dtype(spec.dtype))
    if not spec.shape:
        return f"one {what} value (0-d)"
    axes = ["|".join(map(str, a)) if isinstance(a, tuple) else (
        "any" if a is None else str(a) if isinstance(a, int) else f"{a}={sizes[a]}" if a in sizes else a)
        for a in spec.shape]
    return f"a ({', '.join(axes)}) {what} array"


def _check_member(path, key, a, spec, sizes):
    """Check member ``key`` (an array, or a row array of a lazy phi/psi) against ``spec``; set the names
    of its axes in ``sizes``. Raises :class:`BindFileError` naming the file and the member."""
    if isinstance(a, np.generic):  # a store's 0-d values (attributes) come as numpy scalars
        a = np.asarray(a)
    dtype, shape = getattr(a, "dtype", None), getattr(a, "shape", None)
    ok_dtype = dtype is not None and (dtype == np.dtype(spec.dtype) if spec.dtype[-1].isdigit()
                                      else dtype.kind in spec.dtype)
    ok = ok_dtype and shape is not None and len(shape) == len(spec.shape)
    for want, got in zip(spec.shape, shape or (), strict=False):
        if not ok:
            break
        if isinstance(want, str) and want not in sizes:
            if got < _AT_LEAST.get(want, 0):
                raise BindFileError(f"{path}: {key} has {got} rows: a bind needs at least {_AT_LEAST[want]} "
                                    f"{dict(N='bound points', V='cage vertices')[want]}")
            sizes[want] = got
        elif isinstance(want, str):
            ok = got == sizes[want]
        elif isinstance(want, tuple):
            ok = got in want
        elif want is not None:
            ok = got == want
    if not ok:
        got = f"{dtype} {tuple(shape)}" if dtype is not None and shape is not None else type(a).__name__
        raise BindFileError(f"{path}: {key} must be {_describe(spec, sizes)}, not {got}")
    if not isinstance(a, np.ndarray) or not a.size:  # a lazy phi/psi is checked as it is read
        return
    high = sizes.get(spec.high) if isinstance(spec.high, str) else spec.high
    for s in range(0, len(a) if a.ndim else 1, 65536):  # in slices: no full-size temporary
        part = a[s:s + 65536] if a.ndim else a
        if spec.finite and not np.all(np.isfinite(part)):
            raise BindFileError(f"{path}: {key} holds NaN or inf (file corrupted?)")
        if spec.low is not None and part.min() < spec.low or high is not None and part.max() >= high:
            bad = part.min() if spec.low is not None and part.min() < spec.low else part.max()
            top = "" if high is None else f", below {high}"
            raise BindFileError(f"{path}: {key} holds {bad}, outside its range (at least {spec.low}{top})")


def _check_schema(path, data):
    """Every member of ``data`` against :data:`SCHEMA`; returns the sizes (N, V, T, d, K) found."""
    sizes = {}
    for key, spec in SCHEMA.items():
        if key in data:
            if key == "cage_faces":  # 2D: edges
                spec = Member(spec.dtype, ("T", 3 if sizes["d"] == 3 else 2), 0)
            _check_member(path, key, data[key], spec, sizes)
        if key == "format_version" and int(data[key]) > FORMAT_VERSION:
            raise BindFileError(
                f"{path}: bind file format {int(data[key])} is newer than this gcdeform reads ({FORMAT_VERSION}); "
                "upgrade gcdeform")
        if key == "dim":
            sizes["d"] = int(data[key])
    present = [k for k in CHECKSUMS if k in data]
    if present and len(present) != len(CHECKSUMS):
        raise BindFileError(f"{path}: {', '.join(CHECKSUMS)} must come together")
    if present and sizes["K"] != -(-sizes["N"] // int(data["crc32c_rows"])):
        raise BindFileError(f"{path}: phi_crc32c / psi_crc32c hold {sizes['K']} chunk checksums for "
                            f"{sizes['N']} rows in chunks of {int(data['crc32c_rows'])}")
    rot = [k for k in ROT64 if k in data]
    if rot and (len(rot) != len(ROT64) or not present):
        raise BindFileError(f"{path}: {', '.join(ROT64)} must come together, with {', '.join(CHECKSUMS)}")
    return sizes


def array_hash(*arrays):
    """sha256 hex digest of the arrays' shapes, dtypes and bytes, in order."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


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
    #: False for a file an older gcdeform wrote: a lazily read .npz without chunk checksums (its rows
    #: are then checked only by the zip's CRC-32 of the whole member, after the last row of an in-order
    #: read), or a store whose attributes have no checksum.
    chunk_checksums: bool = True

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

        Works alike for coordinates in memory and for those a lazy :func:`load`
        reads from disk chunk by chunk. ``finite=False`` is for a caller that
        checks what it computes from them instead (deformed positions: NaN and
        inf coefficients give NaN or inf products, and the check then reads
        K*d numbers per row, not V+T; :func:`gcdeform.streaming.check_positions`).
        """
        got = []
        for i, a in enumerate((self.phi, self.psi)):
            buf = None if out is None else out[i]
            if isinstance(a, np.ndarray):
                got.append(a[start:stop])
            else:  # only an .npz's rows (NpzRows) may be read unverified
                got.append(a.read(start, stop, out=buf) if verify else a.read(start, stop, out=buf, verify=False))
        if finite:
            self.check_finite(start, *got)
        return tuple(got)

    @property
    def span_rows(self):
        """Rows per read that several threads may make at once (:func:`gcdeform.streaming.positions_read`):
        the rows of one checksummed chunk when phi and psi are both read by chunks from an .npz (whole chunks,
        by ``pread``, each checked where it lies), else None (in memory, a Zarr store, an unchecked file)."""
        spans = {getattr(a, "checksum_rows", None) for a in (self.phi, self.psi)}
        return spans.pop() if len(spans) == 1 else None

    @property
    def rot64_checked(self):
        """Whether phi and psi are read by chunks from an .npz with ROT64s (:meth:`check_rot64`)."""
        return all(getattr(a, "rot64_checked", False) for a in (self.phi, self.psi))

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


def _checksum_rows(columns, dtype):
    from .npzstream import checksum_rows

    return checksum_rows(*(c * np.dtype(dtype).itemsize for c in columns))


def save(path_or_file, bind):
    """Write ``bind`` (uncompressed .npz), all in memory, to a path or an open binary file,
    with the chunk checksums of phi and psi (as :class:`BindWriter` writes them)."""
    from ..checksum import chunk_rot64
    from .npzstream import chunk_crc32c

    arrays = bind.arrays()
    phi, psi = np.ascontiguousarray(arrays["phi"]), np.ascontiguousarray(arrays["psi"])
    rows = _checksum_rows((phi.shape[1], psi.shape[1]), phi.dtype)
    arrays.update(phi=phi, psi=psi, crc32c_rows=np.int64(rows), phi_crc32c=chunk_crc32c(phi, rows),
                  psi_crc32c=chunk_crc32c(psi, rows), phi_rot64=chunk_rot64(phi, rows),
                  psi_rot64=chunk_rot64(psi, rows))
    np.savez(path_or_file, **arrays)


def is_store(path):
    """Whether ``path`` names a Zarr bind store (a folder or URL ending in ``.zarr``) rather than an .npz."""
    from .zarrstore import is_zarr_path

    return is_zarr_path(os.fspath(path))


def size_bytes(path):
    """Bytes on disk of a bind file, or of every object of a store."""
    if not is_store(path):
        return os.path.getsize(path)
    import fsspec

    fs, root = fsspec.core.url_to_fs(os.fspath(path))
    return int(fs.du(root, total=True))


class BindWriter:
    """Write a bind file whose coordinates arrive in row chunks: ``.npz`` or ``.zarr`` by the name.

    ``BindWriter(path, n, (V, T), dtype, chunk_rows)`` reserves ``phi`` (n,V) and
    ``psi`` (n,T); :meth:`write_rows` takes each chunk (in order for an .npz,
    at multiples of ``chunk_rows`` in any order for a store);
    :meth:`finish` adds the rest of the bind (a :class:`Bind` whose phi/psi are
    ignored) and commits. Used as a context manager, an exception leaves no
    file (a temporary name, then a rename, for both).

    Examples
    --------
    >>> import numpy as np, tempfile, os, gcdeform
    >>> from gcdeform.io import bindfile
    >>> v, f = gcdeform.unit_cube()
    >>> x = np.array([[0.5, 0.5, 0.5], [0.2, 0.3, 0.4], [0.7, 0.6, 0.5]])
    >>> phi, psi = gcdeform.green_coordinates(x, v, f)
    >>> path = os.path.join(tempfile.mkdtemp(), "b.npz")
    >>> with bindfile.BindWriter(path, 3, (8, 12), np.float64, chunk_rows=2) as w:
    ...     w.write_rows(0, phi[:2], psi[:2]); w.write_rows(2, phi[2:], psi[2:])
    ...     w.finish(bindfile.Bind(None, None, x, np.zeros((0, 3), int), v, f))
    >>> b = bindfile.load(path, lazy=True)
    >>> bool(np.array_equal(b.rows(1, 3)[0], phi[1:3]))
    True
    """

    def __init__(self, path, n, columns, dtype, chunk_rows, *, force=True):
        self.path, self.n, self.columns, self.dtype = os.fspath(path), int(n), tuple(columns), np.dtype(dtype)
        self.chunk_rows = max(1, int(chunk_rows))
        self._stack = contextlib.ExitStack()
        if is_store(self.path):
            from .zarrstore import ZarrStoreWriter

            self._w = self._stack.enter_context(ZarrStoreWriter(self.path, force=force))
        else:
            from .atomic import atomic_write
            from .npzstream import NpzStreamWriter

            fh = self._stack.enter_context(atomic_write(self.path, "wb", replace=force))
            self._w = self._stack.enter_context(NpzStreamWriter(fh))
        # a store's chunks carry Zarr's crc32c; an .npz's phi/psi get CRC-32Cs by chunks of ~1 MB
        chunking = {"chunk_rows": self.chunk_rows} if is_store(self.path) else {
            "checksum_rows": _checksum_rows(self.columns, self.dtype)}
        for name, cols in zip(("phi", "psi"), self.columns, strict=True):
            self._w.create(name, (self.n, cols), self.dtype, **chunking)

    @property
    def target(self):
        """Where a store is being written (its temporary name): cluster workers write chunks there."""
        return getattr(self._w, "target", None)

    def write_rows(self, start, phi, psi):
        self._w.write_rows("phi", start, phi)
        self._w.write_rows("psi", start, psi)

    def finish(self, bind):
        """Write everything but phi/psi from ``bind``."""
        for key, value in bind.arrays().items():
            if key not in ("phi", "psi"):
                self._w.put(key, value)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._stack.__exit__(*exc)


def _open(path, lazy):
    """name -> array (or row array for phi/psi when lazy) of a bind file or store."""
    if is_store(path):
        from .zarrstore import open_zarr

        return open_zarr(path, lazy=("phi", "psi") if lazy else ())
    from ._common import require_regular_file
    from .npzstream import open_npz

    try:
        require_regular_file(path)  # a FIFO would block open(), /dev/zero read without end
    except MeshIOError as e:
        raise BindFileError(str(e)) from None
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":  # every .npz is a zip archive
        raise BindFileError(f"{path}: not a gcdeform bind file (the .npz that binding writes)")
    # Rows of phi/psi are checked by their chunk CRC-32Cs; a file without them (an older gcdeform's)
    # by the zip's CRC-32 of the whole member, after its last row (slower: bench/NOTES.md).
    return open_npz(path, lazy=("phi", "psi") if lazy else (), checksum=True)


def load(path, *, lazy=False):
    """Read and validate a bind file (.npz) or store (.zarr); raises :class:`BindFileError` with one line.

    ``lazy=True`` leaves ``phi`` and ``psi`` on disk, read by rows
    (:meth:`Bind.rows`), each chunk checked against its checksum before it
    is used: nothing the size of the coordinates is loaded. Every member is
    checked against :data:`SCHEMA` and its relations to the others.
    """
    path = os.fspath(path)
    try:
        z = _open(path, lazy)
    except BindFileError:
        raise
    except FileNotFoundError:
        raise BindFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise BindFileError(f"{path}: is a directory") from None
    except PermissionError:
        raise BindFileError(f"{path}: permission denied") from None
    except OSError as e:
        raise BindFileError(f"{path}: cannot be read ({e.strerror or type(e).__name__})") from None
    missing = [k for k in REQUIRED if k not in z]
    if missing:
        raise BindFileError(f"{path}: not a gcdeform bind file (missing {', '.join(missing)})")
    data = {k: v for k, v in z.items() if k in SCHEMA}
    sizes = _check_schema(path, data)
    if is_store(path):
        checked = "attributes_crc32c" in data
    else:
        checked = not lazy or not hasattr(data["phi"], "read") or data["phi"].chunk_checked
    b = Bind(
        phi=data["phi"], psi=data["psi"], mesh_vertices=data["mesh_vertices"],
        mesh_faces=data["mesh_faces"], cage_vertices=data["cage_vertices"],
        cage_faces=data["cage_faces"], kind=str(data["kind"]),
        mesh_source=str(data.get("mesh_source", "")), cage_source=str(data.get("cage_source", "")),
        version=str(data.get("version", "")),
        extra={k: data[k] for k in ATTRIBUTES + LOCATION + CAGE if k in data}, path=path,
        chunk_checksums=bool(checked),
    )
    _validate(path, b, data, int(data["format_version"]), sizes)
    _check_loaded_chunks(path, data)  # after the structure, whose errors say more
    return b


def _check_loaded_chunks(path, data):
    """phi/psi loaded whole (not lazily): compare their chunk checksums too (CRC-32Cs, and ROT64s), when
    the file has them."""
    from ..checksum import chunk_rot64
    from .npzstream import chunk_crc32c

    if "crc32c_rows" not in data:
        return
    rows = int(data["crc32c_rows"])
    for key in ("phi", "psi"):
        a = data[key]
        if isinstance(a, np.ndarray):
            bad = np.flatnonzero(chunk_crc32c(a, rows) != data[f"{key}_crc32c"])
            if f"{key}_rot64" in data and not bad.size:
                if a.dtype not in (np.float64, np.float32):
                    raise BindFileError(f"{path}: {key}_rot64 checksums a {a.dtype} {key}: only float64 and "
                                        "float32 ones have ROT64s")
                bad = np.flatnonzero(chunk_rot64(a, rows) != data[f"{key}_rot64"])
            if bad.size:
                s = int(bad[0]) * rows
                raise BindFileError(f"{path}: {key} rows {s}..{min(s + rows, len(a)) - 1} fail their checksum "
                                    "(file corrupted?)")


def _validate(path, b, data, version, sizes):
    """What :data:`SCHEMA` cannot say: the relations between members."""
    n, t, d = sizes["N"], sizes["T"], sizes["d"]
    if d == 3 and b.mesh_vertices.shape[1] != 3:
        raise BindFileError(f"{path}: mesh_vertices must be (N, 3) in 3D, not {b.mesh_vertices.shape}")
    if b.kind not in ("green", "mvc"):
        raise BindFileError(f"{path}: unknown coordinates kind {b.kind!r}")
    _validate_split(path, b, version)
    columns = t if b.split is None else b.split.psi_columns
    if b.psi.shape[1] != (columns if b.kind == "green" else 0):
        raise BindFileError(f"{path}: psi {b.psi.shape} does not match the cage's {columns} normal coordinates")
    if b.phi.dtype != b.psi.dtype:
        raise BindFileError(f"{path}: coordinates are not of one precision (phi {b.phi.dtype}, psi {b.psi.dtype})")
    if str(data["mesh_sha256"]) != b.mesh_sha256 or str(data["cage_sha256"]) != b.cage_sha256:
        raise BindFileError(f"{path}: stored hashes do not match the stored mesh/cage (file corrupted?)")
    _validate_cage(path, b)
    ef, ext = b.extra.get("exit_face"), b.extra.get("exterior")
    if ef is not None and np.any(ef >= 0) and (ext is None or np.any((ef >= 0) & ~ext)):
        bad = int(np.flatnonzero((ef >= 0) & (True if ext is None else ~ext))[0])
        raise BindFileError(f"{path}: exit_face names face {int(ef[bad])} for point {bad}, which is not outside "
                            "the cage (exterior)")
    sizes_, corners = b.extra.get("mesh_polygon_sizes"), b.extra.get("mesh_polygon_corners")
    if (sizes_ is None) != (corners is None) or (sizes_ is not None and int(sizes_.sum()) != len(corners)):
        raise BindFileError(f"{path}: mesh_polygon_sizes / mesh_polygon_corners are inconsistent")
    _validate_corners(path, b, len(corners) if corners is not None else b.mesh_faces.size)
    text, before = b.extra.get("mesh_obj_lines"), b.extra.get("mesh_obj_lines_before")
    if (text is None) != (before is None) or (text is not None and (
            before.shape != (int(np.count_nonzero(text == ord("\n"))),)
            or (before.size and before.max() > (len(sizes_) if sizes_ is not None else len(b.mesh_faces))))):
        raise BindFileError(f"{path}: mesh_obj_lines / mesh_obj_lines_before are inconsistent")
    g = b.extra.get("mesh_gltf")
    if g is not None:
        _validate_scene(path, g, n)
    from .obj import _KEPT

    for key, keys in (("mesh_vt_text", {"vt"}), ("mesh_obj_lines", _KEPT)):
        text = b.extra.get(key)
        if text is not None:
            try:
                lines = text.tobytes().decode("utf-8")
            except UnicodeDecodeError:
                raise BindFileError(f"{path}: {key} is not UTF-8 text") from None
            # an OBJ's statements of these kinds, each newline-terminated, as the reader keeps them
            if lines and (lines[-1] != "\n" or any(ln.split()[:1] and ln.split()[0] not in keys or not ln.split()
                                                    for ln in lines[:-1].split("\n"))):
                raise BindFileError(f"{path}: {key} holds lines that are not OBJ {'/'.join(sorted(keys))} lines")
    if ("mesh_ply_vertex" in b.extra) != ("mesh_ply_vertex_dtype" in b.extra):
        raise BindFileError(f"{path}: mesh_ply_vertex and mesh_ply_vertex_dtype must come together")
    if "mesh_ply_vertex" in b.extra:
        vertex_record(b)  # raises on a bad layout
    if ("mesh_ply_face" in b.extra) != ("mesh_ply_face_dtype" in b.extra):
        raise BindFileError(f"{path}: mesh_ply_face and mesh_ply_face_dtype must come together")
    if "mesh_ply_face" in b.extra:
        face_record(b)


def _validate_cage(path, b):
    """No face of the stored rest cage without area (3D), no edge without length (2D): bind refuses such a
    cage, and applying one would divide by zero (the scale factors)."""
    from ..arrays import bounding_diagonal, face_cross, normalize
    from ..constants import DEGENERATE_TOL

    v, f = b.cage_vertices, b.cage_faces
    split = b.split
    if split is not None and split.centres is not None:  # format 2: faces index the centres after the vertices
        v = split.centres.points(v)
    if not len(f):
        return
    unit = normalize(v)[2]
    diag = bounding_diagonal(unit)
    if b.dim == 3:
        size, what = np.linalg.norm(face_cross(unit, f), axis=-1) / diag, "face {} has no area"
    else:
        size, what = np.linalg.norm(unit[f[:, 1]] - unit[f[:, 0]], axis=-1), "edge {} has no length"
    bad = np.flatnonzero(size <= DEGENERATE_TOL * diag)
    if bad.size:
        raise BindFileError(f"{path}: cage {what.format(bad[0])} ({bad.size} such): not a cage bind accepts "
                            "(file corrupted?)")


def _validate_split(path, b, version):
    """``cage_split`` and the cage's polygons: together, in range, and splitting into exactly ``cage_faces``."""
    from ..errors import MeshIOError, OptionError
    from ..polygons import SPLITS

    present = [k for k in CAGE if k in b.extra]
    if not present:
        if b.cage_faces.size and b.cage_faces.max() >= len(b.cage_vertices):
            raise BindFileError(f"{path}: cage_faces index vertices the cage does not have")
        return
    rule, sizes, corners = (b.extra.get(k) for k in CAGE)
    if len(present) != len(CAGE) or str(rule) not in SPLITS or int(sizes.sum()) != len(corners):
        raise BindFileError(f"{path}: cage_split / cage_polygon_sizes / cage_polygon_corners are inconsistent")
    try:
        split = b.split
    except (MeshIOError, OptionError) as e:
        raise BindFileError(f"{path}: the cage's polygons are invalid ({e})") from None
    flipped = bool(b.extra.get("cage_flipped", False))
    bilinear = split.quads is not None and len(split.quads)
    if bilinear:  # what bind never writes for bilinear quads (exit faces index the triangles: in range already)
        if b.kind != "green":
            raise BindFileError(f"{path}: a bind with bilinear quads has Green Coordinates")
        if any(len(set(q.tolist())) < 4 for q in split.quads):
            raise BindFileError(f"{path}: a bilinear quad repeats a corner")
    faces = split.faces[:, ::-1] if flipped and not bilinear else split.faces  # bilinear: polygons stored turned
    if not np.array_equal(faces, b.cage_faces):
        raise BindFileError(f"{path}: cage_faces are not the {split.rule} split of the cage's polygons")
    if version < b.format_version:
        raise BindFileError(f"{path}: a cage split around centres or with bilinear quads needs format version 2, "
                            f"the file says {version}")


def _validate_scene(path, glb, n):
    """``mesh_gltf``: GLB bytes whose scene's primitives hold exactly the n bound points."""
    from ..errors import MeshIOError
    from .gltf import _parse, instances

    if glb.ndim != 1 or glb.dtype != np.uint8 or glb[:4].tobytes() != b"glTF":
        raise BindFileError(f"{path}: mesh_gltf is not a GLB file's bytes")
    try:
        gltf = _parse(path, glb.tobytes())
        count = sum(gltf.accessors[p["POSITION"]].count for p in instances(path, gltf))
    except MeshIOError as e:
        raise BindFileError(f"{path}: mesh_gltf is not a valid scene ({str(e).split(': ', 1)[-1]})") from None
    if count != n:
        raise BindFileError(f"{path}: mesh_gltf's scene has {count} vertices for {n} bound points")


def _validate_corners(path, b, count):
    """The per-corner members: in pairs, one index per face corner (``count``), each within its table."""
    text, vn = b.extra.get("mesh_vt_text"), b.extra.get("mesh_vn")
    for table, key, rows in ((text, "mesh_corner_vt", None), (vn, "mesh_corner_vn", None)):
        idx = b.extra.get(key)
        if (table is None) != (idx is None):
            raise BindFileError(f"{path}: {key} and its table must come together")
        if idx is None:
            continue
        rows = int(np.count_nonzero(text == ord("\n"))) if table is text else len(vn)
        if idx.shape != (count,) or (idx.size and idx.max() >= rows):
            raise BindFileError(f"{path}: {key} must hold one index per face corner ({count}), below {rows}")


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
