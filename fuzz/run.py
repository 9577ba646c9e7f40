"""The fuzz driver: Hypothesis runs each target for a given time; defects are shrunk, saved and counted.

A target runs in batches: a batch of in-process examples (each a mutated
input and one of the target's entry points, :func:`fuzz.check.call`), then,
while the commands have had less than ``cli_share`` of the target's time, a
few real commands on mutated inputs (:func:`fuzz.check.cli`; a command
costs a second or two, a reader call milliseconds). Hypothesis shrinks each new defect;
the driver keeps, per distinct signature, the first input that showed it
(``raw``) and the last one, which is Hypothesis's shrunk example (``min``),
and saves both under ``findings/TARGET/NN/``. A defect found once is not
raised again in later batches, so the time goes to finding others.

The process runs under an RLIMIT_AS (``memory``), so a reader that
allocates what a header claims shows as a MemoryError.
"""

import dataclasses
import json
import os
import pathlib
import random
import resource
import shutil
import tempfile
import time
import warnings

from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from . import check, mutate, seeds
from .targets import TARGETS, Env


@dataclasses.dataclass
class Finding:
    defect: check.Defect
    raw: object
    min: object
    raw_seed: str  # the seed file each was made from
    min_seed: str
    entry: str
    count: int = 1


@dataclasses.dataclass
class Stats:
    target: str
    calls: int = 0
    commands: int = 0
    seconds: float = 0.0
    cli_seconds: float = 0.0
    findings: dict = dataclasses.field(default_factory=dict)


def _write_input(target, work, data, name):
    """The mutated input on disk as ``work/fuzzed_<name>``: a file, or a folder for a store; its path."""
    path = os.path.join(work, "fuzzed_" + name)
    if os.path.isdir(path):
        shutil.rmtree(path)
    elif os.path.exists(path):
        os.remove(path)
    if target.tree:
        for rel, body in data.items():
            q = os.path.join(path, rel)
            os.makedirs(os.path.dirname(q), exist_ok=True)
            with open(q, "wb") as fh:
                fh.write(body)
        os.makedirs(path, exist_ok=True)
    else:
        with open(path, "wb") as fh:
            fh.write(data)
    return path


def _read_tree(folder):
    return {str(q.relative_to(folder)): q.read_bytes() for q in sorted(pathlib.Path(folder).rglob("*")) if q.is_file()}


def _leaves(e):
    """The exceptions inside ``e``, through nested exception groups (Hypothesis's several failures, flaky ones)."""
    inner = getattr(e, "exceptions", None)
    return [e] if inner is None else [x for i in inner for x in _leaves(i)]


class Runner:
    """Runs the targets: ``seconds`` each, ``findings`` folder, ``cli_share`` of the time for commands (0: none)."""

    def __init__(self, seconds, findings, *, cli_share=0.25, call_seconds=10.0, rng_seed=0, batch=100, log=print,
                 seed_dir=None):
        self.seconds, self.findings, self.cli_share = seconds, pathlib.Path(findings), cli_share
        self.call_seconds, self.batch, self.log = call_seconds, batch, log
        self.rng = random.Random(rng_seed)
        self.tmp = tempfile.mkdtemp(prefix="gcdeform-fuzz-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        self.seed_dir = seed_dir or os.path.join(self.tmp, "seeds")
        self.seeds = seeds.build(self.seed_dir)
        self.env = Env(self.seed_dir, os.path.join(self.tmp, "out"))
        os.makedirs(self.env.out, exist_ok=True)
        self.work = os.path.join(self.tmp, "work")
        os.makedirs(self.work, exist_ok=True)

    def close(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def _seed_data(self, target):
        paths = [p for k in target.kinds for p in self.seeds[k]]
        return paths, [_read_tree(p) if target.tree else p.read_bytes() for p in paths]

    def _strategy(self, target, data):
        return mutate.mutated_tree(data) if target.tree else mutate.mutated(data, target.ops)

    def _record(self, stats, defects, raw, name, entry, known):
        fresh = []
        for d in defects:
            f = stats.findings.get(d.signature)
            if f is None:
                stats.findings[d.signature] = Finding(d, raw, raw, name, name, entry)
            else:
                # the last input that showed it is Hypothesis's shrunk example (it replays that one last)
                f.min, f.min_seed, f.entry, f.count, f.defect = raw, name, entry, f.count + 1, d
            if d.signature not in known:
                fresh.append(d)
        return fresh

    def _batch(self, target, stats, paths, data, n, cli, hard_end):
        """One Hypothesis run of ``n`` examples; the defects it raised stay recorded in ``stats``."""
        known = set(stats.findings)
        strategy = self._strategy(target, data)
        picks = st.integers(0, len(target.commands if cli else target.entries) - 1)

        @seed(self.rng.getrandbits(64))
        @settings(max_examples=n, deadline=None, database=None, derandomize=False, report_multiple_bugs=True,
                  suppress_health_check=list(HealthCheck), phases=[Phase.generate, Phase.shrink])
        @given(strategy, picks)
        def run(sample, pick):
            if time.monotonic() > hard_end:
                return  # out of time: shrinking stops here
            i, body = sample
            suffix = paths[i].name
            path = _write_input(target, self.work, body, suffix)
            if cli:
                argv, outputs = target.commands[pick]
                stats.commands += 1
                argv = [path if a == "{in}" else getattr(self.env, a[1:-1]) if a[:1] == "{" and a[1:-1].isalpha()
                        else a for a in argv]
                defects = check.cli(argv, path, self.env.out, outputs)
                entry = " ".join(["gcdeform", argv[0]])
            else:
                e = target.entries[pick]
                stats.calls += 1
                defects = check.call(lambda: e.fn(path, self.env), path, timeout=self.call_seconds,
                                     names=os.path.basename(path) if e.names else None, out=self.env.out,
                                     outputs=e.outputs, collect=target.tree)
                entry = e.label
            fresh = self._record(stats, defects, body, suffix, entry, known)
            if fresh:
                check.raise_distinct(fresh[0])

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Hypothesis's own (large reprs of the inputs)
                run()
        except Exception as e:  # the defects Hypothesis found and shrank (or found flaky): recorded already
            if not all(isinstance(x, check.Defect) for x in _leaves(e)):
                raise  # a bug of the fuzzer itself

    def warm_up(self, target, stats, paths, data, timeout=600.0):
        """Every entry point once on every seed, unmutated: compiles the kernels outside the per-call time
        limit (a first call of ``report_files`` takes ~10 s); a seed that shows a defect is a finding too."""
        for path, body in zip(paths, data, strict=True):
            for e in target.entries:
                p = _write_input(target, self.work, body, path.name)
                defects = check.call(lambda e=e, p=p: e.fn(p, self.env), p, timeout=timeout,
                                     names=os.path.basename(p) if e.names else None, out=self.env.out,
                                     outputs=e.outputs, collect=target.tree)
                self._record(stats, defects, body, path.name, e.label + " (unmutated seed)", set())

    def run_target(self, name):
        target = TARGETS[name]
        stats = Stats(name)
        paths, data = self._seed_data(target)
        self.warm_up(target, stats, paths, data)
        start = time.monotonic()
        end = start + self.seconds
        hard_end = end + max(30.0, 0.1 * self.seconds)
        while time.monotonic() < end:
            self._batch(target, stats, paths, data, self.batch, False, hard_end)
            while target.commands and stats.cli_seconds < self.cli_share * (time.monotonic() - start) \
                    and time.monotonic() < end:
                t = time.monotonic()
                self._batch(target, stats, paths, data, 4, True, hard_end)
                stats.cli_seconds += time.monotonic() - t
        stats.seconds = time.monotonic() - start
        self.save(target, stats)
        return stats

    def save(self, target, stats):
        """Each finding's shrunk (``min``) and first (``raw``) input and what happened, under findings/TARGET/."""
        folder = self.findings / target.name
        shutil.rmtree(folder, ignore_errors=True)  # this run's findings only
        for k, (sig, f) in enumerate(sorted(stats.findings.items())):
            d = folder / f"{k:02d}"
            d.mkdir(parents=True)
            for label, body, name in (("min", f.min, f.min_seed), ("raw", f.raw, f.raw_seed)):
                p = d / f"{label}_{name}"
                if target.tree:
                    for rel, b in body.items():
                        (p / rel).parent.mkdir(parents=True, exist_ok=True)
                        (p / rel).write_bytes(b)
                else:
                    p.write_bytes(body)
            (d / "defect.json").write_text(json.dumps({
                "target": target.name, "signature": sig, "symptom": f.defect.symptom, "where": f.defect.where,
                "entry": f.entry, "seed": f.min_seed, "count": f.count, "detail": f.defect.detail}, indent=2))
            f.folder = d


def limit_memory(nbytes):
    """RLIMIT_AS for this process and its children: a huge allocation becomes a MemoryError."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        nbytes = min(nbytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (nbytes, hard))
