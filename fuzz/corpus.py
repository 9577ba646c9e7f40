"""``python -m fuzz.corpus FINDING [FINDING ...]``: add saved findings to ``tests/fuzz_corpus/``.

FINDING is a folder that ``make fuzz`` saved (``findings/TARGET/NN``). Its shrunk input (``min_*``)
is cut further (:func:`cut`: lines, then byte runs, dropped while the defect stays, in a scratch copy), copied
as ``tests/fuzz_corpus/TARGET-NN-SEED`` (``TARGET-NN.2-SEED`` if that name is taken: :func:`free_name`) and
listed in ``corpus.json`` with the first entry
point of its target that still shows the defect today, and the defect's signature as the open
``defect`` (the replay marks it xfail, strict, until it is fixed: then it fails the run until the
``defect`` is dropped). A finding that no
entry point shows in process (a command-line one) is reported and skipped.
"""

import json
import os
import pathlib
import shutil
import sys
import tempfile

from gcdeform.io.atomic import atomic_write

from . import check, seeds
from .targets import TARGETS, Env

MEMORY = 3 << 30  # the RLIMIT_AS a MemoryError case is replayed under (make fuzz runs under 6 GB)
CORPUS = pathlib.Path(__file__).resolve().parents[1] / "tests" / "fuzz_corpus"


def reproduce(target, path, env, signature=None, memory=None):
    """The first entry point of ``target`` that shows a defect on ``path`` (``signature``'s, when given):
    ``(entry label, defect)``, or ``(None, None)``; under RLIMIT_AS ``memory`` in a child, when given."""
    for e in TARGETS[target].entries:
        for d in replay({"target": target, "entry": e.label, "memory": memory}, path, env):
            if signature is None or d.signature == signature:
                return e.label, d
    return None, None


def replay(case, path, env):
    """The defects the corpus ``case`` (a corpus.json entry) shows today, reading its file at ``path``.

    A case with ``"memory"`` (bytes) runs in a child process under that RLIMIT_AS, as ``make fuzz`` runs:
    a reader that allocates what a header claims fails there with a MemoryError, which it may hide (an
    unlimited process only reserves the pages and never touches them).
    """
    if case.get("memory"):
        import subprocess

        code = ("import json, resource, sys; from fuzz import corpus, targets; "
                f"resource.setrlimit(resource.RLIMIT_AS, ({int(case['memory'])}, resource.RLIM_INFINITY)); "
                f"found = corpus.replay({dict(case, memory=None)!r}, {str(path)!r}, "
                f"targets.Env({env.seeds!r}, {env.out!r})); "
                "print(json.dumps([[d.symptom, d.where, d.detail] for d in found]))")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           env=dict(os.environ, PYTHONPATH=str(CORPUS.parents[1])))
        if r.returncode:
            return [check.Defect(f"replay exit {r.returncode}", "?", r.stderr[-2000:])]
        return [check.Defect(*d) for d in json.loads(r.stdout.strip().splitlines()[-1])]
    entry = next(e for e in TARGETS[case["target"]].entries if e.label == case["entry"])
    return check.call(lambda: entry.fn(str(path), env), str(path), names=pathlib.Path(path).name if entry.names
                      else None, out=env.out, outputs=entry.outputs, collect=TARGETS[case["target"]].tree)


def cut(target, path, label, signature, env, budget=3000):
    """Drop lines (text), then byte runs, of the file at ``path`` while ``label`` still shows ``signature``:
    Hypothesis shrinks the edits, not the seed they were made to, so a crasher can be cut a lot further.

    Each trial is written to a scratch copy of the same name in a temporary folder (a reader's error names
    the file); ``path`` is replaced, atomically, by the final cut only, so that an interrupted or failing
    run leaves the crasher as it was.
    """
    entry = next(e for e in TARGETS[target].entries if e.label == label)
    with tempfile.TemporaryDirectory() as scratch:
        trial_path = pathlib.Path(scratch) / path.name

        def shows(data):
            trial_path.write_bytes(data)
            found = check.call(lambda: entry.fn(str(trial_path), env), str(trial_path),
                               names=path.name if entry.names else None, out=env.out, outputs=entry.outputs)
            return any(d.signature == signature for d in found)

        data = path.read_bytes()
        for sep in (b"\n", None):
            units = data.split(b"\n") if sep else [data[i:i + 1] for i in range(len(data))]
            join = (lambda u: b"\n".join(u)) if sep else (lambda u: b"".join(u))
            size = max(len(units) // 2, 1)
            while size >= 1 and budget > 0:
                i, changed = 0, False
                while i < len(units) and budget > 0:
                    trial = units[:i] + units[i + size:]
                    budget -= 1
                    if trial and shows(join(trial)):
                        units, changed = trial, True
                    else:
                        i += size
                if not changed:
                    size //= 2
            data = join(units)
            if len(data) > 4096:
                break  # byte by byte would take too long: keep the lines' result
        assert shows(data)
    with atomic_write(path) as fh:
        fh.write(data)
    return data


def free_name(target, finding, seed, taken):
    """``TARGET-NN-SEED``, the corpus name of finding ``NN`` (a folder name) of ``target`` whose input is
    ``SEED``; ``TARGET-NN.2-SEED`` (.3, ...) when that name is in ``taken`` already: findings of two
    ``make fuzz`` runs are numbered from 00 each, and one must not replace the other."""
    name, n = f"{target}-{finding}-{seed}", 1
    while name in taken:
        n += 1
        name = f"{target}-{finding}.{n}-{seed}"
    return name


def _place(src, dst):
    """Copy the finished case ``src`` to ``dst`` in the corpus, never over an existing one."""
    if src.is_dir():
        shutil.copytree(src, dst)  # FileExistsError if it exists
    else:
        with atomic_write(dst, replace=False) as fh:
            fh.write(src.read_bytes())


def main(folders):
    manifest = CORPUS / "corpus.json"
    doc = json.loads(manifest.read_text())
    taken = {c["file"] for c in doc["cases"]} | {p.name for p in CORPUS.iterdir()}
    with tempfile.TemporaryDirectory() as tmp:
        seeds.build(tmp, kinds=("obj",))
        env = Env(tmp, tempfile.mkdtemp(dir=tmp))
        work = pathlib.Path(tempfile.mkdtemp(dir=tmp))  # a case is cut here, and copied to the corpus when done
        for folder in map(pathlib.Path, folders):
            info = json.loads((folder / "defect.json").read_text())
            src = next(folder.glob("min_*"))
            name = free_name(info["target"], folder.name, src.name.removeprefix("min_"), taken)
            case = work / name
            shutil.copytree(src, case) if src.is_dir() else shutil.copyfile(src, case)
            memory = MEMORY if "MemoryError" in info["signature"] else None
            label, d = reproduce(info["target"], case, env, info["signature"], memory)
            if label is None:
                print(f"{folder}: no entry point shows {info['signature']!r} in process; skipped")
                continue
            if case.is_file() and not memory:
                cut(info["target"], case, label, d.signature, env)
            _place(case, CORPUS / name)
            taken.add(name)
            text = (d.detail.strip().splitlines() or [""])[0].replace(str(case), name)[:160]  # a timeout has none
            doc["cases"].append({"file": name, "target": info["target"], "entry": label,
                                 "defect": f"{d.signature}: {text}"}
                                | ({"memory": memory} if memory else {}))
            with atomic_write(manifest, "w") as fh:  # after each case: an interrupt keeps it whole and true
                fh.write(json.dumps(doc, indent=1) + "\n")
            print(f"{CORPUS / name}: {label}: {d.signature}")


if __name__ == "__main__":
    main(sys.argv[1:])
