"""The fuzz corpus replayed, and a short fuzz profile (issue 15; the long one is ``make fuzz``).

``tests/fuzz_corpus/`` holds minimised inputs that ``make fuzz`` found
(:mod:`fuzz`), listed in ``corpus.json`` with the target and entry point that
read them. Each is its own case: the entry point on the file must return or
raise a GcdeformError naming the file, with no warning, no library log record,
no output on stdout/stderr, the input unchanged and nothing left behind
(:func:`fuzz.check.call`); a case with ``"memory"`` runs in a child under
that RLIMIT_AS, as ``make fuzz`` does (:func:`fuzz.corpus.replay`). A case whose defect is still open carries its name
in ``"defect"`` and is marked xfail, strict: once the defect is fixed the case passes, which fails the run
until its ``"defect"`` is dropped from corpus.json (then it is replayed as a case that must pass).
"""

import json
import logging
import os
import pathlib
import shutil
import sys
import time
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the fuzz package lives at the top of the repository

from fuzz import check, corpus, mutate, seeds  # noqa: E402
from fuzz.targets import TARGETS, Env  # noqa: E402
from gcdeform.errors import MeshIOError  # noqa: E402

CORPUS = pathlib.Path(__file__).parent / "fuzz_corpus"
CASES = json.loads((CORPUS / "corpus.json").read_text())["cases"]
SMOKE = ("obj", "off", "ply_ascii", "ply_binary", "npy", "polygon2d")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_seeds")
    built = seeds.build(d, kinds=SMOKE)
    (d / "out").mkdir()
    _compile_kernels(tmp_path_factory.mktemp("warm"))
    return Env(str(d), str(d / "out")), built


def _compile_kernels(d):
    """Run every entry point's pipeline once on the arm, untimed: in a fresh install the first call compiles
    its kernels for seconds, which the replay's 10 s limit (meant for hangs) must not count."""
    import gcdeform

    arm = ROOT / "fixtures" / "arm"
    gcdeform.check_files(arm / "arm_cage.obj", mesh=arm / "arm.obj")
    gcdeform.bind_file(arm / "arm.obj", arm / "arm_cage.obj", d / "b.npz")
    gcdeform.apply_files(d / "b.npz", [arm / "arm_cage_pose1.obj"], d / "o.ply")
    gcdeform.report_files(d / "b.npz", [arm / "arm_cage_pose1.obj"])


def _entry(target, label):
    return next(e for e in TARGETS[target].entries if e.label == label)


@pytest.mark.parametrize("case", [
    pytest.param(c, id=c["file"], marks=[pytest.mark.xfail(strict=True, reason=c["defect"])] if c.get("defect")
                 else []) for c in CASES])
def test_corpus_input_is_refused_cleanly(case, env, tmp_path):
    e, _ = env
    src = CORPUS / case["file"]
    path = tmp_path / case["file"]
    shutil.copytree(src, path) if src.is_dir() else shutil.copyfile(src, path)
    defects = corpus.replay(case, path, e)
    assert not defects, "\n".join(d.signature + "\n" + d.detail for d in defects)


def test_corpus_lists_every_file():
    listed = {c["file"] for c in CASES}
    on_disk = {p.name for p in CORPUS.iterdir() if p.name != "corpus.json"}
    assert listed == on_disk
    for c in CASES:
        _entry(c["target"], c["entry"])  # a known target and entry point


@pytest.mark.parametrize("target", SMOKE)
def test_short_fuzz_profile(target, env):
    """A fixed-seed handful of mutated inputs per reader, in process: the CI profile of ``make fuzz``."""
    e, built = env
    t = TARGETS[target]
    paths = [p for k in t.kinds for p in built[k]]
    data = [p.read_bytes() for p in paths]
    found = {}

    @settings(max_examples=200, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(mutate.mutated(data, t.ops), st.sampled_from([x for x in t.entries if "check_files" not in x.label]))
    def run(sample, entry):
        i, body = sample
        path = pathlib.Path(e.out).parent / ("fuzzed_" + paths[i].name)
        path.write_bytes(body)
        for d in check.call(lambda: entry.fn(str(path), e), str(path), names=path.name if entry.names else None,
                            out=e.out, outputs=entry.outputs):
            found.setdefault(d.signature, d.detail)

    run()
    assert not found, "\n".join(found)


def _hidden_memory_error(path, out):
    try:
        raise MemoryError
    except MemoryError:
        raise MeshIOError(f"{path}: cannot read") from None


@pytest.mark.parametrize("body, symptom", [
    (lambda path, out: warnings.warn("x", RuntimeWarning, stacklevel=2), "RuntimeWarning"),
    (lambda path, out: np.float64(1) / np.float64(0), "RuntimeWarning"),
    (lambda path, out: logging.getLogger("trimesh").warning("failed"), "log WARNING from trimesh"),
    (lambda path, out: [][1], "IndexError"),
    (lambda path, out: np.empty(1 << 43, dtype=np.uint8), "MemoryError"),
    (_hidden_memory_error, "MemoryError hidden in MeshIOError"),
    (lambda path, out: (_ for _ in ()).throw(MeshIOError("bad face")), "MeshIOError does not name the file"),
    (lambda path, out: print("noise", file=sys.stderr), "writes to stderr"),
    (lambda path, out: path.write_bytes(b"changed"), "input changed"),
    (lambda path, out: (out / "x.tmp").write_bytes(b""), "files left behind"),
    (lambda path, out: time.sleep(5), "timeout"),
])
def test_the_check_sees_each_kind_of_defect(body, symptom, tmp_path):
    """What :func:`fuzz.check.call` counts as a defect, one kind each; a clean refusal is none."""
    path, out = tmp_path / "in.obj", tmp_path / "out"
    path.write_bytes(b"v 0 0 0\n")
    out.mkdir()
    found = check.call(lambda: body(path, out), str(path), timeout=0.5, names=path.name, out=str(out))
    assert [d.symptom for d in found if d.symptom.startswith(symptom)], [d.signature for d in found]
    assert not os.listdir(out)  # emptied for the next call


def test_the_check_accepts_a_clean_refusal_and_a_success(tmp_path):
    path, out = tmp_path / "in.obj", tmp_path / "out"
    path.write_bytes(b"v 0 0 0\n")
    out.mkdir()

    def refuse():
        raise MeshIOError(f"{path}: corrupt OBJ file")

    assert check.call(refuse, str(path), names=path.name, out=str(out)) == []
    assert check.call(lambda: (out / "posed.ply").write_bytes(b"ply"), str(path), out=str(out),
                      outputs=("posed.ply",)) == []


def test_npz_member_mutation_leaves_an_archive_with_raw_members_alone():
    """A member not named ``*.npy`` comes out of ``np.load`` as bytes: the member edit skips the archive
    (it raised AttributeError and stopped the bind_npz target, seed 1)."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        with zf.open("phi.npy", "w") as f:
            np.save(f, np.zeros((2, 3)))
        zf.writestr("notes", b"raw bytes")
    raw = buf.getvalue()

    @settings(max_examples=30, derandomize=True, database=None, deadline=None)
    @given(st.data())
    def run(data):
        assert bytes(mutate.npz_member(data.draw, bytearray(raw), [raw])) == raw

    run()


def _fake_call(calls, stop_after=None):
    """A stand-in for :func:`fuzz.check.call`: the defect shows while the file holds ``BAD``; an interrupt
    after ``stop_after`` calls (a Ctrl-C in the middle of a cut)."""
    def call(fn, path, **kw):
        calls.append(pathlib.Path(path).read_bytes())
        if stop_after is not None and len(calls) > stop_after:
            raise KeyboardInterrupt
        return [check.Defect("X", "here")] if b"BAD" in calls[-1] else []
    return call


def test_an_interrupted_cut_leaves_the_crasher_whole(tmp_path, monkeypatch):
    """Trials go to a scratch copy: the crasher was written over with each trial (an interrupt left one)."""
    body = b"v 0 0 0\nv 1 0 0\nBAD\nv 0 1 0\nf 1 2 3\n"
    path = tmp_path / "obj-00-cube.obj"
    path.write_bytes(body)
    calls = []
    monkeypatch.setattr(corpus.check, "call", _fake_call(calls, stop_after=2))
    with pytest.raises(KeyboardInterrupt):
        corpus.cut("obj", path, "read_mesh", "X @ here", Env(str(tmp_path), str(tmp_path)))
    assert len(calls) == 3 and calls[0] != body  # it was cutting
    assert path.read_bytes() == body
    assert os.listdir(tmp_path) == [path.name]


def test_a_cut_puts_only_its_final_result_in_place(tmp_path, monkeypatch):
    path = tmp_path / "obj-00-cube.obj"
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nxBADx\nv 0 1 0\n")
    monkeypatch.setattr(corpus.check, "call", _fake_call([]))
    assert corpus.cut("obj", path, "read_mesh", "X @ here", Env(str(tmp_path), str(tmp_path))) == b"BAD"
    assert path.read_bytes() == b"BAD"
    assert os.listdir(tmp_path) == [path.name]


def test_a_finding_whose_name_is_taken_gets_a_new_one(tmp_path, monkeypatch):
    """Findings of two ``make fuzz`` runs are both numbered 00: the second replaced the first silently."""
    lib = tmp_path / "fuzz_corpus"
    lib.mkdir()
    (lib / "obj-00-cube.obj").write_bytes(b"first")
    old = {"file": "obj-00-cube.obj", "target": "obj", "entry": "read_mesh"}
    (lib / "corpus.json").write_text(json.dumps({"cases": [old]}))
    finding = tmp_path / "findings" / "obj" / "00"
    finding.mkdir(parents=True)
    (finding / "defect.json").write_text(json.dumps({"target": "obj", "signature": "X @ here"}))
    (finding / "min_cube.obj").write_bytes(b"second")
    monkeypatch.setattr(corpus, "CORPUS", lib)
    monkeypatch.setattr(corpus.seeds, "build", lambda folder, kinds=None: {})
    monkeypatch.setattr(corpus, "reproduce", lambda *a: ("read_mesh", check.Defect("X", "here", "bad")))
    monkeypatch.setattr(corpus, "cut", lambda *a: None)
    corpus.main([str(finding), str(finding)])
    assert (lib / "obj-00-cube.obj").read_bytes() == b"first"
    assert (lib / "obj-00.2-cube.obj").read_bytes() == (lib / "obj-00.3-cube.obj").read_bytes() == b"second"
    cases = json.loads((lib / "corpus.json").read_text())["cases"]
    assert [c["file"] for c in cases] == ["obj-00-cube.obj", "obj-00.2-cube.obj", "obj-00.3-cube.obj"]
    assert cases[0] == old
