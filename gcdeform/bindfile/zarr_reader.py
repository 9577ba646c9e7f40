"""A Zarr v3 bind store read: its arrays checked complete and checksummed, ``phi``/``psi`` by rows.

:func:`open_zarr` opens a store that :class:`~gcdeform.bindfile.zarr_writer.ZarrStoreWriter`
wrote (the layout: :mod:`gcdeform.bindfile.zarr_writer`); :class:`ZarrRows` reads
one big array by row ranges, chunk by chunk.
"""

import math

import numpy as np

from ..errors import BindFileError
from .checksums import ATTRIBUTES_CHECKSUM, attributes_crc32c
from .zarr_writer import _READ_ERRORS, _chunk_name, _chunk_rows_of, _first_line, _missing_chunk, _Place, _zarr

#: The rows of the big arrays are read in chunk-aligned pieces of about this many bytes.
_READ_BYTES = 256 << 20



def _read(store, name, arr, start, stop, out):
    """Rows ``[start, stop)`` of ``arr`` into ``out``; a chunk that fails names itself."""
    from zarr.buffer.cpu import NDBuffer  # the public name of zarr.core.buffer.cpu.NDBuffer

    try:
        arr.get_basic_selection(slice(start, stop), out=NDBuffer.from_numpy_array(out))
    except _READ_ERRORS as e:
        _raise_bad_chunk(store, name, arr, start, stop, e)
    return out


def _raise_bad_chunk(store, name, arr, start, stop, error):
    """Find the chunk of rows ``[start, stop)`` that fails to read by reading them one by one (a rare, slow path)."""
    cr, n = _chunk_rows_of(arr), arr.shape[0]
    for i in range(start // cr, math.ceil(stop / cr)):
        try:
            arr[i * cr:min((i + 1) * cr, n)]
        except _READ_ERRORS as e:
            why = "checksum mismatch" if "checksum" in str(e).lower() else _first_line(e)
            raise BindFileError(f"{store}: {_chunk_name(name, i, cr, n)} is corrupt ({why})") from None
    raise BindFileError(f"{store}: {name} rows {start}..{stop - 1} cannot be read ({_first_line(error)})")


class ZarrRows:
    """One big array of a store, ``phi`` or ``psi``, read by rows (a :class:`~gcdeform.bindfile.rows.RowReader`).

    Reads only the chunks a slice of rows covers, each checked by Zarr's crc32c
    codec. ``shape``, ``dtype``, ``ndim``, ``chunk_rows`` (rows per chunk) and
    ``len()`` are those of the array; ``np.asarray(rows)`` reads it all.
    """

    def __init__(self, store, name, array):
        self.store, self.name, self._array = store, name, array
        self.shape = tuple(array.shape)
        self.dtype = np.dtype(array.dtype)
        self.ndim = len(self.shape)
        self.chunk_rows = _chunk_rows_of(array)

    def __len__(self):
        return self.shape[0]

    def __repr__(self):
        return f"ZarrRows({self.name!r}, shape={self.shape}, dtype={self.dtype}, chunk_rows={self.chunk_rows})"

    @property
    def checksum_rows(self):
        """Rows per checksummed chunk: a store's chunks, each with its crc32c."""
        return self.chunk_rows

    @property
    def span_rows(self):
        """None: reads come one at a time (Zarr runs each on its own event loop)."""
        return None

    @property
    def rot64_checked(self):
        """False: a store has no ROT64s; every read is verified."""
        return False

    def check_rot64(self, sums, start, stop):
        """Refused: a store has no ROT64s (:attr:`rot64_checked` is False)."""
        raise ValueError(f"{self!r} has no ROT64 checksums: its reads must be verified")

    def read(self, start, stop, out=None, *, verify=True):
        """Rows ``[start, stop)`` as an array of shape ``(stop - start, *shape[1:])``; into ``out`` if given.

        ``start`` and ``stop`` are clipped as a slice's are. ``out`` must be a
        C-contiguous array of that shape and of this array's dtype. Every read
        is verified (``verify=False`` is a :class:`ValueError`: :attr:`rot64_checked` is False).
        """
        if not verify:
            raise ValueError(f"{self!r} has no ROT64 checksums: its reads must be verified")
        start, stop, _ = slice(start, stop).indices(len(self))
        stop = max(start, stop)
        shape = (stop - start,) + self.shape[1:]
        if out is None:
            out = np.empty(shape, self.dtype)
        elif out.shape != shape or out.dtype != self.dtype or not out.flags.c_contiguous:
            raise ValueError(f"{self.name}: out must be a C-contiguous {self.dtype} array of shape {shape}, "
                             f"got {out.dtype} {out.shape}")
        if out.size == 0:
            return out
        # Pieces of whole chunks: a bounded number of chunks in flight at once.
        step = max(1, _READ_BYTES // max(1, self.dtype.itemsize * math.prod(self.shape[1:]) * self.chunk_rows))
        step *= self.chunk_rows
        s = start
        while s < stop:
            e = min(stop, (s // self.chunk_rows) * self.chunk_rows + step)
            _read(self.store, self.name, self._array, s, e, out[s - start:e - start])
            s = e
        return out

    def __getitem__(self, key):
        rest = ()
        if isinstance(key, tuple):
            key, rest = (key[0], key[1:]) if key else (slice(None), ())
        if isinstance(key, (int, np.integer)):
            i = int(key) + len(self) if key < 0 else int(key)
            if not 0 <= i < len(self):
                raise IndexError(f"{self.name}: row {key} out of range for {len(self)} rows")
            return self.read(i, i + 1)[(0, *rest)]
        if isinstance(key, slice) and key.step in (None, 1):
            return self.read(key.start, key.stop)[(slice(None), *rest)]
        raise TypeError(f"{self.name}: rows are read by an int or a slice of step 1, not {key!r}")

    def __array__(self, dtype=None, copy=None):
        a = self.read(0, len(self))
        return a if dtype is None else a.astype(dtype, copy=False)


def _value(v):
    """An attribute as the 0-d numpy value ``np.load`` would give for the same key."""
    if isinstance(v, bool):
        return np.bool_(v)
    if isinstance(v, int):
        return np.int64(v)
    if isinstance(v, float):
        return np.float64(v)
    if isinstance(v, str):
        return np.str_(v)
    return np.asarray(v)


def _open_array(path, name, arr, keys, lazy):
    """One array of the store, checked complete and checksummed: a :class:`ZarrRows`, or read whole."""
    from zarr.codecs import Crc32cCodec

    if not any(isinstance(c, Crc32cCodec) for c in arr.metadata.codecs):
        raise BindFileError(f"{path}: {name} has no crc32c checksum on its chunks (every array of a bind store "
                            "must have one)")
    chunks = tuple(arr.metadata.chunk_grid.chunk_shape)
    if 0 in chunks:
        raise BindFileError(f"{path}: {name} has chunk shape {chunks}, with a zero")
    missing = _missing_chunk(name, arr, keys)
    if missing:
        raise BindFileError(f"{path}: {missing} is missing")
    if not arr.shape:
        raise BindFileError(f"{path}: {name} is a 0-d array (0-d values are attributes)")
    rows = ZarrRows(str(path), name, arr)
    return rows if lazy else rows.read(0, len(rows))


def _member_names(keys):
    """The root group's children: the first part of every key below the root (``"phi"`` of ``"phi/c/0/0"``)."""
    return sorted({k.split("/", 1)[0] for k in keys if "/" in k})


def _member(path, group, name, keys):
    """The array ``name`` of ``group``, opened alone.

    Not ``group.arrays()``: it opens every child at once as asyncio tasks, so
    that a child that is not a Zarr node is only a ``ZarrUserWarning``, and of
    two broken ones the second's exception is left unretrieved (asyncio logs
    it, with its traceback, as the task is collected).
    """
    import zarr

    if f"{name}/zarr.json" not in keys:
        raise BindFileError(f"{path}: {name} has no zarr.json (not a Zarr array)")
    node = group[name]
    if not isinstance(node, zarr.Array):
        raise BindFileError(f"{path}: {name} is a group, not an array")
    return node


def open_zarr(path, lazy=("phi", "psi")):
    """Open the store at ``path``: a dict of its arrays and root attributes.

    The arrays named in ``lazy`` are :class:`ZarrRows` (read on demand), the
    others ndarrays read whole; each attribute is a 0-d numpy value (``np.int64``,
    ``np.bool_``, ``np.float64``, ``np.str_``), as :func:`numpy.load` gives the
    0-d values of an ``.npz``. Every chunk of every array must be present and
    carry the crc32c codec, which Zarr checks as it decodes the chunk.
    Problems are a one-line :class:`BindFileError` naming the store (and the
    chunk, for a missing or corrupt one).
    """
    zarr = _zarr()

    place = _Place(path, BindFileError)
    try:
        if not place.exists():
            raise BindFileError(f"{path}: no such file or folder")
        keys = place.keys()
        if "zarr.json" not in keys:
            raise BindFileError(f"{path}: not a Zarr v3 store (no zarr.json)")
        group = zarr.open_group(place.url, mode="r", zarr_format=3)
        attrs = dict(group.attrs)
    except BindFileError:
        raise
    except _READ_ERRORS as e:  # not a group, bad metadata (Zarr's errors are ValueErrors), OSErrors
        raise BindFileError(f"{path}: not a readable Zarr v3 group ({_first_line(e)})") from None
    out = {}
    for name in _member_names(keys):
        try:
            arr = _member(path, group, name, keys)
            out[name] = _open_array(path, name, arr, keys, name in lazy)
        except BindFileError:
            raise
        except _READ_ERRORS as e:  # metadata that parsed but does not describe an array Zarr can read
            raise BindFileError(f"{path}: {name} is not a readable array ({_first_line(e)})") from None
    if ATTRIBUTES_CHECKSUM not in attrs:
        raise BindFileError(f"{path}: the root attributes (zarr.json) have no {ATTRIBUTES_CHECKSUM} (not a store "
                            "gcdeform wrote)")
    if attrs[ATTRIBUTES_CHECKSUM] != attributes_crc32c(attrs):
        raise BindFileError(f"{path}: the root attributes (zarr.json) fail their checksum (store corrupted?)")
    for k, v in attrs.items():
        if k in out:
            raise BindFileError(f"{path}: {k} is both an array and an attribute")
        out[k] = _value(v)
    return out
