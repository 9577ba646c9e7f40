"""Streamed .npz files: the zip64 writer filled by row blocks, the pread row reader
and open_npz.  Every file written here is checked by numpy's and zipfile's own
readers (and ``unzip -t`` when installed), never only by the module's reader;
files of np.savez are read lazily too, and every kind of bad file gives one
BindFileError line naming the file and member."""

import os
import pathlib
import shutil
import struct
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

from gcdeform.bindfile.npz_reader import NpzRows, open_npz
from gcdeform.bindfile.npz_writer import NpzStreamWriter, central_header, end_records, local_header, npy_header
from gcdeform.errors import BindFileError
from gcdeform.io import atomic_write

DTYPES = [np.float64, np.float32, np.int64, np.bool_, "<U5"]


def sample(rng, shape, dtype):
    dtype = np.dtype(dtype)
    if dtype.kind == "U":
        return rng.choice(np.array(["", "a", "green", "mvc", "\u00e9t\u00e9"]), shape)
    if dtype.kind == "b":
        return rng.random(shape) < 0.5
    if dtype.kind == "i":
        return rng.integers(-2**62, 2**62, shape, dtype=np.int64)
    return rng.standard_normal(shape).astype(dtype)


def write(path, members, chunk, small=None):
    """Write ``members`` (name -> array) interleaved by row blocks of ``chunk``, then ``small`` with put."""
    with atomic_write(path) as fh, NpzStreamWriter(fh) as w:
        for name, a in members.items():
            w.create(name, a.shape, a.dtype)
        n = max(len(a) for a in members.values())
        for s in range(0, n, chunk):
            for name, a in members.items():
                if s < len(a):
                    w.write_rows(name, s, a[s:s + chunk])
        for name, v in (small or {}).items():
            w.put(name, v)


def assert_same_file(path, expected):
    """np.load and zipfile agree with ``expected`` exactly (values, dtypes, shapes)."""
    with zipfile.ZipFile(path) as zf:
        assert zf.testzip() is None
        assert sorted(zf.namelist()) == sorted(f"{k}.npy" for k in expected)
    with np.load(path, allow_pickle=False) as z:
        for k, v in expected.items():
            v = np.asarray(v)
            assert z[k].dtype == v.dtype and z[k].shape == v.shape, k
            np.testing.assert_array_equal(z[k], v)


def unzip_ok(path):
    if shutil.which("unzip"):
        r = subprocess.run(["unzip", "-t", str(path)], check=False, capture_output=True, text=True)
        assert r.returncode == 0 and "No errors detected" in r.stdout, r.stdout + r.stderr


def expect_error(path, *fragments, lazy=("phi", "psi"), **kw):
    with pytest.raises(BindFileError) as exc:
        z = open_npz(path, lazy=lazy, **kw)
        for v in z.values():
            np.asarray(v)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


# --- record encoding -------------------------------------------------------------

@pytest.mark.parametrize("shape,dtype", [((0,), "<f8"), ((7, 3), "<f4"), ((10_000_000, 1234), "<f8"),
                                         ((2, 3, 4), "?"), ((5,), "<U7"), ((3, 2), ">i8")])
def test_npy_header_is_np_saves(shape, dtype):
    import io
    buf = io.BytesIO()
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if size < 2**20:
        np.save(buf, np.zeros(shape, dtype))
        assert len(buf.getvalue()) == len(npy_header(shape, dtype)) + size
    else:  # too big to save: the header np.save would write, from a broadcast stand-in
        np.lib.format.write_array_header_1_0(
            buf, np.lib.format.header_data_from_array_1_0(np.broadcast_to(np.zeros((), dtype), shape)))
    h = npy_header(shape, dtype)
    assert buf.getvalue()[:len(h)] == h and len(h) % 64 == 0


@pytest.mark.parametrize("version", [(1, 0), (2, 0)])
@pytest.mark.parametrize("fortran", [False, True])
@pytest.mark.parametrize("shape,dtype", [((0, 3), "<f8"), ((4, 3), ">f4"), ((2, 3, 5), "<i2"), ((), "<f8")])
def test_npy_reader_is_np_load(version, fortran, shape, dtype):
    """gcdeform.io.npy reads what np.save writes (both header versions, C and Fortran order) as np.load does,
    and stops at the data: the next byte is the file's."""
    import io

    from gcdeform.io import npy

    a = np.asarray(np.arange(int(np.prod(shape)), dtype=dtype).reshape(shape), order="F" if fortran else "C")
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a, version=version)
    buf.write(b"tail")
    buf.seek(0)
    got_shape, got_fortran, got_dtype = npy.read_header(buf)
    assert (got_shape, got_dtype) == (shape, np.dtype(dtype))
    assert got_fortran == (a.flags.f_contiguous and not a.flags.c_contiguous)
    assert npy.data_bytes(got_shape, got_dtype) == a.nbytes
    b = npy.read_data(buf, got_shape, got_fortran, got_dtype)
    assert b.dtype == a.dtype and np.array_equal(b, a) and buf.read() == b"tail"


@pytest.mark.parametrize("head,why", [(b"{'descr': '<f8', 'fortran_order': False, 'shape': (-2, 3), }", "negative"),
                                      (b"{'descr': '|O', 'fortran_order': False, 'shape': (2,), }", "pickled"),
                                      (b"{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3", "bad header")])
def test_npy_reader_refuses(head, why):
    import io

    from gcdeform.io import npy

    head += b" " * (63 - (10 + len(head)) % 64) + b"\n"
    buf = io.BytesIO(b"\x93NUMPY\x01\x00" + len(head).to_bytes(2, "little") + head + bytes(64))
    with pytest.raises(npy.NpyError, match=why):
        npy.read_header(buf)
    with pytest.raises(npy.NpyError, match="truncated"):
        npy.read_data(io.BytesIO(bytes(7)), (2,), False, np.dtype("<f8"))


def test_npy_header_version_2_for_huge_headers():
    shape = (3,) * 30_000  # a header past 65535 bytes: np.save falls back to format 2.0
    h = npy_header(shape, "<f8")
    assert h[6:8] == b"\x02\x00" and len(h) % 64 == 0
    import io
    assert np.lib.format.read_array_header_2_0(io.BytesIO(h[8:]), max_header_size=10**6)[0] == shape


@pytest.mark.parametrize("size,offset", [(10, 0), (5 * 2**32 + 3, 0), (100, 7 * 2**32 + 11), (2**32, 2**32 - 1)])
def test_zip64_records_with_huge_sizes(size, offset):
    lh = local_header("phi.npy", size, 0xDEADBEEF, offset)
    sig, need, flags, method, _, _, crc, csize, usize, nlen, elen = struct.unpack("<IHHHHHIIIHH", lh[:30])
    assert (sig, need, flags, method, crc, csize, usize) == (0x04034B50, 45, 0, 0, 0xDEADBEEF, 2**32 - 1, 2**32 - 1)
    assert lh[30:30 + nlen] == b"phi.npy" and len(lh) == 30 + nlen + elen
    assert (offset + len(lh)) % 64 == 0  # the npy header (and so the data) starts 64-aligned
    assert struct.unpack("<HHQQ", lh[37:57]) == (1, 16, size, size)
    tag, length = struct.unpack("<HH", lh[57:61])
    assert tag == 0xD935 and 57 + 4 + length == len(lh)

    ch = central_header("phi.npy", size, 0xDEADBEEF, offset)
    f = struct.unpack("<IHHHHHHIIIHHHHHII", ch[:46])
    assert f[0] == 0x02014B50 and f[7:10] == (0xDEADBEEF, 2**32 - 1, 2**32 - 1) and f[16] == 2**32 - 1
    assert struct.unpack("<HHQQQ", ch[46 + 7:]) == (1, 24, size, size, offset)

    # zipfile decodes the central record as we mean it
    zi = zipfile.ZipInfo("phi.npy")
    zi.file_size = zi.compress_size = zi.header_offset = 2**32 - 1
    zi.extra = ch[46 + 7:]
    zi._decodeExtra()
    assert (zi.file_size, zi.compress_size, zi.header_offset) == (size, size, offset)


def test_end_records_huge_directory_offset():
    rec = end_records(3, 6 * 2**32, 250)
    z64 = struct.unpack("<IQHHIIQQQQ", rec[:56])
    assert z64[0] == 0x06064B50 and z64[1] == 44 and z64[6:] == (3, 3, 250, 6 * 2**32)
    assert struct.unpack("<IIQI", rec[56:76]) == (0x07064B50, 0, 6 * 2**32 + 250, 1)
    assert struct.unpack("<IHHHHIIH", rec[76:]) == (0x06054B50, 0, 0, 3, 3, 250, 2**32 - 1, 0)
    small = struct.unpack("<IHHHHIIH", end_records(2, 1000, 150)[76:])
    assert small[5:7] == (150, 1000)


def test_sparse_file_past_4gib(tmp_path):
    """A real > 4 GiB member, its middle never written (a sparse hole), then a small member past
    4 GiB: zipfile, np.load and NpzRows read the zip64 sizes and offsets."""
    p = tmp_path / "big.npz"
    with open(tmp_path / "probe", "wb") as fh:
        fh.seek(2**26)
        fh.write(b"x")
    if os.stat(tmp_path / "probe").st_blocks * 512 > 2**24:
        pytest.skip("the file system does not make sparse files")
    n = 2**29 + 5  # (n, 1) float64: 4 GiB + 40 bytes
    head, tail = np.arange(4.0)[:, None], -np.arange(1.0, 6.0)[:, None]
    with open(p, "wb") as fh, NpzStreamWriter(fh) as w:
        w.create("phi", (n, 1), np.float64)
        w.write_rows("phi", 0, head)
        w._members["phi.npy"].written = n - len(tail)  # skip the zeros in the middle (never written)
        w.write_rows("phi", n - len(tail), tail)
        w.put("after", np.arange(3))
    assert os.stat(p).st_blocks * 512 < 2**24
    with zipfile.ZipFile(p) as zf:
        big, after = zf.getinfo("phi.npy"), zf.getinfo("after.npy")
        assert big.file_size == big.compress_size == 128 + 8 * n > 2**32
        assert after.header_offset > 2**32
    with np.load(p, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["after"], np.arange(3))
    z = open_npz(p)
    with z["phi"] as phi:
        assert phi.offset % 64 == 0 and len(phi) == n
        np.testing.assert_array_equal(phi[:4], head)
        np.testing.assert_array_equal(phi[n - 5:], tail)
        assert not phi[2**28:2**28 + 1000].any()


# --- writer ------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trip_dtypes(tmp_path, dtype):
    rng = np.random.default_rng(1)
    a = sample(rng, (41, 3), dtype)
    small = {"i": np.int64(3), "b": np.bool_(True), "s": np.str_("green"), "arr": sample(rng, (4, 2), dtype)}
    p = tmp_path / "a.npz"
    write(p, {"phi": a}, 6, small)
    assert_same_file(p, {"phi": a, **small})
    unzip_ok(p)
    z = open_npz(p)
    assert isinstance(z["phi"], NpzRows) and z["phi"].dtype == a.dtype
    np.testing.assert_array_equal(np.asarray(z["phi"]), a)
    for k, v in small.items():
        assert type(z[k]) is np.ndarray and z[k].dtype == np.asarray(v).dtype
        np.testing.assert_array_equal(z[k], v)


@pytest.mark.parametrize("n", [0, 1, 23])
@pytest.mark.parametrize("chunk", [1, 7, "n"])
def test_interleaved_members(tmp_path, n, chunk):
    rng = np.random.default_rng(n)
    phi, psi = rng.random((n, 5)), rng.random((n, 9)).astype(np.float32)
    p = tmp_path / "b.npz"
    write(p, {"phi": phi, "psi": psi}, max(n, 1) if chunk == "n" else chunk, {"dim": np.int64(3)})
    assert_same_file(p, {"phi": phi, "psi": psi, "dim": np.int64(3)})
    unzip_ok(p)
    z = open_npz(p)
    for name, a in (("phi", phi), ("psi", psi)):
        assert z[name].shape == a.shape and z[name].dtype == a.dtype
        np.testing.assert_array_equal(z[name][:], a)
        assert z[name].offset % 64 == 0


def test_three_d_member_by_first_axis(tmp_path):
    a = np.random.default_rng(3).random((11, 6, 3))
    p = tmp_path / "c.npz"
    write(p, {"poses": a}, 4)
    assert_same_file(p, {"poses": a})
    with open_npz(p, lazy=("poses",))["poses"] as r:
        assert r.ndim == 3 and len(r) == 11
        np.testing.assert_array_equal(r.read(4, 9), a[4:9])


def test_blocks_cast_to_the_member_dtype(tmp_path):
    p = tmp_path / "d.npz"
    with open(p, "wb") as fh, NpzStreamWriter(fh) as w:
        w.create("psi", (3, 2), np.float32)
        w.write_rows("psi", 0, np.full((3, 2), 0.1))  # float64 rows into a float32 member
    with np.load(p) as z:
        assert z["psi"].dtype == np.float32 and np.all(z["psi"] == np.float32(0.1))


def test_bad_writes_refused(tmp_path):
    with open(tmp_path / "e.npz", "wb") as fh:
        w = NpzStreamWriter(fh)
        w.create("phi", (10, 2), np.float64)
        w.write_rows("phi", 0, np.zeros((3, 2)))
        for start in (0, 2, 4):  # a repeat, an overlap, a gap
            with pytest.raises(ValueError, match="in order"):
                w.write_rows("phi", start, np.zeros((1, 2)))
        with pytest.raises(ValueError, match="shape"):
            w.write_rows("phi", 3, np.zeros((1, 3)))
        with pytest.raises(ValueError, match="complex128"):
            w.write_rows("phi", 3, np.zeros((1, 2), complex))
        with pytest.raises(ValueError, match="past"):
            w.write_rows("phi", 3, np.zeros((8, 2)))
        with pytest.raises(ValueError, match="no member psi.npy"):
            w.write_rows("psi", 0, np.zeros((1, 2)))
        with pytest.raises(ValueError, match="already exists"):
            w.put("phi", np.int64(1))
        with pytest.raises(ValueError, match="object"):
            w.create("o", (2,), object)
        with pytest.raises(ValueError, match="pickle"):
            w.put("o", np.array([None]))


def test_incomplete_member_refused_at_close(tmp_path):
    with open(tmp_path / "f.npz", "wb") as fh:
        w = NpzStreamWriter(fh)
        w.create("phi", (10, 2), np.float64)
        w.create("psi", (10, 1), np.float64)
        w.write_rows("phi", 0, np.zeros((10, 2)))
        w.write_rows("psi", 0, np.zeros((9, 1)))
        with pytest.raises(ValueError, match=r"psi\.npy is incomplete: 9 of 10"):
            w.close()


def test_exception_in_with_block_does_not_finalise(tmp_path):
    p = tmp_path / "g.npz"
    with pytest.raises(RuntimeError), open(p, "wb") as fh, NpzStreamWriter(fh) as w:
        w.put("dim", np.int64(3))
        raise RuntimeError("kernel failed")
    with pytest.raises(zipfile.BadZipFile):
        zipfile.ZipFile(p)


def test_archive_after_a_prefix():
    import io
    buf = io.BytesIO()
    buf.write(b"prefix")
    with NpzStreamWriter(buf) as w:
        w.create("phi", (3, 2), np.int64)
        w.write_rows("phi", 0, np.arange(6).reshape(3, 2))
    with zipfile.ZipFile(buf) as zf:
        assert zf.testzip() is None
        np.testing.assert_array_equal(np.lib.format.read_array(zf.open("phi.npy")), np.arange(6).reshape(3, 2))


def test_identical_arrays_identical_files(tmp_path):
    a = np.arange(30.0).reshape(10, 3)
    write(tmp_path / "1.npz", {"phi": a}, 3, {"k": np.str_("x")})
    write(tmp_path / "2.npz", {"phi": a}, 4, {"k": np.str_("x")})
    assert (tmp_path / "1.npz").read_bytes() == (tmp_path / "2.npz").read_bytes()


def test_end_to_end_50mb(tmp_path):
    rng = np.random.default_rng(5)
    n = 150_001
    phi, psi = rng.random((n, 24)), rng.random((n, 40)).astype(np.float32)  # 29 + 24 MB
    p = tmp_path / "big.npz"
    write(p, {"phi": phi, "psi": psi}, 10_000, {"kind": np.str_("green"), "dim": np.int64(3)})
    assert os.path.getsize(p) > 50e6
    assert_same_file(p, {"phi": phi, "psi": psi, "kind": np.str_("green"), "dim": np.int64(3)})
    unzip_ok(p)
    z = open_npz(p)
    out = np.empty((8192, 24))
    for s in range(0, n, 8192):
        got = z["phi"].read(s, min(n, s + 8192), out=out[:min(n, s + 8192) - s])
        np.testing.assert_array_equal(got, phi[s:s + 8192])


# --- reader ------------------------------------------------------------------------

def test_reads_np_savez_files_lazily(tmp_path):
    rng = np.random.default_rng(6)
    phi, psi = rng.random((70_000, 3)), rng.random((70_000, 2)).astype(np.float32)  # > 65535 rows
    p = tmp_path / "old.npz"
    np.savez(p, phi=phi, psi=psi, kind=np.str_("green"), mesh_faces=np.zeros((0, 3), np.int64))
    z = open_npz(p)
    assert isinstance(z["phi"], NpzRows) and isinstance(z["psi"], NpzRows)
    assert str(z["kind"]) == "green" and z["mesh_faces"].shape == (0, 3)
    np.testing.assert_array_equal(z["phi"][65_530:65_540], phi[65_530:65_540])
    np.testing.assert_array_equal(np.asarray(z["psi"]), psi)
    with zipfile.ZipFile(p) as zf, open(p, "rb") as fh:  # local headers with extra fields, as numpy writes them
        fh.seek(zf.getinfo("psi.npy").header_offset)
        assert struct.unpack("<H", fh.read(30)[28:30])[0] > 0


def test_compressed_lazy_member_loaded_whole(tmp_path):
    p = tmp_path / "c.npz"
    np.savez_compressed(p, phi=np.eye(3), psi=np.ones((3, 0)))
    z = open_npz(p)
    assert type(z["phi"]) is np.ndarray and type(z["psi"]) is np.ndarray
    np.testing.assert_array_equal(z["phi"], np.eye(3))


def test_read_into_out_and_slices(tmp_path):
    a = np.arange(40.0).reshape(10, 4)
    p = tmp_path / "o.npz"
    write(p, {"phi": a}, 3)
    r = open_npz(p)["phi"]
    out = np.full((3, 4), -1.0)
    assert r.read(2, 5, out=out) is out
    np.testing.assert_array_equal(out, a[2:5])
    readonly = np.empty((3, 4))
    readonly.flags.writeable = False
    for bad in (np.empty((3, 4), np.float32), np.empty((4, 4)), np.empty((3, 8))[:, ::2], readonly):
        with pytest.raises(ValueError, match="out must be"):
            r.read(2, 5, out=bad)
    np.testing.assert_array_equal(r[-3:], a[-3:])
    np.testing.assert_array_equal(r[None:2:1], a[:2])
    assert r[7:3].shape == (0, 4)
    for key in (3, slice(0, 4, 2), (slice(None), 0), [1, 2]):
        with pytest.raises(TypeError):
            r[key]
    with pytest.raises(IndexError):
        r.read(5, 11)
    with pytest.raises(IndexError):
        r.read(5, 4)
    assert np.asarray(r, dtype=np.float32).dtype == np.float32
    r.close()
    with pytest.raises(ValueError, match="closed"):
        r.read(0, 1)


@pytest.mark.parametrize("cut", [10, 500, 1500])
def test_truncated_file(tmp_path, cut):
    p = tmp_path / "t.npz"
    write(p, {"phi": np.random.default_rng(9).random((400, 5))}, 50, {"dim": np.int64(3)})
    data = p.read_bytes()
    p.write_bytes(data[:len(data) - cut])
    expect_error(p, "corrupt or truncated")


def test_truncated_after_open(tmp_path):
    p = tmp_path / "t.npz"
    write(p, {"phi": np.zeros((400, 5))}, 50)
    r = open_npz(p)["phi"]
    os.truncate(p, r.offset + 100)
    r.read(0, 2)
    with pytest.raises(BindFileError, match=r"t\.npz: member phi\.npy is truncated"):
        r.read(0, 400)


def test_member_shorter_than_its_header_says(tmp_path):
    p = tmp_path / "s.npz"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("phi.npy", npy_header((10, 3), "<f8") + bytes(8 * 3 * 6))  # 6 of 10 rows
    expect_error(p, "member phi.npy is truncated or padded")


def test_lazy_member_fortran_order_or_objects(tmp_path):
    p = tmp_path / "f.npz"
    np.savez(p, phi=np.asfortranarray(np.ones((4, 3))))
    expect_error(p, "member phi.npy is in Fortran order")
    assert open_npz(p, lazy=())["phi"].shape == (4, 3)  # fine when loaded whole
    p = tmp_path / "obj.npz"
    np.savez(p, phi=np.array([{"a": 1}, None], dtype=object))
    expect_error(p, "member phi.npy holds pickled objects")
    expect_error(p, "member phi.npy holds pickled objects", lazy=())


def test_not_an_npz(tmp_path):
    p = tmp_path / "n.npz"
    p.write_bytes(b"not a zip at all" * 10)
    expect_error(p, "corrupt or truncated .npz")
    expect_error(tmp_path / "missing.npz", "no such file")
    p = tmp_path / "bad.npz"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("phi.npy", b"\x93NUMPY\x01\x00" + b"garbage")
    expect_error(p, "member phi.npy has a bad .npy header")


PEAK = textwrap.dedent("""
    import resource, sys
    import numpy as np
    from gcdeform.io import atomic_write
    from gcdeform.bindfile.npz_reader import open_npz
    from gcdeform.bindfile.npz_writer import NpzStreamWriter
    def rss():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    path, rows, cols = sys.argv[1], 6_400_000, 8   # 410 MB of float64, 8 MB blocks
    block = 2**17  # rows: 8 MB
    base = rss()
    with atomic_write(path) as fh, NpzStreamWriter(fh) as w:
        w.create("phi", (rows, cols), np.float64)
        w.create("psi", (rows, 1), np.float32)
        for s in range(0, rows, block):
            b = np.full((min(block, rows - s), cols), s, dtype=np.float64)
            w.write_rows("phi", s, b)
            w.write_rows("psi", s, b[:, :1])
    wrote = rss()
    phi = open_npz(path)["phi"]
    out = np.empty((block, cols))
    total = 0.0
    for s in range(0, rows, block):
        total += phi.read(s, min(rows, s + block), out=out[:min(block, rows - s)])[:, 0].sum()
    print(base, wrote, rss(), total)
""")


@pytest.mark.slow
def test_peak_memory_streaming_400mb(tmp_path):
    p = tmp_path / "peak.npz"
    root = str(pathlib.Path(__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
    r = subprocess.run([sys.executable, "-c", PEAK, str(p)], check=False, capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    base, wrote, read, total = map(float, r.stdout.split())
    assert os.path.getsize(p) > 400e6
    assert wrote - base < 150e6 and read - base < 150e6, (base, wrote, read)
    rows, block = 6_400_000, 2**17
    assert total == sum(s * min(block, rows - s) for s in range(0, rows, block))
