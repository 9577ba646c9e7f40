"""Every checksum of a bind file: what each covers, how it is computed, and the check of arrays read whole.

=====================  ===============================================================
checksum               covers
=====================  ===============================================================
CRC-32C by chunk       an ``.npz``'s ``phi``/``psi``, each run of ``crc32c_rows`` rows
                       (:func:`chunk_crc32c`; ``phi_crc32c``, ``psi_crc32c``)
ROT64 by chunk         the same chunks (:func:`chunk_rot64`; ``phi_rot64``, ``psi_rot64``)
zip CRC-32             every ``.npz`` member read whole (``zipfile`` compares it)
Zarr crc32c codec      every chunk of every array of a store (Zarr compares it)
attributes CRC-32C     a store's root attributes (:func:`attributes_crc32c`)
sha256                 the stored mesh and cage (:func:`array_hash`; ``mesh_sha256``, ``cage_sha256``)
=====================  ===============================================================

CRC-32C (Castagnoli, Zarr's crc32c codec too) is computed by the ``crc32c``
package (SSE4.2 / ARMv8 instructions, the GIL released).

*ROT64*, the 64-bit checksum of coordinate rows that the apply kernel computes
as it multiplies them. A bind file's CRC-32Cs cost a second pass over the coordinates, ~25% of an
apply from a warm .npz here (the product itself reads them once, at memory
speed). This checksum is built from vector integer operations that ride along
in the product's loop (:func:`gcdeform.kernels.apply.apply_run`), for ~3%.

For an array a (n, c) of float64 (float32), u_{r,i} the bits of a[r, i] as an
unsigned 64-bit (zero-extended 32-bit) integer, G = 0x9E3779B97F4A7C15 (2^64
over the golden ratio) and all arithmetic modulo 2^64::

    k_i   = (i + 1) G                                  a key per column
    h_r   = sum_i rotl(u_{r,i} xor k_i, k_i >> 58)     the row's sum (vectorizes: any order)
    row_r = fmix64(h_r + (r + 1) G)                    r the row's index in the whole array
    H_c   = sum of row_r over the rows of chunk c      what a bind file stores per chunk

fmix64 is MurmurHash3's finalizer (a bijection that mixes every input bit
into every output bit). Properties: any change to one word changes h_r (the
term is a bijection of u), so every single-word error, every bit flip
included, is caught; words moved within a row meet other keys and rotations;
rows swapped or moved meet other row indices, and rows' values are mixed
before they are summed, so errors in different rows do not cancel but by
chance (2^-64). Two errors in one row cancel only if their terms' changes are
opposite: two one-bit flips landing on the same bit after rotation (about
1 in 128 pairs). It is a checksum against corruption, not a cryptographic
hash: the file's CRC-32Cs stay, for every other reader.

:func:`row_checksums` computes it for the writers and readers: in numpy for
small arrays (:mod:`gcdeform.plain.checksum`, nothing compiled), else by
:mod:`gcdeform.kernels.checksum`; the apply kernel inlines the same two steps
(:func:`gcdeform.kernels.checksum.word_term`, :func:`~gcdeform.kernels.checksum.row_value`).
"""

import hashlib
import json

import crc32c
import numpy as np

from ..constants import PLAIN_MAX_WORDS
from ..errors import BindFileError
from ..plain import small


def row_checksums(a, row0=0, *, parallel=True, plain=None, whole=None):
    """``row_r`` (n,) uint64 of each row of ``a`` (n, c) float64 or float32, ``row0`` the index of its first.

    ``parallel=False``: in the calling thread, without the GIL (for a reader that
    may run in several threads). ``plain``: by :mod:`gcdeform.plain.checksum`
    (numpy, nothing compiled; the same bits); None: when the whole array the rows
    belong to (``whole`` words, default ``a``'s) has at most
    :data:`~gcdeform.constants.PLAIN_MAX_WORDS`, whose checksums numpy computes in
    less time than the kernel takes to compile (a chunk of a big file: the kernel).

    >>> a = np.arange(6.0).reshape(3, 2)
    >>> bool((row_checksums(a[1:], 1) == row_checksums(a)[1:]).all())
    True
    """
    a = np.ascontiguousarray(a)
    if a.dtype not in (np.float64, np.float32) or a.ndim != 2:
        raise ValueError(f"row checksums take a 2-d float64 or float32 array, not {a.dtype} {a.shape}")
    if plain or (plain is None and small(a.size if whole is None else whole, PLAIN_MAX_WORDS)):
        from ..plain.checksum import row_checksums as plain_row_checksums

        return plain_row_checksums(a, row0)
    from ..kernels.checksum import row_checksums_kernel

    out = np.empty(len(a), np.uint64)
    row_checksums_kernel(a, row0, out, parallel)
    return out


def chunk_rot64(a, rows):
    """``H_c`` (chunks,) uint64 of each run of ``rows`` rows of ``a`` (n, c) float64 or float32: what a
    bind file stores (``phi_rot64``, ``psi_rot64``).

    >>> a = np.random.default_rng(0).random((5, 3))
    >>> c = chunk_rot64(a, 2)
    >>> c.shape, bool(c[2] == row_checksums(a)[4])
    ((3,), True)
    """
    return chunk_sums(row_checksums(a), 0, rows)


def chunk_sums(values, start, rows):
    """Sums modulo 2^64 of (n,) uint64 ``values`` of rows ``start``.. over each chunk of ``rows`` they
    touch (chunk boundaries at multiples of ``rows``): (chunks,) uint64.

    >>> chunk_sums(np.array([1, 2, 3], np.uint64), 1, 2).tolist()
    [1, 5]
    """
    n = len(values)
    if not n:
        return np.zeros(0, np.uint64)
    cuts = np.arange(-(start % rows), n, rows)
    cuts[0] = 0
    return np.add.reduceat(values, cuts)


#: The member that holds the rows per checksummed chunk, and the suffix of the checksum members.
CHECKSUM_ROWS, CHECKSUM_SUFFIX = "crc32c_rows", "_crc32c"
#: The suffix of the ROT64 members (a float member's, beside its CRC-32Cs).
ROT64_SUFFIX = "_rot64"


def checksum_rows(*row_bytes, target=1 << 20):
    """Rows per checksummed chunk for members of these row sizes: about ``target`` bytes of the widest.

    Big enough that a chunk's checksum costs one call, small enough that a
    reader's buffer of a few chunks stays small.

    >>> checksum_rows(1922 * 8, 642 * 8), checksum_rows(0)
    (68, 1048576)
    """
    return max(1, target // max(1, *row_bytes))


def chunk_crc32c(a, rows):
    """CRC-32C of each run of ``rows`` rows of C-contiguous ``a`` (its bytes), as (ceil(len/rows),) uint32.

    >>> chunk_crc32c(np.zeros((5, 2)), 2).tolist() == [crc32c.crc32c(bytes(32))] * 2 + [
    ...     crc32c.crc32c(bytes(16))]
    True
    """
    a = np.ascontiguousarray(a)
    raw = memoryview(a.reshape(len(a), -1).view(np.uint8)) if a.size else None
    return np.array([crc32c.crc32c(raw[s:s + rows] if raw is not None else b"")
                     for s in range(0, len(a), rows)], dtype=np.uint32)


def array_hash(*arrays):
    """sha256 hex digest of the arrays' shapes, dtypes and bytes, in order."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()

#: The root attribute that holds the CRC-32C of the others (JSON has no checksum of its own).
ATTRIBUTES_CHECKSUM = "attributes_crc32c"


def attributes_crc32c(attrs):
    """CRC-32C of the attributes but :data:`ATTRIBUTES_CHECKSUM`, as canonical JSON (sorted keys, no spaces).

    >>> attributes_crc32c({"dim": 3, "kind": "green"}) == attributes_crc32c({"kind": "green", "dim": 3})
    True
    """
    text = json.dumps({k: v for k, v in attrs.items() if k != ATTRIBUTES_CHECKSUM}, sort_keys=True,
                      separators=(",", ":"), ensure_ascii=False)
    return crc32c.crc32c(text.encode("utf-8"))



def bind_checksum_rows(columns, dtype):
    """Rows per checksummed chunk of a bind's ``phi`` and ``psi`` of ``columns`` (V, T) and ``dtype``."""
    return checksum_rows(*(c * np.dtype(dtype).itemsize for c in columns))


def check_loaded_chunks(path, data):
    """phi/psi loaded whole (not lazily): compare their chunk checksums too (CRC-32Cs and ROT64s), when
    the file has them (an .npz's; a store's chunks are checked by Zarr)."""
    if CHECKSUM_ROWS not in data:
        return
    rows = int(data[CHECKSUM_ROWS])
    for key in ("phi", "psi"):
        a = data[key]
        if isinstance(a, np.ndarray):
            bad = np.flatnonzero(chunk_crc32c(a, rows) != data[key + CHECKSUM_SUFFIX])
            if key + ROT64_SUFFIX in data and not bad.size:
                if a.dtype not in (np.float64, np.float32):
                    raise BindFileError(f"{path}: {key}_rot64 checksums a {a.dtype} {key}: only float64 and "
                                        "float32 ones have ROT64s")
                bad = np.flatnonzero(chunk_rot64(a, rows) != data[key + ROT64_SUFFIX])
            if bad.size:
                s = int(bad[0]) * rows
                raise BindFileError(f"{path}: {key} rows {s}..{min(s + rows, len(a)) - 1} fail their checksum "
                                    "(file corrupted?)")
