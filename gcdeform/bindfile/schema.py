"""The bind-file format: its members (:data:`SCHEMA`), the version rule, and the validation of a file read.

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
(:func:`~gcdeform.bindfile.vertex_record`). A PLY face element's scalar properties: ``mesh_ply_face``
(F, B) u1 and ``mesh_ply_face_dtype`` () str, the element's ``[[name, type], ...]``
with the index list as ``[name, "list"]`` (:func:`~gcdeform.bindfile.face_record`). A glTF scene:
``mesh_gltf`` (B,) u1, the file as GLB
bytes (a .gltf with its buffers and images embedded), into which ``apply``
writes each pose; the bound points are its primitives' world positions.

*Version rule.* Members added without changing what the required ones mean
are optional and keep ``format_version`` 1 (the per-corner members above came
so); a reader ignores optional members it does not know, so an older gcdeform
applies such a file without them. A change to a required member's meaning
raises the version, and readers refuse versions newer than their own.
Version 2 came so: a ``split4`` bind's ``cage_faces`` index centres that are
no cage vertex. A file is written with the lowest version that holds it
(:attr:`~gcdeform.bindfile.Bind.format_version`), so other binds stay version 1.

Files are read with ``allow_pickle=False``: an object array is refused, never
unpickled.

*Streaming.* ``phi`` and ``psi`` never have to fit in memory. A bind is
written row chunk by row chunk (:class:`~gcdeform.bindfile.BindWriter`; the ``.npz`` by
:mod:`gcdeform.bindfile.npz_writer`, uncompressed zip64 members) and read the same
way: :func:`~gcdeform.bindfile.load` with ``lazy=True`` gives ``phi``/``psi`` as row arrays
(``.shape``, ``.dtype``, ``.read(start, stop, out)``) and :meth:`~gcdeform.bindfile.Bind.rows`
reads a chunk of both, checked finite.

*Zarr.* A path or fsspec URL ending in ``.zarr`` is a Zarr v3 store
(:mod:`gcdeform.bindfile.zarr_writer`) with the same keys: ``phi`` and ``psi`` chunked
by rows, the other arrays whole, and the 0-d values (format_version, kind,
dim, the hashes, sources, version, cage_flipped) as attributes of the root
group. The format version and the rules are the same as the ``.npz``'s.

*Hostile files.* A bind file is input like any other: :func:`~gcdeform.bindfile.load` checks
every member against :data:`SCHEMA` (dtype kind, number of dimensions, each
axis against the others', value range; 0-d values must be 0-d), then the
relations the table cannot say (the split, the per-corner counts, the hashes),
and every exception of the zip, npy or Zarr layers on a damaged file becomes
one :class:`BindFileError` naming the file and the member. Members it does
not know are ignored (*Version rule*).

*Checksums.* Every stored array is checked as it is read. In an ``.npz`` the
members read whole carry the zip's CRC-32 (``zipfile`` compares it); ``phi``
and ``psi``, read by rows, carry a CRC-32C per chunk of ``crc32c_rows`` rows
(``phi_crc32c``, ``psi_crc32c``, :mod:`gcdeform.bindfile.npz_writer`), each checked
before a row of it is used. ``phi_rot64`` and ``psi_rot64`` hold each chunk's
ROT64 (:mod:`gcdeform.bindfile.checksums`), which ``apply`` computes in the
product's own pass and compares instead (:meth:`~gcdeform.bindfile.Bind.rows` with
``verify=False``, :meth:`~gcdeform.bindfile.Bind.check_rot64`): a second check of the same
chunks, at ~3% of an apply's time where the CRC-32C pass costs ~25%. An
``.npz`` without them is refused. In a store every chunk of every array
carries Zarr's crc32c codec, and the root attributes their CRC-32C
(``attributes_crc32c``); a store without either is refused.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import BindFileError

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
CHECKSUMS = ("crc32c_rows", "phi_crc32c", "psi_crc32c")  # an .npz's, required there (checked by npz_reader)
ROT64 = ("phi_rot64", "psi_rot64")  # an .npz's, required there (checked by the apply kernel's pass)
STORE_CHECKSUMS = ("attributes_crc32c",)  # a store's, required there (checked by zarr_reader)
#: Optional in the schema's terms: the checksums are each required by one kind of file (:func:`load`).
OPTIONAL = ("mesh_source", "cage_source", "version") + ATTRIBUTES + LOCATION + CAGE + CHECKSUMS + ROT64 + (
    STORE_CHECKSUMS)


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


#: Every member :func:`~gcdeform.bindfile.load` reads, in the order it checks them (names are set before they are used).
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


def check_schema(path, data):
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



def validate(path, b, data, version, sizes):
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
    from ..io.obj import _KEPT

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
        from .record import vertex_record

        vertex_record(b)  # raises on a bad layout
    if ("mesh_ply_face" in b.extra) != ("mesh_ply_face_dtype" in b.extra):
        raise BindFileError(f"{path}: mesh_ply_face and mesh_ply_face_dtype must come together")
    if "mesh_ply_face" in b.extra:
        from .record import face_record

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
    from ..io.gltf import _parse, instances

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
