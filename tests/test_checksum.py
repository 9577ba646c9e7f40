"""ROT64, the coordinates' checksum that the apply kernel computes as it multiplies: the kernel and the
writers against an independent numpy transcription of its definition, and what it must catch."""

import numpy as np
import pytest

import gcdeform
from gcdeform.bindfile.checksums import chunk_rot64, chunk_sums, row_checksums
from gcdeform.bindfile.npz_reader import open_npz
from gcdeform.bindfile.npz_writer import NpzStreamWriter
from gcdeform.deformation import pose_matrix, row_applier
from gcdeform.io import atomic_write

from bounds import product_bound, unit_roundoff

G = 0x9E3779B97F4A7C15
M64 = (1 << 64) - 1


def fmix64(x):
    x ^= x >> 33
    x = (x * 0xFF51AFD7ED558CCD) & M64
    x ^= x >> 33
    x = (x * 0xC4CEB9FE1A85EC53) & M64
    return x ^ (x >> 33)


def reference_rows(a, row0=0):
    """The module docstring's definition, in Python integers (no wrap-around to get wrong)."""
    bits = a.view(np.uint64 if a.dtype == np.float64 else np.uint32)
    out = []
    for r, row in enumerate(bits):
        h = 0
        for i, u in enumerate(row.tolist()):
            k = ((i + 1) * G) & M64
            t, s = int(u) ^ k, k >> 58
            h = (h + (((t << s) | (t >> ((64 - s) % 64))) & M64)) & M64
        out.append(fmix64((h + (row0 + r + 1) * G) & M64))
    return np.array(out, dtype=np.uint64)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("shape", [(7, 13), (1, 1), (4, 0), (0, 5), (33, 70)])
def test_row_checksums_follow_the_definition(dtype, shape):
    a = np.random.default_rng(sum(shape)).standard_normal(shape).astype(dtype)
    if a.size >= 2:
        a.reshape(-1)[:2] = [np.nan, -0.0]
    for row0 in (0, 5, 2**40):
        want = reference_rows(a, row0)
        assert np.array_equal(row_checksums(a, row0, plain=False), want)
        assert np.array_equal(row_checksums(a, row0, parallel=False, plain=False), want)
        assert np.array_equal(row_checksums(a, row0, plain=True), want)  # integers: the same bits


def test_chunk_sums_are_the_sums_of_each_chunks_rows():
    v = np.random.default_rng(1).integers(0, 2**63, 11, dtype=np.uint64) * np.uint64(2)  # large: they wrap
    for start, rows in ((0, 3), (2, 3), (3, 3), (5, 4), (0, 20)):
        idx = start + np.arange(len(v))
        chunk = idx // rows
        want = [sum(int(x) for x, c in zip(v, chunk, strict=True) if c == k) & M64 for k in np.unique(chunk)]
        assert chunk_sums(v, start, rows).tolist() == want


@pytest.mark.parametrize("plain", [False, True])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 29])
@pytest.mark.parametrize("poses", [1, 2, 4])
def test_the_apply_kernels_chunk_sums_equal_the_reference(dtype, n, poses, plain):
    """The kernel's checksums from its first pass, added to their chunks' sums, for every way its four row
    streams fall (n rows, the last repeated past the end: added once) and one to four column passes (K*d =
    3..12), on rows 1000.. of a whole in chunks of 3 (the first chunk partly covered); and the same from
    the plain applier (numpy's product, gcdeform.plain.checksum)."""
    rng = np.random.default_rng(n * poses)
    v, f = gcdeform.unit_cube()
    phi = rng.random((n, len(v))).astype(dtype)
    psi = rng.random((n, len(f))).astype(dtype)
    matrix = pose_matrix(v, np.stack([v * (k + 1) for k in range(poses)]), f, dtype=dtype)
    apply = row_applier(*matrix, plain=plain)
    sums = np.zeros((2, 400), np.uint64)
    out = apply(phi, psi, np.empty((n, 3 * poses)), sums, 1000, 3)
    for m, a in enumerate((phi, psi)):
        want = [0] * 400
        for r, value in enumerate(reference_rows(a, 1000).tolist()):
            want[(1000 + r) // 3] = (want[(1000 + r) // 3] + value) & M64
        assert sums[m].tolist() == want
    unchecked = row_applier(*matrix)(phi, psi, np.empty((n, 3 * poses)))  # the kernel's pass without checks
    # the two passes sum in their own orders: each within gamma_n |a| @ |B| of the exact product (in B's
    # dtype), plus one float64 rounding for the shift
    b, shift = pose_matrix(v, np.stack([v * (k + 1) for k in range(poses)]), f, dtype=dtype)
    bound = product_bound(np.hstack([phi, psi]), b, dtype) + unit_roundoff(np.float64) * np.abs(out)
    assert np.all(np.abs(out - unchecked) <= 2 * bound)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_streamed_writer_stores_each_chunks_rot64(tmp_path, dtype):
    """Rows written in blocks that do not line up with the chunks (of 4 rows): each chunk's ROT64 is that
    of its rows, whatever blocks they came in; an integer member has none."""
    rng = np.random.default_rng(2)
    a = rng.standard_normal((23, 9)).astype(dtype)
    with atomic_write(tmp_path / "a.npz") as fh, NpzStreamWriter(fh) as w:
        w.create("phi", a.shape, a.dtype, checksum_rows=4)
        w.create("psi", (23, 0), a.dtype, checksum_rows=4)  # mean value coordinates: rows of no columns
        w.create("idx", (23, 2), np.int64, checksum_rows=4)
        s = 0
        for size in (1, 2, 5, 4, 3, 8):
            w.write_rows("phi", s, a[s:s + size])
            w.write_rows("psi", s, np.zeros((min(size, 23 - s), 0), dtype))
            w.write_rows("idx", s, np.zeros((min(size, 23 - s), 2), np.int64))
            s += size
    z = open_npz(tmp_path / "a.npz", lazy=())
    assert np.array_equal(z["phi_rot64"], chunk_rot64(a, 4)) and len(z["phi_rot64"]) == 6
    assert np.array_equal(z["psi_rot64"], chunk_rot64(np.zeros((23, 0), dtype), 4))
    assert "idx_rot64" not in z and "idx_crc32c" in z
    lazy = open_npz(tmp_path / "a.npz")  # read by chunks: each checked by its CRC-32C and its ROT64
    assert np.array_equal(lazy["phi"].read(3, 21), a[3:21]) and lazy["psi"].read(0, 23).shape == (23, 0)


def test_every_single_word_change_is_caught():
    """Each bit of a word flipped, a word replaced by another value, or set to +-0, NaN or inf: the chunk's
    ROT64 changes (the term of a word is a bijection of its bits)."""
    rng = np.random.default_rng(3)
    a = rng.standard_normal((6, 40))
    base = chunk_rot64(a, 6)
    changed = 0
    for r, i in rng.integers(0, (6, 40), size=(30, 2)):
        words = a.view(np.uint64)
        for bit in range(64):
            b = words.copy()
            b[r, i] ^= np.uint64(1) << np.uint64(bit)
            assert chunk_rot64(b.view(np.float64), 6) != base
            changed += 1
        for value in (0.0, -0.0, np.nan, np.inf, a[r, i] * (1 + 2**-52), a[(r + 1) % 6, i]):
            b = a.copy()
            b[r, i] = value
            if b.view(np.uint64)[r, i] != words[r, i]:
                assert chunk_rot64(b, 6) != base
                changed += 1
    assert changed > 30 * 64


def test_moved_rows_and_words_are_caught():
    """Every swap of two rows of a chunk, and every swap of two different words of a row: other row
    indices, other keys and rotations."""
    a = np.random.default_rng(4).standard_normal((8, 70))
    base = chunk_rot64(a, 8)
    for r in range(8):
        for q in range(r + 1, 8):
            b = a.copy()
            b[[r, q]] = b[[q, r]]
            assert chunk_rot64(b, 8) != base
    for i in range(70):
        for j in range(i + 1, 70):
            b = a.copy()
            b[3, [i, j]] = b[3, [j, i]]
            assert chunk_rot64(b, 8) != base
