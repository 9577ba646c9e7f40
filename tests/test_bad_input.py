"""Bad input never corrupts a result: one line on stderr, a non-zero exit, no output file."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import gcdeform
from gcdeform.io import write_mesh

from cages import star_cage
from test_cli import ARM, ARM_CAGE, gcdeform_cmd


def assert_clean_failure(r, folder, code=1, needle=None):
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcdeform: error:"), r.stderr
    assert "Traceback" not in r.stderr
    if needle:
        assert needle in lines[0], lines[0]
    leftovers = [p.name for p in folder.iterdir() if p.name.startswith((".out", "out")) or ".tmp" in p.name]
    assert not leftovers, leftovers


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    v, f = star_cage(30)
    pts = np.random.default_rng(30).normal(size=(100, 3)) * 0.15
    write_mesh(d / "cage.obj", v, f)
    np.save(d / "pts.npy", pts)
    write_mesh(d / "open.obj", v, f[:-1])
    write_mesh(d / "inverted.obj", v, f[:, ::-1])
    fn = np.vstack([f, f[:1][:, ::-1], [[f[0, 0], f[0, 1], len(v)], [f[0, 1], f[0, 0], len(v)]]])
    write_mesh(d / "nonmanifold.obj", np.vstack([v, [[0, 0, 3.0]]]), fn)
    vd = v.copy()
    vd[f[0, 1]] = vd[f[0, 0]]  # collapses the faces around that edge
    write_mesh(d / "degenerate.obj", vd, f)
    np.save(d / "nan.npy", np.vstack([pts, [[np.nan, 0, 0]]]))
    np.save(d / "empty.npy", np.zeros((0, 3)))
    (d / "empty.obj").write_text("# nothing\n")
    (d / "mesh.unknownext").write_text("v 0 0 0\n")
    vn = v.copy()
    vn[3] = np.nan
    np.save(d / "nan_cage.npy", vn)
    vc = v.copy()
    vc[f[0, 1]] = vc[f[0, 0]]
    np.save(d / "collapsed.npy", vc)
    c, cf = gcdeform.unit_cube()
    write_mesh(d / "nested.obj", np.vstack([4 * c - 2, c - 0.5]), np.vstack([cf, cf + 8]))  # inner shell faces out
    assert gcdeform_cmd("bind", d / "pts.npy", d / "cage.obj", "-o", d / "good.npz").returncode == 0
    return d


@pytest.mark.parametrize("case, needle", [
    (["bind", "{d}/missing.obj", "{d}/cage.obj"], "missing.obj"),
    (["bind", "{d}/mesh.unknownext", "{d}/cage.obj"], "mesh.unknownext"),
    (["bind", "{d}", "{d}/cage.obj"], None),  # a folder, not a file
    (["bind", "{d}/empty.npy", "{d}/cage.obj"], "empty.npy"),
    (["bind", "{d}/empty.obj", "{d}/cage.obj"], "empty.obj"),
    (["bind", "{d}/nan.npy", "{d}/cage.obj"], "NaN"),
    (["bind", "{d}/pts.npy", "{d}/open.obj"], "not closed"),
    (["bind", "{d}/pts.npy", "{d}/nonmanifold.obj"], "more than two faces"),
    (["bind", "{d}/pts.npy", "{d}/degenerate.obj"], "zero-area"),
    (["bind", "{d}/pts.npy", "{d}/inverted.obj"], "--fix-orientation"),
    (["bind", "{d}/pts.npy", "{d}/cage.obj", "--exit-faces", "9999"], "exit faces"),
    (["apply", "{d}/good.npz", "{d}/nan_cage.npy"], "NaN"),
    (["apply", "{d}/good.npz", "{d}/open.obj"], "open.obj"),
    (["apply", "{d}/truncated.npz", "{d}/cage.obj"], "truncated.npz"),
    (["apply", "{d}/garbage.npz", "{d}/cage.obj"], "garbage.npz"),
    (["apply", "{d}/nokeys.npz", "{d}/cage.obj"], "missing"),
    (["apply", "{d}/newer.npz", "{d}/cage.obj"], "newer"),
    (["apply", "{d}/pickled.npz", "{d}/cage.obj"], "pickled"),
    (["apply", "{d}/tampered.npz", "{d}/cage.obj"], "hashes"),
    (["info", "{d}/pts.npy"], "not a gcdeform bind file"),
    (["apply", "{d}/cage.obj", "{d}/cage.obj"], "not a gcdeform bind file"),
    (["apply", "{d}/good.npz", "{d}/collapsed.npy"], "collapsed face"),
    (["bind", "{d}/pts.npy", "{d}/nested.obj"], "wrong side"),
])
def test_bad_input(files, case, needle):
    d = files
    good = dict(np.load(d / "good.npz"))
    data = (d / "good.npz").read_bytes()
    (d / "truncated.npz").write_bytes(data[: len(data) // 2])
    (d / "garbage.npz").write_bytes(os.urandom(4096))
    np.savez(d / "nokeys.npz", phi=good["phi"])
    np.savez(d / "newer.npz", **{**good, "format_version": np.int64(99)})
    np.savez(d / "pickled.npz", **{**good, "kind": np.array([{"evil": 1}], dtype=object)})
    np.savez(d / "tampered.npz", **{**good, "mesh_vertices": good["mesh_vertices"] + 1e-9})
    for old in d.glob("out.*"):
        old.unlink()
    args = [a.format(d=d) for a in case]
    args += ["-o", str(d / "out.npz" if case[0] == "bind" else d / "out.ply")] if case[0] != "info" else []
    r = gcdeform_cmd(*args)
    assert_clean_failure(r, d, needle=needle)


def test_existing_output_policy(files):
    d = files
    target = d / "keep.ply"
    target.write_bytes(b"precious")
    r = gcdeform_cmd("apply", d / "good.npz", d / "cage.obj", "-o", target, "--no-force")
    assert r.returncode == 1 and "exists" in r.stderr and target.read_bytes() == b"precious"
    r = gcdeform_cmd("apply", d / "good.npz", d / "cage.obj", "-o", target)  # default: replace
    assert r.returncode == 0 and target.read_bytes() != b"precious"
    r = gcdeform_cmd("apply", d / "good.npz", d / "cage.obj", "-o", d / "cage.obj")
    assert r.returncode == 1 and "overwrite the input" in r.stderr
    r = gcdeform_cmd("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.txt")
    assert r.returncode == 2 and ".npz" in r.stderr and not (d / "b.txt").exists()


def test_fix_orientation(files, tmp_path):
    d = files
    r = gcdeform_cmd("bind", d / "pts.npy", d / "inverted.obj", "-o", tmp_path / "b.npz", "--fix-orientation")
    assert r.returncode == 0 and "flipped" in r.stderr
    # poses in the file's (inverted) orientation are flipped alike
    r = gcdeform_cmd("apply", tmp_path / "b.npz", d / "inverted.obj", "-o", tmp_path / "y.npy")
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(np.load(tmp_path / "y.npy"), np.load(d / "pts.npy"), rtol=0, atol=1e-12)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_while_writing_leaves_no_partial_file(tmp_path, sig):
    # a bind big enough that writing it takes a while; signal as soon as the temp file appears
    from gcdeform.io import read_mesh

    base = read_mesh(ARM).vertices
    rng = np.random.default_rng(1)
    pts = np.repeat(base, 200, axis=0) + rng.uniform(-1e-3, 1e-3, (len(base) * 200, 3))
    np.save(tmp_path / "many.npy", pts)
    # the signal's default action in the child: a shell's background job ignores SIGINT, and gcdeform rightly
    # leaves a signal its parent ignores ignored (as under nohup)
    p = subprocess.Popen([sys.executable, "-m", "gcdeform", "bind", str(tmp_path / "many.npy"), str(ARM_CAGE),
                          "-o", str(tmp_path / "b.npz")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(sig, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and p.poll() is None and not any(x.name.startswith(".") for x in tmp_path.iterdir()):
        time.sleep(0.005)
    assert p.poll() is None, "bind finished before the signal; make the input larger"
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + sig and "interrupted" in err and "Traceback" not in err, err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["many.npy"]
