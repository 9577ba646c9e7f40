"""Mutations of seed files, as Hypothesis strategies, so that failures shrink.

A mutated input is a seed plus a short list of edits; Hypothesis draws both,
and shrinks a failing input towards fewer, simpler edits of the first seed
(its minimised crasher). Edits come in families, and a target picks the
families that make sense for its format (:data:`TEXT`, :data:`BINARY`, ...):

* bytes: flip a bit, set a byte to a boundary value, insert or delete bytes,
  duplicate or truncate a chunk, splice two seeds;
* text tokens: replace a number by ``nan``, ``inf``, ``1e308``, ``-1``,
  ``4294967297``, ``3.7``, ``0x10``, ...; drop, duplicate or swap lines;
  change a header count (PLY ``element``, OFF counts);
* structure: the text header of a binary PLY, the header dict of a ``.npy``,
  the JSON chunk of a GLB (re-framed so the chunk lengths stay right), a
  local or central header of a zip, and the members of a bind file (a
  dtype, a shape, a value; with the hashes recomputed, so the change gets
  past them).
"""

import io
import json
import re
import struct
import zipfile

import numpy as np
from hypothesis import strategies as st

NUMBERS = [b"nan", b"inf", b"-inf", b"1e308", b"-1e308", b"1e-320", b"-1", b"0", b"4294967297", b"2147483648",
           b"-2147483649", b"3.7", b"0x10", b"1e999", b"", b"+", b"-0", b"1_000", b"\xef\xbb\xbf1", b"9" * 400]
BYTES = [0x00, 0xFF, 0x7F, 0x80, 0x20, 0x0A, 0x0D, 0x09, ord("-"), ord("."), ord("e"), ord("9"), ord("/"), ord("#")]
_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_COUNT = re.compile(rb"^(element \S+ |)(\d+)", re.M)  # PLY element counts, OFF's "V F E" line
COUNTS = [lambda n: 0, lambda n: n - 1, lambda n: n + 1, lambda n: 2 * n, lambda n: 2 ** 31, lambda n: 2 ** 32 + 1,
          lambda n: 10 ** 12, lambda n: -1]


def _pos(draw, data, end=False):
    return draw(st.integers(0, len(data) if end else max(len(data) - 1, 0)))


# --- bytes -------------------------------------------------------------------------------------------------
def flip(draw, data, seeds):
    if data:
        data[_pos(draw, data)] ^= 1 << draw(st.integers(0, 7))
    return data


def set_byte(draw, data, seeds):
    if data:
        data[_pos(draw, data)] = draw(st.sampled_from(BYTES))
    return data


def insert(draw, data, seeds):
    at = _pos(draw, data, end=True)
    data[at:at] = draw(st.one_of(st.sampled_from(NUMBERS), st.binary(min_size=1, max_size=8)))
    return data


def delete(draw, data, seeds):
    at = _pos(draw, data)
    del data[at:at + draw(st.integers(1, 64))]
    return data


def duplicate(draw, data, seeds):
    at, n = _pos(draw, data), draw(st.integers(1, 256))
    to = _pos(draw, data, end=True)
    data[to:to] = data[at:at + n]
    return data


def truncate(draw, data, seeds):
    return data[:_pos(draw, data)]


def splice(draw, data, seeds):
    other = draw(st.sampled_from(seeds))
    return data[:_pos(draw, data, end=True)] + other[draw(st.integers(0, len(other))):]


# --- text --------------------------------------------------------------------------------------------------
def number(draw, data, seeds):
    """One number of the file replaced by a boundary value."""
    spans = [m.span() for m in _NUMBER.finditer(data)]
    if spans:
        a, b = spans[draw(st.integers(0, len(spans) - 1))]
        data[a:b] = draw(st.sampled_from(NUMBERS))
    return data


def lines(draw, data, seeds):
    """A line dropped, duplicated, or two lines swapped."""
    rows = bytes(data).split(b"\n")
    i, j = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, len(rows) - 1))
    how = draw(st.sampled_from(["drop", "dup", "swap"]))
    if how == "drop":
        del rows[i]
    elif how == "dup":
        rows.insert(j, rows[i])
    else:
        rows[i], rows[j] = rows[j], rows[i]
    return bytearray(b"\n".join(rows))


def count(draw, data, seeds):
    """A header count (PLY ``element NAME N``, OFF's ``V F E``) changed: 0, N±1, 2N, 2^31, 2^32+1, -1."""
    head = bytes(data[:data.find(b"end_header")] if b"end_header" in data else data[:200])
    spans = [m.span(2) for m in _COUNT.finditer(head)]
    if spans:
        a, b = spans[draw(st.integers(0, len(spans) - 1))]
        n = int(data[a:b])
        data[a:b] = str(draw(st.sampled_from(COUNTS))(n)).encode()
    return data


# --- structure ---------------------------------------------------------------------------------------------
PLY_TYPES = [b"char", b"uchar", b"short", b"ushort", b"int", b"uint", b"float", b"double", b"int8", b"uint32",
             b"float64", b"list", b"bogus"]


def ply_header(draw, data, seeds):
    """A type word, a count or a line of a (binary) PLY's text header changed; the body left as it is."""
    end = data.find(b"end_header\n")
    if end < 0:
        return data
    head, body = bytearray(data[:end]), data[end:]
    words = [m.span() for m in re.finditer(rb"\b(?:u?char|u?short|u?int\d*|float\d*|double|int8|list)\b", head)]
    how = draw(st.sampled_from(["type", "count", "line", "format"]))
    if how == "type" and words:
        a, b = words[draw(st.integers(0, len(words) - 1))]
        head[a:b] = draw(st.sampled_from(PLY_TYPES))
    elif how == "count":
        head = count(draw, head, seeds)
    elif how == "line":
        head = lines(draw, head, seeds)
    else:
        head = re.sub(rb"format \S+", b"format " + draw(st.sampled_from(
            [b"ascii", b"binary_little_endian", b"binary_big_endian", b"binary"])), bytes(head), count=1)
    return bytearray(head) + body


NPY_DESCR = ["<f8", "<f4", ">f8", "<f2", "<i8", "<u1", "|b1", "<c16", "|O", "<U3", "|V8", "<M8[s]", "bogus"]


def npy_header(draw, data, seeds):
    """The header dict of a .npy (also one inside an .npz member) changed: dtype, shape, order, length."""
    at = data.find(b"\x93NUMPY")
    if at < 0 or len(data) < at + 10:
        return data
    hlen = struct.unpack("<H", data[at + 8:at + 10])[0]
    head = data[at + 10:at + 10 + hlen].decode("latin1")
    how = draw(st.sampled_from(["descr", "shape", "order", "length", "text"]))
    if how == "descr":
        head = re.sub(r"'descr': '[^']*'", f"'descr': '{draw(st.sampled_from(NPY_DESCR))}'", head)
    elif how == "shape":
        shape = draw(st.lists(st.sampled_from([0, 1, 2, 3, 4, 7, 2 ** 31, 2 ** 40, -1]), max_size=4))
        head = re.sub(r"'shape': \([^)]*\)", f"'shape': ({', '.join(map(str, shape))}{',' if len(shape) == 1 else ''})",
                      head)
    elif how == "order":
        head = head.replace("False", "True") if "False" in head else head.replace("True", "False")
    elif how == "text":
        head = bytes(number(draw, bytearray(head.encode("latin1")), seeds)).decode("latin1")
    new = head.encode("latin1")
    if len(new) > 65535:  # a version 1 header cannot say so
        return data
    size = len(new) if how != "length" else draw(st.sampled_from([0, 1, len(new) - 1, len(new) + 7, 65535]))
    size = min(max(size, 0), 65535)  # what a version 1 header's two bytes can say (an empty dict: -1)
    return data[:at + 8] + struct.pack("<H", size) + new + data[at + 10 + hlen:]


_JSON_VALUES = [-1, 0, 1, 3, 2 ** 31, 2 ** 32 + 1, 10 ** 15, 1e308, 0.5, None, "x", [], {}, True]


def _json_edit(draw, doc):
    """One value somewhere in a JSON document replaced (or a key removed)."""
    paths = []

    def walk(node, path):
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for k, v in items:
            paths.append((*path, k))
            walk(v, (*path, k))

    walk(doc, ())
    if not paths:
        return doc
    path = paths[draw(st.integers(0, len(paths) - 1))]
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if isinstance(parent, dict) and draw(st.booleans()):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(st.sampled_from(_JSON_VALUES))
    return doc


def json_text(draw, data, seeds):
    """A value of a JSON file (a .gltf, a Zarr zarr.json) changed, the file still valid JSON."""
    try:
        doc = json.loads(bytes(data))
    except ValueError:
        return data
    return bytearray(json.dumps(_json_edit(draw, doc)).encode())


def glb_json(draw, data, seeds):
    """A value of a GLB's JSON chunk changed, the GLB re-framed (header and chunk lengths right)."""
    if len(data) < 20 or data[:4] != b"glTF":
        return data
    n = struct.unpack("<I", data[12:16])[0]
    try:
        doc = json.loads(bytes(data[20:20 + n]))
    except ValueError:
        return data
    text = json.dumps(_json_edit(draw, doc)).encode()
    text += b" " * (-len(text) % 4)
    rest = bytes(data[20 + n:])
    body = struct.pack("<I", len(text)) + b"JSON" + text + rest
    return bytearray(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)


def zip_header(draw, data, seeds):
    """A byte of a zip local or central header (method, sizes, CRC, name length, ...) changed."""
    heads = [m.start() for m in re.finditer(rb"PK\x03\x04|PK\x01\x02|PK\x05\x06|PK\x06\x06", data)]
    if heads:
        at = heads[draw(st.integers(0, len(heads) - 1))] + draw(st.integers(4, 45))
        if at < len(data):
            data[at] = draw(st.sampled_from([0x00, 0xFF, data[at] ^ 1, data[at] ^ 0x80, 8, 12, 14, 99]))
    return data


# bind files: members changed through numpy, the hashes recomputed (a valid hash over wrong content)
_HASHED = {"mesh_sha256": ("mesh_vertices", "mesh_faces"), "cage_sha256": ("cage_vertices", "cage_faces")}


def _member_edit(draw, a):
    how = draw(st.sampled_from(["astype", "to_array", "to_scalar", "scale", "negate", "nan", "empty", "huge",
                                "reshape", "transpose", "bool", "string", "grow"]))
    if how == "astype":
        return a.astype(draw(st.sampled_from(["f8", "f4", "i8", "i4", "u1", "?", "c16", "f2"])))
    if how == "to_array":
        return np.atleast_1d(a).repeat(2, axis=0) if a.ndim else np.array([a, a])
    if how == "to_scalar":
        return a.reshape(-1)[0] if a.size else np.float64(0)
    if how == "scale":
        return a * 1.0001 if a.dtype.kind in "fc" else a
    if how == "negate":
        return -a if a.dtype.kind in "fic" else a
    if how == "nan":
        b = a.astype("f8") if a.dtype.kind not in "fc" else a.copy()
        if b.size:
            b.reshape(-1)[draw(st.integers(0, b.size - 1))] = draw(st.sampled_from([np.nan, np.inf, 1e308, -1.0]))
        return b
    if how == "empty":
        return a[:0] if a.ndim else np.zeros(0)
    if how == "huge":
        return np.full_like(a, 2 ** 62) if a.dtype.kind in "iu" and a.dtype.itemsize == 8 else a
    if how == "reshape":
        return a.reshape(-1)
    if how == "transpose":
        return a.T
    if how == "bool":
        return a.astype(bool)
    if how == "string":
        return np.str_(draw(st.sampled_from(["", "green", "mvc", "3", "x" * 300])))
    return np.concatenate([a, a]) if a.ndim else a


def rehash(members):
    """Recompute the bind file's hashes over the (changed) mesh and cage arrays."""
    from gcdeform.bindfile import array_hash

    for key, names in _HASHED.items():
        if key in members and all(n in members for n in names):
            try:
                members[key] = np.str_(array_hash(*(members[n] for n in names)))
            except (TypeError, ValueError):
                pass
    return members


def npz_member(draw, data, seeds):
    """One member of a bind .npz changed (dtype, shape, values, dropped, or a new one), hashes made valid."""
    try:
        with np.load(io.BytesIO(bytes(data)), allow_pickle=False) as z:
            members = {k: z[k] for k in z.files}
    except Exception:  # not a loadable npz any more: nothing to edit
        return data
    if not all(isinstance(v, np.ndarray) for v in members.values()):  # np.load gives a member not named
        return data                                                    # *.npy as its raw bytes
    name = draw(st.sampled_from(sorted(members)))
    if draw(st.integers(0, 9)) == 0:
        del members[name]
    else:
        try:
            members[name] = _member_edit(draw, members[name])
        except (TypeError, ValueError):  # an edit that does not apply to this member (a cast of a string)
            pass
    if draw(st.booleans()) or name in _HASHED:
        rehash(members)
    buf = io.BytesIO()
    np.savez(buf, **members)
    return bytearray(buf.getvalue())


def zip_member_bytes(draw, data, seeds):
    """The bytes of one member of a zip changed (flip, truncation, a number), the archive rebuilt valid."""
    try:
        with zipfile.ZipFile(io.BytesIO(bytes(data))) as zf:
            members = [(i.filename, zf.read(i)) for i in zf.infolist()]
    except Exception:
        return data
    if not members:
        return data
    k = draw(st.integers(0, len(members) - 1))
    name, body = members[k]
    body = draw(st.sampled_from([flip, truncate, npy_header, duplicate]))(draw, bytearray(body), seeds)
    members[k] = (name, bytes(body))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for n, b in members:
            zf.writestr(n, b)
    return bytearray(buf.getvalue())


BYTE_OPS = [flip, set_byte, insert, delete, duplicate, truncate, splice]
TEXT = BYTE_OPS + [number, number, lines, count]
BINARY = BYTE_OPS
PLY_BINARY = BYTE_OPS + [ply_header, ply_header, count]
NPY = BYTE_OPS + [npy_header, npy_header]
GLB = BYTE_OPS + [glb_json, glb_json, glb_json]
GLTF = TEXT + [json_text, json_text, json_text]
NPZ = BYTE_OPS + [zip_header, npy_header, npz_member, npz_member, npz_member, zip_member_bytes]


@st.composite
def mutated(draw, seeds, ops, max_edits=4):
    """``(seed index, bytes)``: one of ``seeds`` (bytes) with 1..``max_edits`` edits drawn from ``ops``."""
    i = draw(st.integers(0, len(seeds) - 1))
    data = bytearray(seeds[i])
    for _ in range(draw(st.integers(1, max_edits))):
        data = bytearray(draw(st.sampled_from(ops))(draw, data, seeds))
    return i, bytes(data)


@st.composite
def mutated_tree(draw, trees, max_edits=3):
    """``(seed index, {relative path: bytes})``: a store (a folder, e.g. Zarr) with files edited or removed.

    JSON metadata gets the JSON and text edits, chunks the byte edits (a chunk's crc32c is then wrong).
    """
    i = draw(st.integers(0, len(trees) - 1))
    tree = dict(trees[i])
    names = sorted(tree)
    for _ in range(draw(st.integers(1, max_edits))):
        name = draw(st.sampled_from(names))
        if name not in tree:
            continue
        if draw(st.integers(0, 19)) == 0:
            del tree[name]
            continue
        ops = GLTF if name.endswith(".json") else BYTE_OPS
        tree[name] = bytes(draw(st.sampled_from(ops))(draw, bytearray(tree[name]), [tree[name]]))
    return i, tree
