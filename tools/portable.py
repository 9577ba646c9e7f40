"""Run the test suite under other CPUs' arithmetic: ``make test-portable``.

The same code rounds differently on another CPU in two ways: numba compiles for
the host (vector width, FMA contraction, fastmath's reassociation), and numpy
dispatches its SIMD loops by the CPU at run time. Each variant below runs the
suite (or, with ``--kernels``, the tests marked ``kernels``) in a subprocess
with one of them changed:

- ``numba:NAME``: the kernels compiled for CPU NAME with that CPU's own
  features (``NUMBA_CPU_NAME=NAME NUMBA_CPU_FEATURES=``), for every target in
  :data:`TARGETS` the host can execute (a target whose instructions the host
  lacks would die of an illegal instruction, so it is skipped, and said so);
- ``numpy:LEVEL``: numpy's dispatched loops narrowed to a lower level
  (``NPY_DISABLE_CPU_FEATURES``), from the targets this numpy build lists.

OpenBLAS's kernels are left as the machine chooses (``OPENBLAS_CORETYPE`` is
never touched): the tests' tolerances come from error bounds, which hold for
any BLAS. Each numba variant caches its kernels in its own folder under
``.portable-cache/`` so that a second run is warm and no variant reads
another's machine code. Exit status: 0 if every variant passed, else 1.

Usage: ``python tools/portable.py [--kernels] [--only NAME ...] [-- PYTEST ARGS]``
"""

import argparse
import os
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent

#: numba targets, each with the LLVM features the host must have to run its code (x86-64 only;
#: ``generic`` is every architecture's baseline). Levels of the x86-64 psABI, and two real CPUs.
TARGETS = {
    "generic": (),
    "x86-64-v2": ("sse4.2", "popcnt", "ssse3"),
    "haswell": ("avx2", "fma", "bmi", "bmi2", "f16c", "movbe", "lzcnt"),
    "skylake-avx512": ("avx2", "fma", "bmi", "bmi2", "avx512f", "avx512cd", "avx512bw", "avx512dq",
                       "avx512vl"),
}


def host_features():
    """The host CPU's LLVM feature names that are on (``{"avx2", ...}``)."""
    import llvmlite.binding as ll

    return {name for name, on in ll.get_host_cpu_features().items() if on}


def numba_variants():
    """``[(name, env or None, why skipped)]`` for each numba target."""
    machine = platform.machine().lower()
    have = host_features()
    out = []
    for cpu, needs in TARGETS.items():
        if cpu != "generic" and machine not in ("x86_64", "amd64"):
            out.append((f"numba:{cpu}", None, f"an x86-64 target on {machine}"))
        elif missing := [f for f in needs if f not in have]:
            out.append((f"numba:{cpu}", None, f"this CPU lacks {', '.join(missing)}"))
        else:
            cache = ROOT / ".portable-cache" / cpu
            out.append((f"numba:{cpu}", {"NUMBA_CPU_NAME": cpu, "NUMBA_CPU_FEATURES": "",
                                         "NUMBA_CACHE_DIR": str(cache)}, None))
    return out


def numpy_variants():
    """``[(name, env, None)]``: numpy's dispatched loops without AVX-512, and with none at all."""
    from numpy._core import _multiarray_umath as um

    dispatch = [f for f in um.__cpu_dispatch__ if um.__cpu_features__.get(f)]
    wide = [f for f in dispatch if "512" in f or f.endswith("_V4")]
    out = []
    if wide and len(wide) < len(dispatch):
        out.append(("numpy:no-avx512", {"NPY_DISABLE_CPU_FEATURES": " ".join(wide)}, None))
    if dispatch:
        out.append(("numpy:baseline", {"NPY_DISABLE_CPU_FEATURES": " ".join(dispatch)}, None))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernels", action="store_true", help="only the tests marked 'kernels'")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="these variants (e.g. numba:generic)")
    parser.add_argument("pytest_args", nargs="*", help="after --: passed to pytest")
    args = parser.parse_args(argv)
    variants = numba_variants() + numpy_variants()
    if args.only:
        unknown = set(args.only) - {name for name, _, _ in variants}
        if unknown:
            parser.error(f"no variant {', '.join(sorted(unknown))}; there are "
                         f"{', '.join(name for name, _, _ in variants)}")
        variants = [v for v in variants if v[0] in args.only]
    cmd = [sys.executable, "-m", "pytest", "-n", "auto", "--dist", "loadscope", "-p", "no:cacheprovider"]
    if args.kernels:
        cmd += ["-m", "kernels"]
    cmd += args.pytest_args
    results = []
    for name, env, skipped in variants:
        if skipped:
            print(f"portable: {name}: skipped ({skipped})", flush=True)
            results.append((name, "skipped", 0.0))
            continue
        print(f"portable: {name}: {' '.join(f'{k}={v!r}' for k, v in env.items())}", flush=True)
        t = time.perf_counter()
        rc = subprocess.call(cmd, cwd=ROOT, env={**os.environ, **env})
        results.append((name, "passed" if rc == 0 else f"FAILED (exit {rc})", time.perf_counter() - t))
    print("portable: summary")
    for name, outcome, seconds in results:
        print(f"  {name:20s} {outcome:18s} {seconds:6.0f} s")
    return 1 if any(o.startswith("FAILED") for _, o, _ in results) else 0


if __name__ == "__main__":
    sys.exit(main())
