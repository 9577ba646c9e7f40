"""Faults: kill -9 mid-write, a full disk, read-only folders, concurrent writers, signals.

Whatever happens, a command writes all its outputs or none (existing files are
left as they were), leaves no temporary behind for longer than the next run, and
exits with a code the README lists: 0, 1 with one ``gcdeform: error:`` line,
130 (SIGINT) or 143 (SIGTERM).
"""

import contextlib
import os
import pathlib
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner

from gcdeform import bindfile as schema
from gcdeform.bindfile.zarr_writer import ZarrStoreWriter
from gcdeform.cli import main
from gcdeform.io import atomic, read_mesh, write_mesh

from facilities import is_root, require
from test_cli import ARM, ARM_CAGE, ARM_POSE

TEMP = atomic.TEMP_NAME


def cli(*args):
    """The command in-process: (exit code, stderr lines)."""
    r = CliRunner().invoke(main, [str(a) for a in args])
    return r.exit_code, r.stderr.strip().splitlines()


def popen(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "gcdeform", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def temporaries(folder):
    return sorted(p.name for p in pathlib.Path(folder).iterdir() if TEMP.match(p.name) or ".tmp" in p.name)


def listing(folder):
    """name -> bytes (a file) or the sorted names under it (a folder)."""
    out = {}
    for p in sorted(pathlib.Path(folder).iterdir()):
        out[p.name] = sorted(str(q.relative_to(p)) for q in p.rglob("*")) if p.is_dir() else p.read_bytes()
    return out


def assert_one_error_line(code, lines):
    assert code == 1, (code, lines)
    assert len(lines) == 1 and lines[0].startswith("gcdeform: error:"), lines


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The arm's bind, and three poses of its cage."""
    d = tmp_path_factory.mktemp("in")
    cage = read_mesh(ARM_CAGE)
    for k in (1, 2, 3):
        write_mesh(d / f"p{k}.obj", cage.vertices * (1 + 0.05 * k), cage.faces)
    code, lines = cli("bind", ARM, ARM_CAGE, "-o", d / "arm.npz", "-q")
    assert code == 0, lines
    return d


# ----------------------------------------------------------------------------- kill -9


@pytest.mark.slow
def test_kill9_mid_bind_leaves_nothing_after_the_next_run(tmp_path, inputs):
    rng = np.random.default_rng(9)
    base = read_mesh(ARM).vertices
    np.save(tmp_path / "many.npy", np.repeat(base, 20, axis=0) + rng.uniform(-1e-3, 1e-3, (len(base) * 20, 3)))
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(inputs / "arm.npz", out / "b.npz")  # the old output
    old = (out / "b.npz").read_bytes()
    seen = 0
    for delay in (0.0, *rng.uniform(0.05, 0.6, 2)):  # right as the temporary appears, then later
        p = popen("bind", tmp_path / "many.npy", ARM_CAGE, "-o", out / "b.npz", "-q")
        mine = f".b.npz.tmp-{p.pid}-"
        deadline = time.time() + 120
        while p.poll() is None and not any(mine in t for t in temporaries(out)) and time.time() < deadline:
            time.sleep(0.002)
        time.sleep(delay)
        p.kill()
        p.communicate()
        seen += any(mine in t for t in temporaries(out))  # what kill -9 leaves behind
    assert seen, "every bind ended before the kill; make the input larger"
    # the next writer into the folder (here a small bind to another name) removes the dead ones' temporaries
    code, lines = cli("bind", ARM, ARM_CAGE, "-o", out / "small.npz", "-q")
    assert code == 0, lines
    assert temporaries(out) == []
    assert sorted(os.listdir(out)) == ["b.npz", "small.npz"]
    b = (out / "b.npz").read_bytes()
    assert b == old or schema.load(out / "b.npz").phi.shape == (len(base) * 20, 58)  # old, or complete


def test_a_live_writers_temporary_is_kept(tmp_path):
    """Only a temporary whose writer is gone is stale: a locked one stays; an unlocked one goes if its pid is
    gone, or is a process started after it was last written (pid reuse), and stays if that process may be it."""
    with atomic.atomic_write(tmp_path / "a.txt", "w") as fh:
        fh.write("x")
        live = temporaries(tmp_path)
        dead = tmp_path / f".b.txt.tmp-{2 ** 22 + 12345}-0123abcd"  # above pid_max's default: no such process
        dead.write_text("y")
        reused = tmp_path / f".d.txt.tmp-{os.getpid()}-0123abcd"  # our pid, but written before we started
        reused.write_text("w")
        os.utime(reused, (time.time() - 86400, time.time() - 86400))
        maybe = tmp_path / ".e.txt.tmp-1-0123abcd"  # pid 1 started before it was written: may be its writer
        maybe.write_text("v")
        (tmp_path / ".c.txt.tmp-0123abcd").write_text("z")  # not this module's scheme: never touched
        store = tmp_path / f".s.zarr.tmp-{2 ** 22 + 12345}-4567cdef"  # a killed writer's Zarr store
        (store / "phi" / "c").mkdir(parents=True)
        (store / "phi" / "c" / "0").write_bytes(b"chunk")
        want = [dead.name, store.name] + ([reused.name] if os.path.exists("/proc/1/stat") else [])
        assert sorted(atomic.remove_stale(tmp_path)) == sorted(want)
        assert temporaries(tmp_path) == sorted(live + [".c.txt.tmp-0123abcd", maybe.name]
                                               + ([] if reused.name in want else [reused.name]))
    assert (tmp_path / "a.txt").read_text() == "x"


def test_old_format_temporaries_of_an_output_go_after_a_day(tmp_path):
    """``.<name>.tmp-<8 hex>`` (gcdeform before pids and locks) has no writer to ask: one of the output being
    written goes once nothing in it was written for 24 hours; a fresh one, or another output's, stays."""
    day = time.time() - 86400 - 60

    def old(path):
        for p in [path, *path.rglob("*")]:
            os.utime(p, (day, day))

    dead, fresh, other = (tmp_path / n for n in (".a.txt.tmp-0123abcd", ".a.txt.tmp-89abcdef", ".b.txt.tmp-0123abcd"))
    for p in (dead, fresh, other):
        p.write_text("x")
    old(dead), old(other)
    dead_store, live_store = tmp_path / ".s.zarr.tmp-0123abcd", tmp_path / ".s.zarr.tmp-89abcdef"
    for p in (dead_store, live_store):
        (p / "phi" / "c").mkdir(parents=True)
        (p / "phi" / "c" / "0").write_bytes(b"chunk")
        old(p)
    (live_store / "phi" / "c" / "1").write_bytes(b"chunk")  # a live writer's new chunk, deep inside
    with atomic.atomic_write(tmp_path / "a.txt", "w") as fh:
        fh.write("new")
    temp = atomic.Temp(tmp_path / "s.zarr", folder=True)
    temp.create()
    temp.remove()
    assert temporaries(tmp_path) == sorted([fresh.name, other.name, live_store.name])
    assert (tmp_path / "a.txt").read_text() == "new"


def test_a_failed_commit_puts_back_what_it_replaced(tmp_path):
    """The commit step is all or nothing: an output that cannot go in place undoes those that went before."""
    (tmp_path / "a.txt").write_text("old")
    (tmp_path / "s.zarr").mkdir()
    (tmp_path / "s.zarr" / "zarr.json").write_text("{}")  # an old store, replaced ...
    with pytest.raises(Exception, match="not a Zarr store") as e:
        with atomic.output_batch():
            with atomic.atomic_write(tmp_path / "a.txt", "w") as fh:
                fh.write("new")
            with ZarrStoreWriter(tmp_path / "s.zarr") as w:
                w.put("x", np.zeros(3))
            (tmp_path / "s.zarr" / "zarr.json").unlink()  # ... unless it is no longer one at the commit
    assert getattr(e.value, "reason", None) == "not_a_store"
    assert (tmp_path / "a.txt").read_text() == "old" and os.listdir(tmp_path / "s.zarr") == []
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "s.zarr"]


def test_many_outputs_in_one_batch(tmp_path, monkeypatch):
    """Beyond MAX_LOCKS staged outputs give up their locks (fds), and are still all committed."""
    monkeypatch.setattr(atomic, "MAX_LOCKS", 2)
    with atomic.output_batch():
        for k in range(5):
            with atomic.atomic_write(tmp_path / f"{k}.txt", "w") as fh:
                fh.write(str(k))
        assert len(temporaries(tmp_path)) == 5 and not any(p.suffix == ".txt" for p in tmp_path.iterdir())
    assert sorted(os.listdir(tmp_path)) == [f"{k}.txt" for k in range(5)]


# ----------------------------------------------------------------------------- a full disk


@contextlib.contextmanager
def tmpfs(path, pages):
    """A tmpfs of ``pages`` 4 KiB pages at ``path``, unmounted at the end; skip where it cannot be mounted (fail
    under CI=true: tests/facilities.py). Its tests are marked ``needs_root`` and ``needs_mount``."""
    path.mkdir()
    require(is_root() and shutil.which("mount") is not None, "mounting a tmpfs needs root and mount")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={pages * 4096}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    require(r.returncode == 0, f"cannot mount a tmpfs here ({r.stderr.strip()})")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _pages(folder):
    sizes = [p.stat().st_size for p in pathlib.Path(folder).rglob("*") if p.is_file()]
    return sum(-(-s // 4096) for s in sizes), min(sizes)


CASES = {  # command -> (arguments with D for the output folder, the output that exists before)
    "bind npz": (["bind", ARM, ARM_CAGE, "-o", "D/b.npz"], "b.npz"),
    "bind zarr": (["bind", ARM, ARM_CAGE, "-o", "D/b.zarr"], None),
    "apply pattern": (["apply", "I/arm.npz", "I/p1.obj", "I/p2.obj", "I/p3.obj", "-o", "D/{stem}.ply"], "p1.ply"),
    "apply frames": (["apply", "I/arm.npz", ARM_CAGE, ARM_POSE, "--frames", "5", "-o", "D/f{index}.ply"], "f0.ply"),
    "apply glb": (["apply", "I/arm.npz", ARM_CAGE, ARM_POSE, "--frames", "3", "-o", "D/anim.glb"], None),
    "deform": (["deform", ARM, ARM_CAGE, "I/p1.obj", "I/p2.obj", "-o", "D/{stem}.obj"], "p2.obj"),
    "report": (["report", "I/arm.npz", "I/p1.obj", "I/p2.obj", "--per-vertex", "D/pv.npz",
                "--heatmap", "D/h{index}.ply"], "h0.ply"),
    "cage": (["cage", "--repair", ARM_CAGE, "-o", "D/c.obj"], None),
}


@pytest.mark.needs_root
@pytest.mark.needs_mount
@pytest.mark.parametrize("case", list(CASES))
def test_full_disk_writes_no_output(tmp_path, inputs, case):
    args, existing = CASES[case]

    def argv(d):
        return [str(a).replace("D/", f"{d}/").replace("I/", f"{inputs}/") for a in args] + ["-q"]

    (tmp_path / "ref").mkdir()
    code, lines = cli(*argv(tmp_path / "ref"))
    assert code == 0, lines
    total, smallest = _pages(tmp_path / "ref")
    # room for all but half of the smallest output (all but half, for one output): the disk fills at the end
    room = total - max(1, (-(-smallest // 4096) if len(os.listdir(tmp_path / "ref")) > 1 else total) // 2)
    with tmpfs(tmp_path / "disk", room + 1 + bool(existing)) as d:  # and a page for each file there before
        (d / "keep.txt").write_text("mine")
        if existing:
            (d / existing).write_bytes(b"old")
        before = listing(d)
        code, lines = cli(*argv(d))
        assert_one_error_line(code, lines)
        assert listing(d) == before, sorted(listing(d))  # nothing new, nothing changed, no temporaries


def test_output_on_dev_full_writes_no_other_output(tmp_path, inputs):
    """Without a tmpfs: the second of two outputs is /dev/full (a symlink to it is written through)."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    os.symlink("/dev/full", tmp_path / "p2.ply")
    code, lines = cli("apply", inputs / "arm.npz", inputs / "p1.obj", inputs / "p2.obj", "-o", tmp_path / "{stem}.ply")
    assert_one_error_line(code, lines)
    assert sorted(os.listdir(tmp_path)) == ["p2.ply"]  # p1.ply, complete before the error, is not kept


# ----------------------------------------------------------------------------- read-only folders


@contextlib.contextmanager
def read_only_folder(path):
    """A folder with one file that nobody (root included, with a mount) may write in."""
    if is_root():
        with tmpfs(path, 16) as d:
            (d / "keep.txt").write_text("mine")
            r = subprocess.run(["mount", "-o", "remount,ro", str(d)], capture_output=True, text=True)
            require(r.returncode == 0, f"cannot remount a tmpfs read-only ({r.stderr.strip()})")
            yield d
    else:
        path.mkdir()
        (path / "keep.txt").write_text("mine")
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(0o755)


@pytest.mark.parametrize("out", ["{stem}.ply", "b.zarr"])
def test_read_only_folder(tmp_path, inputs, out):
    args = (["apply", inputs / "arm.npz", inputs / "p1.obj", inputs / "p2.obj"] if out.endswith(".ply")
            else ["bind", ARM, ARM_CAGE])
    with read_only_folder(tmp_path / "ro") as d:
        code, lines = cli(*args, "-o", d / out)
        assert_one_error_line(code, lines)
        assert sorted(os.listdir(d)) == ["keep.txt"]


# ----------------------------------------------------------------------------- concurrent writers


def _race(tmp_path, name, replace, n=4):
    """``n`` threads write ``name`` at once (all complete before any commits): what each got."""
    ready = threading.Barrier(n)
    got = [None] * n

    def write(k):
        try:
            with atomic.output_batch(replace=replace):
                if name.endswith(".zarr"):
                    with ZarrStoreWriter(tmp_path / name, force=replace) as w:
                        w.put("who", np.array([k]))
                else:
                    with atomic.atomic_write(tmp_path / name, "w") as fh:
                        fh.write(str(k))
                ready.wait(timeout=30)
            got[k] = "ok"
        except Exception as e:  # noqa: BLE001  (what each writer got is the result)
            got[k] = getattr(e, "reason", None) or repr(e)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return got


@pytest.fixture(params=["renameat2", "fallback"])
def renames(request, monkeypatch):
    """The commit's renames by renameat2, or as where it is missing (a hard link, a claimed folder)."""
    if request.param == "fallback":
        monkeypatch.setattr(atomic, "_renameat2", lambda src, dst, flags: False)
    return request.param


@pytest.mark.parametrize("name", ["out.txt", "out.zarr"])
def test_concurrent_writers_without_replacing_one_wins(tmp_path, name, renames):
    got = _race(tmp_path, name, replace=False)
    assert sorted(got) == ["exists"] * 3 + ["ok"], got
    assert os.listdir(tmp_path) == [name]


@pytest.mark.parametrize("name", ["out.txt", "out.zarr"])
def test_concurrent_writers_replacing_all_succeed(tmp_path, name, renames):
    got = _race(tmp_path, name, replace=True)
    if renames == "fallback" and name.endswith(".zarr"):  # a folder is not swapped: a writer may lose the race
        assert "ok" in got and all(g in ("ok", "not_a_store") or "cannot put it in place" in g for g in got), got
    else:
        assert got == ["ok"] * 4, got
    assert os.listdir(tmp_path) == [name]
    if name.endswith(".zarr"):
        assert schema.is_store(tmp_path / name) and (tmp_path / name / "who" / "zarr.json").exists()
    else:
        assert (tmp_path / name).read_text() in "0123"


@pytest.mark.slow
def test_concurrent_binds_no_force_one_wins(tmp_path, inputs):
    ps = [popen("bind", ARM, ARM_CAGE, "-o", tmp_path / "b.npz", "--no-force", "-q") for _ in range(3)]
    results = [(p.wait(timeout=300), p.communicate()[1]) for p in ps]
    codes = sorted(c for c, _ in results)
    assert codes == [0, 1, 1], results
    assert all("exists" in err and len(err.strip().splitlines()) == 1 for c, err in results if c), results
    assert os.listdir(tmp_path) == ["b.npz"] and schema.load(tmp_path / "b.npz").phi.shape == (2089, 58)


# ----------------------------------------------------------------------------- signals


def _handling(pid, sig):
    """Whether process ``pid`` catches ``sig`` yet (its SigCgt mask in /proc)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            mask = next(int(line.split()[1], 16) for line in fh if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(mask >> (sig - 1) & 1)


@pytest.mark.slow
def test_sigterm_at_any_moment_exits_143_or_finishes(tmp_path, inputs):
    if not os.path.exists(f"/proc/{os.getpid()}/status"):
        pytest.skip("needs /proc to see when the handler is in place")
    rng = random.Random(15)
    t0 = time.time()
    p = popen("apply", inputs / "arm.npz", inputs / "p1.obj", inputs / "p2.obj", "-o", tmp_path / "ref{stem}.ply")
    p.communicate()
    span = time.time() - t0
    assert p.returncode == 0
    want = {n: (tmp_path / f"ref{n}").read_bytes() for n in ("p1.ply", "p2.ply")}
    # from the moment the handler is in place (before click or numpy are imported) to past the end
    delays = [0.0, *(rng.uniform(0, 1.1 * span) for _ in range(5)), 0.9 * span, span]
    codes = []
    for batch in range(0, len(delays), 4):
        runs = []
        for k, delay in enumerate(delays[batch:batch + 4], batch):
            out = tmp_path / f"r{k}"
            out.mkdir()
            runs.append((popen("apply", inputs / "arm.npz", inputs / "p1.obj", inputs / "p2.obj",
                               "-o", out / "{stem}.ply"), out, delay))
        for p, _, _ in runs:
            while p.poll() is None and not _handling(p.pid, signal.SIGTERM):
                time.sleep(0.0005)
        start = time.time()
        for p, _out, delay in sorted(runs, key=lambda r: r[2]):
            time.sleep(max(0.0, start + delay - time.time()))
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p, out, delay in runs:
            _, err = p.communicate(timeout=300)
            codes.append(p.returncode)
            assert p.returncode in (0, 143), (p.returncode, delay, span, err)
            assert temporaries(out) == []
            if p.returncode == 0:
                assert {n: (out / n).read_bytes() for n in os.listdir(out)} == want
            else:
                assert os.listdir(out) == [] and err.strip().splitlines() == ["gcdeform: interrupted (SIGTERM); "
                                                                              "no output was written"], err
    assert 143 in codes, codes


def test_an_interrupt_prints_nothing_of_what_it_cut_off_half_built():
    """A signal inside a library's constructor (llvmlite's, in a kernel's compile) leaves an object whose
    __del__ fails as it is collected: Python would print 'Exception ignored in ...' after the one line."""
    code = textwrap.dedent("""
        import os, signal, sys
        from gcdeform.cli import _signals
        _signals.start()

        class Half:
            def __init__(self):
                os.kill(os.getpid(), signal.SIGTERM)  # the handler raises here, before _owned is set
                self._owned = True

            def __del__(self):
                if self._owned:
                    pass

        try:
            Half()
        except KeyboardInterrupt:
            _signals.exit_interrupted()
    """)
    env = {k: v for k, v in os.environ.items() if k != "GCDEFORM_DEBUG"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 143 and r.stderr == "gcdeform: interrupted (SIGTERM); no output was written\n", r.stderr


def test_an_interrupt_a_library_swallowed_still_writes_nothing(tmp_path, monkeypatch):
    # a signal noted while the command runs, whose KeyboardInterrupt something caught (numba's compiler,
    # a class being built): the outputs are not committed, and the exception says which signal
    from gcdeform.cli import _signals
    from gcdeform.io import atomic

    monkeypatch.setattr(atomic, "_before_commit_hooks", [_signals.check])
    monkeypatch.setitem(_signals._state, "phase", "running")
    monkeypatch.setitem(_signals._state, "received", signal.SIGTERM)
    with pytest.raises(_signals.Interrupted) as e, atomic.output_batch():
        with atomic.atomic_write(tmp_path / "out.txt", "w") as fh:
            fh.write("partial")
    assert e.value.signum == signal.SIGTERM and sorted(os.listdir(tmp_path)) == []
    # the interrupt wrapped in another exception is still the interrupt
    try:
        try:
            raise _signals.Interrupted(signal.SIGTERM)
        except KeyboardInterrupt as inner:
            raise RuntimeError("Error calling __set_name__") from inner
    except RuntimeError as wrapped:
        assert _signals.interrupted(wrapped) and not _signals.interrupted(RuntimeError("a bug"))
