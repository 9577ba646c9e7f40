"""The ``.npy`` format read by parts: a header parsed once and checked, then the data read into place.

One reader for the three places that meet ``.npy`` bytes: the point-set
reader (``points.npy``), a bind file's members loaded whole
(:func:`gcdeform.bindfile.npz_reader.open_npz`) and its members read by rows
(:class:`~gcdeform.bindfile.npz_reader.NpzRows`). Each turns :class:`NpyError`
into its own error, naming its file (and member).

Why not ``np.load``: it allocates what the header claims before reading, so
a header claiming ``(10**12, 3)`` in a 100-byte file asks for terabytes. Here
the caller compares the claim (:func:`data_bytes`) with the bytes there are
first, and the data are read straight into the array (no second copy).
"""

import contextlib
import math
import tokenize
import warnings

import numpy as np

MAGIC = b"\x93NUMPY"

#: Far above any header numpy writes (a few hundred bytes for a few fields), far below harm.
MAX_HEADER = 1 << 16


class NpyError(ValueError):
    """A ``.npy`` header or data that cannot be read: one line, for the caller to put after its file's name."""


class NpyObjectsError(NpyError):
    """A ``.npy`` of Python objects: loading it would mean unpickling, which is never done."""


def read_header(fh):
    """``(shape, fortran_order, dtype)`` of the ``.npy`` whose file object ``fh`` is at its first byte;
    ``fh`` is left at the first data byte (``fh.read(n)`` is all it needs).

    Format versions 1.0 and 2.0 (all numpy writes for numeric arrays); object
    dtypes are refused (loading them means unpickling).

    >>> import io
    >>> buf = io.BytesIO(); np.save(buf, np.zeros((2, 3), np.float32)); _ = buf.seek(0)
    >>> read_header(buf)
    ((2, 3), False, dtype('float32'))
    """
    if fh.read(len(MAGIC)) != MAGIC:  # np.load would try to unpickle anything else
        raise NpyError("no NUMPY magic")
    version = tuple(fh.read(2))
    if version not in ((1, 0), (2, 0)):
        raise NpyError(f"format version {'.'.join(map(str, version)) or '?'} is not read")
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    try:
        with _parser_quiet():
            shape, fortran, dtype = read(fh, max_header_size=MAX_HEADER)
    except (ValueError, SyntaxError, TypeError, OverflowError, tokenize.TokenError) as exc:
        # numpy parses the header dict with Python's tokenizer (an unclosed bracket: TokenError)
        raise NpyError(f"bad header: {_first_line(exc)}") from None
    if dtype.hasobject:
        raise NpyObjectsError("pickled objects, which are never loaded")
    if any(s < 0 for s in shape):
        raise NpyError(f"bad header: shape {shape} has a negative size")
    if math.prod(s for s in shape if s) * dtype.itemsize >= 2**63:  # numpy cannot index it, even with no data
        raise NpyError(f"bad header: shape {shape} is too large for any array")
    return shape, fortran, dtype


def data_bytes(shape, dtype):
    """The data bytes a header claims (a Python int: no overflow, however absurd the claim)."""
    return math.prod(int(s) for s in shape) * dtype.itemsize


def read_data(fh, shape, fortran, dtype):
    """The array ``read_header`` described, read from ``fh`` (at the data) straight into its memory.

    Raises :class:`NpyError` when ``fh`` ends first. Check :func:`data_bytes`
    against the bytes there are before calling: this allocates the claim.
    """
    a = np.empty(math.prod(shape), dtype)
    view, got = memoryview(a.view(np.uint8)), 0
    while got < len(view):
        n = fh.readinto(view[got:])
        if not n:
            raise NpyError(f"truncated: {got} of {len(view)} data bytes")
        got += n
    return a.reshape(shape[::-1]).transpose() if fortran else a.reshape(shape)


@contextlib.contextmanager
def _parser_quiet():
    """numpy parses a header dict with ``ast.literal_eval`` (compiling it: a bad header warns SyntaxWarning
    "invalid escape sequence" or "invalid decimal literal", or DeprecationWarning) and retries a failure as
    a Python 2 file (UserWarning "created on Python 2"). None is a defect of what is read (the dict numpy
    returns is checked, a failure is one NpyError), so none reaches stderr."""
    with warnings.catch_warnings():
        for category in (SyntaxWarning, DeprecationWarning):
            warnings.simplefilter("ignore", category)
        warnings.filterwarnings("ignore", ".*created on Python 2", UserWarning)
        yield


def _first_line(exc):
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
