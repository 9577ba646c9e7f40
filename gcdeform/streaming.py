"""Streaming: coordinates, deformed positions and distortion, point chunk by point chunk.

The loops behind ``bind``, ``apply``, ``deform`` and ``report``. Each works on
chunks of points (rows) and on one group of poses at a time, so that memory
is bounded by the budget (:mod:`gcdeform.budget`), not by the mesh:

- :func:`bind_chunks` computes coordinates a chunk at a time (a
  :class:`gcdeform.binders.Binder`, buffers reused) and hands each chunk to
  a sink (a bind file writer, or a deformation);
- :func:`positions` applies a pose group to coordinates that come in chunks
  from any source (a bind file read lazily, or :func:`bind_chunks`);
- :func:`distortion_chunks` computes the Jacobians' metrics chunk by chunk.

Nothing here reads or writes files; the pipeline (:mod:`gcdeform.pipeline`)
wires these to them.
"""

import numpy as np

from .budget import ranges


class Locations:
    """Where each bound point lies, filled chunk by chunk: (N,) ``on_surface``, ``exterior``, ``exit_face``."""

    def __init__(self, n):
        self.arrays = dict(on_surface=np.zeros(n, bool), exterior=np.zeros(n, bool),
                           exit_face=np.full(n, -1, dtype=np.int64))

    def add(self, start, where):
        for k, a in self.arrays.items():
            a[start:start + len(where[k])] = where[k]

    def __getitem__(self, key):
        return self.arrays[key]


def bind_chunks(binder, points, rows, where=None, progress=None):
    """Yield ``(start, stop, phi, psi)`` for chunks of ``rows`` points, filling ``where`` (:class:`Locations`).

    ``phi``/``psi`` are the binder's reused buffers, its sets in turn
    (:meth:`~gcdeform.binders.Binder.reserve`): with one set, consume them
    before the next step; with two, before the step after (a
    :class:`WriteBehind` writes a chunk while the next is computed). Points
    outside the cage without exit faces are named all at once, after the last
    chunk, by the binder's :class:`~gcdeform.errors.PointsOutsideCageError`
    (the chunks are still computed: the winding number comes with the
    coordinates).
    """
    n = len(points)
    where = Locations(n) if where is None else where
    sets = max(1, binder.sets)
    for i, (s, e) in enumerate(ranges(n, rows)):
        phi, psi, w = binder(points[s:e], slot=i % sets)
        where.add(s, w)
        yield s, e, phi, psi
        if progress is not None:
            progress(e)
    binder.raise_outside(points, np.flatnonzero(where["exterior"]))


class WriteBehind:
    """Run one write at a time in a thread of its own, beside the caller's computing.

    ``behind(fn, *args)`` waits for the previous write (re-raising its error),
    then starts ``fn(*args)``: a write may still run while the caller computes
    the next chunk, never two at once, and in order. Leaving the ``with``
    waits for the last one; if the body raised, a write's error does not
    replace the body's. The kernels release the GIL (``nogil``), so a chunk's
    disk write, page faults and checksums overlap the next chunk's kernel; the
    write pays only for what is left when that kernel is done.

    >>> out = []
    >>> with WriteBehind() as behind:
    ...     for i in range(3):
    ...         behind(out.append, i)
    >>> out
    [0, 1, 2]
    """

    def __enter__(self):
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(1, thread_name_prefix="gcdeform-write")
        self._pending = None
        return self

    def __call__(self, fn, *args):
        self.wait()
        self._pending = self._pool.submit(fn, *args)

    def wait(self):
        """Wait for the write in flight, if any; re-raise its error."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def __exit__(self, kind, error, tb):
        try:
            if kind is None:
                self.wait()
            elif self._pending is not None:
                self._pending.exception()  # wait, but keep the body's error
        finally:
            self._pool.shutdown(wait=True)
        return False


def positions(chunks, n, rest_vertices, deformed, faces, *, dtype=np.float64, split=None, explain=None, plain=False):
    """Deformed positions (K, n, d) of a pose group from coordinates that come in chunks.

    ``chunks``: iterable of ``(start, stop, phi, psi)``; ``deformed`` (K,V,d);
    ``split`` that of a cage with polygons (:mod:`gcdeform.polygons`).
    One product per chunk for all K poses
    (:func:`gcdeform.deformation.apply_rows`), in the coordinates' dtype;
    each chunk's positions checked finite (:func:`check_positions`, with ``explain``); ``plain``: by
    numpy (a small job: nothing compiled).
    """
    from .deformation import apply_rows, pose_matrix

    stack = np.asarray(deformed, dtype=np.float64)
    k, _, d = stack.shape
    matrix, shift = pose_matrix(rest_vertices, stack, faces, dtype=dtype, split=split)
    out = np.empty((n, k * d))
    for s, e, phi, psi in chunks:
        apply_rows(phi, psi, matrix, shift, out[s:e], plain=plain)
        check_positions(out[s:e], s, phi, psi, explain)
    return out.reshape(n, k, d).transpose(1, 0, 2)


def positions_read(read, n, columns, span, rest_vertices, deformed, faces, *, dtype=np.float64, split=None,
                   explain=None, threads=None, verify=None, chunk_rows=None, plain=False):
    """:func:`positions` for coordinates that ``read(start, stop, bufs) -> (phi, psi)`` gives (rows
    ``start:stop`` into ``bufs``, a pair of arrays of ``columns = (V, T)`` columns and ``dtype``), safe to
    call from several threads at once.

    Each of ``threads`` threads (default: one per numba thread) takes every
    ``threads``-th span of ``span`` rows, reads it into buffers of its own,
    applies the pose group to it in the same thread
    (:func:`gcdeform.deformation.row_applier`: no GIL)
    while it is still in the CPU's cache, and checks it
    (:func:`check_positions`). A span of a bind file is a run of whole
    checksummed chunks (:data:`gcdeform.constants.APPLY_SPAN_BYTES`): read,
    checked and multiplied by the thread that holds it. With ``verify``, the
    rows are read unchecked and the kernel adds their row checksums
    (:mod:`gcdeform.bindfile.checksums`) to their chunks' (of ``chunk_rows``,
    which spans are made of) in the product's pass: ``verify(sums, start,
    stop)`` (sums (2, K) uint64, of phi and psi) compares the chunks of rows
    start..stop with the file's, once for all rows when the threads are done,
    before the positions are returned (and for a span whose positions are not
    finite, before that error: a damaged chunk says so). ``plain``: the product and
    the checksums by numpy (:func:`gcdeform.deformation.row_applier`). For few columns only
    (K*d <= ``ROW_KERNEL_COLUMNS``). The first error a thread meets stops the
    others after their current span, and is raised.
    """
    import threading
    from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

    from .deformation import pose_matrix, row_applier
    from .plain import thread_count

    stack = np.asarray(deformed, dtype=np.float64)
    k, _, d = stack.shape
    apply = row_applier(*pose_matrix(rest_vertices, stack, faces, dtype=dtype, split=split), plain=plain)
    out = np.empty((n, k * d))
    spans = list(ranges(n, span))
    threads = max(1, min(threads or thread_count(), len(spans)))
    stop = threading.Event()
    sums = None if verify is None else np.zeros((2, -(-n // chunk_rows)), np.uint64)

    def work(t):
        bufs = tuple(np.empty((min(span, n), c), dtype=dtype) for c in columns)
        for s, e in spans[t::threads]:
            if stop.is_set():
                return
            phi, psi = read(s, e, (bufs[0][:e - s], bufs[1][:e - s]))
            if sums is None:
                apply(phi, psi, out[s:e])
            else:
                apply(phi, psi, out[s:e], sums, s, chunk_rows)  # each chunk in one thread's span: no race
            try:
                check_positions(out[s:e], s, phi, psi, explain)
            except Exception:
                if sums is not None:
                    verify(sums, s, e)
                raise

    with ThreadPoolExecutor(threads, thread_name_prefix="gcdeform-apply") as pool:
        futures = [pool.submit(work, t) for t in range(threads)]
        try:
            wait(futures, return_when=FIRST_EXCEPTION)  # not in order: a later thread's error stops the rest
        finally:
            stop.set()
        for f in futures:
            f.result()  # re-raises a thread's error
    if sums is not None:
        verify(sums, 0, n)
    return out.reshape(n, k, d).transpose(1, 0, 2)


def check_positions(block, start, phi, psi, explain=None):
    """Raise unless every deformed position in ``block`` (c, K*d), of rows ``start``.., is finite.

    NaN and inf coefficients give NaN or inf products (the apply kernels' fast
    math keeps NaN semantics, and ``inf * 0`` is NaN), so finite positions
    prove ``phi`` (c,V) and ``psi`` (c,T) finite too, for a scan of K*d numbers
    per row instead of V+T. Otherwise, when the coefficients of those rows are
    at fault, ``explain(start, phi, psi)`` raises the error that names their
    source (:meth:`gcdeform.bindfile.Bind.check_finite`); else (or without
    ``explain``) a :class:`~gcdeform.errors.PoseError`: the pose's positions
    overflow float64.
    """
    if np.isfinite(block).all():
        return
    from .errors import GcdeformError, PoseError

    bad = np.flatnonzero(~np.isfinite(block).all(axis=1))
    wrong = ~(np.isfinite(phi[bad]).all(axis=1) & np.isfinite(psi[bad]).all(axis=1))
    if wrong.any():
        if explain is not None:
            explain(start, phi, psi)
        raise GcdeformError(f"the coordinates of point {start + bad[wrong][0]} hold NaN or inf")
    raise PoseError(f"the deformed position of point {start + bad[0]} overflows float64: the pose is too large "
                    "for double precision (its extent near 1.8e308)")


def distortion_chunks(kind, points, rest_vertices, faces, deformed, rows, *, exit_face=None, on_surface=None,
                      keep_jacobians=False, progress=None, split=None, plain=None):
    """Per-point distortion metrics (:func:`gcdeform.metrics.distortion`) of a pose group, chunk by chunk.

    Returns a dict of (K, n[, ...]) arrays: each metric, ``singular_values``
    and, with ``keep_jacobians``, ``jacobian`` (K, n, d, d). The Jacobians of
    a chunk are dropped once its metrics are taken.
    """
    from .constants import PLAIN_MAX_MATRICES, PLAIN_MAX_PAIRS
    from .coordinates import jacobians_kind
    from .metrics import distortion
    from .plain import small

    stack = np.asarray(deformed, dtype=np.float64)
    n, k, d = len(points), len(stack), stack.shape[2]
    # the whole job's choice of paths (gcdeform.plain), not each chunk's: by its size, unless given (a
    # cluster's task, one span of a job, takes the kernels)
    plain = (small(n * len(faces), PLAIN_MAX_PAIRS), small(n * k, PLAIN_MAX_MATRICES)) if plain is None else (
        plain, plain)
    out = None
    for s, e in ranges(n, rows):
        jac = jacobians_kind(kind, points[s:e], rest_vertices, faces, stack,
                             exit_face=None if exit_face is None else exit_face[s:e],
                             on_surface=None if on_surface is None else on_surface[s:e], split=split,
                             plain=plain[0])
        m = distortion(jac, plain=plain[1])
        if keep_jacobians:
            m["jacobian"] = jac
        if out is None:
            out = {key: np.empty((k, n) + v.shape[2:], dtype=v.dtype) for key, v in m.items()}
        for key, v in m.items():
            out[key][:, s:e] = v
        if progress is not None:
            progress(e)
    if out is None:  # no points: the same keys and trailing shapes, with no rows
        m = distortion(np.zeros((k, 1, d, d)), plain=True)
        if keep_jacobians:
            m["jacobian"] = np.zeros((k, 1, d, d))
        out = {key: np.empty((k, 0) + v.shape[2:], dtype=v.dtype) for key, v in m.items()}
    return out
