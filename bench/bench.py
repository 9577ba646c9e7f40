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

Plain output, one figure per line. Runs in about a minute on two cores.
"""

import time
from functools import partial

import numba
import numpy as np
import trimesh

import gcdeform
from gcdeform import green3d
from gcdeform.cage import signed_volume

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
    g = green3d.CageGeometry(v, f)
    outputs = np.zeros((len(x), len(v))), np.zeros((len(x), len(f))), np.zeros(len(x), dtype=np.bool_)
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


def bind_kernel_only(g, x, phi, psi, mask):
    """The bind kernel alone, writing into outputs that are already mapped.

    Uses gcdeform's private kernel: it separates the kernel's own speed from the
    first touch of fresh output memory, which dominates on some machines.
    """
    green3d._kernel(x, g.vertices, g.edges, g.edge_vec, g.edge_len, g.edge_scale, g.faces, g.face_edges,
                    g.face_consts, g.corner_ptr, g.corner_slots, 1e-12 * g.diagonal, green3d.LANES,
                    numba.get_num_threads(), phi, psi, mask)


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


def main():
    bench_first_touch()
    bench_bind()
    bench_deform()


if __name__ == "__main__":
    main()
