"""``python -m fuzz``: run the fuzz targets (``make fuzz``); exit 1 if any defect was found, 2 on an
error of the fuzzer itself.

    python -m fuzz [--seconds 600] [--targets ply,obj] [--findings findings] [--cli-share 0.25]
                   [--memory 4GB] [--seed 0]

Prints, per target: executions (in-process calls and commands), time, and each distinct defect with
where its shrunk input was saved. ``--list`` names the targets; a family name (``ply``, ``stl``,
``bind``) stands for its targets (``ply_ascii,ply_binary``).
"""

import argparse
import os
import sys
import time


def _bytes(text):
    units = {"kb": 1 << 10, "mb": 1 << 20, "gb": 1 << 30}
    t = text.strip().lower()
    for u, k in units.items():
        if t.endswith(u):
            return int(float(t[:-2]) * k)
    return int(t)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m fuzz", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=float(os.environ.get("FUZZ_SECONDS", 600)))
    ap.add_argument("--targets", default=os.environ.get("FUZZ_TARGETS", ""))
    ap.add_argument("--findings", default=os.environ.get("FUZZ_FINDINGS", "findings"))
    ap.add_argument("--cli-share", type=float, default=0.25,
                    help="the share of each target's time for real commands (0: none)")
    ap.add_argument("--call-seconds", type=float, default=10.0, help="time limit of one in-process call")
    ap.add_argument("--memory", default=os.environ.get("FUZZ_MEMORY", "6GB"), help="RLIMIT_AS of the fuzzer")
    ap.add_argument("--seed", type=int, default=int(os.environ.get("FUZZ_SEED", 0)))
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args(argv)

    from .targets import TARGETS

    if args.list:
        print("\n".join(TARGETS))
        return 0
    names = []
    for t in (t.strip() for t in args.targets.split(",") if t.strip()):  # "ply": ply_ascii and ply_binary
        names += [t] if t in TARGETS else [n for n in TARGETS if n.startswith(t + "_")] or [t]
    names = names or list(TARGETS)
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        ap.error(f"unknown target(s) {', '.join(unknown)}; see --list")

    from .run import Runner, limit_memory

    runner = Runner(args.seconds, args.findings, cli_share=args.cli_share, call_seconds=args.call_seconds,
                    rng_seed=args.seed)
    limit_memory(_bytes(args.memory))  # after the seeds: they need the real compilers and imports
    total, broken = 0, []
    t0 = time.monotonic()
    try:
        for name in names:
            try:
                s = runner.run_target(name)
            except Exception as e:  # a bug of the fuzzer itself: say so, go on with the other targets
                import traceback

                traceback.print_exc()
                from .run import _leaves

                kinds = ", ".join(sorted({type(x).__name__ for x in _leaves(e)}))
                print(f"{name}: fuzzer error ({type(e).__name__}: {e}; {kinds}); target skipped", flush=True)
                broken.append(name)
                continue
            total += len(s.findings)
            print(f"{name}: {s.calls} calls, {s.commands} commands ({s.cli_seconds:.0f} s), {s.seconds:.0f} s, "
                  f"{len(s.findings)} defect(s)", flush=True)
            for sig, f in sorted(s.findings.items()):
                print(f"  - {sig} [{f.entry}; {f.count} input(s)] -> {f.folder}", flush=True)
    finally:
        runner.close()
    print(f"fuzz: {total} defect(s) in {len(names)} target(s), {time.monotonic() - t0:.0f} s"
          + (f"; inputs saved under {args.findings}/" if total else ""))
    return 2 if broken else 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
