"""``.npz`` files written and read by row blocks, never whole in memory.

A bind file's ``phi`` (N,V) and ``psi`` (N,T) can be many GB, and both come
out of the binding kernel one row block at a time, together.  ``zipfile``
writes members one after the other, so streaming both would mean buffering
one whole.  :class:`NpzStreamWriter` is a small zip64 writer of its own
(stdlib only) that lays out each big member's data region at its final size
when it is created, so that row blocks of several members can be filled in
any interleaving; CRC-32s and the central directory are written at the end.
:class:`NpzRows` reads one uncompressed member by row ranges with
``os.pread`` into caller buffers; :func:`open_npz` opens a whole file, the
big members lazily.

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

Why no mmap for reading: file-backed mapped pages count in the process's RSS,
so a memory-mapped multi-GB member looks (and, under a memory limit, acts)
like a multi-GB allocation; ``pread`` into a reused buffer does not.

*Chunk checksums.* The zip's CRC-32 covers a member whole, so a reader by
rows could only check it after the last row, once the earlier rows were used.
A member created with ``checksum_rows=R`` therefore also gets a member
``{name}_crc32c``, (ceil(rows/R),) uint32, the CRC-32C (Castagnoli,
:func:`chunk_crc32c`) of each run of R rows' bytes, and the archive a member
``crc32c_rows``, () int64, R. :class:`NpzRows` given them checks every chunk
it reads before returning a row of it. CRC-32C (Zarr's crc32c codec too),
computed by the ``crc32c`` package (SSE4.2 / ARMv8 instructions, the GIL
released; ``google-crc32c``, zarr's, holds it). The zip's own CRC-32 is
zlib-ng's (``zlib_ng``, several times zlib's speed), so that it costs a big
bind little (figures: bench/NOTES.md).

A float member (rows of float64 or float32) also gets ``{name}_rot64``,
(ceil(rows/R),) uint64, each chunk's ROT64 (:mod:`gcdeform.checksum`):
the checksum that the apply kernel computes in its own pass over the rows, so
that an apply (:func:`gcdeform.streaming.positions_read`) reads whole chunks
unchecked (:meth:`NpzRows.read` with ``verify=False``) and compares their
ROT64s (:meth:`NpzRows.check_rot64`, all at once) before anything computed
from them is used, at ~3% of its time where the CRC-32C pass costs ~25%.
"""

import io
import os
import struct
import tokenize
import weakref
import zipfile
import zlib

import crc32c
import numpy as np
from zlib_ng.zlib_ng import crc32 as zip_crc32  # zlib's CRC-32, several times zlib's speed

from ..errors import BindFileError
from . import npy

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
_MAX_PREAD = 1 << 30  # Linux reads at most ~2 GiB per call; stay well below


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


class NpzStreamWriter:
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

    def create(self, name, shape, dtype, checksum_rows=None, *, rot64=True):
        """Reserve member ``{name}.npy`` of ``shape`` (rows first, ndim >= 1) and ``dtype``, to be
        filled by :meth:`write_rows`.  Its headers are written now, its data region left for the rows.

        ``checksum_rows``: also store the CRC-32C of each chunk of that many
        rows (members ``{name}_crc32c`` and ``crc32c_rows``, written by
        :meth:`close`; one value for all members of an archive), and for a 2-d float member their
        ROT64s (``{name}_rot64``) unless ``rot64=False`` (a file as gcdeform 0.x wrote before them)."""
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
        m.rot64 = m.rot64 and rot64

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

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self._closed = True  # leave the file unfinished: the caller removes it


def _chunk_checksums(m, start, block, raw):
    """Extend member ``m``'s CRC-32Cs (and ROT64s) by chunk with its rows ``block`` from ``start``,
    ``raw`` their bytes."""
    rows, row_bytes, r, count = m.chunk_rows, m.row_bytes, 0, len(block)
    if m.rot64:
        from ..checksum import chunk_sums, row_checksums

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


class _PreadFile:
    """A minimal read-only file object over ``fd`` from ``offset`` (for numpy's header readers)."""

    def __init__(self, fd, offset):
        self.fd, self.pos = fd, offset

    def read(self, n):
        data = os.pread(self.fd, n, self.pos)
        self.pos += len(data)
        return data


def _pread_into(fd, buf, offset):
    """Fill writable byte memoryview ``buf`` from ``offset``; False if the file ends first."""
    got = 0
    while got < len(buf):
        n = os.preadv(fd, [buf[got:got + _MAX_PREAD]], offset + got)
        if n == 0:
            return False
        got += n
    return True


class NpzRows:
    """One uncompressed member of an .npz, read by row ranges with ``os.pread`` into caller buffers.

    ``path`` is the .npz and ``info`` the member's :class:`zipfile.ZipInfo`
    (as from ``zipfile.ZipFile(path).getinfo("phi.npy")``); usually made by
    :func:`open_npz`.  ``name``, ``shape``, ``dtype``, ``ndim`` and ``len()``
    are the array's; ``offset`` is where its data start in the file.

    ``chunks=(R, crcs)`` (the member's ``crc32c_rows`` and ``{name}_crc32c``)
    checks every read: each chunk of R rows that a read touches is read
    whole and its CRC-32C compared before any of its rows is returned
    (:class:`BindFileError` naming the rows on a mismatch); a read of whole
    chunks costs no copy.  Without them (a file of an older gcdeform, or any
    ``np.savez`` file), reads in row order from 0 (each ``start`` the previous
    ``stop``) keep a running CRC-32, compared with the zip directory's when the
    last row is read; other reads just stop the tracking until the next read
    from row 0.  ``checksum=False`` skips that. ``rot64`` (the member's ``{name}_rot64``, with
    ``chunks``) lets a reader of whole chunks verify them itself from the
    checksums it computes (:meth:`read` with ``verify=False``, then
    :meth:`check_rot64`).
    The file descriptor is closed by :meth:`close`, on leaving a ``with``
    block, or when the object is garbage collected.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     np.savez(f"{d}/b.npz", phi=np.arange(12.0).reshape(6, 2))
    ...     with open_npz(f"{d}/b.npz")["phi"] as phi:
    ...         print(phi.shape, phi[4:], phi.read(0, 1, out=np.empty((1, 2))))
    (6, 2) [[ 8.  9.]
     [10. 11.]] [[0. 1.]]
    """

    def __init__(self, path, info, *, checksum=True, chunks=None, rot64=None):
        self.path = os.fspath(path)
        self.name = info.filename.removesuffix(".npy")
        self._member = info.filename
        if info.compress_type != zipfile.ZIP_STORED:
            raise self._error("is compressed, so cannot be read by rows")
        fd = os.open(self.path, os.O_RDONLY)
        self._close = weakref.finalize(self, os.close, fd)
        self._fd = fd
        try:
            self._parse(info)
        except BaseException:
            self.close()
            raise
        self._checksum, self._crc_want = checksum, info.CRC
        self._next, self._crc = None, 0   # next row of an in-order read from 0 (None: not tracking)
        self._chunks = None
        if chunks is not None:
            rows, crcs = int(chunks[0]), np.asarray(chunks[1])
            if rows < 1 or crcs.dtype != np.uint32 or crcs.shape != (-(-self.shape[0] // rows),):
                self.close()
                raise self._error(f"has checksums that do not fit its {self.shape[0]} rows")
            self._chunks = (rows, crcs)
        self._rot64 = None
        if rot64 is not None and self._chunks is not None:
            rot64 = np.asarray(rot64)
            if rot64.dtype != np.uint64 or rot64.shape != self._chunks[1].shape or self.dtype not in (
                    np.float64, np.float32) or self.ndim != 2:
                self.close()
                raise self._error(f"has ROT64 checksums that do not fit its {self.shape[0]} rows")
            self._rot64 = rot64

    def _error(self, what):
        return BindFileError(f"{self.path}: member {self._member} {what}")

    def _parse(self, info):
        fixed = os.pread(self._fd, _LOCAL.size, info.header_offset)
        if len(fixed) < _LOCAL.size or _LOCAL.unpack(fixed)[0] != _LOCAL_SIG:
            raise self._error("has no local header where the zip directory says (file corrupted?)")
        name_len, extra_len = _LOCAL.unpack(fixed)[-2:]
        start = info.header_offset + _LOCAL.size + name_len + extra_len
        f = _PreadFile(self._fd, start)
        try:
            shape, fortran, dtype = npy.read_header(f)
        except npy.NpyObjectsError:
            raise self._error("holds pickled objects, which are never loaded") from None
        except npy.NpyError as e:
            raise self._error(f"has a bad .npy header ({e})") from None
        if fortran and len(shape) > 1:
            raise self._error("is in Fortran order, so cannot be read by rows")
        if not shape:
            raise self._error("is a 0-d array, so has no rows")
        self._header = os.pread(self._fd, f.pos - start, start)
        self.shape, self.dtype, self.ndim, self.offset = shape, dtype, len(shape), f.pos
        self.row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        data_size = shape[0] * self.row_bytes
        if len(self._header) + data_size != info.file_size or info.compress_size != info.file_size:
            raise self._error(f"is truncated or padded: its header says {data_size} data bytes, the zip "
                              f"directory {info.file_size - len(self._header)}")
        if self.offset + data_size > os.fstat(self._fd).st_size:
            raise self._error("is truncated (the file ends inside its data)")

    @property
    def chunk_checked(self):
        """Whether each read is checked chunk by chunk (the file has chunk checksums)."""
        return self._chunks is not None

    @property
    def rot64_checked(self):
        """Whether whole chunks may be read unverified, for the reader to compare their ROT64s itself."""
        return self._rot64 is not None

    @property
    def checksum_rows(self):
        """Rows per checksummed chunk (reads of whole chunks need no copy), or None."""
        return None if self._chunks is None else self._chunks[0]

    def __len__(self):
        return self.shape[0]

    def __repr__(self):
        return f"NpzRows({self.path!r}, {self.name!r}, shape={self.shape}, dtype={self.dtype})"

    def read(self, start, stop, out=None, *, verify=True):
        """Rows ``[start, stop)`` (0 <= start <= stop <= len) as an array (stop-start, \\*shape[1:]),
        read into ``out`` when given (C-contiguous, this dtype and shape), else into a new array.

        ``verify=False`` (a member with ROT64s, rows of whole chunks: ``start`` a multiple of
        :attr:`checksum_rows`, ``stop`` too or the last row) reads the rows unchecked: the caller sums
        their row checksums by chunk and passes them to :meth:`check_rot64` before it uses anything
        made of them."""
        if not self._close.alive:
            raise ValueError(f"{self!r} is closed")
        if not 0 <= start <= stop <= self.shape[0]:
            raise IndexError(f"rows {start}..{stop} out of range for {self.name} of {self.shape[0]} rows")
        shape = (stop - start,) + self.shape[1:]
        if out is None:
            out = np.empty(shape, self.dtype)
        elif out.shape != shape or out.dtype != self.dtype or not out.flags.c_contiguous or not out.flags.writeable:
            raise ValueError(f"out must be a writeable C-contiguous {self.dtype} array of shape {shape}, "
                             f"got {out.dtype} {out.shape}")
        raw = memoryview(out.reshape(-1).view(np.uint8))
        if not verify:
            self._whole_chunks(start, stop)
            self._pread(raw, start)
            return out
        if self._chunks is not None:
            self._read_checked(start, stop, raw)
            return out
        self._pread(raw, start)
        if self._checksum:
            self._track(start, stop, raw)
        return out

    def _pread(self, raw, start):
        try:
            complete = _pread_into(self._fd, raw, self.offset + start * self.row_bytes)
        except OSError as e:
            raise self._error(f"cannot be read ({e.strerror or e})") from None
        if not complete:
            raise self._error("is truncated (the file ends inside its data)")

    def _read_checked(self, start, stop, raw):
        """Rows ``[start, stop)`` into ``raw``, each chunk they touch checked before any row is returned.
        The whole chunks are read with one ``pread`` straight into ``raw``, then checked chunk by chunk
        (one read per chunk is slower: more calls for the same bytes); a partly wanted chunk goes
        through a scratch buffer of its own. Several threads may read at once (``pread``; ``crc32c`` and
        the ROT64 kernel release the GIL)."""
        if start >= stop:
            return
        rows, crcs = self._chunks
        rb, n = self.row_bytes, self.shape[0]
        first, last = start // rows, -(-stop // rows)
        lo = first if start % rows == 0 else first + 1            # the whole chunks: [lo, hi)
        hi = last if stop % rows == 0 or stop == n else last - 1
        if lo < hi:
            whole = raw[(lo * rows - start) * rb:(min(hi * rows, n) - start) * rb]
            self._pread(whole, lo * rows)
            for c in range(lo, hi):
                cs, ce = c * rows, min(c * rows + rows, n)
                self._check(c, raw[(cs - start) * rb:(ce - start) * rb])
        for c in sorted({first, last - 1} - set(range(lo, hi))):
            cs, ce = c * rows, min(c * rows + rows, n)
            scratch = memoryview(np.empty((ce - cs) * rb, np.uint8))
            self._pread(scratch, cs)
            self._check(c, scratch)
            a, b = max(start, cs), min(stop, ce)
            raw[(a - start) * rb:(b - start) * rb] = scratch[(a - cs) * rb:(b - cs) * rb]

    def _whole_chunks(self, start, stop):
        if self._rot64 is None:
            raise ValueError(f"{self!r} has no ROT64 checksums: its reads must be verified")
        rows = self._chunks[0]
        if start % rows or (stop % rows and stop != self.shape[0]):
            raise ValueError(f"rows {start}..{stop} of {self.name} are not whole chunks of {rows}")

    def check_rot64(self, sums, start, stop):
        """Compare the ROT64s of the whole chunks of rows ``start..stop`` with the file's: ``sums`` (K,)
        uint64 holds each chunk's sum of row checksums (:func:`gcdeform.checksum.row_checksums`)
        of rows read with ``verify=False``. A mismatch raises :class:`BindFileError` naming the chunk's rows."""
        self._whole_chunks(start, stop)
        rows = self._chunks[0]
        first, last = start // rows, -(-stop // rows)
        bad = np.flatnonzero(sums[first:last] != self._rot64[first:last])
        if bad.size:
            c = first + int(bad[0])
            raise self._error(f"rows {c * rows}..{min(c * rows + rows, self.shape[0]) - 1} fail their checksum "
                              "(file corrupted?)")

    def _check(self, c, data):
        """Chunk ``c``'s bytes against its CRC-32C, and its ROT64 if it has one (a file is valid only if
        all its checksums are, whichever way it is read)."""
        ok = crc32c.crc32c(data) == self._chunks[1][c]
        rows = self._chunks[0]
        if ok and self._rot64 is not None:
            from ..checksum import row_checksums

            count = min(rows, self.shape[0] - c * rows)  # not from the bytes: a row may have no columns
            block = np.frombuffer(data, self.dtype).reshape(count, self.shape[1])
            whole = int(np.prod(self.shape))
            ok = np.add.reduce(row_checksums(block, c * rows, parallel=False, whole=whole)) == self._rot64[c]
        if not ok:
            raise self._error(f"rows {c * rows}..{min(c * rows + rows, self.shape[0]) - 1} fail their checksum "
                              "(file corrupted?)")

    def _track(self, start, stop, raw):
        if start == 0:
            self._next, self._crc = 0, zip_crc32(self._header)
        if self._next != start:
            self._next = None
            return
        self._crc = zip_crc32(raw, self._crc)
        self._next = stop
        if stop == self.shape[0]:
            self._next = None
            if self._crc != self._crc_want:
                raise self._error("fails its checksum (file corrupted?)")

    def __getitem__(self, key):
        if not isinstance(key, slice) or key.step not in (None, 1):
            raise TypeError(f"{type(self).__name__} takes row slices with step 1, got {key!r}")
        start, stop, _ = key.indices(self.shape[0])
        return self.read(start, max(start, stop))

    def __array__(self, dtype=None, copy=None):
        a = self.read(0, self.shape[0])
        return a if dtype is None else a.astype(dtype, copy=False)

    def close(self):
        """Close the file descriptor (reads then raise ValueError)."""
        self._close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_npz(path, lazy=("phi", "psi"), *, checksum=True):
    """Every member of the .npz at ``path``: name -> ndarray, loaded whole (``allow_pickle=False``),
    except the names in ``lazy``, which become :class:`NpzRows` when stored uncompressed
    (a compressed one, from ``np.savez_compressed``, is loaded whole).

    Anything wrong with the file (not a zip, a truncated or corrupt member, an
    object array, a Fortran-order lazy member) raises :class:`BindFileError`
    with one line naming the file and member.  ``checksum`` is passed to
    :class:`NpzRows`.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     np.savez(f"{d}/b.npz", phi=np.zeros((3, 4)), dim=np.int64(3))
    ...     z = open_npz(f"{d}/b.npz")
    ...     print(type(z["phi"]).__name__, z["phi"].shape, z["dim"])
    ...     z["phi"].close()
    NpzRows (3, 4) 3
    """
    path = os.fspath(path)
    member, out = None, {}
    try:
        with zipfile.ZipFile(path) as zf:
            rows, size = [], os.fstat(zf.fp.fileno()).st_size
            _check_directory(zf)
            for info in zf.infolist():
                member = info.filename
                name = member.removesuffix(".npy")
                if info.flag_bits & 0x1:  # zipfile would raise RuntimeError("... password required")
                    raise NotImplementedError("the zip marks it encrypted, which a bind file never is")
                if name in lazy and info.compress_type == zipfile.ZIP_STORED:
                    rows.append((name, info))
                else:
                    out[name] = _read_member(zf, info, size)
            for name, info in rows:  # after the checksum members, which follow them in the archive
                member = info.filename
                crcs = out.get(name + CHECKSUM_SUFFIX)
                chunks = None if crcs is None or CHECKSUM_ROWS not in out else (out[CHECKSUM_ROWS], crcs)
                out[name] = NpzRows(path, info, checksum=checksum, chunks=chunks,
                                    rot64=out.get(name + ROT64_SUFFIX))
            return out
    except BaseException as e:
        for v in out.values():
            if isinstance(v, NpzRows):
                v.close()
        if isinstance(e, _DAMAGE):
            raise _damage(path, member, e) from None
        raise


#: What zipfile, zlib and numpy's npy reader raise on a damaged archive: a flipped byte of a header gives
#: an unknown compression method (NotImplementedError), a deflate error (zlib.error), a name not in the
#: directory (KeyError), a short read (EOFError, struct.error), a bad npy header (ValueError, SyntaxError).
_DAMAGE = (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, zlib.error, KeyError, EOFError,
           struct.error, ValueError, OSError, SyntaxError, tokenize.TokenError, OverflowError, MemoryError, TypeError)


def _check_directory(zf):
    """The zip directory read holds as many members as its end record counts.

    ``zipfile`` reads the directory by its size and trusts it: a damaged size
    would silently drop the last members (optional ones load without them).
    """
    end = zipfile._EndRecData(zf.fp)
    if end is None or end[zipfile._ECD_ENTRIES_TOTAL] != len(zf.infolist()):
        count = "?" if end is None else end[zipfile._ECD_ENTRIES_TOTAL]
        raise zipfile.BadZipFile(f"the zip directory counts {count} members and holds {len(zf.infolist())}")


def _read_member(zf, info, size):
    """One member read whole, its npy header's size checked against the zip's, and the zip's against the
    file's ``size``, before anything is allocated.

    Read to its end, so that ``zipfile`` compares the zip's CRC-32 (BadZipFile on a mismatch).
    """
    if info.header_offset + info.compress_size > size:
        raise EOFError(f"the zip directory gives it {info.compress_size} bytes, past the file's end")
    with zf.open(info) as f:
        shape, fortran, dtype = npy.read_header(f)
        need, header = npy.data_bytes(shape, dtype), f.tell()
        if header + need != info.file_size:
            raise ValueError(f"its header says {need} data bytes, the zip directory {info.file_size - header}")
        a = npy.read_data(f, shape, fortran, dtype)
        if f.read(1):
            raise ValueError("the member holds bytes after its data")
    return a


def _damage(path, member, e):
    """The one :class:`BindFileError` for exception ``e`` of reading ``member`` (None: the archive)."""
    if isinstance(e, FileNotFoundError):
        return BindFileError(f"{path}: no such file")
    if isinstance(e, IsADirectoryError):
        return BindFileError(f"{path}: is a directory")
    if isinstance(e, PermissionError):
        return BindFileError(f"{path}: permission denied")
    if isinstance(e, npy.NpyObjectsError):
        return BindFileError(f"{path}: member {member} holds pickled objects, which are never loaded")
    why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    where = f"member {_shown(member)}: corrupt or truncated" if member else "corrupt or truncated .npz"
    return BindFileError(f"{path}: {where} ({_shown(why)})")


def _shown(text):
    """``text`` with control characters escaped: a damaged member name (a newline in it) stays on one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))
