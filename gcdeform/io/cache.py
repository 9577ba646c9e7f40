"""Point caches: a fixed vertex list's positions, frame after frame, in one file.

A point cache holds no topology (PC2, MDD) or holds it once (USD), then the
positions of every vertex per frame. Both directions go a frame block at a time:
:class:`PointCacheWriter` appends blocks of frames to a file whose size is known
from its header, and :func:`read_point_cache` maps a file's frames into memory
without reading the rest.

=======  ==========================================================================
format   layout (every number 4 bytes)
=======  ==========================================================================
.pc2     ``b"POINTCACHE2\\0"``, int32 version (1), int32 points, float32 start
         frame, float32 sample rate (frames between samples), int32 samples;
         then samples × points × xyz float32, all little-endian. Frame k is
         at ``start + k * rate``.
.mdd     int32 frames, int32 points, frames × float32 time (seconds); then
         frames × points × xyz float32, all big-endian.
=======  ==========================================================================

gcdeform writes frame k of K at time k / fps: a PC2 with start 0 and rate 1
(frame numbers, as the glTF animation's), an MDD with times k / fps.

>>> import numpy as np, os, tempfile
>>> path = os.path.join(tempfile.mkdtemp(), "a.pc2")
>>> frames = np.arange(24.0).reshape(2, 4, 3)
>>> with PointCacheWriter(path, points=4, frames=2) as w:
...     w.write(frames)
>>> c = read_point_cache(path)
>>> c.positions.shape, c.frames.tolist(), bool((c.positions == frames).all())
((2, 4, 3), [0.0, 1.0], True)
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import MeshIOError
from .atomic import atomic_write

PC2_MAGIC = b"POINTCACHE2\0"
_PC2_HEADER = np.dtype([("magic", "S12"), ("version", "<i4"), ("points", "<i4"), ("start", "<f4"),
                        ("rate", "<f4"), ("samples", "<i4")])
_MDD_HEADER = np.dtype([("frames", ">i4"), ("points", ">i4")])
#: The point-cache formats by extension (USD through :mod:`gcdeform.io.usd`).
CACHE_FORMATS = (".pc2", ".mdd")


def cache_format(path):
    """``"pc2"`` or ``"mdd"`` for a point-cache file name, else None."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    return ext[1:] if ext in CACHE_FORMATS else None


@dataclass
class PointCache:
    """Frames read from a point cache.

    Attributes
    ----------
    positions : (K, N, 3) float32 array
        The frames' positions, as stored (read-only, mapped from the file).
    frames : (K,) float array
        Each frame's number (PC2: start + k × rate) or time in seconds (MDD).
    unit : {"frame", "s"}
        What ``frames`` counts.
    index : (K,) int array
        Each frame's place in the file (0 is the first), as a frame range counts.
    """

    positions: np.ndarray
    frames: np.ndarray
    unit: str
    index: np.ndarray


class PointCacheWriter:
    """Write a PC2 or MDD file frame block by frame block, atomically.

    A context manager: the header goes first (the frame count is given), each
    :meth:`write` appends a block of consecutive frames, converted to float32
    (little-endian for PC2, big-endian for MDD) one frame at a time, and the
    file appears under its name only when every frame is in
    (:func:`gcdeform.io.atomic.atomic_write`); a failure or too few frames
    leave nothing.

    Parameters
    ----------
    path : path
        ``*.pc2`` or ``*.mdd``.
    points, frames : int
        Vertices per frame, and how many frames will be written.
    fps : float
        Frames per second: the MDD's times are k / fps (a PC2 counts frames).
    start : float
        The first frame's number (PC2's start frame; MDD's first time is start / fps).

    Examples
    --------
    >>> import numpy as np, os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "a.mdd")
    >>> with PointCacheWriter(path, points=2, frames=3, fps=30) as w:
    ...     w.write(np.zeros((1, 2, 3)))
    ...     w.write(np.ones((2, 2, 3)))
    >>> (read_point_cache(path).frames * 30).round(5).tolist()  # float32 times, k / 30 s
    [0.0, 1.0, 2.0]
    """

    def __init__(self, path, *, points, frames, fps=24.0, start=0.0):
        self.path, self.points, self.frames = os.fspath(path), int(points), int(frames)
        self.format = cache_format(self.path)
        if self.format is None:
            raise MeshIOError(f"{self.path}: a point cache is written as .pc2 or .mdd")
        if self.points < 1 or self.frames < 1 or max(self.points, self.frames) >= 2**31:
            raise MeshIOError(f"{self.path}: a point cache holds 1 to 2^31-1 points and frames, "
                              f"got {self.points} points, {self.frames} frames")
        self.fps, self.start, self.written = float(fps), float(start), 0
        self._dtype = np.dtype("<f4" if self.format == "pc2" else ">f4")
        self._ctx = self._fh = self._bufs = None

    def header(self):
        """The bytes before the first frame."""
        if self.format == "pc2":
            return np.array((PC2_MAGIC, 1, self.points, self.start, 1.0, self.frames), dtype=_PC2_HEADER).tobytes()
        times = (self.start + np.arange(self.frames)) / self.fps
        return np.array((self.frames, self.points), dtype=_MDD_HEADER).tobytes() + times.astype(">f4").tobytes()

    def __enter__(self):
        self._ctx = atomic_write(self.path, "wb")
        self._fh = self._ctx.__enter__()
        try:
            self._fh.write(self.header())
        except BaseException as exc:
            self._ctx.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def write(self, positions):
        """Append frames: ``positions`` (g, N, 3) or (N, 3), any real dtype."""
        block = np.asarray(positions)
        block = block[None] if block.ndim == 2 else block
        if block.shape[1:] != (self.points, 3):
            raise ValueError(f"{self.path}: frames of shape {block.shape[1:]}, the cache holds ({self.points}, 3)")
        if self.written + len(block) > self.frames:
            raise ValueError(f"{self.path}: more than the {self.frames} frames announced")
        for f in block:  # two buffers: a frame is cast into one while the other is written (the GIL let go)
            if self._bufs is None:
                from concurrent.futures import ThreadPoolExecutor

                self._bufs = [np.empty((self.points, 3), dtype=self._dtype) for _ in range(2)]
                self._pending, self._pool = [None, None], ThreadPoolExecutor(1, thread_name_prefix="gcdeform-cache")
            k = self.written % 2
            if self._pending[k] is not None:
                self._pending[k].result()
            self._bufs[k][...] = f
            self._pending[k] = self._pool.submit(self._fh.write, memoryview(self._bufs[k]).cast("B"))
            self.written += 1

    def _drain(self):
        """Wait for the writes in flight; the first one's error, if any, is raised."""
        if self._bufs is None:
            return
        try:
            for p in self._pending:
                if p is not None:
                    p.result()
        finally:
            self._pool.shutdown()
            self._bufs = None

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            try:
                self._drain()
            except BaseException:  # noqa: S110 - the first error is the one that goes on
                pass
            return self._ctx.__exit__(exc_type, exc, tb)
        try:
            self._drain()
            if self.written != self.frames:
                raise ValueError(f"{self.path}: {self.written} of the {self.frames} frames announced were written")
        except BaseException as e:
            self._ctx.__exit__(type(e), e, e.__traceback__)
            raise
        return self._ctx.__exit__(None, None, None)


def _mapped(path, offset, shape, dtype):
    if int(np.prod(shape)) == 0:
        return np.empty(shape, dtype=dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape)


def read_point_cache(path, frame_range=None):
    """A PC2 or MDD file's frames, mapped from the file.

    Parameters
    ----------
    path : path
        ``*.pc2`` or ``*.mdd``.
    frame_range : slice, optional
        Which frames, by position in the file (0 is the first), e.g. ``slice(10, None, 2)``.

    Returns
    -------
    PointCache

    Raises
    ------
    MeshIOError
        One line naming the file: a missing file, a bad header, a size that is not the header's.
    """
    p = os.fspath(path)
    fmt = cache_format(p)
    if fmt is None:
        raise MeshIOError(f"{p}: a point cache is read from .pc2 or .mdd")
    try:
        size = os.path.getsize(p)
        with open(p, "rb") as fh:
            head = fh.read(_PC2_HEADER.itemsize if fmt == "pc2" else _MDD_HEADER.itemsize)
            if fmt == "pc2":
                if len(head) < _PC2_HEADER.itemsize or not head.startswith(PC2_MAGIC):
                    raise MeshIOError(f"{p}: not a PC2 file (no POINTCACHE2 header)")
                h = np.frombuffer(head, dtype=_PC2_HEADER)[0]
                k, n, offset = int(h["samples"]), int(h["points"]), _PC2_HEADER.itemsize
                start, rate = float(h["start"]), float(h["rate"])
            else:
                if head + fh.read(4) == PC2_MAGIC[:12]:
                    raise MeshIOError(f"{p}: is a PC2 file (a POINTCACHE2 header), not an MDD; name it .pc2")
                fh.seek(len(head))
                if len(head) < _MDD_HEADER.itemsize:
                    raise MeshIOError(f"{p}: not an MDD file (shorter than its header)")
                h = np.frombuffer(head, dtype=_MDD_HEADER)[0]
                k, n, offset = int(h["frames"]), int(h["points"]), _MDD_HEADER.itemsize + 4 * max(int(h["frames"]), 0)
            if k < 1 or n < 1:
                raise MeshIOError(f"{p}: header gives {k} frames of {n} points; a cache needs at least one of each")
            if size != offset + 12 * k * n:
                what = "truncated" if size < offset + 12 * k * n else "bytes after its last frame"
                raise MeshIOError(f"{p}: {size:,} bytes, but its header gives {k:,} frames of {n:,} points "
                                  f"({offset + 12 * k * n:,} bytes): {what}, or not a {fmt.upper()} file")
            if fmt == "pc2":
                if not (np.isfinite(start) and np.isfinite(rate) and rate > 0):
                    raise MeshIOError(f"{p}: PC2 header has start frame {start} and sample rate {rate}")
                frames = start + rate * np.arange(k)
            else:
                frames = np.frombuffer(fh.read(4 * k), dtype=">f4").astype(np.float64)
        positions = _mapped(p, offset, (k, n, 3), "<f4" if fmt == "pc2" else ">f4")
    except OSError as e:
        raise MeshIOError(f"{p}: cannot read ({e.strerror or e})") from None
    index = np.arange(k)
    if frame_range is not None:
        positions, frames, index = positions[frame_range], frames[frame_range], index[frame_range]
    return PointCache(positions=positions, frames=frames, unit="frame" if fmt == "pc2" else "s", index=index)
