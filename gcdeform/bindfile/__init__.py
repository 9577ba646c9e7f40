"""The bind file: coordinates and what applying them needs, stored as an ``.npz`` or a Zarr v3 store.

One module per concept:

================  ==============================================================================
module            what it owns
================  ==============================================================================
``schema``        the format: every member (:data:`~gcdeform.bindfile.schema.SCHEMA`), the version
                  rule, the checks of a file read against both
``record``        :class:`Bind`, the bind in memory; :func:`from_mesh`; the PLY records decoded
``storage``       :func:`load`, :func:`save`, :class:`BindWriter`, :func:`is_store`, :func:`size_bytes`
``rows``          :class:`RowReader`, the one interface of ``phi``/``psi`` read lazily by rows
``checksums``     every checksum of a bind file: CRC-32C and ROT64 by chunk, a store's attributes',
                  the mesh and cage hashes (:func:`array_hash`)
``npz_writer``    the ``.npz`` written by row blocks (a zip64 writer of its own)
``npz_reader``    the ``.npz`` read: :class:`~gcdeform.bindfile.npz_reader.NpzRows` by ``pread``
``zarr_writer``   the Zarr v3 store written by row chunks (a folder or fsspec URL)
``zarr_reader``   the Zarr v3 store read: :class:`~gcdeform.bindfile.zarr_reader.ZarrRows`
================  ==============================================================================

Writes go through :mod:`gcdeform.io.atomic` (a temporary name, then a rename),
as every output of gcdeform does; the ``.npy`` format of the ``.npz``'s
members is read by :mod:`gcdeform.io.npy`, shared with the point-set reader.
"""

from .checksums import array_hash
from .record import Bind, face_record, from_mesh, vertex_record
from .rows import RowReader
from .schema import CHECKSUMS, FORMAT_VERSION, REQUIRED, ROT64, SCHEMA
from .storage import BindWriter, is_store, load, save, size_bytes

__all__ = [
    "Bind", "BindWriter", "CHECKSUMS", "FORMAT_VERSION", "REQUIRED", "ROT64", "RowReader", "SCHEMA", "array_hash",
    "face_record", "from_mesh", "is_store", "load", "save", "size_bytes", "vertex_record",
]
