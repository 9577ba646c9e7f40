"""Point sets: XYZ text and NumPy .npy arrays."""

import re

import numpy as np

from ..errors import MeshIOError
from . import npy
from ._common import Corrupt, Mesh, as_float64, check_file, drop_notes, float_format, positions
from .atomic import atomic_write


def read_xyz(path, data, merge):
    text = data.decode("utf-8", errors="replace")
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = re.split(r"[,\s]+", line)
        if len(parts) < 3:
            raise Corrupt(f"line {lineno} has fewer than 3 numbers")
        rows.append(parts[:3])
    if not rows:
        raise MeshIOError(f"{path}: contains no points")
    try:
        vertices = np.array(rows, dtype=np.float64)
    except ValueError:
        raise Corrupt("a line holds something that is not a number") from None
    return Mesh(vertices, np.zeros((0, 3), dtype=np.int64))


def _open_npy(path):
    """An open ``.npy`` file at its data, and its ``(shape, fortran, dtype)``, the header's claim checked
    against the file's size (:mod:`gcdeform.io.npy`: np.load would allocate the claim first)."""
    st = check_file(path)
    fh = open(path, "rb")
    try:
        shape, fortran, dtype = npy.read_header(fh)
        need, have = npy.data_bytes(shape, dtype), st.st_size - fh.tell()
        if need > have:
            raise npy.NpyError(f"its header claims shape {shape} of {dtype} ({need} "
                               f"bytes), but the file holds {have} bytes of data (truncated, or a bad header)")
    except npy.NpyError as exc:
        fh.close()
        raise _npy_error(path, exc) from None
    except BaseException:
        fh.close()
        raise
    return fh, (shape, fortran, dtype)


def _npy_error(path, exc):
    if isinstance(exc, npy.NpyObjectsError):
        return MeshIOError(f"{path}: holds Python objects, which are never loaded; expected an array of numbers")
    return MeshIOError(f"{path}: corrupt .npy file: {exc}")


def npy_header(path):
    """``(shape, dtype)`` from a ``.npy`` file's header, checked against the file's size."""
    fh, (shape, _fortran, dtype) = _open_npy(path)
    fh.close()
    return shape, dtype


def read_npy_array(path):
    """A ``.npy`` array of real numbers as float64; its header read once and checked first."""
    fh, (shape, fortran, dtype) = _open_npy(path)
    with fh:
        if dtype.kind not in "fiu":
            raise MeshIOError(f"{path}: expected an array of real numbers, got {dtype}")
        try:
            arr = npy.read_data(fh, shape, fortran, dtype)
        except npy.NpyError as exc:
            raise _npy_error(path, exc) from None
        except OSError as exc:
            raise MeshIOError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return as_float64(arr)


def read_npy(path, data, merge):
    arr = read_npy_array(path)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise MeshIOError(f"{path}: expected points of shape (N,3) or (N,2), got {arr.shape}")
    return Mesh(arr, np.zeros((0, 3), dtype=np.int64))


def write_xyz(path, d, float32, normals, notes):
    drop_notes(notes, path, "XYZ", faces=d.polygons if d.polygons is not None else (d.faces if len(d.faces) else None),
          uv=d.uv, colors=d.colors, quality=d.quality)
    f = float_format(float32)
    with atomic_write(path, "w") as fh:
        np.savetxt(fh, positions(d, float32), fmt=f"{f} {f} {f}")


def write_npy(path, d, float32, normals, notes):
    drop_notes(notes, path, "NPY", faces=d.polygons if d.polygons is not None else (d.faces if len(d.faces) else None),
          uv=d.uv, colors=d.colors, quality=d.quality)
    with atomic_write(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(positions(d, float32)), allow_pickle=False)
