"""Beyond one machine: the chunks of a streaming job as tasks on a Dask cluster.

``--scheduler ADDRESS`` (or ``DASK_SCHEDULER_ADDRESS``) runs the point chunks
of ``bind`` (to a ``.zarr`` store), ``apply``, ``deform`` and ``report`` as
tasks on a running ``dask.distributed`` cluster; ``--scheduler local:N``
starts a :class:`~distributed.LocalCluster` of N single-threaded worker
processes for the job. Needs the ``dask`` extra (``pip install gcdeform[dask]``).

What travels: the mesh's points, the cage and the poses are scattered to the
workers once per job (not once per task); a task gets a range of rows and
returns its small result (positions, metrics, where the points lie). A bind's
coordinates never travel: workers write their chunks straight into the store
(a shared path or an object-store URL every worker can reach) and read them
from there. Each task computes exactly what the local path computes for those
rows, so the results agree with it to rounding.

The workers of a ``local:N`` cluster share this process's stderr: what their
tasks warn or log (WARNING and up) is held there and warned and logged again
here at the end of the job (:func:`_retell_noise`), so that the caller's
handling of warnings and logging (the command line's, see
:mod:`gcdeform.cli._noise`) holds for them too.

Chunk sizes follow the budget per worker thread: the ``--memory`` budget, or
less when a worker's own memory limit over its threads is smaller. A task
loops over several chunks (:func:`spans`): about four tasks per worker thread.

A cluster of your own::

    dask scheduler                                   # prints tcp://HOST:8786
    dask worker tcp://HOST:8786 --nworkers 4 --nthreads 1   # on each machine
    gcdeform bind scan.ply cage.obj -o s3://bucket/scan.zarr --scheduler tcp://HOST:8786
"""

import contextlib
import functools
import os

import numpy as np

from .budget import ranges
from .errors import OptionError


def _import():
    from ._optional import require

    require("dask", extra="dask", what="running on a Dask cluster", package="dask and distributed")
    return require("distributed", extra="dask", what="running on a Dask cluster", package="dask and distributed")


def scheduler_address(scheduler=None):
    """The scheduler to use: ``scheduler`` (an address, ``local:N`` or a Client), else
    ``DASK_SCHEDULER_ADDRESS``, else None (run here, also for ``"none"``: the way out of the variable)."""
    value = scheduler if scheduler is not None else os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    if value is None or isinstance(value, str):
        return None if (value or "none").strip().lower() in ("none", "local") else value.strip()
    return value


@contextlib.contextmanager
def connect(scheduler):
    """A :class:`distributed.Client` for ``"local:N"`` (a cluster started and stopped here), an address,
    or a client of the caller's (used as it is).

    A local cluster's workers are single-threaded processes whose kernels
    run on one thread each (``NUMBA_NUM_THREADS=1``): N workers use N cores.
    """
    distributed = _import()
    if isinstance(scheduler, distributed.Client):  # the caller's own: used, not closed
        try:
            yield scheduler
        finally:
            _forget(scheduler)
        return
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
            if n < 1:
                raise ValueError
        except ValueError:
            raise OptionError(f"scheduler {scheduler!r}: local:N needs a worker count N >= 1", reason="scheduler") \
                from None
        import logging
        import warnings

        one = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        # the workers' logs (a failed task's traceback: the job reports the error in one line) and the
        # scheduler's (start-up, a busy dashboard port: none is started) are not gcdeform's to print
        with _quiet_logs(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=one,
                                               dashboard_address=None, silence_logs=logging.CRITICAL,
                                               scheduler_kwargs={"dashboard": False})
        with cluster, distributed.Client(cluster) as client:
            client.run(_hold_noise)
            try:
                yield client
                _retell_noise(client)
            except Exception:
                _retell_noise(client)
                raise
            finally:
                _forget(client)
        return
    try:
        client = distributed.Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as e:
        raise OptionError(f"cannot reach the Dask scheduler {scheduler} ({e})", reason="scheduler") from None
    with client:
        try:
            yield client
        finally:
            _forget(client)


@contextlib.contextmanager
def _quiet_logs():
    """Dask's own INFO/WARNING chatter about starting and stopping a local cluster is not gcdeform's to print."""
    import logging

    loggers = [logging.getLogger(n) for n in ("distributed", "tornado", "asyncio")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


#: On a worker of a local cluster: the warnings and log records its tasks made, held (:func:`_hold_noise`).
_HELD = None


def _hold_noise():
    """Run on each worker of a ``local:N`` cluster (``client.run``): hold its Python warnings and log records
    (WARNING and up) in :data:`_HELD`. The worker processes share gcdeform's stderr, where they would print
    them with source paths (numpy, trimesh); :func:`_retell_noise` hands them to the client's process."""
    global _HELD
    import logging
    import warnings

    if _HELD is not None:
        return
    _HELD = []

    def warning(message, category, filename, lineno, file=None, line=None):
        _HELD.append(("warning", category, str(message), filename, lineno))

    warnings.showwarning = warning
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda r: _HELD.append(("log", r.name, r.levelno, r.getMessage()))
    logging.getLogger().addHandler(handler)  # records reach it, so logging's last resort prints none


def _take_noise():
    """What this worker holds (:func:`_hold_noise`), emptied."""
    held = list(_HELD or ())
    if _HELD:
        _HELD.clear()
    return held


def _retell_noise(client):
    """The workers' held warnings and log records, warned and logged again here, at the end of a job: what
    this process does with them (gcdeform's command line holds them back; ``--debug`` shows them) holds."""
    import logging
    import warnings

    try:
        held = client.run(_take_noise, on_error="ignore")
    except Exception:  # a broken cluster: the job's own error says more
        return
    for items in held.values():
        for kind, *item in items:
            if kind == "warning":
                category, message, filename, lineno = item
                warnings.warn_explicit(message, category, filename, lineno)
            else:
                name, level, message = item
                logging.getLogger(name).log(level, message)


_SHIPPED = {}  # (id(client), id(array)) -> (array, future): what a job has sent to the workers


def ship(client, array):
    """``array`` scattered to every worker once per job (a future), however many task groups use it."""
    if array is None:
        return None
    key = (id(client), id(array))
    if key not in _SHIPPED or _SHIPPED[key][0] is not array:
        _SHIPPED[key] = (array, client.scatter(array, broadcast=True, hash=False))
    return _SHIPPED[key][1]


def _forget(client):
    for key in [k for k in _SHIPPED if k[0] == id(client)]:
        del _SHIPPED[key]


def worker_budget(client, budget):
    """The budget per worker thread: ``budget``, or a worker's memory limit over its threads if smaller."""
    info = client.scheduler_info().get("workers", {})
    limits = [w.get("memory_limit") / max(1, w.get("nthreads", 1)) for w in info.values() if w.get("memory_limit")]
    return int(min([budget, *limits]))


#: Chunks per task at most: a task's output (positions of its rows) stays a small part of the job's.
TASK_CHUNKS = 32


def spans(client, n, rows):
    """``(start, stop)`` task ranges over n rows: whole multiples of ``rows`` (a task loops over its chunks),
    about four tasks per worker thread, at most :data:`TASK_CHUNKS` chunks each.

    Few big tasks, not one per chunk: a chunk computed in a task of its own is
    slower than in a loop of chunks within one task (bench/NOTES.md), as the
    worker's thread hands over to its event loop between tasks and comes back
    to cold caches.
    """
    threads = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()) or 1
    chunks = -(-n // max(1, rows))
    per = max(1, min(TASK_CHUNKS, chunks // (4 * threads)))
    return ranges(n, per * max(1, rows))


def _kernel_threads():
    """Kernels in a task use the worker's share of the cores: one thread per task where workers are threaded."""
    import numba

    try:
        from distributed import get_worker

        nthreads = get_worker().state.nthreads
    except (ImportError, ValueError, AttributeError):
        return
    numba.set_num_threads(max(1, min(numba.config.NUMBA_NUM_THREADS, (os.cpu_count() or 1) // max(1, nthreads))))


@functools.lru_cache(maxsize=2)
def _binder(kind, cage_vertices, cage_faces, exit_faces, dtype, split, thread):
    """One binder per cage and worker thread: the cage's tables built once, and its chunk buffers
    reused by every task of the thread (fresh pages are slow to touch; a thread's tasks run one at a time)."""
    from .binders import Binder
    return Binder(kind, cage_vertices.value, cage_faces.value,
                  exit_faces=None if exit_faces is None else list(exit_faces), dtype=np.dtype(dtype),
                  split=_unpack_split(split))


class _Frozen:
    """An array hashable by identity of content, so a worker's caches key on it."""

    def __init__(self, value):
        self.value = np.ascontiguousarray(value)
        self._key = (self.value.shape, self.value.dtype.str, hash(self.value.tobytes()))

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _Frozen) and self._key == other._key and np.array_equal(self.value, other.value)


def _bind_spec(binder):
    """What a worker needs to rebuild ``binder`` (a :class:`gcdeform.binders.Binder`): small and hashable."""
    ef = None if binder.exit_faces is None else tuple(int(x) for x in binder.exit_faces)
    return (binder.kind, _Frozen(binder.vertices), _Frozen(binder.cells), ef, binder.dtype.str,
            _pack_split(binder.split, len(binder.vertices)))


def _pack_split(split, n_vertices):
    """A :class:`gcdeform.polygons.CageSplit` as small hashable parts (rule, V, polygon sizes, corners), or None."""
    if split is None:
        return None
    sizes = np.array([len(p) for p in split.polygons], dtype=np.int64)
    return (split.rule, int(n_vertices), _Frozen(sizes), _Frozen(np.concatenate(split.polygons)))


def _unpack_split(packed):
    from .polygons import split_cage

    if packed is None:
        return None
    rule, nv, sizes, corners = packed
    return split_cage(np.split(corners.value, np.cumsum(sizes.value)[:-1]), nv, rule)


def _coordinates(spec, points, s, e):
    """The coordinates of rows s..e, in the calling thread's reused buffers (valid until its next task)."""
    import threading

    binder = _binder(*spec, threading.get_ident())
    if binder.capacity < e - s:
        binder.reserve(e - s)
    return binder(points[s:e])


@functools.lru_cache(maxsize=2)
def _stored(path, job):
    """A bind opened once per worker and job (``job``: a token of the driver's): a file rebound between
    two jobs of a long-lived cluster is read afresh."""
    from . import bindfile

    return bindfile.load(path, lazy=True)


# ----------------------------------------------------------------------------- tasks (run on the workers)


def _bind_task(spec, points, target, s, e, rows):
    """Coordinates of rows s..e, chunk by chunk of ``rows``, written into the store ``target``;
    returns where those points lie."""
    from .bindfile.zarr_writer import write_block
    from .streaming import Locations

    _kernel_threads()
    where = Locations(e - s)
    for a, b in ranges(e - s, rows):
        phi, psi, w = _coordinates(spec, points, s + a, s + b)
        where.add(a, w)
        if not (w["exterior"].any() and spec[3] is None):  # a failing bind writes nothing more
            write_block(target, "phi", s + a, phi)
            write_block(target, "psi", s + a, psi)
    return s, where.arrays


def _positions_task(source, s, e, rows, matrix, shift):
    """Deformed positions (e-s, K*d) of rows s..e, chunk by chunk of ``rows``: coordinates read from a
    bind or computed here."""
    from .deformation import apply_rows
    from .streaming import Locations, check_positions

    _kernel_threads()
    where = None if source[0] == "bind" else Locations(e - s)
    out = np.empty((e - s, matrix.shape[1]))
    for a, b in ranges(e - s, rows):
        explain = None
        if source[0] == "bind":
            bind = _stored(source[1], source[2])
            phi, psi = bind.rows(s + a, s + b, finite=False)  # the positions are checked
            explain = bind.check_finite
        else:
            phi, psi, w = _coordinates(source[1], source[2], s + a, s + b)
            where.add(a, w)
        apply_rows(phi, psi, matrix, shift, out[a:b])
        check_positions(out[a:b], s + a, phi, psi, explain)
    return s, out, None if where is None else where.arrays


def _distortion_task(kind, points, cage_vertices, cage_faces, stack, exit_face, on_surface, s, e, rows, keep,
                     split):
    from .streaming import distortion_chunks

    _kernel_threads()
    m = distortion_chunks(kind, points[s:e], cage_vertices, cage_faces, stack, rows,
                          exit_face=None if exit_face is None else exit_face[s:e],
                          on_surface=None if on_surface is None else on_surface[s:e], keep_jacobians=keep,
                          split=_unpack_split(split), plain=False)
    return s, m


# ----------------------------------------------------------------------------- drivers (run here)


def _gather(client, futures, progress):
    """Results of ``futures`` (a dict future -> its number of rows) as they complete, with
    ``progress(rows done)``.

    On the first failure the other tasks are waited for before the error is
    raised: none may still write into a store the failed job is about to
    remove (a cancelled task that has started runs on to its end).
    """
    distributed = _import()
    done = 0
    for fut in distributed.as_completed(list(futures)):
        try:
            result = fut.result()
        except BaseException:
            distributed.wait(list(futures))
            raise
        yield result
        done += futures[fut]
        if progress is not None:
            progress(done)


def bind_to_store(client, binder, points, target, rows, where, progress=None):
    """Run the chunks of a bind as tasks writing into the store ``target``; fill ``where``; raise as locally."""
    spec = _bind_spec(binder)
    pts = ship(client, points)
    futures = {client.submit(_bind_task, spec, pts, target, s, e, rows, pure=False): e - s
               for s, e in spans(client, len(points), rows)}
    for s, w in _gather(client, futures, progress):
        where.add(s, w)
    binder.raise_outside(points, np.flatnonzero(where["exterior"]))


def positions(client, source, n, rest_vertices, deformed, faces, rows, *, dtype=np.float64, where=None,
              binder=None, progress=None, split=None):
    """:func:`gcdeform.streaming.positions` with the chunks run as tasks.

    ``source``: ``("bind", path)`` (workers read the bind file or store) or
    ``("mesh", points)`` with ``binder`` (workers compute the coordinates;
    ``where`` is filled and points outside without exit faces raise as locally).
    """
    from .deformation import pose_matrix

    stack = np.asarray(deformed, dtype=np.float64)
    k, _, d = stack.shape
    matrix, shift = pose_matrix(rest_vertices, stack, faces, dtype=dtype, split=split)
    m_f, sh_f = client.scatter(matrix, broadcast=True, hash=False), client.scatter(shift, broadcast=True, hash=False)
    if source[0] == "mesh":
        points = source[1]
        task_source = ("mesh", _bind_spec(binder), ship(client, points))
    else:
        task_source = (*source, os.urandom(8).hex())
    futures = {client.submit(_positions_task, task_source, s, e, rows, m_f, sh_f, pure=False): e - s
               for s, e in spans(client, n, rows)}
    out = np.empty((n, k * d))
    for s, block, w in _gather(client, futures, progress):
        out[s:s + len(block)] = block
        if w is not None and where is not None:
            where.add(s, w)
    if source[0] == "mesh":
        binder.raise_outside(source[1], np.flatnonzero(where["exterior"]))
    return out.reshape(n, k, d).transpose(1, 0, 2)


def distortion(client, kind, points, rest_vertices, faces, deformed, rows, *, exit_face=None, on_surface=None,
               keep_jacobians=False, progress=None, split=None):
    """:func:`gcdeform.streaming.distortion_chunks` with the chunks run as tasks."""
    n = len(points)
    scattered = [ship(client, a) for a in (points, rest_vertices, faces, exit_face, on_surface)]
    scattered.insert(3, client.scatter(np.asarray(deformed, np.float64), broadcast=True, hash=False))
    futures = {client.submit(_distortion_task, kind, *scattered, s, e, rows, keep_jacobians,
                             _pack_split(split, len(rest_vertices)),
                             pure=False): e - s
               for s, e in spans(client, n, rows)}
    out = None
    for s, m in _gather(client, futures, progress):
        if out is None:
            out = {key: np.empty(v.shape[:1] + (n,) + v.shape[2:], dtype=v.dtype) for key, v in m.items()}
        for key, v in m.items():
            out[key][:, s:s + v.shape[1]] = v
    return out
