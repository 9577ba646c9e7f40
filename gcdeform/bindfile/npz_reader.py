"""``.npz`` members read by row ranges with ``os.pread`` into caller buffers, each chunk checked.

:class:`NpzRows` reads one uncompressed member (as
:mod:`gcdeform.bindfile.npz_writer` lays it out, or any ``np.savez`` file's);
:func:`open_npz` opens a whole file, the big members lazily, every other member
read whole with its zip CRC-32 compared.

Why no mmap: file-backed mapped pages count in the process's RSS, so a
memory-mapped multi-GB member looks (and, under a memory limit, acts) like a
multi-GB allocation; ``pread`` into a reused buffer does not.
"""

import os
import struct
import tokenize
import weakref
import zipfile
import zlib

import crc32c
import numpy as np

from ..errors import BindFileError
from ..io import npy
from .checksums import CHECKSUM_ROWS, CHECKSUM_SUFFIX, ROT64_SUFFIX, row_checksums
from .npz_writer import _LOCAL, _LOCAL_SIG

_MAX_PREAD = 1 << 30  # Linux reads at most ~2 GiB per call; stay well below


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
    """One uncompressed member of an .npz, read by row ranges with ``os.pread`` into caller buffers
    (a :class:`~gcdeform.bindfile.rows.RowReader`).

    ``path`` is the .npz and ``info`` the member's :class:`zipfile.ZipInfo`
    (as from ``zipfile.ZipFile(path).getinfo("phi.npy")``); usually made by
    :func:`open_npz`.  ``name``, ``shape``, ``dtype``, ``ndim`` and ``len()``
    are the array's; ``offset`` is where its data start in the file.

    ``chunks=(R, crcs)`` (the member's ``crc32c_rows`` and ``{name}_crc32c``)
    checks every read: each chunk of R rows that a read touches is read
    whole and its CRC-32C compared before any of its rows is returned
    (:class:`BindFileError` naming the rows on a mismatch); a read of whole
    chunks costs no copy.  Without them (any ``np.savez`` file: a bind file
    always has them, :func:`gcdeform.bindfile.load` refuses one without) reads
    are not checked. ``rot64`` (the member's ``{name}_rot64``, with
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

    def __init__(self, path, info, *, chunks=None, rot64=None):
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
    def rot64_checked(self):
        """Whether whole chunks may be read unverified, for the reader to compare their ROT64s itself."""
        return self._rot64 is not None

    @property
    def chunk_rows(self):
        """None: a read costs only the rows it reads (one ``pread``; :class:`~gcdeform.bindfile.rows.RowReader`)."""
        return None

    @property
    def checksum_rows(self):
        """Rows per checksummed chunk (reads of whole chunks need no copy), or None."""
        return None if self._chunks is None else self._chunks[0]

    @property
    def span_rows(self):
        """Rows per read that several threads may make at once: whole checksummed chunks (``pread``, each
        checked where it lies), or None."""
        return self.checksum_rows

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
        uint64 holds each chunk's sum of row checksums (:func:`gcdeform.bindfile.checksums.row_checksums`)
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
            count = min(rows, self.shape[0] - c * rows)  # not from the bytes: a row may have no columns
            block = np.frombuffer(data, self.dtype).reshape(count, self.shape[1])
            whole = int(np.prod(self.shape))
            ok = np.add.reduce(row_checksums(block, c * rows, parallel=False, whole=whole)) == self._rot64[c]
        if not ok:
            raise self._error(f"rows {c * rows}..{min(c * rows + rows, self.shape[0]) - 1} fail their checksum "
                              "(file corrupted?)")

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


def open_npz(path, lazy=("phi", "psi")):
    """Every member of the .npz at ``path``: name -> ndarray, loaded whole (``allow_pickle=False``),
    except the names in ``lazy``, which become :class:`NpzRows` when stored uncompressed
    (a compressed one, from ``np.savez_compressed``, is loaded whole).

    Anything wrong with the file (not a zip, a truncated or corrupt member, an
    object array, a Fortran-order lazy member) raises :class:`BindFileError`
    with one line naming the file and member.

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
                out[name] = NpzRows(path, info, chunks=chunks,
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
