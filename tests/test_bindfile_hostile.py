"""The bind file as hostile input: every malformed member, damaged byte or changed coordinate is one
BindFileError naming the file (exit 1 on the command line), never an internal error or a silent change.

The files are built without the binding kernels (random coordinates of the right shapes): loading
checks structure and checksums, not what the coordinates mean.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from gcdeform import bindfile
from gcdeform.bindfile.npz_reader import open_npz
from gcdeform.bindfile.npz_writer import NpzStreamWriter
from gcdeform.cli import main
from gcdeform.errors import BindFileError
from gcdeform.io import read_mesh
from gcdeform.polygons import split_cage

# A quad cube cage (split4: format 2, the cage_split members) and a quad mesh inside it with vt, vn and
# o/g lines (every per-corner member), plus per-vertex UVs and colours.
CAGE = """v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1
f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 3 4 8 7\nf 1 5 8 4\nf 2 3 7 6
"""
MESH = """o sheet\nv 0.2 0.2 0.5\nv 0.5 0.2 0.5\nv 0.8 0.2 0.5\nv 0.2 0.8 0.5\nv 0.5 0.8 0.5\nv 0.8 0.8 0.5
vt 0 0\nvt 0.5 0\nvt 1 0\nvt 0 1\nvt 0.5 1\nvt 1 1\nvn 0 0 1\ng left
f 1/1/1 2/2/1 5/5/1 4/4/1\ng right\nf 2/2/1 3/3/1 6/6/1 5/5/1
"""


def write_bind(path, d):
    """A bind file as ``bind`` writes it (BindWriter, the streamed zip64 layout with chunk checksums)."""
    cage, mesh = read_mesh(d / "cage.obj"), read_mesh(d / "mesh.obj")
    split = split_cage(cage.polygons, len(cage.vertices), "split4")
    rng = np.random.default_rng(15)
    n = len(mesh.vertices)
    phi, psi = rng.random((n, len(cage.vertices))), rng.random((n, split.psi_columns))
    where = dict(exterior=np.zeros(n, bool), exit_face=np.full(n, -1), on_surface=np.zeros(n, bool))
    b = bindfile.from_mesh(phi, psi, where, mesh, cage.vertices, split.faces, cage_split=split,
                           mesh_source="mesh.obj", cage_source="cage.obj")
    b.extra.update(mesh_uv=rng.random((n, 2)), mesh_colors=rng.integers(0, 255, (n, 4)).astype(np.uint8))
    with bindfile.BindWriter(path, n, phi.shape[1:] + psi.shape[1:], np.float64, chunk_rows=4) as w:
        w.write_rows(0, phi[:4], psi[:4])
        w.write_rows(4, phi[4:], psi[4:])
        w.finish(b)
    return path


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile")
    (d / "cage.obj").write_text(CAGE)
    (d / "mesh.obj").write_text(MESH)
    path = write_bind(d / "good.npz", d)
    return d, path, dict(np.load(path, allow_pickle=False))


def content(b):
    """What a loaded bind holds, as comparable arrays (lazy coordinates read whole, through their checks)."""
    n = b.points
    phi, psi = (np.array(x) for x in b.rows(0, n))
    out = dict(phi=phi, psi=psi, mesh_vertices=b.mesh_vertices, mesh_faces=b.mesh_faces,
               cage_vertices=b.cage_vertices, cage_faces=b.cage_faces, kind=np.str_(b.kind),
               mesh_source=np.str_(b.mesh_source), cage_source=np.str_(b.cage_source), version=np.str_(b.version))
    out.update(b.extra)
    return out


def same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype.kind == b.dtype.kind and a.shape == b.shape and np.array_equal(a, b)


def outcome(path, expect):
    """Load ``path`` whole and lazily (reading every row): each either raises BindFileError (returns
    False) or gives exactly ``expect``'s content (returns True); anything else fails the test."""
    results = []
    for lazy in (False, True):
        try:
            got = content(bindfile.load(path, lazy=lazy))
        except BindFileError as e:
            assert str(path) in str(e) and "\n" not in str(e)
            results.append(False)
            continue
        assert set(got) == set(expect), f"{path}: members {sorted(set(got) ^ set(expect))} differ"
        bad = [k for k in got if not same(got[k], expect[k])]
        assert not bad, f"{path} loaded (lazy={lazy}) with {bad} changed"
        results.append(True)
    return any(results)  # a whole load checks the zip's CRC-32s, a lazy one phi/psi's chunk checksums instead


def mutations(key, a):
    """(what, value or None to drop) of member ``key``: wrong dtype, shape, dimensions, range, NaN/inf."""
    yield "missing", None
    if a.ndim == 0:
        yield "1-d instead of 0-d", np.atleast_1d(a)
    elif a.size:
        yield "0-d instead of 1-d", a.reshape(-1)[0]
        yield "one row less", a[:-1]
        yield "one row more", np.concatenate([a, a[-1:]])
        yield "ndim + 1", a[None]
        if a.ndim == 2:
            yield "one column less", a[:, :-1]
    kind = a.dtype.kind
    yield "dtype", a.astype({"U": "S", "f": np.int64, "b": np.int8}.get(kind, np.float64))
    if kind in "iu" and a.size:
        for value in (-2, 2**40):
            b = a.copy().astype(np.int64)
            b.reshape(-1)[0] = value
            yield f"value {value}", b
    if kind == "f" and a.size:
        for value in (np.nan, np.inf):
            b = a.copy()
            b.reshape(-1)[-1] = value
            yield f"value {value}", b
    if key == "phi":
        yield "phi x 1.0001", a * 1.0001  # the issue's silent change: the checksums no longer match


#: Mutations that give another valid file: an OBJ may have normals no corner uses, colours may be RGB,
#: a checksummed chunk may hold all rows.
STILL_VALID = {("mesh_vn", "one row more"), ("mesh_colors", "one column less"),
               ("crc32c_rows", f"value {2**40}")}  # one chunk of all rows: the same checksum


@pytest.mark.slow
def test_every_malformed_member_is_a_bind_file_error(good, tmp_path):
    _, path, arrays = good
    expect = content(bindfile.load(path, lazy=True))
    p = tmp_path / "m.npz"
    np.savez(p, **arrays, zzz_unknown=np.arange(3))  # an unknown member is ignored (Version rule)
    assert outcome(p, expect)
    tried = 0
    for key, a in arrays.items():
        for what, value in mutations(key, a):
            mutated = {k: v for k, v in arrays.items() if k != key}
            if value is not None:
                mutated[key] = value
            np.savez(p, **mutated)
            want = {k: v for k, v in expect.items() if k != key or value is not None}
            if value is None and key in ("mesh_source", "cage_source", "version"):
                want[key] = np.str_("")  # what a bind without them says
            if (key, what) in STILL_VALID and key in want:
                want[key] = value
            loaded = outcome(p, want)
            if value is not None and (key, what) not in STILL_VALID:  # loads only if the value is the same
                assert not loaded or same(value, a), f"{key}: {what} loaded"
            elif value is None and (key in bindfile.REQUIRED or key in bindfile.CHECKSUMS):
                assert not loaded, f"{key}: missing, loaded"
            tried += 1
    assert tried > 200


def test_the_issues_cases_name_the_member(good, tmp_path):
    _, path, arrays = good
    cases = {
        "dim": (np.array([3]), r"x\.npz: dim must be one integer value \(0-d\), not int64 \(1,\)$"),
        "mesh_polygon_sizes": (arrays["mesh_polygon_sizes"] * 1.0,
                               r"x\.npz: mesh_polygon_sizes must be a \(any\) integer array, not float64 \(2,\)$"),
        "mesh_faces": (-arrays["mesh_faces"],
                       r"x\.npz: mesh_faces holds -5, outside its range \(at least 0, below 6\)$"),
        "phi": (arrays["phi"] * 1.0001,
                r"x\.npz: member phi\.npy rows 0\.\.5 fail their checksum \(file corrupted\?\)$"),
    }
    for key, (value, message) in cases.items():
        np.savez(tmp_path / "x.npz", **{**arrays, key: value})
        with pytest.raises(BindFileError, match=message):
            bindfile.load(tmp_path / "x.npz", lazy=True).rows(0, 6)
    n0 = {k: (v[:0] if k in ("phi", "psi", "mesh_vertices", "exterior", "on_surface", "exit_face", "mesh_uv",
                             "mesh_colors") else v) for k, v in arrays.items()}
    np.savez(tmp_path / "x.npz", **n0)
    with pytest.raises(BindFileError, match="x.npz: mesh_vertices has 0 rows: a bind needs at least 1 bound"):
        bindfile.load(tmp_path / "x.npz")


def flips_and_cuts(size):
    """Offsets to flip (the headers, the directory and end records, a stride through the rest) and
    lengths to cut the file at."""
    flips = sorted(set(range(0, 64)) | set(range(max(0, size - 200), size)) | set(range(64, size, 61)))
    cuts = sorted(set(range(0, size, 211)) | {1, 4, 22, size - 1, size - 22, size - 23})
    return flips, cuts


@pytest.mark.slow
def test_damaged_bytes_are_bind_file_errors_or_harmless(good, tmp_path):
    """A flipped byte or a cut anywhere: the same content (pads, unused fields) or BindFileError."""
    _, path, _ = good
    expect, data = content(bindfile.load(path)), path.read_bytes()
    flips, cuts = flips_and_cuts(len(data))
    p = tmp_path / "d.npz"
    harmless = 0
    for off in flips:
        p.write_bytes(data[:off] + bytes([data[off] ^ 0x5A]) + data[off + 1:])
        harmless += outcome(p, expect)
    for n in cuts:
        p.write_bytes(data[:n])
        assert not outcome(p, expect)
    # most flips are caught; the rest fall on alignment pads and fields no reader uses (times, versions)
    assert harmless < len(flips) // 2


def test_header_byte_flip_is_not_an_internal_error(good, tmp_path):
    """The issue's case: a compression method byte flipped in the directory (NotImplementedError in zipfile)."""
    _, path, _ = good
    data = bytearray(path.read_bytes())
    at = data.rfind(b"PK\x01\x02") + 10  # the last central directory entry's compression method
    data[at] = 99
    (tmp_path / "h.npz").write_bytes(bytes(data))
    with pytest.raises(BindFileError, match=r"h\.npz: member .*: corrupt or truncated"):
        bindfile.load(tmp_path / "h.npz")


@pytest.mark.parametrize("threads", [1, 4])
def test_chunk_checksums_are_checked_before_rows_are_returned(tmp_path, threads):
    """Reads of any range check every chunk they touch: a flipped byte in chunk 2 fails the reads that
    touch it, before anything is returned, and no other read; alike when several threads read at once
    (as apply's do: each read its own buffers, a partly wanted chunk its own scratch)."""
    from concurrent.futures import ThreadPoolExecutor

    p = tmp_path / "c.npz"
    a = np.arange(40.0).reshape(10, 4)
    with open(p, "wb") as fh, NpzStreamWriter(fh) as w:
        w.create("phi", a.shape, a.dtype, checksum_rows=3)
        for s in range(0, 10, 4):
            w.write_rows("phi", s, a[s:s + 4])
    z = open_npz(p)
    assert z["crc32c_rows"] == 3 and z["phi_crc32c"].shape == (4,) and np.array_equal(z["phi"][2:9], a[2:9])
    data = bytearray(p.read_bytes())
    data[z["phi"].offset + 7 * 32 + 5] ^= 1  # row 7: chunk 2 (rows 6..8)
    p.write_bytes(bytes(data))
    phi = open_npz(p)["phi"]

    def reads(_):
        for start, stop in ((0, 6), (9, 10), (3, 6), (1, 2), (4, 5)):
            assert np.array_equal(phi.read(start, stop), a[start:stop])
        for start, stop in ((0, 10), (6, 7), (8, 9), (5, 10)):
            with pytest.raises(BindFileError, match=r"c\.npz: member phi\.npy rows 6\.\.8 fail their checksum"):
                phi.read(start, stop)

    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(reads, range(50 * threads)))


def one_error_line(r, name):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and lines[0].startswith("gcdeform: error: ") and name in lines[0], \
        (r.returncode, r.stderr)


def test_commands_on_malformed_files_give_one_error_line(good, tmp_path):
    """apply, report and info on the issue's files: exit 1 and one line (in process), and in a real process
    for two of them (stderr holds nothing else)."""
    d, path, arrays = good
    data = bytearray(path.read_bytes())
    data[data.rfind(b"PK\x01\x02") + 10] = 99
    (tmp_path / "header.npz").write_bytes(bytes(data))
    files = {"header.npz": None, "dim.npz": {"dim": np.array([3])},
             "sizes.npz": {"mesh_polygon_sizes": arrays["mesh_polygon_sizes"] * 1.0},
             "negative.npz": {"mesh_faces": -arrays["mesh_faces"]}, "phi.npz": {"phi": arrays["phi"] * 1.0001}}
    for name, change in files.items():
        if change is not None:
            np.savez(tmp_path / name, **{**arrays, **change})
    cage = str(d / "cage.obj")
    for name in files:
        for args in (["apply", cage, "-o", str(tmp_path / "o.ply")], ["report", cage], ["info"]):
            r = CliRunner().invoke(main, [args[0], str(tmp_path / name), *args[1:]])
            lines = r.stderr.strip().splitlines()
            if name == "phi.npz" and args[0] != "apply":  # info and report read no coordinates
                assert r.exit_code == 0
                continue
            assert r.exit_code == 1 and len(lines) == 1 and lines[0].startswith("gcdeform: error: "), \
                (name, args[0], r.exit_code, r.stderr)
            assert name in lines[0]
    assert not (tmp_path / "o.ply").exists()
    for name, cmd in (("phi.npz", "apply"), ("negative.npz", "report")):
        r = subprocess.run([sys.executable, "-m", "gcdeform", cmd, str(tmp_path / name), cage]
                           + (["-o", str(tmp_path / "o.ply")] if cmd == "apply" else []),
                           capture_output=True, text=True, timeout=120)
        one_error_line(r, name)


@pytest.mark.slow
def test_zarr_store_members_and_checksums(good, tmp_path):
    """A store: the same schema (attributes too), and an array without the crc32c codec is refused."""
    import shutil

    import zarr

    from gcdeform.bindfile.checksums import attributes_crc32c

    d, npz, _ = good
    store = write_bind(tmp_path / "b.zarr", d)
    expect = content(bindfile.load(npz))
    assert outcome(store, expect)
    meta = store / "zarr.json"
    doc = json.loads(meta.read_text())
    for change, message in (({"dim": [3]}, "dim must be one integer value"),
                            ({"cage_flipped": "no"}, "cage_flipped must be one bool"),
                            ({"format_version": {"a": 1}}, "format_version must be"),
                            ({"format_version": 0}, r"format_version holds 0, outside its range \(at least 1\)")):
        bad = tmp_path / "bad.zarr"
        shutil.rmtree(bad, ignore_errors=True)
        shutil.copytree(store, bad)
        attrs = {**doc["attributes"], **change}
        attrs["attributes_crc32c"] = attributes_crc32c(attrs)  # a consistent store that holds bad values
        (bad / "zarr.json").write_text(json.dumps({**doc, "attributes": attrs}))
        with pytest.raises(BindFileError, match=message):
            bindfile.load(bad)
    raw = meta.read_bytes()
    for off in range(0, len(raw), 19):  # damaged JSON or values: an error, or the same content
        bad.joinpath("zarr.json").write_bytes(raw[:off] + bytes([raw[off] ^ 0x5A]) + raw[off + 1:])
        outcome(bad, expect)
    shutil.rmtree(bad)
    shutil.copytree(store, bad)
    arr = zarr.open_array(str(store), path="mesh_uv", mode="r")
    shutil.rmtree(bad / "mesh_uv")
    plain = zarr.open_group(str(bad), mode="r+").create_array("mesh_uv", shape=arr.shape, dtype=arr.dtype,
                                                               compressors=None, filters=None)
    plain[...] = arr[...]
    with pytest.raises(BindFileError, match=r"bad\.zarr: mesh_uv has no crc32c checksum"):
        bindfile.load(bad)


def test_zarr_store_with_broken_member_folders(good, tmp_path, caplog):
    """A member folder without zarr.json, and two members whose zarr.json is empty: one BindFileError
    naming the store and the member, with no ZarrUserWarning and no asyncio 'Task exception was never
    retrieved' record (``group.arrays()`` opened every member at once as tasks; bind_zarr-00 and -19)."""
    import gc
    import logging
    import shutil
    import warnings

    d, _, _ = good
    store = write_bind(tmp_path / "b.zarr", d)
    for broken, message in ((("cage_faces",), r"bad\.zarr: cage_faces has no zarr\.json"),
                            (("mesh_uv", "phi"), r"bad\.zarr: mesh_uv is not a readable array")):
        bad = tmp_path / "bad.zarr"
        shutil.rmtree(bad, ignore_errors=True)
        shutil.copytree(store, bad)
        for name in broken:
            meta = bad / name / "zarr.json"
            meta.unlink() if len(broken) == 1 else meta.write_bytes(b"")
        caplog.clear()
        with warnings.catch_warnings(), caplog.at_level(logging.DEBUG):
            warnings.simplefilter("error")
            with pytest.raises(BindFileError, match=message):
                bindfile.load(bad)
            gc.collect()  # an unretrieved task exception is logged as the task is collected
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text


def test_a_member_marked_encrypted_is_a_bind_file_error(good, tmp_path):
    """Bit 0 of a member's flags in the zip directory (encrypted): zipfile's RuntimeError ('password
    required') was an internal error (bind_npz-11)."""
    _, path, _ = good
    raw = bytearray(path.read_bytes())
    at = raw.find(b"PK\x01\x02")
    while at >= 0:  # every directory entry (flags at +8): the lazy members and the ones read whole
        raw[at + 8] |= 1
        at = raw.find(b"PK\x01\x02", at + 1)
    bad = tmp_path / "enc.npz"
    bad.write_bytes(bytes(raw))
    for lazy in (False, True):
        with pytest.raises(BindFileError, match=r"enc\.npz: member \S+\.npy: .*encrypted"):
            bindfile.load(bad, lazy=lazy)


@pytest.mark.parametrize("member, change, message", [
    ("phi", {"chunk_shape": [0, 8]}, r"phi has chunk shape \(0, 8\), with a zero"),  # was ZeroDivisionError
    ("mesh_vertices", {"shape": [6, 2**62]}, r"mesh_vertices chunk c/0/1 is missing"),  # was MemoryError
])
def test_zarr_array_geometry_is_checked_before_its_chunks_are_listed(good, tmp_path, member, change, message):
    """A damaged shape or chunk shape in an array's zarr.json: the store's chunk keys are listed lazily
    (np.ndindex built a range per axis first: 2**59 chunks), and a zero chunk side is refused."""
    d, _, _ = good
    store = write_bind(tmp_path / "g.zarr", d)
    meta = store / member / "zarr.json"
    doc = json.loads(meta.read_text())
    if "chunk_shape" in change:
        doc["chunk_grid"]["configuration"]["chunk_shape"] = change["chunk_shape"]
    else:
        doc.update(change)
    meta.write_text(json.dumps(doc))
    with pytest.raises(BindFileError, match=r"g\.zarr: " + message):
        bindfile.load(store)
