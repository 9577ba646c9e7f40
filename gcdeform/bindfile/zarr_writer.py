"""The bind file as a Zarr v3 store: a local folder or an fsspec URL, written by row chunks.

The store holds the keys of :mod:`gcdeform.bindfile.schema` (same names, shapes,
dtypes). Arrays are Zarr arrays of the root group; the 0-d values
(``format_version``, ``kind``, ``dim``, the hashes, sources, ``version``,
``cage_flipped``) are the root group's attributes, as JSON numbers, strings and
booleans. The big arrays ``phi`` (N,V) and ``psi`` (N,T) are chunked by rows,
``(chunk_rows, V)``, so that a block of mesh points is one chunk file: written
whole by whoever computed it (another process, a Dask worker) and read without
loading the rest.

Every chunk is stored uncompressed (coordinates are dense floats that do not
compress, and speed matters) followed by a crc32c checksum
(:class:`zarr.codecs.Crc32cCodec`), so that a damaged chunk is an error, not
silently wrong coordinates. A *missing* chunk Zarr would read as its fill value
(NaN for floats); :func:`~gcdeform.bindfile.zarr_reader.open_zarr` (:mod:`gcdeform.bindfile.zarr_reader`)
therefore lists the store and refuses one.

The root attributes carry the CRC-32C of the others (``attributes_crc32c``,
:func:`~gcdeform.bindfile.checksums.attributes_crc32c`), compared as the store is opened; a store without
it is refused.

A store is written under a temporary name next to the target
(``.<name>.tmp-<pid>-XXXXXXXX``, locked while it exists: see
:mod:`gcdeform.io.atomic`) and renamed into place when
:meth:`ZarrStoreWriter.close` commits (with the other outputs of the batch, if
any): a reader never sees a half-written store, and an exception leaves nothing
behind.

>>> import numpy as np
>>> from gcdeform.bindfile.zarr_reader import open_zarr
>>> with ZarrStoreWriter("memory://doc/bind.zarr") as w:
...     w.create("phi", (5, 2), np.float32, chunk_rows=2)
...     w.write_rows("phi", 2, np.ones((2, 2), np.float32))   # any order, a whole chunk each
...     w.write_rows("phi", 0, np.zeros((2, 2), np.float32))
...     w.write_rows("phi", 4, np.full((1, 2), 2, np.float32))  # the last chunk may be short
...     w.put("cage_faces", np.array([[0, 1, 2]]))
...     w.put("kind", "green")
...     w.put("dim", np.int64(3))
>>> d = open_zarr("memory://doc/bind.zarr")
>>> d["phi"]
ZarrRows('phi', shape=(5, 2), dtype=float32, chunk_rows=2)
>>> d["phi"][1:5, 0]
array([0., 1., 1., 2.], dtype=float32)
>>> str(d["kind"]), int(d["dim"]), d["cage_faces"].tolist()
('green', 3, [[0, 1, 2]])

*Zarr's configuration* (``zarr.config``), as it bears on this module: reads
and writes of several chunks run concurrently on Zarr's own event-loop thread
(``async.concurrency``, 10 chunks at a time), the file I/O of a local store in
a thread pool (``threading.max_workers``, default ``min(32, cpus + 4)``
threads), and the checksum is computed on the event-loop thread. These threads
mostly wait on the disk or copy memory; they only compete with numba's kernel
threads if writing overlaps computing, which gcdeform's pipeline does not do
(it writes a block after computing it). ``array.write_empty_chunks`` is
``False`` by default, which compares every chunk to the fill value and skips
writing an all-fill chunk; the arrays here set it ``True``, so that every chunk
exists (a missing one means loss) and no comparison is made.
"""

import contextlib
import os
import secrets
import shutil

import numpy as np

from ..errors import MeshIOError
from ..io import atomic
from .checksums import ATTRIBUTES_CHECKSUM, attributes_crc32c

#: What Zarr and the stores raise on a bad store or chunk: Zarr's own errors are ValueErrors
#: (a checksum mismatch and JSON errors too), a store's are OSErrors; the rest guards against
#: malformed metadata (an unknown codec or chunk grid, a shape of the wrong type, a short chunk).
_READ_ERRORS = (ValueError, OSError, TypeError, KeyError, IndexError, AttributeError, NotImplementedError,
                OverflowError, RecursionError)



def is_zarr_path(path):
    """True if ``path`` (a local path or a URL such as ``s3://b/x.zarr``) names a Zarr store: it ends in ``.zarr``.

    >>> is_zarr_path("out/bind.zarr"), is_zarr_path("memory://x.zarr/"), is_zarr_path("bind.npz")
    (True, True, False)
    """
    return os.fspath(path).lower().rstrip("/").endswith(".zarr")


# ------------------------------------------------------------------ locations


class _Place:
    """Where a store is: an fsspec filesystem, the path in it, and what Zarr is given to open it.

    A local path (or a ``file://`` URL) is opened by Zarr as a :class:`zarr.storage.LocalStore`
    on the plain path (and put in place by :mod:`gcdeform.io.atomic`); any other URL through fsspec.
    """

    def __init__(self, path, error):
        import fsspec

        text = os.fspath(path)
        text = text.removeprefix("file://")
        try:
            self.fs, root = fsspec.core.url_to_fs(text)
        except (ValueError, ImportError) as e:  # "Protocol not known: foo", a backend not installed
            raise error(f"{path}: cannot open ({_first_line(e)})") from None
        self.root = root.rstrip("/") or root
        self.local = "://" not in text
        self.url = self.root if self.local else self.fs.unstrip_protocol(self.root)

    def sibling(self, name):
        """The :class:`_Place` of ``name`` in the same folder."""
        other = object.__new__(_Place)
        other.fs, other.local = self.fs, self.local
        other.root = self.fs.sep.join([self.fs._parent(self.root).rstrip("/"), name])
        other.url = other.root if self.local else self.fs.unstrip_protocol(other.root)
        return other

    @property
    def name(self):
        return self.root.rsplit("/", 1)[-1]

    def exists(self):
        return os.path.lexists(self.root) if self.local else self.fs.exists(self.root)

    def is_store(self):
        """Whether a Zarr store (its root ``zarr.json``) is here: only that may be replaced."""
        meta = self.fs.sep.join([self.root.rstrip("/"), "zarr.json"])
        return os.path.isfile(meta) if self.local else self.fs.isfile(meta)

    def keys(self):
        """Every file of the store, as a key relative to its root (``"phi/c/3/0"``)."""
        found = self.fs.find(self.root)
        cut = len(self.root.rstrip("/")) + 1
        return {p[cut:] for p in found}

    def remove(self):
        if self.local:
            if os.path.isdir(self.root) and not os.path.islink(self.root):
                shutil.rmtree(self.root)
            elif os.path.lexists(self.root):
                os.unlink(self.root)
        elif self.fs.exists(self.root):
            self.fs.rm(self.root, recursive=True)

    def move_to(self, other):
        """Move the store to ``other`` (a URL's: a local one is put in place by :mod:`gcdeform.io.atomic`)."""
        self.fs.mv(self.root, other.root, recursive=True)


def _zarr():
    """The zarr module, or the one error that names the extra installing it."""
    from .._optional import require

    return require("zarr", extra="zarr", what="reading or writing a Zarr bind store (.zarr)")


def _first_line(e):
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


# ------------------------------------------------------------------ writing


def _checksummed():
    from zarr.codecs import Crc32cCodec

    return [Crc32cCodec()]


def _chunk_rows_of(arr):
    return arr.metadata.chunk_grid.chunk_shape[0]


def _chunk_name(name, i, chunk_rows, n):
    return f"{name} chunk {i} (rows {i * chunk_rows}..{min((i + 1) * chunk_rows, n) - 1})"


def _write_rows(arr, name, start, block):
    """Write ``block`` to rows ``[start, start + len(block))`` of ``arr``, a whole number of chunks."""
    block = np.asarray(block)
    n, cr = arr.shape[0], _chunk_rows_of(arr)
    if block.ndim != len(arr.shape) or block.shape[1:] != tuple(arr.shape[1:]):
        raise ValueError(f"{name}: a block of shape {block.shape} does not fit rows of shape {tuple(arr.shape[1:])}")
    stop = start + len(block)
    # Whole chunks only: two writers of one chunk would each read, modify and rewrite it.
    if start < 0 or stop > n or start % cr or (stop % cr and stop != n):
        raise ValueError(f"{name}: rows {start}..{stop - 1} are not whole chunks of {cr} rows within {n} rows")
    if len(block):
        arr[start:stop] = np.ascontiguousarray(block, dtype=arr.dtype)


def write_block(target, name, start, block):
    """Write rows ``[start, start + len(block))`` of array ``name`` in the store at ``target``.

    The same as :meth:`ZarrStoreWriter.write_rows`, for another process (a Dask
    worker) that has only :attr:`ZarrStoreWriter.target`, a string. ``start``
    must be a multiple of the array's chunk rows and the block whole chunks
    (the last may be short), else :class:`ValueError`.
    """
    zarr = _zarr()

    try:
        arr = zarr.open_array(target, path=name, mode="r+")
    except (FileNotFoundError, zarr.errors.BaseZarrError) as e:
        raise MeshIOError(f"{target}: no array {name!r} to write to ({_first_line(e)})") from None
    _write_rows(arr, name, start, block)


def _attribute(name, value):
    """``value`` as a JSON-native attribute: bool, int, float or str."""
    if isinstance(value, np.ndarray):
        value = value[()]
    if isinstance(value, np.generic):
        value = value.item()
    if not isinstance(value, (bool, int, float, str)):
        raise TypeError(f"{name}: a {type(value).__name__} is not a bool, int, float, str or array")
    return value


class ZarrStoreWriter(atomic.Committing):
    """Writes a Zarr v3 store at ``path`` (a local ``.zarr`` folder or an fsspec URL).

    Writes under a temporary name next to the target and renames it into place
    on close; an exception (or Ctrl-C) removes the temporary store, leaving nothing.
    Use it as a context manager, or call :meth:`close` (commit) or
    :meth:`abort` yourself.

    With ``force=False`` an existing target is refused (:class:`MeshIOError`);
    with ``force=True`` it is replaced, on close. A missing parent folder of a
    local target is a :class:`MeshIOError` (it is not created).

    ``target`` is the temporary store's path or URL: other processes may write
    blocks of the arrays created here with :func:`write_block`.
    """

    def __init__(self, path, *, force=True):
        zarr = _zarr()

        self.path = os.fspath(path)
        self.force = force
        self._place = _Place(self.path, MeshIOError)
        if self._place.local:
            folder = os.path.dirname(os.path.abspath(self._place.root))
            if not os.path.isdir(folder):
                raise MeshIOError(f"{self.path}: output folder {folder} does not exist")
        self._refuse_to_replace(force)
        self._temp = None  # a local store's atomic.Temp: a locked folder, staged for the commit on close
        if self._place.local:
            self._temp = atomic.Temp(self._place.root, folder=True)
            self._tmp = _Place(self._temp.path, MeshIOError)
        else:
            self._tmp = self._place.sibling(f".{self._place.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")
        self.target = self._tmp.url
        self._attrs = {}
        self._arrays = {}
        self._open = True
        try:
            if self._temp is not None:
                self._temp.create()
            self._group = zarr.open_group(self.target, mode="w-", zarr_format=3)
        except BaseException as e:
            self._remove_tmp()
            if isinstance(e, (OSError, zarr.errors.BaseZarrError)):
                raise MeshIOError(f"{self.path}: cannot write ({_first_line(e)})") from None
            raise

    def __repr__(self):
        return f"ZarrStoreWriter({self.path!r}, target={self.target!r})"

    def create(self, name, shape, dtype, chunk_rows):
        """Create a big array ``name`` of ``shape`` (N, ...) stored in chunks of ``chunk_rows`` rows.

        No compression, a crc32c checksum per chunk; fill value NaN for floats
        (0 otherwise), which is what Zarr would return for a chunk never written.
        """
        shape, dtype = tuple(int(s) for s in shape), np.dtype(dtype)
        if int(chunk_rows) < 1:
            raise ValueError(f"{name}: chunk_rows must be at least 1, got {chunk_rows}")
        # Zarr chunks have no empty side: a (N,0) psi still has chunks of one column.
        chunks = (int(chunk_rows),) + tuple(max(1, s) for s in shape[1:])
        self._arrays[name] = self._new_array(name, shape, dtype, chunks)

    def _new_array(self, name, shape, dtype, chunks):
        if name in self._arrays or name in self._attrs:
            raise ValueError(f"{name}: already written")
        if dtype.kind not in "biuf":
            raise TypeError(f"{name}: dtype {dtype} is not bool, integer or float")
        return self._group.create_array(
            name, shape=shape, dtype=dtype, chunks=chunks, compressors=_checksummed(), filters=None,
            fill_value=np.nan if dtype.kind == "f" else 0, config={"write_empty_chunks": True})

    def write_rows(self, name, start, block):
        """Write ``block`` to rows ``[start, start + len(block))`` of the big array ``name``.

        ``start`` must be a multiple of the array's ``chunk_rows`` and the block
        whole chunks (only the array's last chunk may be short), else
        :class:`ValueError`; blocks may come in any order.
        """
        if name not in self._arrays:
            raise KeyError(f"{name}: not created (create it first)")
        _write_rows(self._arrays[name], name, int(start), block)

    def put(self, name, value):
        """Store a small value: an array of one or more dimensions as a one-chunk array,
        a 0-d array, numpy scalar or Python scalar as an attribute of the root group."""
        if isinstance(value, (np.ndarray, list, tuple)) and np.ndim(value) > 0:
            value = np.asarray(value)
            arr = self._new_array(name, value.shape, value.dtype, tuple(max(1, s) for s in value.shape))
            self._arrays[name] = arr
            if value.size:
                arr[...] = np.ascontiguousarray(value)
        else:
            if name in self._arrays:
                raise ValueError(f"{name}: already written")
            self._attrs[name] = _attribute(name, value)

    def _unwritten(self):
        """The first chunk of an array never written, named, or None."""
        keys = self._tmp.keys()
        for name, arr in self._arrays.items():
            missing = _missing_chunk(name, arr, keys)
            if missing:
                return missing
        return None

    def close(self):
        """Commit: write the attributes, check every chunk was written, rename the store into place
        (a local store: when the current :func:`gcdeform.io.atomic.output_batch` commits, if any).

        A chunk never written is a :class:`MeshIOError` (nothing is committed).
        An existing target (``force=True``) is swapped with the new store, and then deleted.
        """
        if not self._open:
            return
        try:
            self._group.attrs.update({**self._attrs, ATTRIBUTES_CHECKSUM: attributes_crc32c(self._attrs)})
            missing = self._unwritten()
            if missing:
                raise MeshIOError(f"{self.path}: {missing} was never written")
            if self._temp is not None:
                atomic.fsync_folder(self._temp.path)
                temp, self._temp = self._temp, None  # the batch owns it now
                atomic.stage(temp, self.path, replace=self.force,
                             may_replace=lambda: self._refuse_to_replace(self.force))
            else:
                self._commit()
        except BaseException as e:
            self._remove_tmp()
            if isinstance(e, OSError):
                raise MeshIOError(f"{self.path}: cannot write ({_first_line(e)})") from None
            raise
        finally:
            self._open = False

    def _refuse_to_replace(self, force):
        """An existing target is replaced only with ``force``, and only if it is a Zarr store: a folder
        (or an object-store prefix) of anything else that happens to end in .zarr is never deleted."""
        if self._place.exists():
            if not force:
                raise MeshIOError(f"{self.path}: exists (and is not to be replaced)", reason="exists")
            if not self._place.is_store():
                raise MeshIOError(f"{self.path}: exists and is not a Zarr store; it is not replaced",
                                  reason="not_a_store")

    def _commit(self):
        """Put a URL's store in place (a local one is staged with :mod:`gcdeform.io.atomic` instead)."""
        place = self._place
        old = None
        if place.exists():
            self._refuse_to_replace(self.force)
            # A folder cannot be renamed over a folder: move the old one aside first.
            old = place.sibling(f".{place.name}.old-{secrets.token_hex(4)}")
            place.move_to(old)
        try:
            self._tmp.move_to(place)
        except BaseException:
            if old is not None:
                old.move_to(place)
            raise
        if old is not None:
            with contextlib.suppress(OSError):
                old.remove()

    def _remove_tmp(self):
        if self._temp is not None:
            self._temp.remove()
            return
        with contextlib.suppress(Exception):
            self._tmp.remove()

    def abort(self):
        """Remove the temporary store; the target is left as it was."""
        if self._open:
            self._open = False
            self._remove_tmp()


# ------------------------------------------------------------------ reading


def _grid_indices(grid):
    """Every index of a grid of shape ``grid``, in C order, lazily (``np.ndindex`` builds every axis's
    range first: a MemoryError for an axis of 2**59 chunks)."""
    ix = [0] * len(grid)
    while True:
        yield tuple(ix)
        axis = len(grid) - 1
        while axis >= 0 and ix[axis] == grid[axis] - 1:
            ix[axis] = 0
            axis -= 1
        if axis < 0:
            return
        ix[axis] += 1


def _chunk_keys(arr):
    """The keys of all chunks of ``arr``, relative to the array (``"c/3/0"``), in row order.

    A generator: a damaged shape can claim billions of chunks, and the first
    missing one ends the search (:func:`_missing_chunk`) after at most as many
    keys as the store has files.
    """
    grid = [-(-s // c) for s, c in zip(arr.shape, arr.metadata.chunk_grid.chunk_shape, strict=True)]  # ceil
    if not grid:
        yield arr.metadata.encode_chunk_key(())
        return
    if 0 in grid:
        return
    # One chunk across every axis but the first (as this module writes them): chunk i is rows.
    rest = [0] * (len(grid) - 1)
    if any(g != 1 for g in grid[1:]):
        yield from (arr.metadata.encode_chunk_key(ix) for ix in _grid_indices(grid))
    else:
        yield from (arr.metadata.encode_chunk_key((i, *rest)) for i in range(grid[0]))


def _missing_chunk(name, arr, keys):
    """The first chunk of ``arr`` not in ``keys``, named (by its rows if a chunk spans the other axes)."""
    chunks = arr.metadata.chunk_grid.chunk_shape
    by_rows = len(arr.shape) > 0 and all(s <= c for s, c in zip(arr.shape[1:], chunks[1:], strict=True))
    for i, key in enumerate(_chunk_keys(arr)):
        if f"{name}/{key}" not in keys:
            return _chunk_name(name, i, _chunk_rows_of(arr), arr.shape[0]) if by_rows else f"{name} chunk {key}"
    return None
