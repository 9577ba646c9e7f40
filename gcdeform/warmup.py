"""Compile the kernels a kind of job needs, ahead of the job: ``gcdeform warmup``.

numba compiles a kernel on its first call and caches the machine code on disk
(:mod:`gcdeform.kernels.jit`), so the first run of each kind of job pays the
compile and every later one loads it. A CI job in a fresh container pays it
every time, unless the cache is kept between jobs: run the warm-up once, keep
the cache folder, and later jobs compile nothing.

Each job kind is the real pipeline call on a tiny problem (a unit-cube cage and
a few points, in a temporary folder) with every plain-numpy path turned off
(:func:`gcdeform.plain.compiled_only`: a job that small would compile nothing),
so exactly the specialisations a big job of that kind runs are compiled, and
nothing else. The kinds run in parallel,
one process each (compiling is single-threaded); then each runs once more in
this process, which loads what the others cached and compiles whatever a race
between two processes saving one kernel's index lost. A kind that then still
compiles is a bug of this module's: it is said.
"""

import os
import pathlib
import tempfile
import time

import numpy as np

#: The job kinds: their names, in the order they run, and whether plain ``warmup`` (no ``--all``) runs them.
KINDS = {
    "bind": True,  # Green Coordinates of a triangle cage, float64 and float32 storage; the cage checks
    "apply": True,  # one pose and a batch, normals moved by the Jacobian, float32 coordinates
    "deform": True,
    "report": True,
    "check": True,
    "quads": True,  # bilinear quads: bind, apply, report
    "compare": False,  # mean value coordinates beside Green Coordinates
    "exit-faces": False,  # points outside, through exit faces
    "2d": False,  # polygon cages
    "cage": False,  # cage generation and repair
}


def _inputs(d):
    """The tiny problem's files in folder ``d``: cages (triangles, quads, a 2D polygon), a pose of each,
    a mesh with normals inside, a point set with points outside."""
    from .arrays import unit_cube
    from .io import write_mesh

    v, f = unit_cube()
    vq, q = unit_cube(quads=True)
    a = np.array([[1.1, 0.05, 0.0], [-0.05, 0.95, 0.1], [0.0, 0.05, 1.05]])  # a mild shear and stretch
    write_mesh(d / "cage.obj", v, f)
    write_mesh(d / "pose.obj", v @ a.T, f)
    write_mesh(d / "quads.obj", vq, faces=q)
    write_mesh(d / "quads_pose.obj", vq @ a.T, faces=q)
    rng = np.random.default_rng(0)
    write_mesh(d / "mesh.obj", 0.3 + 0.4 * v, f, normals=True)  # a box inside, with normals
    np.save(d / "points.npy", np.vstack([0.3 + 0.4 * v, [[1.2, 0.5, 0.5], [0.5, -0.1, 0.5]]]))
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    loop = np.column_stack([np.cos(ang), np.sin(ang)])
    (d / "cage2d.txt").write_text("\n".join(f"{float(x)!r} {float(y)!r}" for x, y in loop) + "\n")
    (d / "pose2d.txt").write_text("\n".join(f"{1.2 * float(x)!r} {float(y)!r}" for x, y in loop) + "\n")
    np.save(d / "points2d.npy", 0.5 * rng.uniform(-1, 1, (20, 2)))
    return d


def _run_kind(kind, d):
    """Run job kind ``kind`` on the tiny problem in ``d`` (its outputs go there too)."""
    from . import pipeline as p

    d = pathlib.Path(d)
    if kind == "bind":
        p.bind_file(d / "mesh.obj", d / "cage.obj", d / f"{kind}.npz")
        p.bind_file(d / "mesh.obj", d / "cage.obj", d / f"{kind}32.npz", float32=True)
    elif kind == "apply":
        p.bind_file(d / "mesh.obj", d / "cage.obj", d / f"{kind}.npz")
        p.bind_file(d / "mesh.obj", d / "cage.obj", d / f"{kind}32.npz", float32=True)
        p.apply_files(d / f"{kind}.npz", [d / "pose.obj"], d / f"{kind}.ply")
        p.apply_files(d / f"{kind}.npz", [d / "cage.obj", d / "pose.obj"], d / f"{kind}_{{index}}.ply")
        p.apply_files(d / f"{kind}32.npz", [d / "pose.obj"], d / f"{kind}32.ply", float32=True)
    elif kind == "deform":
        p.deform_files(d / "mesh.obj", d / "cage.obj", [d / "pose.obj"], d / f"{kind}.ply")
    elif kind == "report":
        p.bind_file(d / "mesh.obj", d / "cage.obj", d / f"{kind}.npz")
        p.report_files(d / f"{kind}.npz", [d / "pose.obj"])
    elif kind == "check":
        p.check_files(d / "cage.obj", mesh=d / "mesh.obj")
    elif kind == "quads":
        p.bind_file(d / "mesh.obj", d / "quads.obj", d / f"{kind}.npz")
        p.apply_files(d / f"{kind}.npz", [d / "quads_pose.obj"], d / f"{kind}.ply")
        p.report_files(d / f"{kind}.npz", [d / "quads_pose.obj"])
        p.check_files(d / "quads.obj", mesh=d / "mesh.obj")
    elif kind == "compare":
        p.compare_files(d / "mesh.obj", d / "cage.obj", [d / "pose.obj"])
    elif kind == "exit-faces":
        p.bind_file(d / "points.npy", d / "cage.obj", d / f"{kind}.npz", exit_faces="auto")
        p.apply_files(d / f"{kind}.npz", [d / "pose.obj"], d / f"{kind}.npy")
        p.report_files(d / f"{kind}.npz", [d / "pose.obj"])
    elif kind == "2d":
        p.bind_file(d / "points2d.npy", d / "cage2d.txt", d / f"{kind}.npz")
        p.apply_files(d / f"{kind}.npz", [d / "pose2d.txt"], d / f"{kind}.npy")
        p.report_files(d / f"{kind}.npz", [d / "pose2d.txt"])
    elif kind == "cage":
        p.cage_file(d / "mesh.obj", d / f"{kind}.obj", faces=60)
    else:
        raise ValueError(f"unknown warm-up kind {kind!r}")


def _compile_count(kind, d):
    """Run ``kind`` in this process: the number of gcdeform kernels it compiled (cache misses)."""
    import numba.core.event as ev

    count = []

    class Count(ev.Listener):
        def on_start(self, event):
            func = getattr(event.data.get("dispatcher"), "py_func", None)
            if getattr(func, "__module__", "").startswith("gcdeform."):
                count.append(func.__qualname__)

        def on_end(self, event):
            pass

    from .plain import compiled_only

    listener = Count()
    ev.register("numba:compile", listener)
    try:
        with compiled_only():  # the kernels of big jobs: a small one compiles none (gcdeform.plain)
            _run_kind(kind, d)
    finally:
        ev.unregister("numba:compile", listener)
    return len(count)


def _worker(kind):
    """One process's job: ``kind`` in a folder of its own; ``(seconds, kernels compiled)``."""
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="gcdeform-warmup-") as d:
        compiled = _compile_count(kind, _inputs(pathlib.Path(d)))
    return time.perf_counter() - start, compiled


def warmup(kinds=None, *, processes=None, progress=None):
    """Compile (or load from the cache) every kernel the job ``kinds`` run; returns ``{kind: (seconds,
    kernels compiled)}`` (0 compiled: they were all in the cache already).

    kinds     : names from :data:`KINDS`; None: those marked for plain ``warmup``; ``"all"``: every one
    processes : how many kinds compile at once (default: the cores this process may use)
    progress  : optional ``progress(done, total)`` as kinds finish

    Raises RuntimeError if a kind still compiles after the warm-up (a kernel that does not cache).
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    from .errors import OptionError

    if kinds is None:
        kinds = [k for k, default in KINDS.items() if default]
    elif kinds == "all":
        kinds = list(KINDS)
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise OptionError(f"unknown warm-up kind(s) {', '.join(unknown)}; choose from {', '.join(KINDS)}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    processes = max(1, min(len(kinds), processes or cores))
    seconds = {}
    # the slowest kinds first, so that the pool's last task is a short one
    with ProcessPoolExecutor(processes, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_worker, k): k for k in kinds}
        for done, fut in enumerate(as_completed(futures), 1):
            seconds[futures[fut]] = fut.result()
            if progress is not None:
                progress(done, len(kinds) + 1)
    with tempfile.TemporaryDirectory(prefix="gcdeform-warmup-") as d:
        folder = _inputs(pathlib.Path(d))
        again = {k: _compile_count(k, folder) for k in kinds}  # loads; compiles what a race lost
        still = {k: _compile_count(k, folder) for k, n in again.items() if n}
    if progress is not None:
        progress(len(kinds) + 1, len(kinds) + 1)
    broken = [k for k, n in still.items() if n]
    if broken:
        raise RuntimeError(f"kernels of {', '.join(broken)} compile on every run: they are not cached")
    return {k: seconds[k] for k in kinds}
