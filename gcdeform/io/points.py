"""Point sets: XYZ text and NumPy .npy arrays."""

import re

import numpy as np

from ..errors import MeshIOError
from ._common import Corrupt, Mesh, check_file, drop_notes, float_format, one_line, positions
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


def read_npy_array(path):
    check_file(path)
    with open(path, "rb") as fh:
        magic = fh.read(6)
    if magic != b"\x93NUMPY":  # np.load would try to unpickle anything else
        raise MeshIOError(f"{path}: not a valid .npy array file")
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as exc:
        if "pickle" in str(exc):
            raise MeshIOError(f"{path}: holds Python objects, which are never loaded; expected an array of "
                              "numbers") from None
        raise MeshIOError(f"{path}: corrupt .npy file: {one_line(exc)}") from None
    except Exception as exc:
        raise MeshIOError(f"{path}: corrupt .npy file: {one_line(exc)}") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise MeshIOError(f"{path}: expected an array of real numbers, got {getattr(arr, 'dtype', type(arr))}")
    return arr.astype(np.float64)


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
