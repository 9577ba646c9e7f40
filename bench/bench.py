"""gcdeform benchmarks: the bind kernel and the deform step (``make bench``).

Bind: N = 100,000 points inside an icosphere(3) cage (642 vertices, 1,280
faces), float64 and float32 output, on all cores and on one, after a warm-up
call; the figure is pairs (points x faces) per second, best of a few runs, with
the allocation of the outputs included (as a caller sees it): their first
touch is a page fault per page, which the first line measures on its own.

Deform: 200,000 points bound to a 1,500-face torus cage (750 vertices), so
200,000 x 2,250 coordinates, applied to 1 pose and to a stack of 100 poses,
with float64 and float32 coordinates; the figure is seconds (best of 3 for one
pose, one run for the stack) and GB/s of coordinates read. deform is numpy
only, so it needs no warm-up.

Report: the Jacobians of the same 100,000 points for one pose, against the
bind (the issue's budget: about 3x a bind).

Metrics: singular values and distortion metrics of 1,000,000 Jacobians (3x3
and 2x2, the identity plus noise, as a pose gives them), by the compiled
kernel against batched ``np.linalg.svd`` (the previous path); the report's
statistics of 1,000,000 values, one sort against one per quantile (the
previous path), weighted and unweighted.

Apply: the per-chunk product of ``gcdeform apply`` (deformation.apply_rows) for
one pose, 200,000 points x (642 + 1,280) coordinates (3.1 GB float64), in
float64 and float32, against the read-bandwidth floor: the time of the fastest
plain read of the same arrays found (a numba parallel sum, np.add.reduce).
Timings interleaved, best of 5 each; also the float32 result's distance to the
float64 one.

Splats: the math of a 3D Gaussian splat pose (gcdeform.splats) for 1,000,000
splats, Jacobians the identity plus noise: deform_gaussians (J Sigma J^T, its
log scales and quaternions), polar_rotation, and rotate_sh of degree-3 f_rest
(45 float32 values, as in a 3DGS PLY); seconds of wall and of CPU time, best of 3 each
(the code is single-threaded: CPU time is the figure other jobs on the machine cannot inflate much).

2D: 100,000 points inside a 256-edge polygon, pairs (points x edges) per second.

Bilinear: the quad kernel (gcdeform.kernels.bilinear) at its full accuracy
(reproduction 1e-10 x diag): 100,000 points inside a star-shaped 96-quad cage,
and the hard case, 10,000 points 1e-3 x diag inside the faces of a 6-quad
twisted cube; M point-quad pairs per second, end to end, after a warm-up call,
and the quadrature nodes per pair. Bilinear bind: ``bind_file`` end to end on
the star and on a generated 500-face quad cage of a torus, to the disk, to
/dev/shm and with no file, against ``--quads split4``; and its report.

CLI: ``gcdeform --help``, an end-to-end bind of 2,000 points with a 100-face
cage in a fresh process (JIT cache warm), and ``apply`` of 100 poses to a
100,000-point bind against the time to read its coordinates once.

Cage: ``generate_cage`` on a 60,000-vertex mesh at N = 500 faces (floor 30 s).

Checksums: ``apply_files`` of one pose from a 300,000-point x (642 + 1,280)
.npz bind (4.6 GB, warm page cache), with each row chunk's ROT64 computed by
the product kernel and compared (what apply does), and the same reads and
kernel with no checksum, interleaved, best and median of 15 each; a file with
CRC-32Cs only (an older gcdeform's: a CRC pass per chunk); a file older still
(the zip's CRC-32 of the whole member); and the raw speed of crc32c
(from memory and on a chunk in cache), zlib.crc32 and zlib_ng.crc32.
``GCDEFORM_BENCH_CHECKSUM_POINTS`` sets the points (0 skips it).

Caches: a 1,000,000-vertex, 100-frame point cache (1.2 GB of float32) written from float64 frames in
blocks of 10, as apply hands them over: PC2, MDD and binary USD (``.usdc``, with the ``usd`` extra: a Mesh
of 2M triangles, positions only, as the other formats), against ``numpy.save`` of the same (100, N, 3)
float32 array to the same folder, plain and followed by an fsync (every gcdeform output is fsynced before
its rename), and of the float64 positions as apply has them; best of 5, interleaved, each after an
``os.sync``; text USD (``.usda``) once, on 10 frames. ``GCDEFORM_BENCH_CACHE_POINTS`` sets N (0 skips
it); the folder is ``GCDEFORM_BENCH_DIR`` (default: the system's temporary folder).

Plain output, one figure per line. Runs in about two minutes on two cores.
"""

import os
import subprocess
import sys
import tempfile
import time
from functools import partial

import numba
import numpy as np
import trimesh

import gcdeform
import gcdeform.analysis.check
import gcdeform.bindfile
from gcdeform.arrays import signed_volume
from gcdeform.deformation import apply_rows, pose_matrix
from gcdeform.kernels import green3d

BIND_POINTS = 100_000
DEFORM_POINTS = 200_000
POSES = 100
REPEATS = 3


def best_time(fn, repeats=REPEATS):
    """The shortest of ``repeats`` wall-clock runs of ``fn()``, in seconds."""
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def ball_points(rng, n, radius):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * radius * rng.random(n)[:, None] ** (1 / 3)


def torus_points(rng, n, major, minor):
    """Uniform-ish points strictly inside a torus tube."""
    ang = rng.uniform(0, 2 * np.pi, n)
    r = minor * 0.8 * np.sqrt(rng.random(n))
    a = rng.uniform(0, 2 * np.pi, n)
    rad = major + r * np.cos(a)
    return np.column_stack([rad * np.cos(ang), rad * np.sin(ang), r * np.sin(a)])


def bench_first_touch():
    """Writing fresh memory costs page faults, paid inside every bind (its outputs)."""
    a = np.empty(BIND_POINTS * 1922)  # the size of the float64 outputs of the bind below
    t = time.perf_counter()
    a.fill(0.0)
    t = time.perf_counter() - t
    print(f"memory: first write to {a.nbytes / 1e9:.2f} GB of fresh pages: {a.nbytes / t / 1e9:.2f} GB/s")


def bench_bind():
    m = trimesh.creation.icosphere(3)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    x = ball_points(np.random.default_rng(0), BIND_POINTS, 0.9)
    pairs = BIND_POINTS * len(f)
    cores = numba.get_num_threads()
    print(f"bind: {BIND_POINTS} points x {len(f)} faces ({len(v)} vertices), {cores} cores")
    g = gcdeform.green3d.CageGeometry(v, f)
    outputs = (np.zeros((len(x), len(v))), np.zeros((len(x), len(f))), np.zeros(len(x), dtype=np.bool_),
               np.zeros(len(x)))
    for threads in sorted({cores, 1}, reverse=True):
        numba.set_num_threads(threads)
        for dtype in (np.float64, np.float32):
            bind = partial(gcdeform.green_coordinates, x, v, f, dtype=dtype)
            bind()  # warm-up: compiles (or loads the cache) and sizes numba's thread pool
            t = best_time(bind)
            label = f"{threads} thread{'s' if threads > 1 else ''}"
            print(f"bind {np.dtype(dtype).name} output, {label}: {pairs / t / 1e6:.1f} M pairs/s ({t:.3f} s)")
        t = best_time(partial(bind_kernel_only, g, x, *outputs))
        print(f"bind float64, {label}, outputs already in memory (kernel only): {pairs / t / 1e6:.1f} M pairs/s")
    numba.set_num_threads(cores)


def bind_kernel_only(g, x, phi, psi, mask, winding):
    """The bind kernel alone, writing into outputs that are already mapped.

    Uses gcdeform's private kernel: it separates the kernel's own speed from the
    first touch of fresh output memory, which dominates on some machines.
    """
    green3d.green_rows(g.to_unit(x), g, 1e-12 * g.unit_diagonal, g.scale, phi, psi, mask, winding)


def bench_deform():
    major, minor = 1.0, 0.4
    m = trimesh.creation.torus(major, minor, major_sections=30, minor_sections=25)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    if signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    rng = np.random.default_rng(1)
    x = torus_points(rng, DEFORM_POINTS, major, minor)
    phi, psi = gcdeform.green_coordinates(x, v, f)
    poses = v[None] + 0.05 * rng.normal(size=(POSES, *v.shape))
    print(f"deform: {DEFORM_POINTS} points x ({len(v)} + {len(f)}) coordinates")
    for dtype in (np.float64, np.float32):
        p, s = phi.astype(dtype), psi.astype(dtype)
        gb = (p.nbytes + s.nbytes) / 1e9
        for k, cage, repeats in ((1, poses[0], REPEATS), (POSES, poses, 1)):
            t = best_time(partial(gcdeform.deform, p, s, v, cage, f), repeats)
            what = "1 pose" if k == 1 else f"{k} poses"
            print(f"deform {np.dtype(dtype).name} coordinates, {what}: {t:.3f} s, {gb / t:.2f} GB/s read")


@numba.njit(parallel=True, fastmath={"reassoc", "nsz"})
def _parallel_sum(a):
    """Sum of a C-contiguous 2D array, one contiguous run of rows per thread: a plain read."""
    n, tasks = a.shape[0], numba.get_num_threads()
    parts = np.zeros(tasks)
    for t in numba.prange(tasks):
        s = a.dtype.type(0)
        for r in range(t * n // tasks, (t + 1) * n // tasks):
            for j in range(a.shape[1]):
                s += a[r, j]
        parts[t] = s
    return parts.sum()


def bench_apply(chunk=16384, repeats=5):
    m = trimesh.creation.icosphere(3)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    rng = np.random.default_rng(7)
    phi = rng.random((DEFORM_POINTS, len(v)))
    phi /= phi.sum(axis=1, keepdims=True)  # a partition of unity, as bound points have
    psi = 1e-3 * rng.normal(size=(DEFORM_POINTS, len(f)))
    p32, s32 = phi.astype(np.float32), psi.astype(np.float32)
    pose = v + 0.05 * rng.normal(size=v.shape)
    out = np.empty((DEFORM_POINTS, 3))
    gb = (phi.nbytes + psi.nbytes) / 1e9

    def apply(p, s):
        b, shift = pose_matrix(v, pose, f, dtype=p.dtype)
        for i in range(0, len(p), chunk):  # as the streaming pipeline calls it
            apply_rows(p[i:i + chunk], s[i:i + chunk], b, shift, out[i:i + chunk])
        return out

    cases = {"sum": lambda: (_parallel_sum(phi), _parallel_sum(psi)),
             "reduce": lambda: (np.add.reduce(phi, axis=None), np.add.reduce(psi, axis=None)),
             "float64": partial(apply, phi, psi), "float32": partial(apply, p32, s32),
             "deform float64": partial(gcdeform.deform, phi, psi, v, pose, f),
             "deform float32": partial(gcdeform.deform, p32, s32, v, pose, f)}
    best = dict.fromkeys(cases, np.inf)
    for fn in cases.values():
        fn()  # warm-up: compiles or loads the kernels, maps the output
    for _ in range(repeats):  # interleaved: a busy machine slows every case alike
        for key, fn in cases.items():
            t = time.perf_counter()
            fn()
            best[key] = min(best[key], time.perf_counter() - t)
    floor = min(best["sum"], best["reduce"])
    y64 = apply(phi, psi).copy()
    err = np.abs(apply(p32, s32) - y64).max() / np.linalg.norm(np.ptp(pose, axis=0))
    print(f"apply: {DEFORM_POINTS} points x ({len(v)} + {len(f)}) coordinates, 1 pose, chunks of {chunk} rows; "
          f"read floor {floor:.3f} s ({gb / floor:.1f} GB/s; numba sum {best['sum']:.3f} s, "
          f"np.add.reduce {best['reduce']:.3f} s)")
    for key in ("float64", "float32", "deform float64", "deform float32"):
        print(f"apply {key}: {best[key]:.3f} s, {best[key] / floor:.2f} x the float64 read floor")
    print(f"apply: float32 {best['float64'] / best['float32']:.2f} x faster than float64 (deform "
          f"{best['deform float64'] / best['deform float32']:.2f} x); float32 result within {err:.1e} x the cage "
          f"diagonal of float64")


def bench_report():
    m = trimesh.creation.icosphere(3)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    rng = np.random.default_rng(2)
    x = ball_points(rng, BIND_POINTS, 0.9)
    pose = v + 0.05 * rng.normal(size=v.shape)
    bind = partial(gcdeform.green_coordinates, x, v, f)
    report = partial(gcdeform.jacobians, x, v, f, pose)
    bind()
    report(), gcdeform.distortion(report())
    tb, tr = best_time(bind), best_time(report)
    td = best_time(partial(gcdeform.distortion, report()), 1)
    print(f"report: jacobians of {BIND_POINTS} points x {len(f)} faces, 1 pose: {tr:.3f} s "
          f"({BIND_POINTS * len(f) / tr / 1e6:.1f} M pairs/s), {tr / tb:.2f} x the bind ({tb:.3f} s); "
          f"singular values and metrics {td:.3f} s")


METRIC_POINTS = 1_000_000


def bench_metrics():
    from gcdeform.analysis.report import summarize, weighted_quantile
    from gcdeform.metrics import _distortion_svd, distortion

    rng = np.random.default_rng(7)
    for d in (3, 2):
        jac = np.eye(d) + 0.2 * rng.normal(size=(METRIC_POINTS, d, d))
        distortion(jac[:10], plain=False)  # compile or load the kernel
        t_svd, t = best_time(partial(_distortion_svd, jac), 1), best_time(partial(distortion, jac, plain=False))
        print(f"metrics: distortion of {METRIC_POINTS} {d}x{d} Jacobians: {t:.3f} s (svd: {t_svd:.3f} s, "
              f"{t_svd / t:.1f}x)")
    x, w = rng.lognormal(size=METRIC_POINTS), rng.random(METRIC_POINTS)

    def one_sort_per_quantile(weights):  # what summarize did
        ww = np.ones_like(x) if weights is None else weights
        keep = np.isfinite(x) & (ww > 0)
        xk, wk = x[keep], ww[keep]
        return [xk.min(), np.sum(wk * xk) / np.sum(wk), xk.max()] + [weighted_quantile(xk, wk, q)
                                                                      for q in (0.5, 0.95, 0.99)]

    for weights, label in ((w, "weighted"), (None, "unweighted")):
        t_old, t = best_time(partial(one_sort_per_quantile, weights)), best_time(partial(summarize, x, weights))
        print(f"metrics: summarize {METRIC_POINTS} values, {label}: {t:.3f} s (a sort per quantile: "
              f"{t_old:.3f} s, {t_old / t:.1f}x)")


SPLATS = 1_000_000


def bench_splats():
    from gcdeform.splats import deform_gaussians, polar_rotation, rotate_sh

    rng = np.random.default_rng(8)
    jac = np.eye(3) + 0.2 * rng.normal(size=(SPLATS, 3, 3))
    scales, quats = -4.0 + rng.normal(size=(SPLATS, 3)), rng.normal(size=(SPLATS, 4))
    f_rest = rng.normal(size=(SPLATS, 45)).astype(np.float32)
    rot = polar_rotation(jac)
    steps = {"deform_gaussians": partial(deform_gaussians, jac, scales, quats),
             "polar_rotation": partial(polar_rotation, jac), "rotate_sh degree 3": partial(rotate_sh, f_rest, rot)}
    wall, cpu = {}, {}
    for name, fn in steps.items():  # wall and CPU time (single-threaded code: CPU time is what others cannot steal)
        wall[name], cpu[name] = np.inf, np.inf
        for _ in range(REPEATS):
            t, c = time.perf_counter(), time.process_time()
            fn()
            wall[name], cpu[name] = min(wall[name], time.perf_counter() - t), min(cpu[name], time.process_time() - c)
    figures = ", ".join(f"{name} {wall[name]:.2f} s (CPU {cpu[name]:.2f} s)" for name in steps)
    total, total_cpu = sum(wall.values()), sum(cpu.values())
    print(f"splats: {SPLATS} splats, one pose: {figures}; {total:.2f} s in all (CPU {total_cpu:.2f} s), "
          f"{total / SPLATS * 1e6:.2f} us per splat")


def bench_2d():
    ang = np.linspace(0, 2 * np.pi, 256, endpoint=False)
    loop = np.column_stack([np.cos(ang), np.sin(ang)]) * (1 + 0.1 * np.sin(5 * ang))[:, None]
    rng = np.random.default_rng(3)
    r = 0.8 * np.sqrt(rng.random(BIND_POINTS))
    a = rng.uniform(0, 2 * np.pi, BIND_POINTS)
    x = np.column_stack([r * np.cos(a), r * np.sin(a)])
    bind = partial(gcdeform.green_coordinates, x, loop)
    bind()
    t = best_time(bind)
    print(f"bind 2D: {BIND_POINTS} points x 256 edges: {BIND_POINTS * 256 / t / 1e6:.1f} M pairs/s ({t:.3f} s)")


def _star_quads():
    """The tests' star-shaped cage of 96 quads (tests/cages.py: the subdivided cube on the sphere, random radii)."""
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
    from cages import star_quad_cage

    return star_quad_cage(0)


def bench_bilinear():
    from gcdeform.kernels import bilinear

    cores = numba.get_num_threads()
    v, q = _star_quads()
    x = ball_points(np.random.default_rng(0), BIND_POINTS, 0.5)
    run = partial(bilinear.bilinear_coordinates, x, v, q)
    run(), run()  # warm-up: compiles (or loads the cache) and sizes numba's thread pool
    t = best_time(run)
    pairs = len(x) * len(q)
    print(f"bilinear: {len(x)} points x {len(q)} quads (star), {cores} cores: {pairs / t / 1e6:.2f} M pairs/s "
          f"({t:.3f} s; floor 3; machine load {os.getloadavg()[0]:.1f}); {_nodes_per_pair(x, v, q):.0f} nodes "
          "per pair")
    # the hard case: a twisted cube (large quads) and points 1e-3 x diag inside its faces
    v, q = gcdeform.unit_cube(quads=True)
    v = v.copy()
    c, s = np.cos(np.radians(35.0)), np.sin(np.radians(35.0))
    top = v[4:, :2] - 0.5
    v[4:, 0], v[4:, 1] = 0.5 + c * top[:, 0] - s * top[:, 1], 0.5 + s * top[:, 0] + c * top[:, 1]
    g = bilinear.QuadGeometry(v, q)
    rng = np.random.default_rng(1)
    n = 10_000
    qi, u, w = rng.integers(len(q), size=n), rng.uniform(0.05, 0.95, n), rng.uniform(0.05, 0.95, n)
    hats = np.stack([(1 - u) * (1 - w), u * (1 - w), u * w, (1 - u) * w], axis=1)
    corners, normals = v[q[qi]], bilinear.corner_normals(v, q)[qi]
    nrm = np.einsum("nk,nkj->nj", hats, normals)
    x = np.einsum("nk,nkj->nj", hats, corners) - 1e-3 * np.sqrt(3.0) * nrm / np.linalg.norm(nrm, axis=1)[:, None]
    run = partial(bilinear.bilinear_coordinates, x, v, q, geometry=g)
    run()
    t = best_time(run)
    print(f"bilinear: {n} points 1e-3 x diag inside the faces of a 6-quad twisted cube: "
          f"{n * len(q) / t / 1e6:.2f} M pairs/s ({t:.3f} s); {_nodes_per_pair(x, v, q):.0f} nodes per pair")
    # points on the cage (the inside limit: a second pass about each foot), inside faces, on edges, at corners
    edge = (1 - u)[:, None] * corners[:, 0] + u[:, None] * corners[:, 1]  # on each quad's edge a-b
    on = np.vstack([np.einsum("nk,nkj->nj", hats, corners), edge, corners[:, 0]])[::10]
    run = partial(bilinear.bilinear_coordinates, on, v, q, geometry=g)
    run()
    t = best_time(run)
    print(f"bilinear: {len(on)} points on that cube (faces, edges, corners): {1e3 * t / len(on):.3f} ms a point "
          f"({len(on) * len(q) / t / 1e6:.2f} M pairs/s)")


def _nodes_per_pair(x, v, q):
    """The bilinear kernel's quadrature nodes per point-quad pair (the quads of a mixed cage only)."""
    from gcdeform.kernels import bilinear

    return float(bilinear.bilinear_coordinates(x, v, q, nodes=True)[3].sum() / (len(x) * len(q)))


def bench_bilinear_bind():
    """``bind --quads bilinear`` end to end (files in, bind file out; the issue's floor: 3 M point-face pairs/s
    on 2 cores): 100,000 points in the star 96-quad cage, and the 60,000 vertices of bench_cage's torus in
    its 500-face quad-dominant cage from ``generate_cage(quad_dominant=True)``; best of 3 after a warm-up. Each bind
    is timed to a file on the disk (the floor's figure), to one in memory (/dev/shm), and without a file (the
    coordinates alone): on this VM a big file's first write can cost more than its coordinates, because new
    page-cache pages come from the host (free page reporting) at 0.1-5 GB/s. The same for ``--quads split4``,
    and the kernel's quadrature nodes per point-quad pair."""
    from gcdeform.cagegen import generate_cage
    from gcdeform.io import write_mesh

    t = trimesh.creation.torus(1.0, 0.35, major_sections=300, minor_sections=200)
    tv = np.asarray(t.vertices) * [1.0, 0.7, 1.0]
    c = generate_cage(tv, np.asarray(t.faces), max_faces=500, quad_dominant=True)
    sv, sq = _star_quads()
    cases = [("star, 96 quads", sv, [list(x) for x in sq], ball_points(np.random.default_rng(0), BIND_POINTS, 0.5)),
             (f"torus cage, {c.stats['faces']} faces ({c.stats['quads']} quads)", c.vertices, c.polygons, tv)]
    shm = "/dev/shm" if os.access("/dev/shm", os.W_OK) else None
    with tempfile.TemporaryDirectory() as d, tempfile.TemporaryDirectory(dir=shm) as m:
        for label, cv, faces, pts in cases:
            np.save(f"{d}/pts.npy", pts)
            write_mesh(f"{d}/cage.obj", cv, faces=faces)
            pairs = len(pts) * len(faces)
            quads = np.array([f for f in faces if len(f) == 4])
            times = {}
            for scheme in ("bilinear", "split4"):
                times[scheme, "compute"] = best_time(partial(_bind_compute, f"{d}/cage.obj", pts, scheme))
                for where, folder in (("disk", d), ("memory", m)):
                    bind = partial(gcdeform.bind_file, f"{d}/pts.npy", f"{d}/cage.obj", f"{folder}/b.npz",
                                   quads=scheme)
                    bind()
                    times[scheme, where] = best_time(bind)
                    os.unlink(f"{folder}/b.npz")  # not held in the page cache through the next runs
            dt = times["bilinear", "disk"]
            print(f"bind --quads bilinear: {len(pts)} points, {label}: {pairs / dt / 1e6:.2f} M point-face pairs/s "
                  f"end to end ({dt:.2f} s; floor 3); to {shm or d} {pairs / times['bilinear', 'memory'] / 1e6:.2f} M; "
                  f"coordinates alone (no file) {pairs / times['bilinear', 'compute'] / 1e6:.2f} M; "
                  f"{_nodes_per_pair(pts, cv, quads):.0f} nodes per point-quad pair")
            print("  the same with --quads split4: " + ", ".join(
                f"{where} {times['split4', where]:.2f} s (bilinear "
                f"{times['bilinear', where] / times['split4', where]:.1f} x that)"
                for where in ("disk", "memory", "compute")))
            bind = partial(gcdeform.bind_file, f"{d}/pts.npy", f"{d}/cage.obj", f"{d}/b.npz", quads="bilinear")
            bind()
            pose = cv + 0.02 * np.sin(3 * cv[:, [1, 2, 0]]) * np.ptp(cv, axis=0).max()
            write_mesh(f"{d}/pose.obj", pose, faces=faces)
            report = partial(gcdeform.report_files, f"{d}/b.npz", [f"{d}/pose.obj"])
            report()
            tr = best_time(report)
            print(f"  report on that bilinear bind, 1 pose: {tr:.2f} s, {tr / dt:.2f} x its bind (floor 3)")


def _bind_compute(cage, points, quads):
    """The coordinates of ``points`` in the cage file, chunk by chunk as ``bind`` computes them, written nowhere."""
    from gcdeform.binders import Binder
    from gcdeform.budget import coordinate_rows, memory_budget
    from gcdeform.io import read_cage
    from gcdeform.streaming import bind_chunks

    v, f, info = read_cage(cage, split=quads)
    binder = Binder("green", v, f, split=info.split)
    rows = coordinate_rows(memory_budget(None), binder.columns, binder.dtype.itemsize, sets=2)  # as bind_file
    rows = binder.reserve(rows, len(points), sets=2)
    for _ in bind_chunks(binder, points, rows):
        pass


def bench_check():
    """check_cage, self-intersection test included, on the issue's cage -- a cylinder of
    two 10,000-vertex rings whose caps are fans of slivers across the whole cap
    (39,996 faces) -- and on a 20,480-face icosphere; best of 3 after a warm-up."""
    n = 10_000
    t = 2 * np.pi * np.arange(n) / n
    ring = np.column_stack([np.cos(t), np.sin(t)])
    v = np.vstack([np.column_stack([ring, np.zeros(n)]), np.column_stack([ring, np.ones(n)])])
    i, k = np.arange(n), np.arange(1, n - 1)
    j = (i + 1) % n
    f = np.vstack([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i]),
                   np.column_stack([np.zeros(n - 2, np.int64), k + 1, k]),
                   np.column_stack([np.full(n - 2, n), n + k, n + k + 1])])
    ico = trimesh.creation.icosphere(5)
    times = []
    for cv, cf in [(v, f), (np.asarray(ico.vertices), np.asarray(ico.faces))]:
        check = partial(gcdeform.analysis.check.check_cage, cv, cf)
        assert [x.code for x in check()] == ["closed"]
        times.append(best_time(check))
    print(f"check: fanned cylinder ({len(f)} faces) {times[0]:.2f} s, icosphere ({len(ico.faces)} faces) "
          f"{times[1]:.3f} s (self-intersections included)")


def _cli(*args, env=None, check=True):
    """Wall time of one whole ``gcdeform`` process, start-up included (``check=False``: a refusal)."""
    exe = os.path.join(os.path.dirname(sys.executable), "gcdeform")
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "gcdeform"]
    t = time.perf_counter()
    subprocess.run(cmd + [str(a) for a in args], check=check, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=env)
    return time.perf_counter() - t


FIX = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fixtures", "arm")


def bench_small_jobs():
    """The issue's floors for Makefile pipelines: whole processes on the arm (2,089 points x 112 faces)."""
    arm, cage, pose = (os.path.join(FIX, n) for n in ("arm.obj", "arm_cage.obj", "arm_cage_pose1.obj"))
    with tempfile.TemporaryDirectory() as d:
        b, out = os.path.join(d, "arm.npz"), os.path.join(d, "posed.ply")
        _cli("bind", arm, cage, "-o", b)  # warm the JIT cache
        t_help = min(_cli("--help") for _ in range(5))
        t_bind = min(_cli("bind", arm, cage, "-o", b) for _ in range(5))
        t_apply = min(_cli("apply", b, pose, "-o", out) for _ in range(5))
        print(f"small jobs (warm, whole process): --help {t_help:.3f} s (floor 0.15), arm bind {t_bind:.3f} s "
              f"(floor 1.0), arm apply one pose {t_apply:.3f} s (floor 0.25)")


def bench_first_run():
    """Issue 26's floors: whole processes on the arm, the first run from an empty kernel cache (a fresh
    install) and warm (best of 5), against each job's floor; a small job computes in numpy (gcdeform.plain)."""
    arm, cage, pose = (os.path.join(FIX, n) for n in ("arm.obj", "arm_cage.obj", "arm_cage_pose1.obj"))
    floors = {"bind": (1.0, 0.35), "apply": (0.5, 0.25), "report": (1.0, 0.4), "compare": (2.0, 1.0),
              "check": (1.0, 0.4), "refused (outside)": (0.5, None), "refused (unwritable)": (0.5, None)}
    with tempfile.TemporaryDirectory() as d:
        b = os.path.join(d, "arm.npz")
        far = os.path.join(d, "far.npy")
        np.save(far, np.vstack([np.asarray(gcdeform.io.read_mesh(arm).vertices), [[1e3, 1e3, 1e3]]]))
        jobs = {"bind": ("bind", arm, cage, "-o", b), "apply": ("apply", b, pose, "-o", os.path.join(d, "p.ply")),
                "report": ("report", b, pose), "compare": ("compare", arm, cage, pose), "check": ("check", cage, arm),
                "refused (outside)": ("bind", far, cage, "-o", os.path.join(d, "x.npz")),
                "refused (unwritable)": ("bind", arm, cage, "-o", "/proc/x.npz")}
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(d, "cache"))
        env.pop("PYTHONDONTWRITEBYTECODE", None)  # as an install runs: pip compiles its bytecode (~0.1 s a run)
        cold = {k: _cli(*a, env=env, check=not k.startswith("refused")) for k, a in jobs.items()}
        warm = {k: min(_cli(*a, env=env, check=not k.startswith("refused")) for _ in range(5)) for k, a in jobs.items()}
    for k in jobs:
        fc, fw = floors[k]
        print(f"first run: {k:21s} cold {cold[k]:5.2f} s (floor {fc})   warm {warm[k]:5.2f} s"
              + (f" (floor {fw})" if fw else ""))


def bench_fit():
    """Issue 28's floors for fit: whole processes on the arm as ratios to one apply (warm, best of 5), and in
    process, 100k points in the arm's cage, the factorisation and a frame's fit after it."""
    from gcdeform import fitting

    arm, cage, pose = (os.path.join(FIX, n) for n in ("arm.obj", "arm_cage.obj", "arm_cage_pose1.obj"))
    with tempfile.TemporaryDirectory() as d:
        b, posed = os.path.join(d, "arm.npz"), os.path.join(d, "posed.ply")
        _cli("bind", arm, cage, "-o", b)
        _cli("apply", b, pose, "-o", posed)
        binding = gcdeform.load(b)
        rest, p1 = binding.cage_vertices, gcdeform.io.read_cage(pose)[0]
        # eased in and out: not linear in time, so that no start is exact (a sequence starts each frame from
        # the last two extrapolated)
        frames = np.stack([rest + 0.5 * (1 - np.cos(np.pi * t)) * (p1 - rest) for t in np.linspace(0.0, 1.0, 60)])
        np.save(os.path.join(d, "frames.npy"), binding.deform(frames))
        t_apply = min(_cli("apply", b, pose, "-o", os.path.join(d, "p.ply")) for _ in range(5))
        t_fit = min(_cli("fit", b, posed, "-o", os.path.join(d, "f.obj")) for _ in range(5))
        t_seq = min(_cli("fit", b, os.path.join(d, "frames.npy"), "-o", os.path.join(d, "anim.npy"))
                    for _ in range(5))
    print(f"fit (warm, whole process): apply one pose {t_apply:.3f} s; fit one target {t_fit:.3f} s = "
          f"{t_fit / t_apply:.2f}x (floor 1.5x); a 60-frame sequence {t_seq:.3f} s = {t_seq / t_apply:.2f}x "
          "(floor 4x)")

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
    import trimesh
    from targets import two_bone_bend

    m = gcdeform.io.read_mesh(arm)
    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(m.vertices, m.faces, process=False), 100_000, seed=0)
    t = time.perf_counter()
    big = gcdeform.bind(pts, binding.cage_vertices, binding.cage_faces)  # the arm's surface: inside its cage
    t_bind = time.perf_counter() - t
    model, frame = fitting.pose_model(big.cage_vertices, big.cage_faces, big.split, big.kind)
    c = fitting.unit_columns(big.phi, big.psi, model, frame[1])
    t_qr = best_time(lambda: fitting.Projection(c), 3)
    fitter = fitting.Fitter(model, frame, big.phi, big.psi, float(np.linalg.norm(np.ptp(pts, axis=0))))
    fitter.projection  # noqa: B018  (factored once, before the frames)
    for name, y in (("gcdeform pose", big.deform(p1)), ("two-bone bend 60 deg", two_bone_bend(pts))):
        x0 = fitter.start(pts, y)
        t_frame = best_time(lambda: fitter.fit(y, x0), 3)  # noqa: B023
        f = fitter.fit(y, x0)
        print(f"fit in process, 100k points in the arm's cage ({112 + 58} coordinates, bind {t_bind:.1f} s): "
              f"factorisation {t_qr:.3f} s (floor 1 s); {name}: {t_frame * 1e3:.0f} ms a frame (floor "
              f"{50 if name.startswith('gcd') else 100} ms), {f.report.iterations} steps, rms {f.rms:.2e}, "
              f"max {f.max:.2e}, lambda {f.regularize:g}")


def bench_plain_chunks():
    """The plain-numpy paths' chunk size (constants.PLAIN_CHUNK_PAIRS): the arm's Green Coordinates, their
    Jacobians and MVC's Jacobians, best of 3, at point-face pairs per chunk from 8k to 64k."""
    import gcdeform.plain.gradients3d
    import gcdeform.plain.green3d
    import gcdeform.plain.mvc
    from gcdeform.mvc import mvc_jacobians

    arm, cage = (gcdeform.io.read_mesh(os.path.join(FIX, n)) for n in ("arm.obj", "arm_cage.obj"))
    x, v, f = np.asarray(arm.vertices), np.asarray(cage.vertices), np.asarray(cage.faces)
    mods = (gcdeform.plain.green3d, gcdeform.plain.gradients3d, gcdeform.plain.mvc)
    before = [m.PLAIN_CHUNK_PAIRS for m in mods]
    try:
        for pairs in (8192, 16384, 32768, 65536):
            for m in mods:
                m.PLAIN_CHUNK_PAIRS = pairs
            t = [best_time(lambda: gcdeform.green_coordinates(x, v, f, plain=True), 3),
                 best_time(lambda: gcdeform.jacobians(x, v, f, v, plain=True), 3),
                 best_time(lambda: mvc_jacobians(x, v, f, v, plain=True), 3)]
            print(f"plain chunks of {pairs:6d} pairs: arm green {t[0]:.3f} s, its Jacobians {t[1]:.3f} s, "
                  f"MVC Jacobians {t[2]:.3f} s")
    finally:
        for m, b in zip(mods, before, strict=True):
            m.PLAIN_CHUNK_PAIRS = b


def bench_cli():
    with tempfile.TemporaryDirectory() as d:
        t = min(_cli("--help") for _ in range(3))
        print(f"cli: gcdeform --help: {t:.3f} s")
        # a 100-face cage: the convex hull of 52 points on the unit sphere (2V - 4 faces)
        s = np.random.default_rng(4).normal(size=(52, 3))
        hull = trimesh.convex.convex_hull(s / np.linalg.norm(s, axis=1, keepdims=True))
        cv, cf = np.asarray(hull.vertices), np.asarray(hull.faces)
        trimesh.Trimesh(cv, cf, process=False).export(os.path.join(d, "cage.ply"))
        np.save(os.path.join(d, "pts.npy"), ball_points(np.random.default_rng(4), 2000, 0.3))
        _cli("bind", os.path.join(d, "pts.npy"), os.path.join(d, "cage.ply"), "-o", os.path.join(d, "b.npz"))
        t = min(_cli("bind", os.path.join(d, "pts.npy"), os.path.join(d, "cage.ply"), "-o",
                     os.path.join(d, "b.npz")) for _ in range(3))
        print(f"cli: bind 2,000 points x {len(cf)} faces, end to end in a fresh process: {t:.3f} s")
        big = trimesh.creation.icosphere(3)
        bv, bf = np.asarray(big.vertices), np.asarray(big.faces)
        trimesh.Trimesh(bv, bf, process=False).export(os.path.join(d, "big.ply"))
        np.save(os.path.join(d, "many.npy"), ball_points(np.random.default_rng(5), BIND_POINTS, 0.9))
        _cli("bind", os.path.join(d, "many.npy"), os.path.join(d, "big.ply"), "-o", os.path.join(d, "big.npz"))
        poses = bv[None] + 0.02 * np.random.default_rng(6).normal(size=(POSES, *bv.shape))
        np.save(os.path.join(d, "poses.npy"), poses)
        t_read = best_time(lambda: gcdeform.bindfile.load(os.path.join(d, "big.npz")), 1)
        t = _cli("apply", os.path.join(d, "big.npz"), os.path.join(d, "poses.npy"), "-o",
                 os.path.join(d, "out{index:03d}.npy"))
        size = os.path.getsize(os.path.join(d, "big.npz")) / 1e9
        print(f"cli: apply {POSES} poses to a {BIND_POINTS}-point bind ({size:.2f} GB): {t:.2f} s end to end; "
              f"reading the bind once takes {t_read:.2f} s")


def bench_normals():
    """apply with normals moved by cof(J) against apply without: a sphere mesh of ~100k vertices with one
    normal per vertex (OBJ ``v//vn``) in a 1,280-face cage, one pose, from an in-memory (page cache) bind."""
    import tempfile

    from gcdeform.io import write_mesh

    s = trimesh.creation.icosphere(7, radius=0.8)  # 163,842 vertices
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    cage = trimesh.creation.icosphere(3)
    cv, cf = np.asarray(cage.vertices), np.asarray(cage.faces)
    with tempfile.TemporaryDirectory() as d:
        lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
        lines += [f"vn {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v / np.linalg.norm(v, axis=1, keepdims=True)]
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in f + 1]
        with open(f"{d}/m.obj", "w") as fh:
            fh.write("\n".join(lines) + "\n")
        write_mesh(f"{d}/cage.obj", cv, faces=cf)
        write_mesh(f"{d}/pose.obj", cv + 0.05 * np.sin(3 * cv[:, [1, 2, 0]]), faces=cf)
        gcdeform.bind_file(f"{d}/m.obj", f"{d}/cage.obj", f"{d}/b.npz")
        runs = {mode: partial(gcdeform.apply_files, f"{d}/b.npz", [f"{d}/pose.obj"], f"{d}/o_{mode}.npy"
                              if mode == "none" else f"{d}/o_{mode}.obj", normals=None if mode == "none" else mode)
                for mode in ("none", "drop", "jacobian")}
        for fn in runs.values():
            fn()
        t = {mode: best_time(fn) for mode, fn in runs.items()}
    extra = t["jacobian"] - t["drop"]
    print(f"normals: apply of {len(v)} vertices x {len(cf)} faces, 1 pose: positions only (.npy) {t['none']:.3f} s, "
          f"OBJ without normals {t['drop']:.3f} s, OBJ with normals by cof(J) {t['jacobian']:.3f} s "
          f"(+{extra:.3f} s for the normals, {len(v) * len(cf) / extra / 1e6:.0f}"
          " M pairs/s)")


def bench_cage():
    """``generate_cage`` on a 60,000-vertex mesh at N = 500 (the issue's floor: 30 s): a torus of 300 x 200
    vertices with a body-like bulge, after a warm-up on a small mesh (the JIT cache)."""
    from gcdeform.cagegen import generate_cage

    small = trimesh.creation.icosphere(2)
    generate_cage(small.vertices, small.faces, max_faces=100)
    t = trimesh.creation.torus(1.0, 0.35, major_sections=300, minor_sections=200)
    v = np.asarray(t.vertices) * [1.0, 0.7, 1.0]
    for quads in (False, True):
        t0 = time.perf_counter()
        c = generate_cage(v, np.asarray(t.faces), max_faces=500, quad_dominant=quads)
        s = c.stats
        kind = f" ({s['quads']} quads)" if quads else ""
        print(f"cage{' --quads' if quads else ''}: {len(v)}-vertex mesh -> {s['faces']} faces{kind} (genus "
              f"{s['genus']}) in {time.perf_counter() - t0:.1f} s (floor 30); fit p95 {s['fit_p95']:.4f} "
              f"max {s['fit_max']:.4f}")


def bench_checksums(repeats=3):
    import zlib

    import crc32c
    from zlib_ng import zlib_ng

    from gcdeform.bindfile.npz_reader import NpzRows

    buf = np.random.default_rng(8).random(32 << 20).view(np.uint8)  # 256 MB
    hot = buf[:1 << 20]  # one chunk, in cache
    speed = {name: reps * a.nbytes / best_time(lambda f=f, a=a, r=reps: [f(a) for _ in range(r)], 3) / 1e9
             for name, f, a, reps in (("crc32c", crc32c.crc32c, buf, 1), ("crc32c hot", crc32c.crc32c, hot, 256),
                                      ("zlib.crc32", zlib.crc32, buf, 1), ("zlib_ng.crc32", zlib_ng.crc32, buf, 1))}
    print(f"checksums: {speed['crc32c']:.1f} GB/s crc32c ({speed['crc32c hot']:.1f} on a 1 MB chunk in cache), "
          f"{speed['zlib.crc32']:.1f} GB/s zlib.crc32 and {speed['zlib_ng.crc32']:.1f} GB/s zlib_ng.crc32 (the zip's "
          "CRC-32 as gcdeform computes it), 256 MB from memory, one thread")
    n = int(os.environ.get("GCDEFORM_BENCH_CHECKSUM_POINTS", 300_000))
    if not n:
        return
    m = trimesh.creation.icosphere(3)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    rng = np.random.default_rng(9)
    rows = 4096
    phi = rng.random((rows, len(v)))
    phi /= phi.sum(axis=1, keepdims=True)
    psi = 1e-3 * rng.normal(size=(rows, len(f)))
    pts = 0.5 * rng.random((n, 3)) - 0.25
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "b.npz")
        bind = gcdeform.bindfile.Bind(None, None, pts, np.zeros((0, 3), np.int64), v, f)
        with gcdeform.bindfile.BindWriter(path, n, (len(v), len(f)), np.float64, rows) as w:
            for s in range(0, n, rows):
                w.write_rows(s, phi[:min(rows, n - s)], psi[:min(rows, n - s)])
            w.finish(bind)
        np.save(os.path.join(d, "pose.npy"), v * 1.1)
        pose, out = [os.path.join(d, "pose.npy")], os.path.join(d, "out.npy")
        from gcdeform import deformation

        applier, check = deformation.row_applier, gcdeform.bindfile.Bind.check_rot64
        rot64 = NpzRows.rot64_checked

        def run(file, verify=True, crc=False):
            if not verify:  # the same reads and kernel, no checksum in it and none compared: the floor
                deformation.row_applier = lambda *a: (lambda f: lambda phi, psi, out, *_: f(phi, psi, out))(applier(*a))
                gcdeform.bindfile.Bind.check_rot64 = lambda *a: None
            if crc:  # the CRC-32C pass instead of the ROT64s (as for rows narrower than ROT64_MIN_ROW_BYTES)
                NpzRows.rot64_checked = property(lambda self: False)
            try:
                gcdeform.apply_files(file, pose, out)
            finally:
                deformation.row_applier, gcdeform.bindfile.Bind.check_rot64 = applier, check
                NpzRows.rot64_checked = rot64

        cases = {"checked": partial(run, path), "unchecked": partial(run, path, False),
                 "crc": partial(run, path, crc=True)}
        times = {k: [] for k in cases}
        for fn in cases.values():
            fn()  # warm-up: the page cache, the kernels
        for rep in range(max(repeats, 15)):  # interleaved, in turns, the median too: a 5% budget on a shared VM
            for key in list(cases)[rep % 3:] + list(cases)[:rep % 3]:
                t = time.perf_counter()
                cases[key]()
                times[key].append(time.perf_counter() - t)
        best = {k: min(v) for k, v in times.items()}
        med = {k: float(np.median(v)) for k, v in times.items()}
        gb = os.path.getsize(path) / 1e9

    def cost(key, of):
        return f"{100 * (of[key] / of['unchecked'] - 1):+.1f}%"
    print(f"checksums: apply 1 pose, {n} points x ({len(v)} + {len(f)}) coordinates ({gb:.1f} GB .npz, warm cache), "
          f"best (median) of {len(times['checked'])}: {best['checked']:.3f} s ({med['checked']:.3f}) with each "
          f"chunk's ROT64 computed in the product and compared, {best['unchecked']:.3f} s ({med['unchecked']:.3f}) "
          f"unchecked: {cost('checked', best)} ({cost('checked', med)}), budget 5%; read with the CRC-32C pass "
          f"{best['crc']:.3f} s, {cost('crc', best)} ({cost('crc', med)})")


def bench_caches(frames=100, block=10, repeats=5):
    from gcdeform.io.atomic import output_batch
    from gcdeform.io.cache import PointCacheWriter

    n = int(os.environ.get("GCDEFORM_BENCH_CACHE_POINTS", 1_000_000))
    if n == 0:
        return
    rng = np.random.default_rng(0)
    base = rng.random((n, 3))
    frames64 = np.stack([base + 0.001 * k for k in range(frames)])
    frames32 = frames64.astype(np.float32)
    folder = tempfile.mkdtemp(prefix="gcdeform-bench-caches-", dir=os.environ.get("GCDEFORM_BENCH_DIR"))
    side = int(np.sqrt(n))  # a USD stage is a Mesh, as apply writes it: a grid's triangles over the points
    i = np.arange(side * side).reshape(side, side)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    faces = np.vstack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])

    def npsave(sync, array=frames32):
        with open(os.path.join(folder, "a.npy"), "wb") as fh:
            np.save(fh, array)
            if sync:
                fh.flush()
                os.fsync(fh.fileno())

    def cache(ext, k=frames):
        if ext.startswith(".usd"):
            from gcdeform.io.usd import UsdCacheWriter

            writer = UsdCacheWriter(os.path.join(folder, "c" + ext), points=n, frames=k, fps=24.0, faces=faces)
        else:
            writer = PointCacheWriter(os.path.join(folder, "c" + ext), points=n, frames=k)
        with output_batch(), writer as w:
            for s in range(0, k, block):
                w.write(frames64[s:min(s + block, k)])

    jobs = {"numpy.save": partial(npsave, False), "numpy.save + fsync": partial(npsave, True),
            "numpy.save, float64": partial(npsave, False, frames64),
            ".pc2": partial(cache, ".pc2"), ".mdd": partial(cache, ".mdd")}
    try:
        import pxr  # noqa: F401

        jobs[".usdc"] = partial(cache, ".usdc")
    except ImportError:
        print("caches: no usd-core (pip install 'gcdeform[usd]'): .usdc and .usda left out")
    best = dict.fromkeys(jobs, np.inf)
    try:
        for _ in range(repeats):
            for name, fn in jobs.items():
                os.sync()  # the last run's dirty pages on disk first: each run starts with the same write-back
                t = time.perf_counter()
                fn()
                best[name] = min(best[name], time.perf_counter() - t)
                for f in os.listdir(folder):
                    os.remove(os.path.join(folder, f))
        gb = frames32.nbytes / 1e9
        print(f"caches: {n:,} vertices x {frames} frames ({gb:.2f} GB of float32), in blocks of {block} frames")
        for name, t in best.items():
            print(f"  {name:20s} {t:6.2f} s  {gb / t:5.2f} GB/s  {t / best['numpy.save']:5.2f}x numpy.save  "
                  f"{t / best['numpy.save + fsync']:5.2f}x numpy.save + fsync")
        if "pxr" in sys.modules:
            t = time.perf_counter()
            cache(".usda", k=10)
            t = time.perf_counter() - t
            size = os.path.getsize(os.path.join(folder, "c.usda"))
            print(f"  .usda, 10 frames     {t:6.2f} s  {size / 1e9:.2f} GB of text "
                  f"({t * frames / 10:.0f} s for {frames} frames at that rate)")
    finally:
        for f in os.listdir(folder):
            os.remove(os.path.join(folder, f))
        os.rmdir(folder)


def main():
    if len(sys.argv) > 1:  # e.g. `python bench/bench.py first_run small_jobs`: those only
        for name in sys.argv[1:]:
            globals()[f"bench_{name}"]()
        return
    bench_cage()
    bench_first_touch()
    bench_bind()
    bench_report()
    bench_metrics()
    bench_splats()
    bench_2d()
    bench_bilinear()
    bench_bilinear_bind()
    bench_deform()
    bench_apply()
    bench_checksums()
    bench_normals()
    bench_check()
    bench_cli()
    bench_small_jobs()
    bench_plain_chunks()
    bench_first_run()
    bench_fit()
    bench_caches()


if __name__ == "__main__":
    main()
