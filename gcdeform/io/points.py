"""Point sets: XYZ text and NumPy .npy arrays."""

import contextlib
import re
import tokenize
import warnings

import numpy as np

from ..errors import MeshIOError
from ._common import Corrupt, Mesh, as_float64, check_file, drop_notes, float_format, one_line, positions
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


def npy_header(path):
    """``(shape, dtype, data_offset)`` from a ``.npy`` file's header, checked against the file's size.

    np.load allocates the array the header describes before it reads the data,
    so a header claiming ``(10**12, 3)`` in a 100-byte file would ask for
    terabytes (and a smaller false claim would take the memory and time of a
    real one) before failing: the claim is checked against the bytes there are.
    """
    st = check_file(path)
    with open(path, "rb") as fh:
        if fh.read(6) != b"\x93NUMPY":  # np.load would try to unpickle anything else
            raise MeshIOError(f"{path}: not a valid .npy array file")
        fh.seek(0)
        try:
            version = np.lib.format.read_magic(fh)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            with _header_parser_quiet():
                shape, _fortran, dtype = read(fh, max_header_size=1 << 16)
        except (ValueError, SyntaxError, TypeError, OverflowError, tokenize.TokenError) as exc:
            # numpy parses the header dict with Python's tokenizer (an unclosed bracket: TokenError)
            raise MeshIOError(f"{path}: corrupt .npy file: {one_line(exc)}") from None
        offset = fh.tell()
    if dtype.hasobject:
        raise MeshIOError(f"{path}: holds Python objects, which are never loaded; expected an array of numbers")
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if need > st.st_size - offset:
        raise MeshIOError(f"{path}: corrupt .npy file: its header claims shape {shape} of {dtype} ({need} bytes), "
                          f"but the file holds {st.st_size - offset} bytes of data (truncated, or a bad header)")
    return shape, dtype, offset


@contextlib.contextmanager
def _header_parser_quiet():
    """numpy parses a ``.npy`` header dict with ``ast.literal_eval``, and retries a failure as a Python 2 file:
    a header with ``'\\@'`` in it warns "invalid escape sequence" (SyntaxWarning or DeprecationWarning), the
    retry "created on Python 2" (UserWarning). Neither is a defect of what is read: the dict numpy then returns
    is checked (:func:`npy_header`), so these warnings are kept off stderr."""
    with warnings.catch_warnings():
        for category in (SyntaxWarning, DeprecationWarning):
            warnings.filterwarnings("ignore", "invalid escape sequence", category)
        warnings.filterwarnings("ignore", ".*created on Python 2", UserWarning)
        yield


def read_npy_array(path):
    """A ``.npy`` array of real numbers as float64, its header checked first (:func:`npy_header`)."""
    npy_header(path)
    try:
        with _header_parser_quiet():  # np.load parses the header again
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
