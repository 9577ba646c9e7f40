"""``.npz`` files written by row blocks, never whole in memory: a zip64 writer of its own.

A bind file's ``phi`` (N,V) and ``psi`` (N,T) can be many GB, and both come
out of the binding kernel one row block at a time, together.  ``zipfile``
writes members one after the other, so streaming both would mean buffering
one whole.  :class:`NpzStreamWriter` is a small zip64 writer of its own
(stdlib only) that lays out each big member's data region at its final size
when it is created, so that row blocks of several members can be filled in
any interleaving; CRC-32s and the central directory are written at the end.
:class:`~gcdeform.bindfile.npz_reader.NpzRows` reads one uncompressed member
by row ranges (:mod:`gcdeform.bindfile.npz_reader`).

The files are plain ``.npz``: ``np.load(path, allow_pickle=False)`` reads
them, and any ``np.savez`` file (uncompressed) reads lazily too.

Layout written (all offsets little-endian, ZIP_STORED, zip64 records on
every member so that sizes and offsets past 4 GiB need no special case)::

    per member:  local header | zip64 extra | alignment pad | npy header | data
    then:        central directory | zip64 end record | zip64 locator | end record

The pad (an extra field, Android zipalign's tag ``0xD935``) ends each local
header at a multiple of 64 bytes in the file; numpy pads its own header to a
multiple of 64 bytes, so each array's data start 64-byte aligned in the file.
Timestamps are fixed (1980-01-01 00:00) so that equal arrays give equal files.

*Chunk checksums.* The zip's CRC-32 covers a member whole, so a reader by
rows could only check it after the last row, once the earlier rows were used.
A member created with ``checksum_rows=R`` therefore also gets a member
``{name}_crc32c``, (ceil(rows/R),) uint32, the CRC-32C (Castagnoli,
:func:`~gcdeform.bindfile.checksums.chunk_crc32c`) of each run of R rows' bytes, and the archive a member
``crc32c_rows``, () int64, R. :class:`~gcdeform.bindfile.npz_reader.NpzRows` given them checks every chunk
it reads before returning a row of it. CRC-32C (Zarr's crc32c codec too),
computed by the ``crc32c`` package (SSE4.2 / ARMv8 instructions, the GIL
released; ``google-crc32c``, zarr's, holds it). The zip's own CRC-32 is
zlib-ng's (``zlib_ng``, several times zlib's speed), so that it costs a big
bind little (figures: bench/NOTES.md).

A float member (rows of float64 or float32) also gets ``{name}_rot64``,
(ceil(rows/R),) uint64, each chunk's ROT64 (:mod:`gcdeform.bindfile.checksums`):
the checksum that the apply kernel computes in its own pass over the rows, so
that an apply (:func:`gcdeform.streaming.positions_read`) reads whole chunks
unchecked (:meth:`~gcdeform.bindfile.npz_reader.NpzRows.read` with ``verify=False``) and compares their
ROT64s (:meth:`~gcdeform.bindfile.npz_reader.NpzRows.check_rot64`, all at once) before anything computed
from them is used, at ~3% of its time where the CRC-32C pass costs ~25%.
"""

import io
import struct

import crc32c
import numpy as np
from zlib_ng.zlib_ng import crc32 as zip_crc32  # zlib's CRC-32, several times zlib's speed

from ..io.atomic import Committing
from .checksums import CHECKSUM_ROWS, CHECKSUM_SUFFIX, ROT64_SUFFIX, chunk_sums, row_checksums

# zip record layouts (APPNOTE.TXT 4.3); "<" = little-endian, no padding
_LOCAL = struct.Struct("<IHHHHHIIIHH")            # 30 bytes, signature 0x04034b50
_CENTRAL = struct.Struct("<IHHHHHHIIIHHHHHII")     # 46 bytes, signature 0x02014b50
_ZIP64_END = struct.Struct("<IQHHIIQQQQ")          # 56 bytes, signature 0x06064b50
_ZIP64_LOCATOR = struct.Struct("<IIQI")            # 20 bytes, signature 0x07064b50
_END = struct.Struct("<IHHHHIIH")                  # 22 bytes, signature 0x06054b50
_LOCAL_SIG, _CENTRAL_SIG = 0x04034B50, 0x02014B50
_ZIP64_END_SIG, _ZIP64_LOCATOR_SIG, _END_SIG = 0x06064B50, 0x07064B50, 0x06054B50
_ZIP64_TAG, _ALIGN_TAG = 0x0001, 0xD935
_VERSION = 45                                      # "4.5: uses zip64"
_MADE_BY = (3 << 8) | _VERSION                     # host 3 = unix, so external_attr holds a mode
_UNIX_FILE = (0o100644 << 16)
_DOS_DATE, _DOS_TIME = (0 << 9) | (1 << 5) | 1, 0  # 1980-01-01 00:00:00
_FF32 = 0xFFFFFFFF
ALIGN = 64


def local_header(name, size, crc, offset, align=ALIGN):
    """The local file header of a stored zip64 member, padded so that it ends on a multiple of ``align``.

    ``name`` is the member name (``str``), ``size`` its length in bytes
    (stored, so compressed and uncompressed sizes are equal), ``crc`` its
    CRC-32 and ``offset`` where the header starts in the archive.  The 32-bit
    size fields hold 0xFFFFFFFF and the sizes are in the zip64 extra field.

    >>> h = local_header("phi.npy", 5 * 2**32, 0, offset=0)
    >>> len(h) % 64, h[:4]
    (0, b'PK\\x03\\x04')
    """
    raw = name.encode("utf-8")
    zip64 = struct.pack("<HHQQ", _ZIP64_TAG, 16, size, size)
    used = offset + _LOCAL.size + len(raw) + len(zip64) + 6   # 6: the pad field's tag, length and alignment
    pad = struct.pack("<HHH", _ALIGN_TAG, 2 + (-used) % align, align) + bytes((-used) % align)
    flags = 0 if raw.isascii() else 0x800                       # bit 11: the name is UTF-8
    return _LOCAL.pack(_LOCAL_SIG, _VERSION, flags, 0, _DOS_TIME, _DOS_DATE, crc, _FF32, _FF32,
                       len(raw), len(zip64) + len(pad)) + raw + zip64 + pad


def central_header(name, size, crc, offset):
    """The central directory entry of a stored zip64 member whose local header is at ``offset``.

    Sizes and offset are in the zip64 extra field (0xFFFFFFFF in the 32-bit fields).

    >>> len(central_header("psi.npy", 6 * 2**32 + 5, 7, offset=2**33))
    81
    """
    raw = name.encode("utf-8")
    zip64 = struct.pack("<HHQQQ", _ZIP64_TAG, 24, size, size, offset)
    flags = 0 if raw.isascii() else 0x800
    return _CENTRAL.pack(_CENTRAL_SIG, _MADE_BY, _VERSION, flags, 0, _DOS_TIME, _DOS_DATE, crc, _FF32, _FF32,
                         len(raw), len(zip64), 0, 0, 0, _UNIX_FILE, _FF32) + raw + zip64


def end_records(count, cd_offset, cd_size):
    """The zip64 end of central directory record, its locator and the end record, for a central
    directory of ``count`` entries and ``cd_size`` bytes at ``cd_offset`` (the records follow it).

    The 16/32-bit fields of the classic end record hold the values when they
    fit, else 0xFFFF/0xFFFFFFFF (readers then take the zip64 record's).

    >>> len(end_records(3, 2**40, 300))
    98
    """
    zip64_at = cd_offset + cd_size
    return (_ZIP64_END.pack(_ZIP64_END_SIG, _ZIP64_END.size - 12, _MADE_BY, _VERSION, 0, 0,
                            count, count, cd_size, cd_offset)
            + _ZIP64_LOCATOR.pack(_ZIP64_LOCATOR_SIG, 0, zip64_at, 1)
            + _END.pack(_END_SIG, 0, 0, min(count, 0xFFFF), min(count, 0xFFFF),
                        min(cd_size, _FF32), min(cd_offset, _FF32), 0))


def npy_header(shape, dtype):
    """The ``.npy`` header (magic, version, padded dict) of a C-order array, as ``np.save`` writes it.

    The oldest format version that holds the header is used (1.0, else 2.0);
    its length is a multiple of 64.

    >>> h = npy_header((10, 4), np.float64)
    >>> len(h), h[:6]
    (128, b'\\x93NUMPY')
    """
    d = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
         "shape": tuple(int(s) for s in shape)}
    buf = io.BytesIO()
    try:
        np.lib.format.write_array_header_1_0(buf, d)
    except ValueError:  # header longer than 65535 bytes: what np.save falls back to
        buf = io.BytesIO()
        np.lib.format.write_array_header_2_0(buf, d)
    return buf.getvalue()


class _Member:
    """Where one member lies in the archive and how much of it has been written.

    A created member has a ``shape``; its ``header`` is the npy header and
    ``data`` the archive offset of its first row.  A member given whole
    (:meth:`NpzStreamWriter.put`) has none: ``header`` is all its bytes.
    """

    def __init__(self, name, offset, header, shape=None, dtype=None):
        self.name, self.offset, self.header = name, offset, header
        self.shape, self.dtype = shape, dtype
        self.rows = 0 if shape is None else shape[0]
        self.row_bytes = 0 if shape is None else int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        self.written = 0
        self.crc = zip_crc32(header)
        self.chunk_rows, self.chunk_crcs, self.chunk_crc = None, [], 0  # the CRC-32Cs by row chunk
        self.rot64 = shape is not None and len(shape) == 2 and dtype in (np.float64, np.float32)
        self.chunk_rots, self.chunk_rot = [], np.zeros(1, np.uint64)  # the ROT64s (arrays: they wrap silently)
        self.size = len(header) + self.rows * self.row_bytes
        self.data = offset + len(local_header(name, self.size, 0, offset)) + len(header)


def _write_all(fh, buf):
    """``fh.write`` until all of ``buf`` is written (raw files may write less)."""
    buf = memoryview(buf).cast("B")
    while len(buf):
        n = fh.write(buf)
        if n is None:  # a buffered writer wrote everything
            return
        buf = buf[n:]


class NpzStreamWriter(Committing):
    """Write an .npz whose big members are filled by row blocks.

    ``fh`` is a seekable binary file opened by the caller (gcdeform wraps it in
    :func:`gcdeform.io.atomic_write`, which handles the temporary name, the
    rename and the removal on error); the archive starts at ``fh.tell()``.
    :meth:`create` reserves a member of known shape, :meth:`write_rows` fills
    it in row order, :meth:`put` adds a small array whole, :meth:`close`
    writes the CRCs and the directory (``fh`` stays open).  As a context
    manager, a normal exit closes; an exit by exception leaves the file
    unfinished (the caller discards it).

    >>> buf = io.BytesIO()
    >>> with NpzStreamWriter(buf) as w:
    ...     w.create("phi", (5, 2), np.float64)
    ...     w.create("psi", (5, 3), np.float32)
    ...     for s in range(0, 5, 2):
    ...         w.write_rows("phi", s, np.full((min(2, 5 - s), 2), s))
    ...         w.write_rows("psi", s, np.ones((min(2, 5 - s), 3)))
    ...     w.put("kind", np.str_("green"))
    >>> z = np.load(io.BytesIO(buf.getvalue()), allow_pickle=False)
    >>> z["phi"][:, 0], z["psi"].dtype, str(z["kind"])
    (array([0., 0., 2., 2., 4.]), dtype('float32'), 'green')
    """

    def __init__(self, fh):
        self._fh = fh
        self._base = fh.tell()
        self._members = {}   # member name ("phi.npy") -> _Member, in file order
        self._end = 0        # archive offset of the first byte not yet reserved
        self._closed = False
        self._checksum_rows = None

    def _reserve(self, name, header, shape=None, dtype=None):
        if self._closed:
            raise ValueError("the npz writer is closed")
        member = f"{name}.npy"
        if member in self._members:
            raise ValueError(f"member {member} already exists")
        m = _Member(member, self._end, header, shape, dtype)
        self._fh.seek(self._base + m.offset)
        _write_all(self._fh, local_header(member, m.size, 0, m.offset) + header)
        self._members[member] = m
        self._end = m.data + m.size - len(header)
        return m

    def create(self, name, shape, dtype, checksum_rows=None):
        """Reserve member ``{name}.npy`` of ``shape`` (rows first, ndim >= 1) and ``dtype``, to be
        filled by :meth:`write_rows`.  Its headers are written now, its data region left for the rows.

        ``checksum_rows``: also store the CRC-32C of each chunk of that many
        rows (members ``{name}_crc32c`` and ``crc32c_rows``, written by
        :meth:`close`; one value for all members of an archive), and for a 2-d float member their
        ROT64s (``{name}_rot64``)."""
        shape = tuple(int(s) for s in shape)
        dtype = np.dtype(dtype)
        if not shape or min(shape) < 0:
            raise ValueError(f"{name}: a streamed member needs rows and sizes >= 0, got shape {shape}")
        if dtype.hasobject:
            raise ValueError(f"{name}: object arrays cannot be stored (they would need pickling)")
        if checksum_rows is not None:
            checksum_rows = int(checksum_rows)
            if checksum_rows < 1 or self._checksum_rows not in (None, checksum_rows):
                raise ValueError(f"{name}: checksum_rows must be one value >= 1 for the archive, got {checksum_rows}")
        m = self._reserve(name, npy_header(shape, dtype), shape, dtype)
        if checksum_rows is not None:
            self._checksum_rows = m.chunk_rows = checksum_rows

    def write_rows(self, name, start, block):
        """Write rows ``[start, start + len(block))`` of created member ``{name}.npy``.

        ``block`` has the member's row shape and is cast to its dtype (same
        kind of number: a float64 block fills a float32 member).  Rows must
        come in order, ``start`` being the number of rows written so far,
        because the CRC-32 is computed as they come.
        """
        m = self._members.get(f"{name}.npy")
        if m is None or m.shape is None:
            raise ValueError(f"no member {name}.npy was created to write rows into")
        block = np.asarray(block)
        if block.ndim != len(m.shape) or block.shape[1:] != m.shape[1:]:
            raise ValueError(f"{name}: rows of shape {block.shape[1:]} given for a member of shape {m.shape}")
        if not np.can_cast(block.dtype, m.dtype, "same_kind"):
            raise ValueError(f"{name}: {block.dtype} rows cannot be stored as {m.dtype}")
        if start != m.written:
            raise ValueError(f"{name}: rows must come in order: {m.written} rows written, a block at {start} given")
        if start + len(block) > m.rows:
            raise ValueError(f"{name}: rows {start}..{start + len(block)} past the member's {m.rows}")
        if not len(block):
            return
        block = np.ascontiguousarray(block, dtype=m.dtype)
        raw = block.reshape(-1).view(np.uint8)
        self._fh.seek(self._base + m.data + start * m.row_bytes)
        _write_all(self._fh, raw)
        m.crc = zip_crc32(raw, m.crc)
        if m.chunk_rows:
            _chunk_checksums(m, start, block, raw)
        m.written += len(block)

    def put(self, name, value):
        """Store a small array or numpy scalar (0-d, e.g. ``np.int64``, ``np.bool_``, ``np.str_``)
        whole as member ``{name}.npy`` (``np.lib.format.write_array``, no pickles)."""
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
        self._reserve(name, buf.getvalue())

    def close(self):
        """Finish the archive: check every created member is complete (else ValueError naming it),
        write the CRCs into the local headers, then the central directory and end records."""
        if self._closed:
            return
        for m in list(self._members.values()):
            if m.written != m.rows:
                raise ValueError(f"member {m.name} is incomplete: {m.written} of {m.rows} rows written")
            if m.chunk_rows:
                if m.rows % m.chunk_rows:  # the last chunk is short
                    m.chunk_crcs.append(m.chunk_crc)
                    m.chunk_rots.append(m.chunk_rot[0])
                self.put(m.name.removesuffix(".npy") + CHECKSUM_SUFFIX, np.array(m.chunk_crcs, dtype=np.uint32))
                if m.rot64:
                    self.put(m.name.removesuffix(".npy") + ROT64_SUFFIX, np.array(m.chunk_rots, dtype=np.uint64))
        if self._checksum_rows is not None:
            self.put(CHECKSUM_ROWS, np.int64(self._checksum_rows))
        fh, central = self._fh, []
        for m in self._members.values():
            fh.seek(self._base + m.offset + 14)  # the CRC-32 field of the local header
            _write_all(fh, struct.pack("<I", m.crc))
            central.append(central_header(m.name, m.size, m.crc, m.offset))
        directory = b"".join(central)
        fh.seek(self._base + self._end)
        _write_all(fh, directory + end_records(len(central), self._end, len(directory)))
        fh.flush()
        self._closed = True

    def abort(self):
        """Stop writing, the archive unfinished (the caller removes the file)."""
        self._closed = True


def _chunk_checksums(m, start, block, raw):
    """Extend member ``m``'s CRC-32Cs (and ROT64s) by chunk with its rows ``block`` from ``start``,
    ``raw`` their bytes."""
    rows, row_bytes, r, count = m.chunk_rows, m.row_bytes, 0, len(block)
    if m.rot64:
        # one core: a bind's write-behind thread runs this beside a parallel kernel
        sums = chunk_sums(row_checksums(block, start, parallel=False, whole=int(np.prod(m.shape))), start, rows)
        sums[:1] += m.chunk_rot  # the chunk that earlier rows opened
        done = (start + count) % rows == 0
        m.chunk_rots.extend(sums if done else sums[:-1])
        m.chunk_rot = np.zeros(1, np.uint64) if done else sums[-1:]
    while r < count:
        row = start + r
        take = min(count - r, rows - row % rows)
        m.chunk_crc = crc32c.crc32c(raw[r * row_bytes:(r + take) * row_bytes], m.chunk_crc)
        r += take
        if (row + take) % rows == 0:
            m.chunk_crcs.append(m.chunk_crc)
            m.chunk_crc = 0
