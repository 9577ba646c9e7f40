"""The bind file as a Zarr v3 store: round trips, row chunks, atomic commit, damaged stores."""

import multiprocessing
import os
import subprocess
import sys
import textwrap
import uuid

import fsspec
import numpy as np
import pytest

from gcdeform.bindfile.zarr_reader import ZarrRows, open_zarr
from gcdeform.bindfile.zarr_writer import ZarrStoreWriter, is_zarr_path, write_block
from gcdeform.errors import BindFileError, MeshIOError

RNG = np.random.default_rng(7)


@pytest.fixture(params=["local", "memory"])
def where(request, tmp_path):
    """A folder to write stores in: a local one, or a fresh memory:// one (removed after)."""
    if request.param == "local":
        yield str(tmp_path)
        return
    folder = f"memory://zt-{uuid.uuid4().hex[:8]}"
    yield folder
    fs = fsspec.filesystem("memory")
    if fs.exists(folder):
        fs.rm(folder, recursive=True)


def listing(folder):
    """Every name in ``folder`` (local or memory://), hidden ones included."""
    if "://" in folder:
        fs, root = fsspec.core.url_to_fs(folder)
        return sorted(p[len(root.rstrip("/")) + 1:] for p in fs.ls(root, detail=False)) if fs.exists(root) else []
    return sorted(os.listdir(folder))


def write_bind(path, phi, psi, chunk_rows, **kw):
    with ZarrStoreWriter(path, **kw) as w:
        for name, a in (("phi", phi), ("psi", psi)):
            w.create(name, a.shape, a.dtype, chunk_rows)
            for s in range(0, len(a), chunk_rows):
                w.write_rows(name, s, a[s:s + chunk_rows])
        w.put("kind", "green")
        w.put("dim", np.int64(3))


def test_is_zarr_path():
    assert all(is_zarr_path(p) for p in ("a.zarr", "a.zarr/", "s3://b/x.zarr", "memory://x.zarr", "file:///t/B.ZARR"))
    assert not any(is_zarr_path(p) for p in ("a.npz", "a.zarr.npz", "zarr", "s3://b/zarr/x"))


def test_round_trip_of_every_kind_of_member(where):
    n = 37
    phi, psi = RNG.random((n, 5)), RNG.random((n, 8)).astype(np.float32)
    small = {"mesh_vertices": RNG.random((n, 3)), "mesh_faces": RNG.integers(0, n, (11, 3)),
             "exterior": RNG.random(n) < 0.5, "exit_face": RNG.integers(-1, 8, n),
             "mesh_colors": RNG.integers(0, 256, (n, 4)).astype(np.uint8), "empty_faces": np.zeros((0, 3), np.int64),
             "on_surface": np.zeros(n, bool)}  # all fill value (False): must be stored all the same
    attrs = {"format_version": np.int64(1), "kind": np.str_("green"), "dim": 3, "mesh_sha256": "ab" * 32,
             "cage_flipped": np.bool_(True), "on": False, "scale": np.float64(0.25), "source": "dir/ä mesh.obj"}
    path = f"{where}/bind.zarr"
    with ZarrStoreWriter(path) as w:
        w.create("phi", phi.shape, phi.dtype, 8)
        w.create("psi", psi.shape, psi.dtype, 8)
        for s in range(0, n, 8):
            w.write_rows("phi", s, phi[s:s + 8])
            w.write_rows("psi", s, psi[s:s + 8])
        for k, v in {**small, **attrs}.items():
            w.put(k, v)
    assert listing(where) == ["bind.zarr"]  # the temporary store was renamed, nothing else left
    d = open_zarr(path)
    assert set(d) == {"phi", "psi", *small, *attrs, "attributes_crc32c"}  # the checksum of the others
    assert isinstance(d["phi"], ZarrRows) and d["phi"].chunk_rows == 8 and d["psi"].dtype == np.float32
    assert np.array_equal(np.asarray(d["phi"]), phi) and np.array_equal(np.asarray(d["psi"]), psi)
    for k, v in small.items():
        assert type(d[k]) is np.ndarray and d[k].dtype == v.dtype and np.array_equal(d[k], v), k
    for k, v in attrs.items():
        assert d[k] == v, k
    assert type(d["dim"]) is np.int64 and type(d["cage_flipped"]) is np.bool_ and type(d["on"]) is np.bool_
    assert type(d["kind"]) is np.str_ and type(d["scale"]) is np.float64
    assert int(d["format_version"]) == 1 and str(d["kind"]) == "green" and bool(d["cage_flipped"])
    eager = open_zarr(path, lazy=())
    assert type(eager["phi"]) is np.ndarray and np.array_equal(eager["phi"], phi)


@pytest.mark.parametrize(("n", "chunk_rows"), [(10, 3), (10, 1), (12, 4), (1, 4), (1, 1), (0, 4)])
def test_rows_out_of_order_and_uneven_chunks(tmp_path, n, chunk_rows):
    phi = RNG.random((n, 4)).astype(np.float32)
    psi = np.zeros((n, 0))  # mvc: psi has no columns
    with ZarrStoreWriter(tmp_path / "b.zarr") as w:
        w.create("phi", phi.shape, phi.dtype, chunk_rows)
        w.create("psi", psi.shape, psi.dtype, chunk_rows)
        starts = list(range(0, n, chunk_rows))[::-1]
        RNG.shuffle(starts)
        for s in starts:
            w.write_rows("phi", s, phi[s:s + chunk_rows])
            w.write_rows("psi", s, psi[s:s + chunk_rows])
    d = open_zarr(tmp_path / "b.zarr")
    rows = d["phi"]
    assert len(rows) == n and rows.shape == (n, 4) and rows.ndim == 2
    assert np.array_equal(rows.read(0, n), phi) and np.asarray(d["psi"]).shape == (n, 0)
    assert np.array_equal(rows[1:n], phi[1:]) and np.array_equal(rows[:, 2], phi[:, 2])
    if n:
        assert np.array_equal(rows[-1], phi[-1]) and np.array_equal(rows[n - 1, 1:3], phi[n - 1, 1:3])
        out = np.full((n - n // 2, 4), -1, np.float32)
        assert rows.read(n // 2, n, out=out) is out and np.array_equal(out, phi[n // 2:])
    with pytest.raises(TypeError):
        rows[::2]
    assert np.asarray(rows, dtype=np.float64).dtype == np.float64


def test_writes_must_be_whole_chunks(tmp_path):
    with ZarrStoreWriter(tmp_path / "b.zarr") as w:
        w.create("phi", (10, 2), np.float64, 4)
        for start, rows in ((1, 4), (4, 3), (8, 1), (8, 3), (-4, 4)):
            with pytest.raises(ValueError, match="whole chunks"):
                w.write_rows("phi", start, np.zeros((rows, 2)))
        with pytest.raises(ValueError, match="does not fit"):
            w.write_rows("phi", 0, np.zeros((4, 3)))
        w.write_rows("phi", 0, np.zeros((8, 2)))  # two chunks at once
        w.write_rows("phi", 8, np.ones((2, 2)))  # the short last chunk
    assert np.asarray(open_zarr(tmp_path / "b.zarr")["phi"]).sum() == 4


def test_an_exception_leaves_nothing(where):
    with pytest.raises(KeyboardInterrupt), ZarrStoreWriter(f"{where}/b.zarr") as w:
        w.create("phi", (8, 2), np.float64, 4)
        w.write_rows("phi", 0, np.zeros((4, 2)))
        assert listing(where) == [w.target.rsplit("/", 1)[-1]]  # the temporary store, while writing
        raise KeyboardInterrupt
    assert listing(where) == []


def test_a_chunk_never_written_fails_the_commit(where):
    with pytest.raises(MeshIOError, match=r"phi chunk 1 \(rows 4\.\.7\) was never written"), \
            ZarrStoreWriter(f"{where}/b.zarr") as w:
        w.create("phi", (10, 2), np.float64, 4)
        w.write_rows("phi", 0, np.zeros((4, 2)))
        w.write_rows("phi", 8, np.zeros((2, 2)))
    assert listing(where) == []


def test_existing_target_replaced_with_force_refused_without(where):
    path = f"{where}/b.zarr"
    write_bind(path, np.zeros((4, 2)), np.zeros((4, 3)), 2)
    write_bind(path, np.ones((6, 2)), np.ones((6, 3)), 4)  # force=True is the default
    assert listing(where) == ["b.zarr"]  # the old store moved aside and deleted
    assert np.array_equal(np.asarray(open_zarr(path)["phi"]), np.ones((6, 2)))
    with pytest.raises(MeshIOError, match="exists"):
        ZarrStoreWriter(path, force=False)
    assert listing(where) == ["b.zarr"]


def test_never_replaces_what_is_not_a_store(tmp_path):
    """A file or a folder of anything else that happens to be named *.zarr is a user's data: refused, kept."""
    (tmp_path / "b.zarr").write_text("old")
    (tmp_path / "c.zarr").mkdir()
    (tmp_path / "c.zarr" / "important.txt").write_text("data")
    for name in ("b.zarr", "c.zarr"):
        for path in (tmp_path / name, f"file://{tmp_path / name}"):
            with pytest.raises(MeshIOError, match="not a Zarr store"):
                write_bind(path, np.ones((3, 2)), np.ones((3, 1)), 2)
    assert (tmp_path / "b.zarr").read_text() == "old" and (tmp_path / "c.zarr" / "important.txt").exists()
    assert sorted(os.listdir(tmp_path)) == ["b.zarr", "c.zarr"]


def test_deleted_chunk_is_named(where):
    path = f"{where}/b.zarr"
    write_bind(path, RNG.random((10, 3)), RNG.random((10, 2)), 4)
    fs, root = fsspec.core.url_to_fs(path)
    fs.rm(f"{root}/psi/c/1/0")
    with pytest.raises(BindFileError, match=r"b\.zarr: psi chunk 1 \(rows 4\.\.7\) is missing$"):
        open_zarr(path)


def flip_byte(fs, key):
    data = bytearray(fs.cat_file(key))
    data[len(data) // 2] ^= 0x10
    fs.pipe_file(key, bytes(data))


def test_corrupt_chunk_is_named(where):
    path = f"{where}/b.zarr"
    phi = RNG.random((10, 3))
    with ZarrStoreWriter(path) as w:
        w.create("phi", phi.shape, phi.dtype, 4)
        w.write_rows("phi", 0, phi[:8])
        w.write_rows("phi", 8, phi[8:])
        w.put("cage_vertices", RNG.random((5, 3)))
    fs, root = fsspec.core.url_to_fs(path)
    flip_byte(fs, f"{root}/phi/c/2/0")
    rows = open_zarr(path)["phi"]  # lazy: nothing read yet
    assert np.array_equal(rows.read(0, 8), phi[:8])  # the good chunks still read
    msg = r"b\.zarr: phi chunk 2 \(rows 8\.\.9\) is corrupt \(checksum mismatch\)$"
    with pytest.raises(BindFileError, match=msg):
        rows.read(5, 10)
    with pytest.raises(BindFileError, match=msg):
        open_zarr(path, lazy=())
    flip_byte(fs, f"{root}/cage_vertices/c/0/0")
    with pytest.raises(BindFileError, match=r"cage_vertices chunk 0 \(rows 0\.\.4\) is corrupt"):
        open_zarr(path)


@pytest.mark.parametrize(("make", "match"), [
    (lambda d: None, "no such file or folder"),
    (lambda d: (d / "x.zarr").mkdir(), r"not a Zarr v3 store \(no zarr.json\)"),
    (lambda d: (d / "x.zarr").touch(), "not a Zarr v3 store"),
    (lambda d: ((d / "x.zarr").mkdir(), (d / "x.zarr" / "zarr.json").write_text("{nope")), "not a readable"),
    (lambda d: __import__("zarr").create_array(f"{d}/x.zarr", shape=(2,), dtype="f8"), "not a readable"),
])
def test_bad_stores_are_one_line_errors(tmp_path, make, match):
    make(tmp_path)
    with pytest.raises(BindFileError, match=match) as err:
        open_zarr(tmp_path / "x.zarr")
    assert "\n" not in str(err.value) and str(err.value).startswith(str(tmp_path / "x.zarr"))
    assert err.value.__cause__ is None and (err.value.__context__ is None or err.value.__suppress_context__)


def test_bad_urls_and_folders(tmp_path):
    with pytest.raises(BindFileError, match=r"foo://b/x\.zarr: cannot open \(.*Protocol not known: foo\)$"):
        open_zarr("foo://b/x.zarr")
    with pytest.raises(MeshIOError, match="cannot open"):
        ZarrStoreWriter("foo://b/x.zarr")
    with pytest.raises(MeshIOError, match="output folder .* does not exist"):
        ZarrStoreWriter(tmp_path / "no" / "x.zarr")
    with pytest.raises(MeshIOError, match="no array 'phi'"):
        write_block(str(tmp_path / "none.zarr"), "phi", 0, np.zeros((1, 1)))


def _worker(target, starts):
    phi = np.arange(40, dtype=np.float32).reshape(10, 4)
    for s in starts:
        write_block(target, "phi", s, phi[s:s + 3])


def test_write_block_from_another_process(tmp_path):
    with ZarrStoreWriter(tmp_path / "b.zarr") as w:
        w.create("phi", (10, 4), np.float32, 3)
        p = multiprocessing.get_context("spawn").Process(target=_worker, args=(w.target, [3, 9, 0]))
        p.start()
        p.join(60)
        assert p.exitcode == 0
        w.write_rows("phi", 6, np.arange(24, 36, dtype=np.float32).reshape(3, 4))
    assert np.array_equal(np.asarray(open_zarr(tmp_path / "b.zarr")["phi"]), np.arange(40).reshape(10, 4))


@pytest.mark.slow
def test_peak_memory_of_writing_and_reading_by_chunks(tmp_path):
    """~400 MB written and read back 32 MB at a time: the peak stays far below the array's size."""
    script = textwrap.dedent(f"""
        import resource, numpy as np
        from gcdeform.bindfile.zarr_reader import open_zarr
        from gcdeform.bindfile.zarr_writer import ZarrStoreWriter
        v, cr = 64, (32 << 20) // 256
        n = 25 * cr // 2                   # 12.5 chunks, 400 MB
        block = np.empty((cr, v), np.float32)
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        with ZarrStoreWriter({str(tmp_path / "big.zarr")!r}) as w:
            w.create("phi", (n, v), np.float32, cr)
            for s in range(0, n, cr):
                block[:] = s
                w.write_rows("phi", s, block[:min(cr, n - s)])
        rows = open_zarr({str(tmp_path / "big.zarr")!r})["phi"]
        for s in range(0, n, cr):
            got = rows.read(s, s + cr, out=block[:min(cr, n - s)])
            assert got[0, 0] == s and got[-1, -1] == s
        print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024)
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120,
                         check=False)
    assert out.returncode == 0, out.stderr
    print(f"peak RSS grew by {out.stdout.strip()} MB")
    assert float(out.stdout) < 200, f"peak RSS grew by {out.stdout.strip()} MB"


def test_npz_and_zarr_rows_answer_one_interface(tmp_path):
    """NpzRows and ZarrRows are both RowReaders: the same read signature and properties, each answering for its
    file (a store: its chunks, no concurrent spans, no ROT64s, so no unverified reads)."""
    import gcdeform
    from gcdeform import bindfile

    v, f = gcdeform.unit_cube()
    x = np.array([[0.5, 0.5, 0.5], [0.2, 0.3, 0.4], [0.7, 0.6, 0.5]])
    phi, psi = gcdeform.green_coordinates(x, v, f)
    for name in ("b.npz", "b.zarr"):
        with bindfile.BindWriter(tmp_path / name, 3, (8, 12), np.float64, chunk_rows=2) as w:
            w.write_rows(0, phi[:2], psi[:2])
            w.write_rows(2, phi[2:], psi[2:])
            w.finish(bindfile.Bind(None, None, x, np.zeros((0, 3), int), v, f))
    npz, store = (bindfile.load(tmp_path / name, lazy=True) for name in ("b.npz", "b.zarr"))
    for b in (npz, store):
        assert all(isinstance(a, bindfile.RowReader) for a in (b.phi, b.psi))
        assert np.array_equal(b.phi.read(1, 3, verify=True), phi[1:3]) and b.readers is not None
    assert (store.phi.chunk_rows, store.phi.checksum_rows, store.phi.span_rows) == (2, 2, None)
    assert npz.phi.chunk_rows is None and npz.phi.span_rows == npz.phi.checksum_rows == npz.span_rows
    assert npz.rot64_checked and not store.rot64_checked and store.span_rows is None
    r = npz.phi.checksum_rows
    assert store.whole_chunks(5) == 2 and npz.whole_chunks(5) == 5 and npz.whole_chunks(2 * r + 1) == 2 * r
    with pytest.raises(ValueError, match="must be verified"):
        store.rows(0, 2, verify=False)
    with pytest.raises(ValueError, match="must be verified"):
        store.phi.check_rot64(np.zeros(2, np.uint64), 0, 2)
