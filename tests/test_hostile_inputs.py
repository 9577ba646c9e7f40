"""Hostile inputs to the readers: special files, lying headers, bad face indices, library noise on stderr.

Each case is one the reliability review (issue 15) met: it must end in one
``gcdeform: error:`` line naming the file (exit 1), or in a result with
nothing on stderr but gcdeform's own lines.  Whatever could hang or eat memory
on a regression (a FIFO, ``/dev/zero``) runs in a subprocess with a timeout
and an address-space limit.
"""

import json
import os
import pathlib
import re
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from gcdeform.errors import MeshIOError
from gcdeform.io import read_cage, read_mesh, read_polygon_cage

ROOT = pathlib.Path(__file__).resolve().parents[1]
CUBE = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                 [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float)
QUADS = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 4, 7, 3)]


def _env():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("GCDEFORM_DEBUG", None)
    return env


def _limit_memory():  # a regression that reads /dev/zero fails fast instead of taking the machine down
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))


def python(code, timeout=60):
    """Run ``code`` in a fresh interpreter (memory-limited, with a timeout): (returncode, stdout, stderr)."""
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                       timeout=timeout, env=_env(), preexec_fn=_limit_memory)
    return r.returncode, r.stdout, r.stderr


def gcdeform(*args, cwd=None, timeout=60):
    r = subprocess.run([sys.executable, "-m", "gcdeform", *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, env=_env(), cwd=cwd, preexec_fn=_limit_memory)
    # the first run compiles the kernels and says so; that notice is gcdeform's own and not under test here
    lines = [ln for ln in r.stderr.splitlines() if "compiling kernels" not in ln]
    return r.returncode, lines


def one_error(lines, *words):
    """Exactly one stderr line, gcdeform's error, holding every word."""
    assert len(lines) == 1 and lines[0].startswith("gcdeform: error: "), lines
    for w in words:
        assert w in lines[0], (w, lines)
    return lines[0]


# --- special files: refused by os.stat before any open() -------------------------------------------------------

def test_special_files_are_refused_by_every_reader(tmp_path):
    """A FIFO (open() would block forever), a symlink to /dev/zero (read until memory runs out), /dev/null,
    a folder and a broken symlink: every reader entry point refuses each with one error naming it."""
    os.mkfifo(tmp_path / "fifo")
    for ext in (".obj", ".ply", ".off", ".stl", ".glb", ".gltf", ".npy", ".xyz", ".txt", ".dae"):
        os.symlink(tmp_path / "fifo", tmp_path / f"fifo{ext}")
        os.symlink("/dev/zero", tmp_path / f"zero{ext}")
        os.symlink("/dev/null", tmp_path / f"null{ext}")
        os.mkdir(tmp_path / f"dir{ext}")
        os.symlink(tmp_path / "nowhere", tmp_path / f"broken{ext}")
    code = f"""
        import json, pathlib
        from gcdeform.errors import MeshIOError
        from gcdeform.io import read_mesh, read_cage, read_cage_stack, read_polygon_cage
        out = {{}}
        for p in sorted(pathlib.Path({str(tmp_path)!r}).glob("*.*")):
            readers = [read_polygon_cage] if p.suffix in (".txt",) else [read_mesh, read_cage, read_cage_stack]
            if p.suffix in (".npy", ".obj"):
                readers.append(read_polygon_cage)
            for read in readers:
                try:
                    read(str(p))
                    out[p.name + " " + read.__name__] = "read"
                except MeshIOError as e:
                    out[p.name + " " + read.__name__] = str(e)
        print(json.dumps(out))
    """
    rc, stdout, stderr = python(code)
    assert rc == 0 and not stderr, stderr
    results = json.loads(stdout)
    assert len(results) == 5 * (7 * 3 + 2 * 4 + 1)  # 5 kinds x 10 extensions x their readers
    for key, msg in results.items():
        name = key.split()[0]
        assert msg.startswith(str(tmp_path / name) + ": "), (key, msg)
        expected = {"fifo": "is a FIFO (named pipe), not a regular file", "zero": "is a device, not a regular file",
                    "null": "is a device, not a regular file", "dir": "is a folder, not a file",
                    "broken": "no such file"}[name.split(".")[0]]
        assert expected in msg, (key, msg)


@pytest.mark.slow
def test_special_files_on_the_command_line(tmp_path):
    """The CLI: each input of a command (mesh, cage, pose) as a FIFO or /dev/zero: one line, exit 1, no hang."""
    cage = tmp_path / "cage.obj"
    cage.write_text("".join("v %g %g %g\n" % tuple(p) for p in CUBE)
                    + "".join("f " + " ".join(str(i + 1) for i in q) + "\n" for q in QUADS))
    np.save(tmp_path / "pts.npy", np.zeros((4, 3)))
    os.mkfifo(tmp_path / "fifo.obj")
    os.symlink("/dev/zero", tmp_path / "zero.npy")
    rc, lines = gcdeform("bind", "zero.npy", "fifo.obj", "-o", "b.npz", cwd=tmp_path)
    assert rc == 1
    one_error(lines, "zero.npy: is a device")
    rc, lines = gcdeform("check", "fifo.obj", cwd=tmp_path)
    assert rc == 1
    one_error(lines, "fifo.obj: is a FIFO")
    assert not (tmp_path / "b.npz").exists()
    # a bind file: the loader stats it before its open() (which a FIFO would block) or its read of the magic
    os.mkfifo(tmp_path / "fifo.npz")
    os.symlink("/dev/zero", tmp_path / "zero.npz")
    for name, words in (("fifo.npz", "fifo.npz: is a FIFO"), ("zero.npz", "zero.npz: is a device")):
        for args in (("info", name), ("apply", name, "cage.obj", "-o", "p.ply")):
            rc, lines = gcdeform(*args, cwd=tmp_path)
            assert rc == 1, (args, lines)
            one_error(lines, words)
    assert not (tmp_path / "p.ply").exists()


def test_require_regular_file():
    from gcdeform.io._common import require_regular_file

    with pytest.raises(MeshIOError, match="is a device"):
        require_regular_file("/dev/null")
    assert require_regular_file(__file__).st_size > 0


# --- headers that claim more than the file holds -----------------------------------------------------------------

def _npy_with_header(path, shape):
    header = f"{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}".encode()
    header += b" " * (118 - len(header)) + b"\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + bytes(48))


@pytest.mark.parametrize("shape", [(10**12, 3), (10**7, 3)])
def test_npy_header_larger_than_the_file(tmp_path, shape):
    """A .npy header claiming more rows than its bytes hold is refused from the header, before np.load
    allocates them (10**7 x 3 would be 240 MB taken, then a read error; 10**12 x 3 a MemoryError)."""
    p = tmp_path / "pts.npy"
    _npy_with_header(p, shape)
    for read in (read_mesh, lambda q: read_polygon_cage(q)):
        with pytest.raises(MeshIOError, match=r"pts\.npy: corrupt \.npy file: its header claims shape"):
            read(p)


# --- library noise: nothing but gcdeform's lines on stderr ---------------------------------------------------------

def _cube_obj(path, scale=1.0):
    path.write_text("".join("v %r %r %r\n" % tuple(map(float, p)) for p in CUBE * scale)
                    + "".join("f " + " ".join(str(i + 1) for i in q) + "\n" for q in QUADS))
    return path


@pytest.mark.slow
def test_stl_with_a_bad_facet_normal_is_one_error(tmp_path):
    """``facet normal 0x10 0 0``: trimesh logged "failed to extract face_normals" with a whole traceback
    and bind went on (exit 0); a token that is not a number is bad input: one line, exit 1."""
    facets = "".join(
        f"facet normal {'0x10' if j == 0 else '0'} 0 0\nouter loop\n"
        + "".join("vertex %r %r %r\n" % tuple(map(float, CUBE[i])) for i in t) + "endloop\nendfacet\n"
        for j, q in enumerate(QUADS) for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3])))
    (tmp_path / "cage.stl").write_text("solid cube\n" + facets + "endsolid cube\n")
    np.save(tmp_path / "pts.npy", np.zeros((3, 3)))
    rc, lines = gcdeform("bind", "pts.npy", "cage.stl", "-o", "b.npz", cwd=tmp_path)
    assert rc == 1, lines
    one_error(lines, "cage.stl: corrupt STL file: a 'facet normal' holds something that is not a number")
    assert not (tmp_path / "b.npz").exists()


def test_huge_cage_coordinates_print_no_numpy_warnings(tmp_path):
    """A cage at 1e200 (valid, finite): the reader's folded-face test squared coordinates and printed numpy
    RuntimeWarnings (overflow in multiply, with source paths) before check's result; now it prints nothing."""
    _cube_obj(tmp_path / "cage.obj", 1e200)
    rc, lines = gcdeform("check", "cage.obj", cwd=tmp_path)
    assert rc == 0 and lines == [], lines
    _v, _f, info = read_cage(tmp_path / "cage.obj", split="split4")
    assert info.n_folded == 0 and info.warnings == []


_NOISY = """
    import logging, sys, warnings
    import numpy as np
    import gcdeform.pipeline as pipeline
    from gcdeform.cli import main

    real = pipeline.check_files
    def noisy(*args, **kwargs):  # what numpy, numba, trimesh... may do inside a command
        np.float64(1e300) * np.float64(1e300)
        warnings.warn("a library's own warning", UserWarning)
        try:
            raise ValueError("inner")
        except ValueError:
            logging.getLogger("trimesh").warning("failed to extract face_normals", exc_info=True)
        return real(*args, **kwargs)
    pipeline.check_files = noisy
    sys.argv = ["gcdeform", "check", sys.argv[1]]
    main()
"""


@pytest.mark.parametrize("debug", [False, True])
def test_library_warnings_and_log_records_become_one_line(tmp_path, debug):
    """Whatever escapes the readers' own handling (numpy RuntimeWarnings, Python warnings, logging records
    with tracebacks) is held back for the whole command and told in one gcdeform warning line; --debug
    (GCDEFORM_DEBUG=1) shows the libraries' output as it is."""
    cage = _cube_obj(tmp_path / "cage.obj")
    env = dict(_env(), GCDEFORM_DEBUG="1") if debug else _env()
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(_NOISY), str(cage)], capture_output=True, text=True,
                       timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "compiling kernels" not in ln]
    if debug:
        assert "Traceback" in r.stderr and "RuntimeWarning" in r.stderr and "a library's own warning" in r.stderr
    else:
        assert lines == ["gcdeform: warning: 3 library warnings held back (first: RuntimeWarning: overflow "
                         "encountered in scalar multiply); the results may be affected; --debug shows them"], lines


# --- face indices: integers in range, or an error naming the file, the face and the index ----------------------------

def _ply_ascii(faces, index_type="int"):
    head = ("ply\nformat ascii 1.0\nelement vertex 8\nproperty double x\nproperty double y\nproperty double z\n"
            f"element face {len(faces)}\nproperty list uchar {index_type} vertex_indices\nend_header\n")
    return head + "".join("%g %g %g\n" % tuple(p) for p in CUBE) + "".join(f + "\n" for f in faces)


def _with_face(fmt, bad):
    """The cube with its face 1 (file order) replaced by ``bad``'s corner tokens, as ``fmt`` writes it."""
    rows = [" ".join(map(str, q)) for q in QUADS]
    rows[1] = bad
    if fmt == "off":
        return "OFF\n8 6 0\n" + "".join("%g %g %g\n" % tuple(p) for p in CUBE) + "".join(f"4 {r}\n" for r in rows)
    if fmt == "obj":
        one = [" ".join(str(int(t) + 1) if t.isdigit() else t for t in r.split()) for r in rows]
        return "".join("v %g %g %g\n" % tuple(p) for p in CUBE) + "".join(f"f {r}\n" for r in one)
    return _ply_ascii([f"4 {r}" for r in rows], fmt.split("-")[1])


@pytest.mark.parametrize("fmt,bad,message", [
    # ascii PLY, int lists: plyfile said only "malformed input"; older numpys truncated 3.7 to 3
    ("ply-int", "4 5 3.7 7", "face 1 has a non-integer vertex index 3.7"),
    ("ply-int", "4 5 nan 7", "face 1 has a non-integer vertex index nan"),
    ("ply-int", "4 5 1e308 7", "face 1 has a non-integer vertex index 1e308"),
    ("ply-int", "4 5 4294967297 7", "face 1 refers to vertex 4294967297, but the file has 8 vertices"),
    ("ply-uint", "4 5 -1 7", "face 1 refers to vertex -1, but the file has 8 vertices"),
    # float lists: 1e308 was printed as a 309-digit integer; a float32 1e308 (inf) warned on stderr
    ("ply-double", "4 5 1e308 7", "face 1 refers to vertex 1e+308, but the file has 8 vertices"),
    ("ply-float", "4 5 1e308 7", "face 1 has a non-integer vertex index inf"),
    ("ply-float", "4 5 6.5 7", "face 1 has a non-integer vertex index 6.5"),
    # OFF: a huge index went through a float64 cast (numpy warning) to "polygon vertex index
    # -9223372036854775808 is negative", without the file's name
    ("off", "4 5 99999999999999999999999 7", "face 1 refers to vertex 99999999999999999999999, but the file has 8 "
                                             "vertices"),
    ("off", "4 5 6.5 7", "face 1 has a non-integer vertex index 6.5"),
    # OBJ (1-based: the test adds 1 to each index): "Python int too large to convert to C long"
    ("obj", "4 5 99999999999999999999999 7", "line 10: the face refers to vertex 100000000000000000000000, but the "
                                             "file has 8 vertices"),
])
def test_bad_face_indices_are_named(tmp_path, fmt, bad, message):
    path = tmp_path / f"cage.{fmt.split('-')[0]}"
    path.write_text(_with_face(fmt, bad))
    with warnings_as_errors():
        for read in (read_mesh, read_cage):
            with pytest.raises(MeshIOError) as exc:
                read(path)
            assert str(exc.value).startswith(f"{path}: corrupt "), str(exc.value)
            assert str(exc.value).endswith(message), str(exc.value)


def test_binary_ply_float_index_lists(tmp_path):
    """Binary PLY, float-typed index lists (memory-mapped): the face and the index as stored."""
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 8\nproperty double x\nproperty double y\n"
            "property double z\nelement face 6\nproperty list uchar float vertex_indices\nend_header\n").encode()
    for value, message in ((7.5, "face 5 has a non-integer vertex index 7.5"),
                           (3e38, "face 5 refers to vertex 3e+38, but the file has 8 vertices"),
                           (np.inf, "face 5 has a non-integer vertex index inf")):
        faces = [list(q) for q in QUADS[:-1]] + [[0, 4, value, 3]]
        body = b"".join(bytes([4]) + np.array(q, "<f4").tobytes() for q in faces)
        (tmp_path / "b.ply").write_bytes(head + CUBE.astype("<f8").tobytes() + body)
        with warnings_as_errors(), pytest.raises(MeshIOError, match=re.escape(f"b.ply: corrupt PLY file: {message}")):
            read_cage(tmp_path / "b.ply")


def test_2d_polyline_index_out_of_range(tmp_path):
    """A 2D cage's ``l`` line with an index past int64 was an internal error (OverflowError)."""
    p = tmp_path / "loop.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nl 1 2 99999999999999999999999 4 1\n")
    with pytest.raises(MeshIOError, match=r"loop.obj: line 5: 'l' index 99999999999999999999999 is outside the 4"):
        read_polygon_cage(p)


@pytest.mark.parametrize("count,message", [(3 * 10**7, "accessor 1 runs past its buffer"),
                                           (-3, "accessor 1 has count -3; a count is a whole number")])
def test_gltf_position_count_checked_before_use(tmp_path, count, message):
    """A primitive without indices took np.arange(POSITION count) before the count was checked against the
    buffer: 10**8 took 26 s and 800 MB before failing; a negative count read as an empty mesh part."""
    import pygltflib
    import trimesh

    glb = trimesh.creation.box().export(file_type="glb")
    g = pygltflib.GLTF2.load_from_bytes(glb)
    prim = g.meshes[0].primitives[0]
    prim.indices = None
    g.accessors[prim.attributes.POSITION].count = count
    (tmp_path / "s.glb").write_bytes(b"".join(g.save_to_bytes()))
    import tracemalloc

    tracemalloc.start()
    try:
        with pytest.raises(MeshIOError, match=f"s.glb: {message}"):
            read_mesh(tmp_path / "s.glb")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 << 20, f"{peak / 2**20:.0f} MB taken before the count was checked"


class warnings_as_errors:
    """Any warning in the block is an error (a reader that warns on stderr fails the test)."""

    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)


# --- values a reader cannot represent: read faithfully or refused naming the file, never a numpy warning ---

SNAN32 = np.frombuffer(b"\x00\x00\xa0\x7f", "<f4")[0]  # a float32 signalling NaN: its cast to float64 warns


def _coff(tmp_path, colour):
    rows = "".join(f"{' '.join(map(str, v))} {colour if j == 7 else '10 20 30'}\n" for j, v in enumerate(CUBE))
    faces = "".join(f"4 {' '.join(map(str, q))}\n" for q in QUADS)
    path = tmp_path / "cage.off"
    path.write_text(f"COFF\n8 6 0\n{rows}{faces}")
    return path


def _binary_ply(tmp_path, x7=1.0, nx7=0.0):
    vert = np.zeros(8, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")])
    for j, k in enumerate("xyz"):
        vert[k] = CUBE[:, j]
    vert["x"][7], vert["nx"][7] = x7, nx7
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 8\n"
            + "".join(f"property float {k}\n" for k in ("x", "y", "z", "nx", "ny", "nz"))
            + "element face 6\nproperty list uchar int vertex_indices\nend_header\n")
    face = np.array([(4, q) for q in QUADS], dtype=[("n", "u1"), ("i", "<i4", (4,))])
    path = tmp_path / "cage.ply"
    path.write_bytes(head.encode() + vert.tobytes() + face.tobytes())
    return path


def _ascii_ply(tmp_path, x7):
    rows = "".join(f"{x7 if j == 7 else v[0]} {v[1]} {v[2]}\n" for j, v in enumerate(CUBE))
    path = tmp_path / "cage.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n"
                    "element face 6\nproperty list uchar int vertex_indices\nend_header\n" + rows
                    + "".join(f"4 {' '.join(map(str, q))}\n" for q in QUADS))
    return path


def _binary_stl(tmp_path, value):
    tri = np.array([(q[0], q[1], q[2]) for q in QUADS] + [(q[0], q[2], q[3]) for q in QUADS])
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = CUBE[tri]
    rec["v"][5, 1, 0] = value
    path = tmp_path / "cage.stl"
    path.write_bytes(b"\0" * 80 + np.uint32(len(tri)).tobytes() + rec.tobytes())
    return path


def _npy(tmp_path, value):
    v = CUBE.astype("<f4")
    v[3, 2] = value
    np.save(tmp_path / "pts.npy", v)
    return tmp_path / "pts.npy"


@pytest.mark.parametrize("make, message", [
    (lambda d: _coff(d, "9999999999999999999 0 0"), "cage.off: vertex 7 has colour value 1e+19"),  # cast warning
    (lambda d: _coff(d, "nan 0 0"), "cage.off: vertex 7 has colour value nan"),  # cast warning
    (lambda d: _coff(d, "300 0 0"), "cage.off: vertex 7 has colour value 300"),  # was clipped to 255, silently
    (lambda d: _coff(d, "0.5 -2.5 0.5"), "cage.off: vertex 7 has colour value -2"),  # was clipped to 0
    (lambda d: _binary_ply(d, x7=SNAN32), "cage.ply: coordinates contain NaN or inf (first at vertex 7)"),
    (lambda d: _binary_stl(d, SNAN32), "cage.stl: coordinates contain NaN or inf"),  # warned inside trimesh
    (lambda d: _npy(d, SNAN32), "pts.npy: coordinates contain NaN or inf (first at vertex 3)"),
])
def test_values_a_reader_cannot_cast_are_refused_without_a_warning(tmp_path, make, message):
    path = make(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(MeshIOError, match=re.escape(message)):
            read_mesh(path)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("make, check", [
    # ascii PLY: plyfile parsed "1e308" as float32 (inf, with a cast warning); it is read as the file says
    (lambda d: _ascii_ply(d, "1e308"), lambda m: m.vertices[7, 0] == 1e308),
    (lambda d: _ascii_ply(d, "0.1"), lambda m: m.vertices[7, 0] == np.float32(0.1)),  # in range: as before
    # a NaN normal (a signalling one warned in the cast): the normals are dropped with a note, as for any NaN
    (lambda d: _binary_ply(d, nx7=SNAN32), lambda m: m.normals is None and "normals dropped" in m.warnings[0]),
    # an ascii STL at 1e300: trimesh's face normals overflowed (warnings); gcdeform never uses them
    (lambda d: (d / "c.stl").write_text(
        "solid c\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1e300 0 0\nvertex 0 1e300 0\n"
        "endloop\nendfacet\nendsolid c\n") and d / "c.stl", lambda m: m.vertices.max() == 1e300),
])
def test_values_a_reader_can_represent_are_read_without_a_warning(tmp_path, make, check):
    path = make(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mesh = read_mesh(path)
    assert [str(w.message) for w in caught] == [] and check(mesh)


def test_npy_header_the_tokenizer_cannot_read(tmp_path):
    """An unclosed bracket in the header dict: numpy's header parser let tokenize.TokenError out."""
    head = b"{'descr': '<f8', 'fortran_order': False, 'shape': (8, 3"
    head += b" " * (63 - (10 + len(head)) % 64) + b"\n"
    (tmp_path / "c.npy").write_bytes(b"\x93NUMPY\x01\x00" + len(head).to_bytes(2, "little") + head + b"\0" * 192)
    with pytest.raises(MeshIOError, match=r"c\.npy: corrupt \.npy file"):
        read_polygon_cage(tmp_path / "c.npy")


def test_2d_obj_polyline_without_indices(tmp_path):
    """A bare ``l``: the reader's error message used the line's name, which the 'l' branch had rebound to
    the list of indices (AttributeError: 'list' object has no attribute 'strip')."""
    (tmp_path / "c.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nl\n")
    with pytest.raises(MeshIOError, match=r"c\.obj: line 4: cannot read 'l'"):
        read_polygon_cage(tmp_path / "c.obj")


def test_flat_2d_cage_is_a_finding_naming_the_file(tmp_path):
    """A sliver whose signed area is positive but within the kernel's tolerance of 0: check passed it and the
    kernel then raised a CageError naming no file from inside check (and bind); now it is check's finding."""
    from gcdeform.errors import CageError
    from gcdeform.pipeline import bind_file, check_files

    (tmp_path / "c.txt").write_text("0 0\n4 0\n47483648 4\n")
    doc = check_files(tmp_path / "c.txt").doc
    assert [(x["level"], x["code"]) for x in doc["findings"]] == [("error", "degenerate")]
    np.save(tmp_path / "p.npy", np.zeros((1, 2)))
    with pytest.raises(CageError, match=re.escape(f"{tmp_path / 'c.txt'}: cage encloses no area")):
        bind_file(tmp_path / "p.npy", tmp_path / "c.txt", tmp_path / "b.npz")


def test_binary_ply_list_count_larger_than_the_file(tmp_path):
    """A ``uint32`` face list count of 4e9 in a small file: plyfile's row reader asked for 16 GB at once (a
    MemoryError under a memory limit, hidden in 'truncated'); the read is now refused before any allocation.
    In a child under RLIMIT_AS 3 GB, where an allocation of 16 GB fails at once."""
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nelement face 2\nproperty list uint32 int vertex_indices\nend_header\n")
    body = np.eye(3, dtype="<f4").tobytes() + np.array([3, 0, 1, 2, 4_000_000_000, 0], "<u4").tobytes()
    (tmp_path / "c.ply").write_bytes(head.encode() + body)
    rc, out, err = python(f"""
        from gcdeform.io import read_mesh
        try:
            read_mesh({str(tmp_path / 'c.ply')!r})
        except Exception as e:
            chain, x = [], e
            while x is not None:
                chain.append(type(x).__name__)
                x = x.__context__
            print(" ".join(chain), e, sep=" | ")
    """)
    assert rc == 0 and err == "", err
    chain, message = out.strip().split(" | ", 1)
    assert chain.startswith("MeshIOError") and "MemoryError" not in chain, chain
    assert "c.ply: corrupt PLY file: element 'face' row 1 property 'vertex_indices': truncated" in message


def test_points_too_far_from_the_cage_are_one_error(tmp_path):
    """Points 1e308 away from a unit cage are finite, but the kernel's squares of them are not: the winding
    number came out NaN and bind died with an internal error (int(nan)); now one line and exit 1."""
    cage = tmp_path / "cage.obj"
    cage.write_text("".join("v %g %g %g\n" % tuple(p) for p in CUBE)
                    + "".join("f " + " ".join(str(i + 1) for i in q) + "\n" for q in QUADS))
    np.save(tmp_path / "far.npy", np.array([[1e308, 0.0, 0.0], [0.1, 0.2, 0.3]]))
    rc, lines = gcdeform("bind", "far.npy", "cage.obj", "-o", "b.npz", cwd=tmp_path)
    assert rc == 1
    one_error(lines, "far.npy: vertex 0 lies more than 1e+100 cage sizes from the cage")
    assert not (tmp_path / "b.npz").exists()

