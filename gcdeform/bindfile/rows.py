"""The one interface of a bind's ``phi`` or ``psi`` read lazily by rows, whichever file holds it.

:func:`gcdeform.bindfile.load` with ``lazy=True`` gives each as a
:class:`RowReader`: an ``.npz`` member (:class:`~gcdeform.bindfile.npz_reader.NpzRows`)
or a Zarr store's array (:class:`~gcdeform.bindfile.zarr_reader.ZarrRows`).
Both check every row they return against the file's checksums before it is
returned (``verify=True``); what differs between them is said by the
properties below, with the same meaning for both, so that a caller never asks
which file it reads.
"""

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class RowReader(Protocol):
    """A 2-d array on disk (``phi`` (N,V) or ``psi`` (N,T)), read by row ranges.

    ``name``, ``shape``, ``dtype``, ``ndim`` and ``len()`` are the array's;
    ``reader[a:b]`` reads rows ``a..b-1`` and ``np.asarray(reader)`` all of them.
    """

    name: str
    shape: tuple
    dtype: np.dtype
    ndim: int

    def __len__(self) -> int: ...

    def read(self, start: int, stop: int, out: np.ndarray | None = None, *, verify: bool = True) -> np.ndarray:
        """Rows ``[start, stop)`` as an array ``(stop - start, *shape[1:])``, into ``out`` when given
        (C-contiguous, this dtype and shape), each chunk they touch checked first.

        ``verify=False`` reads whole chunks (``start`` a multiple of :attr:`checksum_rows`, ``stop`` too or
        the last row) unchecked, only where :attr:`rot64_checked`: the caller sums their row checksums by
        chunk and passes them to :meth:`check_rot64` before it uses anything made of them
        (:class:`ValueError` elsewhere)."""
        ...

    @property
    def chunk_rows(self) -> int | None:
        """Rows per chunk of storage, which any read of one of its rows decodes whole (a store's chunks),
        or None where a read costs only the rows it reads (an ``.npz``: one ``pread``)."""
        ...

    @property
    def checksum_rows(self) -> int | None:
        """Rows per checksummed chunk: a read checks every chunk it touches whole, so reads of whole chunks
        check no row twice (an ``.npz``'s CRC-32C chunks; a store's chunks, each with its crc32c)."""
        ...

    @property
    def span_rows(self) -> int | None:
        """Rows per read that several threads may make at once, whole checksummed chunks each
        (:func:`gcdeform.streaming.positions_read`), or None where reads must come one at a time (a store:
        Zarr reads on its own event loop)."""
        ...

    @property
    def rot64_checked(self) -> bool:
        """Whether the file holds ROT64s of the checksummed chunks, so that whole chunks may be read with
        ``verify=False`` and checked by :meth:`check_rot64` (an ``.npz``'s float rows; never a store)."""
        ...

    def check_rot64(self, sums: np.ndarray, start: int, stop: int) -> None:
        """Compare the ROT64s of the whole chunks of rows ``start..stop`` with the file's: ``sums`` (K,)
        uint64, each chunk's sum of row checksums (:func:`gcdeform.bindfile.checksums.row_checksums`) of
        rows read with ``verify=False``; :class:`~gcdeform.errors.BindFileError` naming the rows if one
        differs, :class:`ValueError` if the file has no ROT64s."""
        ...
