"""PLY through plyfile: mixed polygons in binary files, bit-exact float64, the
name mapping, unknown properties, and every kind of bad file giving one
MeshIOError line that names the file.  Fixture files are built here byte by
byte (struct/numpy) or with plyfile directly, never with gcdeform's writer,
unless a test is about the writer."""

import io
import os
import struct
import warnings

import numpy as np
import plyfile
import pytest

from gcdeform import io as mi
from gcdeform.io import MeshIOError


def bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def expect_error(path, *fragments, merge=False):
    with pytest.raises(MeshIOError) as exc, warnings.catch_warnings():
        warnings.simplefilter("error")  # one error, nothing else on the way
        mi.read_mesh(path, merge=merge)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


def header(fmt, nv, vprops, nf=None, fprops=(), extra=""):
    lines = ["ply", f"format {fmt} 1.0", "comment made by test_ply", f"element vertex {nv}"]
    lines += [f"property {p}" for p in vprops]
    if nf is not None:
        lines += [f"element face {nf}", *(f"property {p}" for p in fprops)]
    return ("\n".join(lines) + "\n" + extra + "end_header\n").encode("ascii")


V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0]], dtype=np.float64)
MIXED = [(0, 1, 2, 3), (0, 1, 4), (0, 1, 5, 2, 3), (3, 2, 4)]
MIXED_TRIANGLES = [[0, 1, 2], [0, 2, 3], [0, 1, 4], [0, 1, 5], [0, 5, 2], [0, 2, 3], [3, 2, 4]]


# --------------------------------------------------------------------------- mixed polygons, binary


@pytest.mark.parametrize("endian,fmt", [("<", "binary_little_endian"), (">", "binary_big_endian")])
def test_mixed_binary_polygons_with_unknown_properties(tmp_path, endian, fmt):
    """Triangles, quads and a pentagon in one binary file, built with struct, with properties
    gcdeform does not know before, between and after the ones it reads: all ignored."""
    conf = np.linspace(0.5, 3.0, len(V))
    head = header(fmt, len(V), ["double x", "ushort flags", "double y", "double z", "float confidence"],
                  len(MIXED), ["uchar kind", "list uchar int vertex_indices", "list int short extra", "float w"],
                  extra="element material 2\nproperty list uchar uchar name\n")
    body = b"".join(struct.pack(endian + "dHddf", x, 7, y, z, c) for (x, y, z), c in zip(V, conf, strict=True))
    for j, q in enumerate(MIXED):
        body += struct.pack(endian + "BB", 9, len(q)) + struct.pack(endian + f"{len(q)}i", *q)
        body += struct.pack(endian + "i2h", 2, -j, j) + struct.pack(endian + "f", 0.25)
    body += b"\x03abc\x01z"
    (tmp_path / "m.ply").write_bytes(head + body)
    m = mi.read_mesh(tmp_path / "m.ply")
    assert np.array_equal(m.vertices, V) and m.vertices.dtype == np.float64
    assert m.polygons == MIXED
    assert m.faces.tolist() == MIXED_TRIANGLES
    assert m.uv is None and m.colors is None and m.quality is None and m.warnings == []


@pytest.mark.parametrize("polys", [
    [(0, 1, 2), (0, 2, 3), (3, 2, 4), (0, 1, 5, 2)],  # triangles, then a quad (the triangle fast path fails late)
    [(0, 1, 2, 3), (0, 1, 5, 2), (0, 1, 4)],         # quads, then a triangle (both fast paths fail)
    [(0, 1, 2, 3), (0, 1, 5, 2)],                    # quads only (the quad fast path)
    [(0, 1, 2), (3, 2, 4)],                          # triangles only
], ids=["tri-then-quad", "quad-then-tri", "quads", "triangles"])
def test_every_face_reading_path_gives_the_file_faces(tmp_path, polys):
    head = header("binary_little_endian", len(V), ["float x", "float y", "float z"], len(polys),
                  ["list uchar int vertex_indices"])
    body = V.astype("<f4").tobytes() + b"".join(bytes([len(q)]) + np.array(q, "<i4").tobytes() for q in polys)
    (tmp_path / "m.ply").write_bytes(head + body)
    m = mi.read_mesh(tmp_path / "m.ply")
    assert m.faces.tolist() == mi.triangulate(polys).tolist()
    assert m.polygons == (None if all(len(q) == 3 for q in polys) else polys)
    v, f, info = mi.read_cage(tmp_path / "m.ply")
    assert np.array_equal(f, m.faces) and info.n_polygons == len(polys)


def test_mixed_polygons_with_per_face_texcoords_written_by_plyfile(tmp_path):
    """A file plyfile itself writes (object arrays of lists): UVs per corner come back per position."""
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.25, 0.75]])
    vert = np.empty(len(V), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    vert["x"], vert["y"], vert["z"] = V.T
    face = np.empty(len(MIXED), dtype=[("vertex_indices", object), ("texcoord", object)])
    face["vertex_indices"] = np.fromiter((np.array(q, "i4") for q in MIXED), object, len(MIXED))
    face["texcoord"] = np.fromiter((uv[list(q)].astype("f4").ravel() for q in MIXED), object, len(MIXED))
    elements = [plyfile.PlyElement.describe(vert, "vertex"),
                plyfile.PlyElement.describe(face, "face", val_types={"texcoord": "f4"})]
    plyfile.PlyData(elements, byte_order=">").write(str(tmp_path / "t.ply"))
    m = mi.read_mesh(tmp_path / "t.ply")
    assert m.polygons == MIXED and m.faces.tolist() == MIXED_TRIANGLES
    assert np.array_equal(m.uv, uv.astype(np.float32))


def test_names_are_mapped_whatever_the_types(tmp_path):
    """Colours as floats with alpha, UVs as s/t, MeshLab's quality as double; unknown ones ignored."""
    head = header("ascii", 3, ["float x", "float y", "float z", "float red", "float green", "float blue",
                               "float alpha", "double s", "double t", "double quality", "int tag"],
                  1, ["list uchar uint vertex_index", "uchar red"])
    body = b"0 0 0 1 0 0 1 0.125 0.5 -2.5 4\n1 0 0 0 1 0 0.5 0.25 0.5 0 5\n0 1 0 0 0 1 0 0.5 1 1e300 6\n3 0 1 2 200\n"
    (tmp_path / "a.ply").write_bytes(head + body)
    m = mi.read_mesh(tmp_path / "a.ply")
    assert m.faces.tolist() == [[0, 1, 2]]
    assert m.colors.tolist() == [[255, 0, 0, 255], [0, 255, 0, 128], [0, 0, 255, 0]]
    assert m.uv.tolist() == [[0.125, 0.5], [0.25, 0.5], [0.5, 1.0]]
    assert m.quality.tolist() == [-2.5, 0.0, 1e300]


# --------------------------------------------------------------------------- float64, written by plyfile


def extreme_values(n=200):
    rng = np.random.default_rng(7)
    v = rng.standard_normal((n, 3)) * 10.0 ** rng.uniform(-300, 300, (n, 3))
    v[:6] = [[-0.0, 0.0, 5e-324], [1.7976931348623157e308, -1.7976931348623157e308, 2.2250738585072014e-308],
             [1e-310, -4.9e-324, 0.1], [1 / 3, -2 / 3, np.nextafter(1.0, 2.0)],
             [np.nextafter(0.0, -1.0), 2.0**-1074 * 3, 1e308], [123456789.123456789, -1e-300, 2.0**52 + 1]]
    return v


def test_float64_round_trip_is_bit_exact_at_the_extremes(tmp_path):
    v = extreme_values()
    faces = np.arange(len(v) - len(v) % 3).reshape(-1, 3)
    path = tmp_path / "x.ply"
    q = np.linspace(-1, 1, len(v))
    mi.write_mesh(path, v, faces, quality=q)
    m = mi.read_mesh(path)
    assert np.array_equal(bits(m.vertices), bits(v))
    assert np.array_equal(m.faces, faces)
    assert np.array_equal(m.quality, q.astype(np.float32))
    # independently of gcdeform's reader: the doubles are in the file, little-endian, as given
    data = path.read_bytes()
    start = data.index(b"end_header\n") + len(b"end_header\n")
    assert b"property double x\nproperty double y\nproperty double z\nproperty float quality\n" in data[:start]
    stored = np.frombuffer(data, [("xyz", "<f8", 3), ("q", "<f4")], count=len(v), offset=start)
    assert np.array_equal(bits(stored["xyz"]), bits(v))


def test_float32_option_and_attribute_types_as_plyfile_reads_them(tmp_path):
    rng = np.random.default_rng(8)
    v = rng.standard_normal((5, 3))
    polys = [(0, 1, 2, 3), (0, 3, 4)]
    c = rng.integers(0, 256, (5, 3), dtype=np.uint8)
    q, uv = rng.standard_normal(5), rng.random((5, 2))
    mi.write_mesh(tmp_path / "f.ply", v, polys, uv=uv, colors=c, quality=q, float32=True, normals=True)
    d = plyfile.PlyData.read(str(tmp_path / "f.ply"))
    vert = d["vertex"].data
    assert [(p.name, p.val_dtype) for p in d["vertex"].properties] == [
        ("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
        ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("texture_u", "f4"), ("texture_v", "f4"), ("quality", "f4")]
    assert np.array_equal(np.column_stack([vert[k] for k in "xyz"]), v.astype(np.float32))
    assert np.array_equal(np.column_stack([vert[k] for k in ("red", "green", "blue")]), c)
    assert np.array_equal(vert["quality"], q.astype(np.float32))
    assert [tuple(r) for r in d["face"].data["vertex_indices"]] == polys
    assert np.allclose(np.linalg.norm(np.column_stack([vert[k] for k in ("nx", "ny", "nz")]), axis=1), 1)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    v = extreme_values(12)
    path = tmp_path / "keep.ply"
    polys = [(0, 1, 2), (3, 4, 5, 6), (7, 8, 9, 10, 11)]  # mixed sizes: the plyfile writer (uniform ones: numpy)
    mi.write_mesh(path, v, polys)
    before = path.read_bytes()

    def broken(self, stream):
        stream.write(b"ply\nformat binary_little_endian 1.0\n")  # half a file, then a failure
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plyfile.PlyData, "write", broken)
    with pytest.raises(MeshIOError, match="keep.ply.*No space left"):
        mi.write_mesh(path, v[::-1], polys)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["keep.ply"]


# --------------------------------------------------------------------------- bad files

ASCII3 = header("ascii", 3, ["float x", "float y", "float z"], 1, ["list uchar int vertex_indices"]) \
    + b"0 0 0\n1 0 0\n0 1 0\n"
ASCII4 = header("ascii", 4, ["float x", "float y", "float z"], 1, ["list uchar int vertex_indices"]) \
    + b"0 0 0\n1 0 0\n1 1 0\n0 1 0\n"


@pytest.mark.parametrize("content,fragments", [
    (ASCII4 + b"4 0 3.7 2 1\n", ["face 0 has a non-integer vertex index 3.7"]),
    (ASCII3.replace(b"list uchar int", b"list uchar float") + b"3 0 1 2.5\n",
     ["face 0 has a non-integer vertex index 2.5"]),
    (ASCII3 + b"3 0 1 3\n", ["face 0 refers to vertex 3, but the file has 3 vertices"]),
    (ASCII3 + b"3 0 -1 2\n", ["face 0 refers to vertex -1, but the file has 3 vertices"]),
    (ASCII3.replace(b"list uchar int", b"list uchar double") + b"3 0 1 1e20\n",
     ["face 0 refers to vertex 1e+20, but the file has 3 vertices"]),
    (ASCII3.replace(b"list uchar int", b"list uchar uint") + b"3 0 1 4294967295\n",
     ["face 0 refers to vertex 4294967295, but the file has 3 vertices"]),
    (ASCII3 + b"300 0 1 2\n", ["300"]),
    (ASCII3 + b"4 0 1 2\n", ["element 'face'", "'vertex_indices'", "truncated"]),
    (ASCII3 + b"3 0 1 2 9\n", ["element 'face'", "more values"]),
    (ASCII3 + b"1 0\n", ["face 0 has 1 vertices"]),
    (ASCII3 + b"0\n", ["face 0 has 0 vertices"]),
    (ASCII3.replace(b"element face 1", b"element face 1000000000") + b"3 0 1 2\n",
     ["element 'face' declares 1000000000 rows"]),
    (ASCII3.replace(b"element vertex 3", b"element vertex -3") + b"3 0 1 2\n", ["negative count"]),
    (ASCII3.replace(b"element vertex 3", b"element vertex 3.5") + b"3 0 1 2\n", ["header line 4", "integer count"]),
    (ASCII3.replace(b"property float z", b"property real z") + b"3 0 1 2\n", ["header line 7", "'real'"]),
    (ASCII3.replace(b"format ascii", b"format binary_middle_endian") + b"3 0 1 2\n", ["header line 2"]),
    (ASCII3.split(b"end_header")[0], ["early end-of-file"]),
    (b"PLY\nformat ascii 1.0\n", ["'ply' magic"]),
    (b"  \n\t\n", ["empty"]),
    (ASCII3.replace(b"made by", "caf\u00e9".encode()) + b"3 0 1 2\n", ["ascii"]),
], ids=["non-integer-index", "float-list-index", "index-range", "negative-index", "huge-float-index",
        "huge-uint-index", "list-count-overflow", "short-list", "extra-value", "one-vertex-face", "empty-face",
        "face-count-too-big", "negative-count", "non-integer-count", "unknown-type", "unknown-format",
        "no-end-header", "no-magic", "blank", "non-ascii"])
def test_bad_ascii_files(tmp_path, content, fragments):
    (tmp_path / "bad.ply").write_bytes(content)
    expect_error(tmp_path / "bad.ply", *fragments)


def binary_mixed(endian="<"):
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    head = header(fmt, len(V), ["double x", "double y", "double z"], len(MIXED), ["list uchar int vertex_indices"])
    faces = b"".join(bytes([len(q)]) + np.array(q, endian + "i4").tobytes() for q in MIXED)
    return head, V.astype(endian + "f8").tobytes(), faces


@pytest.mark.parametrize("cut", [1, 5, 17, 30])
def test_truncated_binary_files(tmp_path, cut):
    head, verts, faces = binary_mixed()
    (tmp_path / "t.ply").write_bytes((head + verts + faces)[:-cut])
    expect_error(tmp_path / "t.ply", "truncated")
    (tmp_path / "v.ply").write_bytes(head + verts[:-cut])  # inside the vertex block
    expect_error(tmp_path / "v.ply", "truncated")


def test_binary_counts_and_indices(tmp_path):
    head, verts, faces = binary_mixed(">")
    bad = {
        "range.ply": (head, verts, faces.replace(np.array([5], ">i4").tobytes(), np.array([6], ">i4").tobytes())),
        "neg.ply": (head, verts, faces.replace(np.array([4], ">i4").tobytes(), np.array([-4], ">i4").tobytes())),
        "count.ply": (head.replace(b"element face 4", b"element face 400"), verts, faces),
        "vcount.ply": (head.replace(b"element vertex 6", b"element vertex 60"), verts, faces),
        "list.ply": (head, verts, bytes([200]) + faces[1:]),
    }
    expected = {"range.ply": "refers to vertex 6, but the file has 6 vertices",
                "neg.ply": "refers to vertex -4, but the file has 6 vertices",
                "count.ply": "element 'face' declares 400 rows", "vcount.ply": "element 'vertex' declares 60 rows",
                "list.ply": "truncated"}
    for name, parts in bad.items():
        (tmp_path / name).write_bytes(b"".join(parts))
        expect_error(tmp_path / name, expected[name])
    (tmp_path / "ok.ply").write_bytes(head + verts + faces)  # the unaltered file is fine
    assert mi.read_mesh(tmp_path / "ok.ply").polygons == MIXED


def test_cage_reader_reports_bad_ply_the_same_way(tmp_path):
    (tmp_path / "c.ply").write_bytes(ASCII4 + b"4 0 3.7 2 1\n")
    with pytest.raises(MeshIOError, match="c.ply: corrupt PLY file: face 0 has a non-integer vertex index 3.7"):
        mi.read_cage(tmp_path / "c.ply")


@pytest.mark.parametrize("k", [3, 4])
def test_the_numpy_face_writer_writes_what_plyfile_writes(tmp_path, k):
    """Uniform faces are written by numpy (plyfile's row loop is slow): the bytes must be plyfile's own."""
    rng = np.random.default_rng(k)
    v = rng.normal(size=(40, 3))
    faces = rng.integers(0, 40, size=(25, k))
    mi.write_mesh(tmp_path / "ours.ply", v, faces if k == 3 else [tuple(q) for q in faces])
    vert = np.empty(40, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
    vert["x"], vert["y"], vert["z"] = v.T
    face = np.empty(25, dtype=[("vertex_indices", "<i4", (k,))])
    face["vertex_indices"] = faces
    ref = plyfile.PlyData([plyfile.PlyElement.describe(vert, "vertex"),
                           plyfile.PlyElement.describe(face, "face", len_types={"vertex_indices": "u1"},
                                                       val_types={"vertex_indices": "i4"})],
                          text=False, byte_order="<", comments=["written by gcdeform"])
    buf = io.BytesIO()
    ref.write(buf)
    assert (tmp_path / "ours.ply").read_bytes() == buf.getvalue()
