"""PLY (ascii, binary little and big endian): reader and writer."""

import re
import struct

import numpy as np

from ..errors import MeshIOError
from ._common import AttrNote, Corrupt, Mesh, corner_uvs, faces_from_polygons, one_line, triangulate, vertex_normals
from .atomic import atomic_write

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


def _ply_type(name):
    try:
        return _PLY_TYPES[name]
    except KeyError:
        raise Corrupt(f"unknown PLY property type '{name}'") from None


def _parse_ply(data):
    """{element: {property: array}}; list properties are (n,k) arrays or lists of arrays."""
    if not data.startswith(b"ply"):
        raise Corrupt("missing the 'ply' magic line")
    m = re.search(rb"end_header[ \t]*\r?\n", data)
    if m is None:
        raise Corrupt("header has no 'end_header' line")
    header = data[: m.start()].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for line in header[1:]:
        t = line.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        if t[0] == "format" and len(t) >= 2:
            fmt = t[1]
        elif t[0] == "element" and len(t) == 3:
            try:
                elements.append((t[1], int(t[2]), []))
            except ValueError:
                raise Corrupt(f"bad header line {line!r}") from None
        elif t[0] == "property" and elements and len(t) == 5 and t[1] == "list":
            elements[-1][2].append((t[4], _ply_type(t[2]), _ply_type(t[3])))
        elif t[0] == "property" and elements and len(t) == 3:
            elements[-1][2].append((t[2], _ply_type(t[1]), None))
        else:
            raise Corrupt(f"bad header line {line!r}")
    body = data[m.end():]
    if fmt == "ascii":
        return _ply_ascii(body, elements)
    if fmt in ("binary_little_endian", "binary_big_endian"):
        return _ply_binary(body, elements, "<" if fmt == "binary_little_endian" else ">")
    raise Corrupt(f"unsupported PLY format {fmt!r}")


def _ply_ascii(body, elements):
    tokens = body.split()
    at, out = 0, {}
    for name, count, props in elements:
        if not any(p[2] for p in props):
            k = len(props)
            chunk = tokens[at: at + count * k]
            if len(chunk) < count * k:
                raise Corrupt(f"element '{name}' is truncated")
            at += count * k
            try:
                table = np.array(chunk, dtype=np.float64).reshape(count, k)
            except ValueError:
                raise Corrupt(f"element '{name}' holds something that is not a number") from None
            out[name] = {p[0]: table[:, j].astype(p[1]) for j, p in enumerate(props)}
            continue
        cols = {p[0]: [] for p in props}
        try:
            for _ in range(count):
                for pname, ptype, item in props:
                    if item is None:
                        cols[pname].append(float(tokens[at]))
                        at += 1
                    else:
                        k = int(tokens[at])
                        vals = tokens[at + 1: at + 1 + k]
                        if len(vals) < k:
                            raise IndexError
                        cols[pname].append(np.array(vals, dtype=np.float64).astype(item))
                        at += 1 + k
        except IndexError:
            raise Corrupt(f"element '{name}' is truncated") from None
        except ValueError:
            raise Corrupt(f"element '{name}' holds something that is not a number") from None
        out[name] = {p[0]: (cols[p[0]] if p[2] else np.array(cols[p[0]]).astype(p[1])) for p in props}
    return out


def _ply_binary(body, elements, endian):
    at, out, size = 0, {}, len(body)
    for name, count, props in elements:
        if not any(p[2] for p in props):
            dt = np.dtype([(p[0], endian + p[1]) for p in props])
            if at + count * dt.itemsize > size:
                raise Corrupt(f"element '{name}' is truncated")
            arr = np.frombuffer(body, dt, count=count, offset=at)
            at += count * dt.itemsize
            out[name] = {p[0]: arr[p[0]].astype(p[1]) for p in props}
            continue
        if count == 0:
            out[name] = {p[0]: ([] if p[2] else np.zeros(0, p[1])) for p in props}
            continue
        fixed = _ply_binary_fixed(body, at, count, props, endian)
        if fixed is not None:
            out[name], at = fixed
            continue
        # lists of varying length: walk the rows
        cols = {p[0]: [] for p in props}
        try:
            for _ in range(count):
                for pname, ptype, item in props:
                    if item is None:
                        cols[pname].append(struct.unpack_from(endian + _STRUCT[ptype], body, at)[0])
                        at += np.dtype(ptype).itemsize
                    else:
                        k = struct.unpack_from(endian + _STRUCT[ptype], body, at)[0]
                        at += np.dtype(ptype).itemsize
                        nbytes = k * np.dtype(item).itemsize
                        if at + nbytes > size:
                            raise struct.error
                        cols[pname].append(np.frombuffer(body, endian + item, count=k, offset=at).astype(item))
                        at += nbytes
        except struct.error:
            raise Corrupt(f"element '{name}' is truncated") from None
        out[name] = {p[0]: (cols[p[0]] if p[2] else np.array(cols[p[0]]).astype(p[1])) for p in props}
    return out


def _ply_binary_fixed(body, at, count, props, endian):
    """Vectorised read when every list in the element has the first row's length."""
    fields, pos = [], at
    try:
        for pname, ptype, item in props:
            if item is None:
                fields.append((pname, endian + ptype))
                pos += np.dtype(ptype).itemsize
            else:
                k = struct.unpack_from(endian + _STRUCT[ptype], body, pos)[0]
                fields.append((f"__count_of_{pname}", endian + ptype))
                fields.append((pname, endian + item, (k,)))
                pos += np.dtype(ptype).itemsize + k * np.dtype(item).itemsize
    except struct.error:
        raise Corrupt("file is truncated") from None
    dt = np.dtype(fields)
    if at + count * dt.itemsize > len(body):
        return None
    arr = np.frombuffer(body, dt, count=count, offset=at)
    cols = {}
    for pname, ptype, item in props:
        if item is None:
            cols[pname] = arr[pname].astype(ptype)
        else:
            k = arr.dtype[pname].shape[0]
            if not np.all(arr[f"__count_of_{pname}"] == k):
                return None
            cols[pname] = arr[pname].astype(item).reshape(count, k)
    return cols, at + count * dt.itemsize


def read_ply(path, data, merge):
    try:
        elements = _parse_ply(data)
    except (ValueError, struct.error) as exc:
        raise Corrupt(one_line(exc)) from None
    vert = elements.get("vertex")
    if not vert or not all(k in vert for k in "xyz"):
        raise MeshIOError(f"{path}: has no vertex element with x, y, z")
    n = len(vert["x"])
    if n == 0:
        raise MeshIOError(f"{path}: contains no vertices")
    vertices = np.column_stack([np.asarray(vert[k], dtype=np.float64) for k in "xyz"])
    warnings, polygons = [], None
    faces = np.zeros((0, 3), dtype=np.int64)
    face = elements.get("face", {})
    index_name = next((k for k in ("vertex_indices", "vertex_index") if k in face), None)
    raw = face.get(index_name) if index_name else None
    if raw is not None and len(raw):
        if isinstance(raw, np.ndarray) and raw.ndim == 2:
            if raw.shape[1] == 3:
                faces = raw.astype(np.int64)
            else:
                polygons = [tuple(int(i) for i in r) for r in raw]
                faces = triangulate(raw)
        else:
            faces, polygons = faces_from_polygons([list(r) for r in raw])
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise Corrupt(f"a face refers to vertex {int(faces.max() if faces.max() >= n else faces.min())} of {n}")
    colors = None
    for names in (("red", "green", "blue", "alpha"), ("diffuse_red", "diffuse_green", "diffuse_blue", "diffuse_alpha"),
                  ("r", "g", "b", "a")):
        if all(k in vert for k in names[:3]):
            cols = [vert[k] for k in names if k in vert]
            colors = np.column_stack(cols)
            break
    uv = None
    for a, b in (("texture_u", "texture_v"), ("s", "t"), ("u", "v"), ("texture_s", "texture_t")):
        if a in vert and b in vert:
            uv = np.column_stack((vert[a], vert[b])).astype(np.float64)
            break
    if uv is None and "texcoord" in face and len(face["texcoord"]) and raw is not None:
        tc = face["texcoord"]
        def flat(lists, dtype):
            if isinstance(lists, np.ndarray) and lists.ndim == 2:
                return lists.astype(dtype).reshape(-1)
            return np.concatenate([np.asarray(r, dtype=dtype) for r in lists])

        corner_v, corner_uv = flat(raw, np.int64), flat(tc, np.float64)
        if len(corner_uv) != 2 * len(corner_v):
            warnings.append(AttrNote(f"{path}: per-face texcoords dropped (not 2 values per corner)"))
        else:
            uv = corner_uvs(path, n, corner_v, corner_uv, merge, warnings)
    quality = np.asarray(vert["quality"], dtype=np.float64) if "quality" in vert else None
    return Mesh(vertices, faces, uv=uv, colors=colors, quality=quality, polygons=polygons, warnings=warnings)


def write_ply(path, d, float32, normals, notes):
    real = "float" if float32 else "double"
    rt = "<f4" if float32 else "<f8"
    fields, props = [("x", rt), ("y", rt), ("z", rt)], [f"property {real} {k}" for k in "xyz"]
    has_n = normals and d.n_faces > 0
    if has_n:
        fields += [("nx", rt), ("ny", rt), ("nz", rt)]
        props += [f"property {real} {k}" for k in ("nx", "ny", "nz")]
    cnames = ("red", "green", "blue", "alpha")
    if d.colors is not None:
        k = d.colors.shape[1]
        fields += [(c, "u1") for c in cnames[:k]]
        props += [f"property uchar {c}" for c in cnames[:k]]
    if d.uv is not None:
        fields += [("texture_u", rt), ("texture_v", rt)]
        props += [f"property {real} texture_u", f"property {real} texture_v"]
    if d.quality is not None:
        fields += [("quality", "<f4")]
        props += ["property float quality"]
    arr = np.empty(len(d.vertices), dtype=np.dtype(fields))
    for j, k in enumerate("xyz"):
        arr[k] = d.vertices[:, j]
    if has_n:
        nrm = vertex_normals(d.vertices, d.triangles())
        for j, k in enumerate(("nx", "ny", "nz")):
            arr[k] = nrm[:, j]
    if d.colors is not None:
        for j in range(d.colors.shape[1]):
            arr[cnames[j]] = d.colors[:, j]
    if d.uv is not None:
        arr["texture_u"], arr["texture_v"] = d.uv[:, 0], d.uv[:, 1]
    if d.quality is not None:
        arr["quality"] = d.quality
    lines = ["ply", "format binary_little_endian 1.0", "comment written by gcdeform",
             f"element vertex {len(d.vertices)}", *props]
    if d.n_faces:
        sizes = [len(q) for q in d.polygons] if d.polygons is not None else [3]
        ctype = "uchar" if max(sizes) <= 255 else "int"
        lines += [f"element face {d.n_faces}", f"property list {ctype} int vertex_indices"]
    lines.append("end_header")
    with atomic_write(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(arr.tobytes())
        if not d.n_faces:
            return
        if d.polygons is None:
            fa = np.empty(len(d.faces), dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
            fa["n"], fa["i"] = 3, d.faces
            fh.write(fa.tobytes())
        else:
            cfmt = "<B" if ctype == "uchar" else "<i"
            fh.write(b"".join(struct.pack(cfmt, len(q)) + np.asarray(q, dtype="<i4").tobytes() for q in d.polygons))
