"""Scale: peak memory and time of whole ``gcdeform`` commands on big problems, as a user runs them.

Each job runs the real command line in a subprocess under ``/usr/bin/time -v``
(peak RSS of the whole process: interpreter, libraries, mesh, buffers,
outputs) with the default 1 GB memory budget, in a scratch folder (needs
~10 GB of free disk; removed at the end). JIT caches are warmed first, so the
figures are those of a second run.

- ``floors``: the issue's memory floors (each <= 1.5 GB): deform of 2M points x a
  1,280-face cage x 3 poses to .npy; bind of 1M points to .zarr --float32
  (a 7.7 GB store) and apply of 10 poses from it; report --json of 300k points
  x 40 poses; and deform --scheduler local:1 against local:2 on 400k points (``scaling``), beside the
  same deform in one process on 1 and 2 kernel threads.
- ``table``: the README's cost table: time and peak memory against N (points),
  T (cage faces) and K (poses) for bind, apply, deform and report.

Usage: ``python bench/bench_scale.py [floors] [scaling] [table] [--keep DIR]``.
"""

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import trimesh

HERE = os.path.dirname(os.path.abspath(__file__))
GCDEFORM = [sys.executable, "-m", "gcdeform"]


def make_inputs(d, n, subdivisions, poses, seed=0):
    """Points in a ball inside an icosphere cage (subdivisions 2/3/4: 320/1,280/5,120 faces) and ``poses`` poses."""
    from gcdeform.io import write_mesh

    m = trimesh.creation.icosphere(subdivisions)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, 3))
    x *= (0.9 * rng.random(n) ** (1 / 3) / np.linalg.norm(x, axis=1))[:, None]
    tag = f"n{n}_t{len(f)}"
    pts = os.path.join(d, f"{tag}.npy")
    if not os.path.exists(pts):
        np.save(pts, x)
    cage = os.path.join(d, f"cage{len(f)}.obj")
    write_mesh(cage, v, faces=f)
    names = []
    for k in range(poses):
        name = os.path.join(d, f"cage{len(f)}_pose{k:03d}.obj")
        if not os.path.exists(name):
            write_mesh(name, v * (1 + 0.05 * np.sin(k + 3 * v[:, :1])) + 0.02 * k, faces=f)
        names.append(name)
    return pts, cage, names


def run(args, env=None):
    """(seconds, peak RSS bytes) of one command; raises on a non-zero exit."""
    t = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-v", *GCDEFORM, *args], capture_output=True, text=True,
                       env={**os.environ, **(env or {})})
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"failed: gcdeform {' '.join(args)}\n{r.stderr[-2000:]}")
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1)) * 1024
    return wall, rss


def show(what, wall, rss, limit=None):
    verdict = "" if limit is None else ("  (floor 1.5 GB: met)" if rss <= limit else "  (floor 1.5 GB: MISSED)")
    print(f"{what}: {wall:.1f} s, peak RSS {rss / 1e9:.2f} GB{verdict}", flush=True)


def floors(d):
    gb = 1.5e9
    pts, cage, poses = make_inputs(d, 2_000_000, 3, 10)
    run(["deform", pts, cage, poses[0], "-o", os.path.join(d, "warm.npy"), "-q"])  # warm the JIT cache
    show("deform 2M points x 1280 faces x 3 poses -> .npy",
         *run(["deform", pts, cage, *poses[:3], "-o", os.path.join(d, "d_{stem}.npy"), "-q"]), gb)
    pts, cage, poses = make_inputs(d, 1_000_000, 3, 10)
    store = os.path.join(d, "b1m.zarr")
    wall, rss = run(["bind", pts, cage, "-o", store, "--float32", "-q"])
    size = sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(store) for f in fs)
    show(f"bind 1M points x 1280 faces -> .zarr --float32 ({size / 1e9:.1f} GB store)", wall, rss, gb)
    show("apply 10 poses from that store", *run(["apply", store, *poses, "-o", os.path.join(d, "a_{stem}.npy"),
                                                 "-q"]), gb)
    shutil.rmtree(store)
    pts, cage, poses = make_inputs(d, 300_000, 3, 40)
    bind = os.path.join(d, "b300k.npz")
    run(["bind", pts, cage, "-o", bind, "-q"])
    show("report --json 300k points x 40 poses", *run(["report", bind, *poses, "--json", "-q"]), gb)
    os.remove(bind)
    scaling(d, subdivisions=(3,))  # the floor's own cage; the job ``scaling`` adds a 5,120-face one


def scaling(d, repeats=3, subdivisions=(3, 4)):
    """deform of 400k points on ``--scheduler local:1`` against ``local:2``, best of ``repeats`` (interleaved:
    a busy VM slows every case alike), beside the same deform in one process on 1 and 2 kernel threads: the
    machine's own two-core scaling of the job, which no scheduler can beat. With the 1,280-face cage of the
    other floors, and with a 5,120-face one (4x the work per point against the same start-up costs)."""
    for sub in subdivisions:
        _scaling(d, repeats, sub)


def _scaling(d, repeats, subdivisions):
    pts, cage, poses = make_inputs(d, 400_000, subdivisions, 1)
    faces = (320, 1280, 5120)[subdivisions - 2]
    cases = {"local:1": (["--scheduler", "local:1"], {}), "local:2": (["--scheduler", "local:2"], {}),
             "1 thread": (["--scheduler", "none"], {"NUMBA_NUM_THREADS": "1"}),
             "2 threads": (["--scheduler", "none"], {"NUMBA_NUM_THREADS": "2"})}
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(repeats):
        for key, (extra, env) in cases.items():
            out = os.path.join(d, "scaling.npy")
            best[key] = min(best[key], run(["deform", pts, cage, poses[0], "-o", out, "-q", *extra], env)[0])
            os.remove(out)
    print(f"deform 400k points x {faces} faces, best of {repeats}: --scheduler local:1 {best['local:1']:.1f} s, "
          f"local:2 {best['local:2']:.1f} s: {best['local:1'] / best['local:2']:.2f} x (cluster start-up included); "
          f"in one process, 1 kernel thread {best['1 thread']:.1f} s, 2 threads {best['2 threads']:.1f} s: "
          f"{best['1 thread'] / best['2 threads']:.2f} x (this machine's two-core scaling of the job)", flush=True)


def table(d):
    print("\n| job | N points | T faces | K poses | time (s) | peak RSS (GB) |\n|---|---|---|---|---|---|")
    for n, sub, k in [(30_000, 3, 1), (100_000, 3, 1), (300_000, 3, 1), (100_000, 2, 1), (100_000, 4, 1),
                      (100_000, 3, 10), (100_000, 3, 40)]:
        pts, cage, poses = make_inputs(d, n, sub, k)
        t = (320, 1280, 5120)[sub - 2]
        bind = os.path.join(d, "t.npz")
        run(["deform", pts, cage, poses[0], "-o", os.path.join(d, "warm.npy"), "-q"])  # warm the cache for this T
        rows = [("bind (.npz)", run(["bind", pts, cage, "-o", bind, "-q"])),
                ("apply", run(["apply", bind, *poses, "-o", os.path.join(d, "o_{index}.npy"), "-q"])),
                ("deform", run(["deform", pts, cage, *poses, "-o", os.path.join(d, "o_{index}.npy"), "-q"])),
                ("report", run(["report", bind, *poses, "--json", "-q"]))]
        for job, (wall, rss) in rows:
            if job == "bind (.npz)" and k > 1:
                continue
            print(f"| {job} | {n:,} | {t:,} | {k} | {wall:.1f} | {rss / 1e9:.2f} |", flush=True)
        os.remove(bind)


def main():
    args = sys.argv[1:]
    keep = None
    if "--keep" in args:
        keep = args[args.index("--keep") + 1]
        args = [a for a in args if a not in ("--keep", keep)]
    d = keep or tempfile.mkdtemp(prefix="gcdeform-scale-")
    os.makedirs(d, exist_ok=True)
    try:
        for job in args or ["floors", "table"]:
            {"floors": floors, "scaling": scaling, "table": table}[job](d)
    finally:
        if keep is None:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
