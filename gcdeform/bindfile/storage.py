"""A bind to and from a path: :func:`load`, :func:`save`, :class:`BindWriter`; ``.npz`` or ``.zarr`` by the name.

The format is :mod:`gcdeform.bindfile.schema`'s; the ``.npz`` is written by
:mod:`~gcdeform.bindfile.npz_writer` and read by :mod:`~gcdeform.bindfile.npz_reader`,
the store by :mod:`~gcdeform.bindfile.zarr_writer` and :mod:`~gcdeform.bindfile.zarr_reader`.
"""

import contextlib
import os

import numpy as np

from ..errors import BindFileError, MeshIOError
from .checksums import bind_checksum_rows, check_loaded_chunks, chunk_crc32c, chunk_rot64
from .record import Bind
from .schema import (
    ATTRIBUTES,
    CAGE,
    CHECKSUMS,
    LOCATION,
    REQUIRED,
    ROT64,
    SCHEMA,
    STORE_CHECKSUMS,
    check_schema,
    validate,
)
from .zarr_writer import is_zarr_path


def save(path_or_file, bind):
    """Write ``bind`` (uncompressed .npz), all in memory, to a path or an open binary file,
    with the chunk checksums of phi and psi (as :class:`BindWriter` writes them)."""
    arrays = bind.arrays()
    phi, psi = np.ascontiguousarray(arrays["phi"]), np.ascontiguousarray(arrays["psi"])
    rows = bind_checksum_rows((phi.shape[1], psi.shape[1]), phi.dtype)
    arrays.update(phi=phi, psi=psi, crc32c_rows=np.int64(rows), phi_crc32c=chunk_crc32c(phi, rows),
                  psi_crc32c=chunk_crc32c(psi, rows), phi_rot64=chunk_rot64(phi, rows),
                  psi_rot64=chunk_rot64(psi, rows))
    np.savez(path_or_file, **arrays)


def is_store(path):
    """Whether ``path`` names a Zarr bind store (a folder or URL ending in ``.zarr``) rather than an .npz."""
    return is_zarr_path(os.fspath(path))


def size_bytes(path):
    """Bytes on disk of a bind file, or of every object of a store."""
    if not is_store(path):
        return os.path.getsize(path)
    import fsspec

    fs, root = fsspec.core.url_to_fs(os.fspath(path))
    return int(fs.du(root, total=True))


class BindWriter:
    """Write a bind file whose coordinates arrive in row chunks: ``.npz`` or ``.zarr`` by the name.

    ``BindWriter(path, n, (V, T), dtype, chunk_rows)`` reserves ``phi`` (n,V) and
    ``psi`` (n,T); :meth:`write_rows` takes each chunk (in order for an .npz,
    at multiples of ``chunk_rows`` in any order for a store);
    :meth:`finish` adds the rest of the bind (a :class:`Bind` whose phi/psi are
    ignored) and commits. Used as a context manager, an exception leaves no
    file (a temporary name, then a rename, for both).

    Examples
    --------
    >>> import numpy as np, tempfile, os, gcdeform
    >>> from gcdeform import bindfile
    >>> v, f = gcdeform.unit_cube()
    >>> x = np.array([[0.5, 0.5, 0.5], [0.2, 0.3, 0.4], [0.7, 0.6, 0.5]])
    >>> phi, psi = gcdeform.green_coordinates(x, v, f)
    >>> path = os.path.join(tempfile.mkdtemp(), "b.npz")
    >>> with bindfile.BindWriter(path, 3, (8, 12), np.float64, chunk_rows=2) as w:
    ...     w.write_rows(0, phi[:2], psi[:2]); w.write_rows(2, phi[2:], psi[2:])
    ...     w.finish(bindfile.Bind(None, None, x, np.zeros((0, 3), int), v, f))
    >>> b = bindfile.load(path, lazy=True)
    >>> bool(np.array_equal(b.rows(1, 3)[0], phi[1:3]))
    True
    """

    def __init__(self, path, n, columns, dtype, chunk_rows, *, force=True):
        self.path, self.n, self.columns, self.dtype = os.fspath(path), int(n), tuple(columns), np.dtype(dtype)
        self.chunk_rows = max(1, int(chunk_rows))
        self._stack = contextlib.ExitStack()
        if is_store(self.path):
            from .zarr_writer import ZarrStoreWriter

            self._w = self._stack.enter_context(ZarrStoreWriter(self.path, force=force))
        else:
            from ..io.atomic import atomic_write
            from .npz_writer import NpzStreamWriter

            fh = self._stack.enter_context(atomic_write(self.path, "wb", replace=force))
            self._w = self._stack.enter_context(NpzStreamWriter(fh))
        # a store's chunks carry Zarr's crc32c; an .npz's phi/psi get CRC-32Cs by chunks of ~1 MB
        chunking = {"chunk_rows": self.chunk_rows} if is_store(self.path) else {
            "checksum_rows": bind_checksum_rows(self.columns, self.dtype)}
        for name, cols in zip(("phi", "psi"), self.columns, strict=True):
            self._w.create(name, (self.n, cols), self.dtype, **chunking)

    @property
    def target(self):
        """Where a store is being written (its temporary name): cluster workers write chunks there."""
        return getattr(self._w, "target", None)

    def write_rows(self, start, phi, psi):
        self._w.write_rows("phi", start, phi)
        self._w.write_rows("psi", start, psi)

    def finish(self, bind):
        """Write everything but phi/psi from ``bind``."""
        for key, value in bind.arrays().items():
            if key not in ("phi", "psi"):
                self._w.put(key, value)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._stack.__exit__(*exc)


def _open(path, lazy):
    """name -> array (or row array for phi/psi when lazy) of a bind file or store."""
    if is_store(path):
        from .zarr_reader import open_zarr

        return open_zarr(path, lazy=("phi", "psi") if lazy else ())
    from ..io._common import require_regular_file
    from .npz_reader import open_npz

    try:
        require_regular_file(path)  # a FIFO would block open(), /dev/zero read without end
    except MeshIOError as e:
        raise BindFileError(str(e)) from None
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":  # every .npz is a zip archive
        raise BindFileError(f"{path}: not a gcdeform bind file (the .npz that binding writes)")
    return open_npz(path, lazy=("phi", "psi") if lazy else ())


def load(path, *, lazy=False):
    """Read and validate a bind file (.npz) or store (.zarr); raises :class:`BindFileError` with one line.

    ``lazy=True`` leaves ``phi`` and ``psi`` on disk, read by rows
    (:meth:`Bind.rows`), each chunk checked against its checksum before it
    is used: nothing the size of the coordinates is loaded. Every member is
    checked against :data:`SCHEMA` and its relations to the others.
    """
    path = os.fspath(path)
    try:
        z = _open(path, lazy)
    except BindFileError:
        raise
    except FileNotFoundError:
        raise BindFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise BindFileError(f"{path}: is a directory") from None
    except PermissionError:
        raise BindFileError(f"{path}: permission denied") from None
    except OSError as e:
        raise BindFileError(f"{path}: cannot be read ({e.strerror or type(e).__name__})") from None
    missing = [k for k in REQUIRED + (STORE_CHECKSUMS if is_store(path) else CHECKSUMS + ROT64) if k not in z]
    if missing:
        raise BindFileError(f"{path}: not a gcdeform bind file (missing {', '.join(missing)})")
    data = {k: v for k, v in z.items() if k in SCHEMA}
    sizes = check_schema(path, data)
    b = Bind(
        phi=data["phi"], psi=data["psi"], mesh_vertices=data["mesh_vertices"],
        mesh_faces=data["mesh_faces"], cage_vertices=data["cage_vertices"],
        cage_faces=data["cage_faces"], kind=str(data["kind"]),
        mesh_source=str(data.get("mesh_source", "")), cage_source=str(data.get("cage_source", "")),
        version=str(data.get("version", "")),
        extra={k: data[k] for k in ATTRIBUTES + LOCATION + CAGE if k in data}, path=path,
    )
    validate(path, b, data, int(data["format_version"]), sizes)
    check_loaded_chunks(path, data)  # after the structure, whose errors say more
    return b
