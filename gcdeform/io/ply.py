"""PLY (ascii, binary little and big endian) through plyfile: reader and writer.

plyfile parses and writes the format; this module only maps gcdeform's
names onto PLY properties and checks what it gets:

* positions ``x y z`` of the ``vertex`` element, in file order and number;
* colours ``red green blue [alpha]`` (also ``diffuse_*`` and ``r g b [a]``);
* UVs ``texture_u texture_v`` / ``s t`` / ``u v`` / ``texture_s texture_t``,
  or per-face ``texcoord`` lists (per corner, see :func:`corner_uvs`);
* MeshLab's per-vertex ``quality``;
* per-vertex normals ``nx ny nz`` (moved by the deformation on apply);
* faces ``vertex_indices`` (or ``vertex_index``) of the ``face`` element:
  any mix of polygon sizes; polygons are kept and triangulated by
  :func:`triangulate`.  Indices must be integers in range.

Any other element or property is ignored.  Binary files whose faces all have
the same size (all triangles, or all quads) are memory-mapped by plyfile
(``known_list_len``); other files go through plyfile's row-by-row reader.
"""

import io
import os
import warnings

import numpy as np
from plyfile import PlyData, PlyElement, PlyElementParseError, PlyHeaderParseError, PlyListProperty, PlyParseError

from ..errors import MeshIOError
from ._common import (
    AttrNote,
    Corrupt,
    Mesh,
    as_float64,
    check_file,
    corner_indices,
    corner_uvs,
    triangulate,
    vertex_normals,
)
from .atomic import atomic_write

_INDEX_NAMES = ("vertex_indices", "vertex_index")
_COLOUR_NAMES = (("red", "green", "blue", "alpha"), ("diffuse_red", "diffuse_green", "diffuse_blue", "diffuse_alpha"),
                 ("r", "g", "b", "a"))
_UV_NAMES = (("texture_u", "texture_v"), ("s", "t"), ("u", "v"), ("texture_s", "texture_t"))

_RECORD = object()  # key of an element's whole structured array in _read_elements' dicts
#: vertex properties gcdeform reads and writes itself; any other makes the vertex record travel (see read_ply)
_MAPPED = frozenset(("x", "y", "z", "nx", "ny", "nz", "quality", *(n for g in _COLOUR_NAMES for n in g),
                     *(n for g in _UV_NAMES for n in g)))

_PLYFILE_WORDING = {
    "early end-of-file": "truncated (the file ends early)",
    "early end-of-line": "truncated (the line ends early)",
    "malformed input": "malformed input (not a number of the property's type)",
    "expected end-of-line": "more values than the properties declare",
}


def read_ply(path, merge):
    check_file(path)
    elements = _read_elements(path)
    vert = elements.get("vertex")
    if vert is None or not all(k in vert for k in "xyz"):
        raise MeshIOError(f"{path}: has no vertex element with x, y, z")
    n = len(vert["x"])
    if n == 0:
        raise MeshIOError(f"{path}: contains no vertices")
    vertices = np.column_stack([as_float64(vert[k]) for k in "xyz"])
    notes, polygons = [], None
    faces = np.zeros((0, 3), dtype=np.int64)
    face = elements.get("face", {})
    index_name = next((k for k in _INDEX_NAMES if k in face), None)
    corner_v = None
    if index_name is not None and len(face[index_name]):
        corner_v, sizes = _flat_lists(face[index_name])
        corner_v = _indices(corner_v, sizes, n)
        if np.all(sizes == 3):
            faces = corner_v.reshape(-1, 3)
        else:
            ends = np.cumsum(sizes).tolist()
            flat = corner_v.tolist()
            polygons = [tuple(flat[s:e]) for s, e in zip([0, *ends[:-1]], ends, strict=True)]
            faces = triangulate(corner_v.reshape(-1, sizes[0]) if np.all(sizes == sizes[0]) else polygons)
    colors = None
    for names in _COLOUR_NAMES:
        if all(k in vert for k in names[:3]):
            colors = np.column_stack([vert[k] for k in names if k in vert])
            break
    uv = None
    for a, b in _UV_NAMES:
        if a in vert and b in vert:
            uv = as_float64(np.column_stack((vert[a], vert[b])))
            break
    if uv is None and corner_v is not None and "texcoord" in face:
        corner_uv, _ = _flat_lists(face["texcoord"])
        if len(corner_uv) != 2 * len(corner_v):
            notes.append(AttrNote(f"{path}: per-face texcoords dropped (not 2 values per corner)"))
        else:
            uv = corner_uvs(path, n, corner_v, corner_uv, merge, notes)
    quality = as_float64(vert["quality"]) if "quality" in vert else None
    normals = None
    if all(k in vert for k in ("nx", "ny", "nz")):
        normals = np.column_stack([as_float64(vert[k]) for k in ("nx", "ny", "nz")])
        if not np.all(np.isfinite(normals)):
            notes.append(AttrNote(f"{path}: normals dropped (NaN or inf in nx ny nz)"))
            normals = None
    record = _vertex_record(path, vert, notes)
    face_record = _face_record(face, index_name) if index_name is not None and len(face[index_name]) else None
    return Mesh(vertices, faces, uv=uv, colors=colors, quality=quality, polygons=polygons, normals=normals,
                vertex_record=record, face_record=face_record, warnings=notes)


def _face_record(face, index_name):
    """The face element's scalar properties (per-face colours, flags, ...) as ``(record (F,), order)`` when it
    has any: order lists every property as ``(name, type)``, the index list as ``(name, "list")``."""
    data = face[_RECORD]
    order = [(n, "list" if n == index_name else data.dtype[n].newbyteorder("=").str) for n in data.dtype.names
             if n == index_name or (data.dtype[n].shape == () and data.dtype[n].kind in "biuf")]
    scalars = [n for n, t in order if t != "list"]
    if not scalars:
        return None
    record = np.empty(len(data), dtype=[(n, t) for n, t in order if t != "list"])
    for n in scalars:
        record[n] = data[n]
    return record, order


def _vertex_record(path, vert, notes):
    """The vertex element as a structured array (N,) of its scalar properties, in the file's order and types,
    when it has properties gcdeform does not map (3D Gaussian splats' scales, rotations, SH...), else None."""
    data = vert[_RECORD]
    names = [n for n in data.dtype.names if data.dtype[n].shape == () and data.dtype[n].kind in "biuf"]
    if set(names) <= _MAPPED:
        return None
    lists = [n for n in data.dtype.names if n not in names]
    if lists:
        notes.append(AttrNote(f"{path}: vertex list properties {', '.join(lists)} dropped"))
    record = np.empty(len(data), dtype=[(n, data.dtype[n].newbyteorder("=")) for n in names])
    for n in names:
        record[n] = data[n]
    return record


def _read_elements(path):
    """{element: {property: array}} (list properties: (F,k) or object arrays of rows).

    The arrays may be views of plyfile's memory map of the file: read_ply
    keeps only copies (converted to float64/int64), so the map goes with them.

    plyfile memory-maps binary elements whose list lengths it is told: faces
    are first read as triangles, then (if the first face is not one) as
    quads; plyfile checks every list length and refuses a mismatch.  Any
    other file goes through plyfile's general reader, whose error is the one
    reported.
    """
    try:
        k = 3 if _check_header(path) else None
        while True:
            known = {} if k is None else {"face": {"vertex_indices": k, "vertex_index": k, "texcoord": 2 * k}}
            try:
                with warnings.catch_warnings():
                    # plyfile reads ascii lists with np.loadtxt (which refuses "3.7" for an int list):
                    # an empty list warns, and is refused below as a face with fewer than 3 vertices
                    warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
                    # ... and older numpys truncated "3.7" to 3 with only a DeprecationWarning: an error here
                    warnings.filterwarnings("error", ".*integer via a float", DeprecationWarning)
                    data = _read_plydata(path, known)
                    out = {e.name: {p.name: e.data[p.name] for p in e.properties} for e in data.elements}
                    for name in ("vertex", "face"):  # the whole records, for properties gcdeform does not map
                        if name in out:
                            out[name][_RECORD] = data[name].data
                    return out
            except PlyElementParseError as exc:
                if k is None or exc.element is None or exc.element.name != "face":
                    raise
                if exc.message == "unexpected list length":  # some face has not k vertices
                    k = 4 if k == 3 and exc.row == 0 else None
                elif exc.message == "early end-of-file" and exc.prop is None:  # rows shorter than k
                    k = None
                else:
                    raise
    except MeshIOError:
        raise
    except PlyElementParseError as exc:
        _ascii_index_error(path, exc)
        raise Corrupt(_element_error(exc)) from None
    except DeprecationWarning:  # numpy < 2.x's loadtxt parsing "3.7" as an int (made an error above)
        raise Corrupt("a face's vertex index list holds a number that is not an integer") from None
    except PlyHeaderParseError as exc:
        raise Corrupt(f"header line {exc.line}: {exc.message}") from None
    except (PlyParseError, ValueError, OverflowError, IndexError, MemoryError) as exc:
        raise Corrupt(str(exc) or type(exc).__name__) from None


def _read_plydata(path, known):
    """``PlyData.read(path, mmap="c", known_list_len=known)``, but an ascii file's float32 scalar properties
    are read faithfully, and a binary list count larger than the file is the end of the file (:class:`_NoOverread`).

    plyfile parses an ascii ``float`` with ``np.float32(token)``, which turns 1e308 into inf with an
    "overflow encountered in cast" warning on stderr (a binary float32 cannot hold such a value). Here such
    properties are parsed as float64; a property whose values all fit float32 is then rounded to it, exactly
    what plyfile reads, so its type is kept when the file is written back; one with a value beyond float32
    stays float64, every value as the file writes it. Float lists (``texcoord``) are still parsed as
    declared: one overflowing there becomes inf, quietly, and the UVs are dropped as non-finite.
    """
    with open(path, "rb") as fh:
        data = PlyData._parse_header(fh)
        widened = []
        if data.text:
            for e in data.elements:
                for p in e.properties:
                    if not isinstance(p, PlyListProperty) and p.val_dtype == "f4":
                        p.val_dtype = "f8"
                        widened.append((e, p.name))
        stream = io.TextIOWrapper(fh, "ascii") if data.text else _NoOverread(fh)
        with np.errstate(over="ignore"):
            for e in data:
                e._read(stream, data.text, data.byte_order, "c", known_list_len=known.get(e.name, {}))
        if data.text:
            stream.detach()
    for e, name in widened:
        col = e.data[name]
        if np.all(~np.isfinite(col) | (np.abs(col) <= np.finfo(np.float32).max)):
            e.data = _with_type(e.data, name, "f4")
    return data


class _NoOverread:
    """A binary file whose ``read(n)`` returns nothing (the end of the file) when fewer than n bytes are left.

    plyfile's row-by-row binary reader reads a list's values with ``read(count * size)`` for the count the
    row gives: a ``uint32`` count of 4e9 allocated 16 GB before plyfile found the file short (a MemoryError
    it then reported as the end of the file). Here the read is refused before any allocation, and plyfile
    reports the row as truncated, which it is. Everything else (``fileno`` for the memory map, ``seek``,
    ``tell``) is the file's.
    """

    def __init__(self, fh):
        self._fh, self._size = fh, os.fstat(fh.fileno()).st_size

    def read(self, n=-1):
        if n is not None and n > self._size - self._fh.tell():
            return b""
        return self._fh.read(n)

    def __getattr__(self, name):
        return getattr(self._fh, name)


def _with_type(record, name, dtype):
    """``record`` (structured) with field ``name`` cast to ``dtype`` (its values fit)."""
    types = [(n, dtype if n == name else record.dtype[n]) for n in record.dtype.names]
    return record.astype(types)


def _ascii_index_error(path, exc):
    """Raise the face and index as written for an ascii face row plyfile found malformed in its index list
    (``4 0 3.7 2 1``, ``nan``, ``4294967297``), as :func:`corner_indices` would for a float list; return
    when the row's indices are integers in range (plyfile's own message then says what is wrong)."""
    if (exc.element is None or exc.element.name != "face" or exc.prop is None or exc.row is None
            or exc.prop.name not in _INDEX_NAMES):
        return
    with open(path, "rb") as fh:
        head = PlyData._parse_header(fh)
        names = [e.name for e in head.elements]
        if not head.text or "vertex" not in names:
            return
        for _ in range(sum(e.count for e in head.elements[:names.index("face")]) + exc.row):
            fh.readline()  # an ascii element row is one line
        fields = iter(fh.readline().decode("ascii", "replace").split())
    try:
        for prop in head["face"].properties:  # walk the row to the index list
            count = int(next(fields)) if isinstance(prop, PlyListProperty) else 1
            values = [next(fields) for _ in range(count)]
            if prop.name == exc.prop.name:
                break
    except (StopIteration, ValueError):
        return
    n = head["vertex"].count
    for tok in values:
        try:
            i = int(tok)
        except ValueError:
            try:
                float(tok)
            except ValueError:
                raise Corrupt(f"face {exc.row} has a vertex index {tok[:20]!r} that is not a number") from None
            raise Corrupt(f"face {exc.row} has a non-integer vertex index {tok[:20]}") from None
        if not 0 <= i < n:
            raise Corrupt(f"face {exc.row} refers to vertex {tok[:40]}, but the file has {n} vertices")


def _check_header(path):
    """True for a binary file.  Refuses a file without the ``ply`` magic, and element counts it cannot hold.

    plyfile allocates an element's rows before it reads them, so a bad count
    (``element face 1000000000`` in a small file) would take gigabytes of
    memory and minutes before failing.  A binary row takes at least its
    scalars and list counts; an ascii row at least a digit and a separator per
    property.  ``PlyData._parse_header`` is plyfile's header parser, which it
    does not export (hence the pin to plyfile 1.1.x).
    """
    with open(path, "rb") as fh:
        magic = fh.read(3)
        if magic != b"ply":
            blank = not (magic + fh.read(1 << 20)).strip() and not fh.read(1)
            raise MeshIOError(f"{path}: file is empty" if blank else
                              f"{path}: corrupt PLY file: missing the 'ply' magic line")
        fh.seek(0)
        head = PlyData._parse_header(fh)
        room = os.fstat(fh.fileno()).st_size - fh.tell()
    need = 0
    for e in head.elements:
        if e.count < 0:
            raise Corrupt(f"element '{e.name}' has a negative count ({e.count})")
        if head.text:
            row = 2 * len(e.properties)
        else:
            row = sum(np.dtype(p.len_dtype if isinstance(p, PlyListProperty) else p.val_dtype).itemsize
                      for p in e.properties)
        need += e.count * row
        if need > room + 1:  # + 1: the last ascii value needs no separator
            raise Corrupt(f"element '{e.name}' declares {e.count} rows, more than the file's "
                          f"{room} bytes of data can hold (truncated, or a bad count)")
    return not head.text


def _element_error(exc):
    where = [f"element '{exc.element.name}'"] if exc.element is not None else []
    if exc.row is not None:
        where.append(f"row {exc.row}")
    if exc.prop is not None:
        where.append(f"property '{exc.prop.name}'")
    return f"{' '.join(where)}: {_PLYFILE_WORDING.get(exc.message, exc.message)}"


def _flat_lists(col):
    """(values, sizes) of a list property: an (F,k) array from the memory map or an object array of rows."""
    if col.dtype != object:
        return col.reshape(-1), np.full(len(col), col.shape[1], dtype=np.int64)
    sizes = np.fromiter((len(r) for r in col), dtype=np.int64, count=len(col))
    return np.concatenate(list(col)), sizes


def _indices(values, sizes, n):
    """Face corner indices as int64; refuses short faces, non-integers and indices outside 0..n-1."""
    if sizes.min() < 3:
        j = int(np.flatnonzero(sizes < 3)[0])
        raise Corrupt(f"face {j} has {int(sizes[j])} vertices; a face needs at least 3")
    return corner_indices(values, sizes, n)


def write_ply(path, d, float32, normals, notes):
    if d.vertex_record is not None:
        vert = _record_out(d, normals)
    else:
        vert = _vertex_out(d, float32, normals)
    _write_elements(path, d, vert)


def _record_out(d, normals):
    """The input's vertex record with the positions (and normals, where it has them) replaced: every other
    property as it was, in the file's order and types."""
    vert = d.vertex_record.copy()
    for j, k in enumerate("xyz"):
        vert[k] = d.vertices[:, j]
    if all(k in vert.dtype.names for k in ("nx", "ny", "nz")):
        nrm = d.normals if d.normals is not None else (
            vertex_normals(d.vertices, d.triangles()) if normals and d.n_faces else None)
        for j, k in enumerate(("nx", "ny", "nz")):  # none to write: zeros (what 3DGS writes), never stale ones
            vert[k] = 0.0 if nrm is None else nrm[:, j]
    return vert


def _vertex_out(d, float32, normals):
    real = "f4" if float32 else "f8"
    fields = [("x", real), ("y", real), ("z", real)]
    has_n = d.normals is not None or (normals and d.n_faces > 0)
    if has_n:
        fields += [("nx", real), ("ny", real), ("nz", real)]
    cnames = ("red", "green", "blue", "alpha")
    if d.colors is not None:
        fields += [(c, "u1") for c in cnames[: d.colors.shape[1]]]
    if d.uv is not None:
        fields += [("texture_u", real), ("texture_v", real)]
    if d.quality is not None:
        fields += [("quality", "f4")]  # "property float quality": what MeshLab reads and writes
    vert = np.empty(len(d.vertices), dtype=np.dtype(fields))
    for j, k in enumerate("xyz"):
        vert[k] = d.vertices[:, j]
    if has_n:
        nrm = d.normals if d.normals is not None else vertex_normals(d.vertices, d.triangles())
        for j, k in enumerate(("nx", "ny", "nz")):
            vert[k] = nrm[:, j]
    if d.colors is not None:
        for j in range(d.colors.shape[1]):
            vert[cnames[j]] = d.colors[:, j]
    if d.uv is not None:
        vert["texture_u"], vert["texture_v"] = d.uv[:, 0], d.uv[:, 1]
    if d.quality is not None:
        vert["quality"] = d.quality
    return vert


def _write_elements(path, d, vert):
    elements = [PlyElement.describe(vert, "vertex")]
    sizes = {3} if d.polygons is None else {len(q) for q in d.polygons}
    uniform = d.n_faces and len(sizes) == 1 and max(sizes) <= 255
    record, order = d.face_record if d.face_record is not None else (None, [("vertex_indices", "list")])
    index = next(n for n, t in order if t == "list")
    extra = [(n, "<" + np.dtype(t).str[1:]) for n, t in order if t != "list"]
    if uniform:  # one list length: plyfile describes the element, numpy writes its rows
        k = sizes.pop()
        face = np.empty(d.n_faces, dtype=[x for n, t in order for x in (
            [(n + "\0n", "u1"), (n, "<i4", (k,))] if t == "list" else [(n, "<" + np.dtype(t).str[1:])])])
        face[index + "\0n"] = k
        face[index] = d.faces if d.polygons is None else np.asarray(d.polygons, dtype=np.int64)
        for n, _ in extra:
            face[n] = record[n]
        shape = np.empty(d.n_faces, dtype=[(n, "<i4", (k,)) if t == "list" else (n, "<" + np.dtype(t).str[1:])
                                           for n, t in order])  # for the header only
        elements.append(PlyElement.describe(shape, "face", len_types={index: "u1"}, val_types={index: "i4"}))
    elif d.n_faces:
        face = np.empty(len(d.polygons), dtype=[(n, object) if t == "list" else (n, "<" + np.dtype(t).str[1:])
                                                for n, t in order])
        face[index] = np.fromiter((np.asarray(q, dtype="i4") for q in d.polygons), dtype=object,
                                  count=len(d.polygons))
        for n, _ in extra:
            face[n] = record[n]
        count_type = "u1" if max(sizes) <= 255 else "i4"
        elements.append(PlyElement.describe(face, "face", len_types={index: count_type}, val_types={index: "i4"}))
    ply = PlyData(elements, text=False, byte_order="<", comments=["written by gcdeform"])
    with atomic_write(path, "wb") as fh:
        if uniform:  # plyfile writes list rows one by one in Python: slow for big meshes (bench/NOTES.md)
            fh.write((ply.header + "\n").encode("ascii"))
            fh.write(vert.astype(vert.dtype.newbyteorder("<")).tobytes())
            fh.write(face.tobytes())
        else:
            ply.write(fh)
