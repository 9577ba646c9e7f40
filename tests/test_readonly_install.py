"""A read-only install run by a user with no writable HOME (issue 15, item 5).

A system-wide install in a CI image or a container: the package's
``__pycache__`` is not writable and HOME does not exist, so numba has no cache
locator of its own. ``bind`` and ``check`` must still work, caching the kernels
in a private temporary directory, and say so in one gcdeform line.
"""

import hashlib
import os
import pathlib
import shutil
import site
import stat
import subprocess
import sys
import tempfile

import numpy as np
import pytest

import gcdeform
from gcdeform import bindfile as schema
from gcdeform.io import write_mesh
from gcdeform.kernels import jit

from cages import inside_ball_points, star_cage
from facilities import is_root, require

NOBODY = ["setpriv", "--reuid=nobody", "--regid=nogroup", "--clear-groups"]


def _uid_gid(name="nobody", group="nogroup"):
    import grp
    import pwd

    return pwd.getpwnam(name).pw_uid, grp.getgrnam(group).gr_gid


def _site_dirs():
    """This interpreter's package folders, for a PYTHONPATH (no .pth: the editable install is not seen)."""
    return [d for d in site.getsitepackages() if os.path.isdir(d)]


def _nobody_python():
    """A python that ``nobody`` can run and that imports this environment's packages; else skip (fail under
    CI=true: tests/facilities.py). Its tests are marked ``needs_root`` and ``needs_setpriv``.

    This interpreter first; if ``nobody`` cannot reach it (a python under
    /root), a system one of the same version (the packages' binary wheels
    need that version).
    """
    require(is_root() and shutil.which("setpriv") is not None,
            "needs root and setpriv to run as an unprivileged user")
    try:
        _uid_gid()
    except KeyError:
        require(False, "no user nobody / group nogroup")
    v = f"{sys.version_info.major}.{sys.version_info.minor}"
    env = dict(PATH="/usr/bin:/bin", HOME="/nonexistent", PYTHONPATH=os.pathsep.join(_site_dirs()))
    for exe in (sys.executable, f"/usr/bin/python{v}", f"/usr/local/bin/python{v}"):
        if not os.path.exists(exe):
            continue
        r = subprocess.run(NOBODY + [exe, "-c", "import numba, numpy, click, trimesh"], env=env, cwd="/",
                           capture_output=True, timeout=60)
        if r.returncode == 0:
            return exe
    require(False, f"nobody cannot run a python {v} that imports this environment's packages")


@pytest.fixture
def world(tmp_path_factory):
    """A folder everyone can traverse (pytest's own tmp folders are private to their user), removed after."""
    base = pathlib.Path(tempfile.mkdtemp(prefix="gcdeform-ro-"))
    base.chmod(0o755)
    yield base
    for root, dirs, _files in os.walk(base):
        for d in dirs:
            os.chmod(os.path.join(root, d), 0o755)
    shutil.rmtree(base)


def _read_only_copy(dest):
    """The gcdeform package copied to ``dest`` (no caches), every file and folder read-only for all."""
    src = pathlib.Path(gcdeform.__file__).parent
    shutil.copytree(src, dest / "gcdeform", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for root, _dirs, files in os.walk(dest, topdown=False):
        for f in files:
            os.chmod(os.path.join(root, f), 0o444)
        os.chmod(root, 0o555)
    return dest


def _seed_cache(cache_dir, copy):
    """Copy this session's compiled kernels (those there are) into the cache ``nobody`` will use.

    Compiling them all takes ~25 s on a loaded CI core; cached code is keyed by
    the source's content hash, the same for the copy. ``green2d`` is left out:
    a big 2D bind compiles it, and nobody writes it to the private cache (bind,
    check and report of a small 3D cage compile nothing: gcdeform.plain).
    """
    from gcdeform.kernels import green3d

    try:
        session = pathlib.Path(green3d._kernel._cache._cache_path)
    except AttributeError:  # numba's internals changed: no seed, a slower test
        return
    kernels = os.path.abspath(copy / "gcdeform" / "kernels")
    sub = cache_dir / f"kernels_{hashlib.sha1(kernels.encode()).hexdigest()}"  # numba's cache subpath
    sub.mkdir(parents=True)
    for f in list(session.glob("*.nbi")) + list(session.glob("*.nbc")):
        if not f.name.startswith("green2d."):
            shutil.copy(f, sub / f.name)
    uid, gid = _uid_gid()
    for root, _dirs, files in os.walk(cache_dir):
        for name in [root] + [os.path.join(root, f) for f in files]:
            os.chown(name, uid, gid)


@pytest.mark.slow
@pytest.mark.needs_root
@pytest.mark.needs_setpriv
def test_bind_and_check_from_a_read_only_install_with_no_home(world):
    python = _nobody_python()
    copy = _read_only_copy(world / "install")
    tmp = world / "tmp"  # the user's TMPDIR: world-writable and sticky, like /tmp
    tmp.mkdir(mode=0o1777)
    tmp.chmod(0o1777)
    out = world / "out"
    out.mkdir()
    os.chown(out, *_uid_gid())
    cache = tmp / f"gcdeform-numba-{_uid_gid()[0]}"
    cache.mkdir(mode=0o700)
    _seed_cache(cache, copy)
    os.chown(cache, *_uid_gid())

    v, f = star_cage(7)
    x = inside_ball_points(np.random.default_rng(7), 50, 0.5)
    inputs = world / "inputs"
    inputs.mkdir()
    write_mesh(inputs / "cage.obj", v, f)
    write_mesh(inputs / "points.ply", x, np.zeros((0, 3), np.int64))
    (inputs / "square.txt").write_text("0 0\n1 0\n1 1\n0 1\n")
    from gcdeform.constants import PLAIN_MAX_PAIRS  # a 2D bind too big for the plain path: it compiles

    np.save(inputs / "points2d.npy", np.random.default_rng(7).uniform(0.1, 0.9, (PLAIN_MAX_PAIRS // 4 + 1, 2)))
    inputs.chmod(0o555)

    env = dict(PATH="/usr/bin:/bin", HOME="/nonexistent", TMPDIR=str(tmp), LANG="C.UTF-8",
               PYTHONPATH=os.pathsep.join([str(copy)] + _site_dirs()))

    def gcdeform_as_nobody(*args, compiles=False):
        r = subprocess.run(NOBODY + [python, "-m", "gcdeform", *map(str, args)], env=env, cwd="/",
                           capture_output=True, text=True, timeout=300)
        lines = r.stderr.splitlines()
        assert r.returncode == 0, r.stderr
        # gcdeform's own lines only (the summary of bind included): no numba noise, no traceback
        assert all(ln.startswith(("gcdeform: ", "bound ")) for ln in lines), r.stderr
        # where the kernels went, once, as a note (not an error), by a command that compiles one only
        notes = [ln for ln in lines if "compiled kernels are cached in" in ln]
        assert notes == [f"gcdeform: the install and HOME are read-only: compiled kernels are cached in {cache} "
                         "(set NUMBA_CACHE_DIR to keep them elsewhere)"] * compiles, r.stderr
        return r

    gcdeform_as_nobody("bind", inputs / "points.ply", inputs / "cage.obj", "-o", out / "b.npz")
    r = gcdeform_as_nobody("check", inputs / "cage.obj", inputs / "points.ply")
    assert "ok" in r.stdout and "closed" in r.stdout
    r = gcdeform_as_nobody("report", out / "b.npz", inputs / "cage.obj")
    assert "conformal" in r.stdout
    gcdeform_as_nobody("bind", inputs / "points2d.npy", inputs / "square.txt", "-o", out / "b2.npz", compiles=True)
    # nothing written into the install; the kernels cached by nobody, in the private folder only
    assert not list(copy.rglob("__pycache__"))
    assert all(p.stat().st_uid == _uid_gid()[0] for p in cache.rglob("*"))
    assert list(cache.rglob("green2d.*.nbi"))

    b = schema.load(out / "b.npz")
    phi, psi = gcdeform.green_coordinates(x, v, f)
    np.testing.assert_allclose(b.phi, phi, rtol=0, atol=1e-13)
    np.testing.assert_allclose(b.psi, psi, rtol=0, atol=1e-13)


# --- the fallback chain, in process ---------------------------------------------------------------


def test_private_temp_dir_refuses_a_folder_it_does_not_own(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    path = tmp_path / f"gcdeform-numba-{os.getuid()}"
    assert jit._private_temp_dir() == str(path)  # created, 0700
    assert stat.S_IMODE(path.stat().st_mode) == 0o700
    path.chmod(0o777)  # writable by others: someone could plant compiled code
    assert jit._private_temp_dir() is None
    path.rmdir()
    path.symlink_to(tmp_path)
    assert jit._private_temp_dir() is None
    path.unlink()
    if os.geteuid() == 0:
        path.mkdir(mode=0o700)
        os.chown(path, *_uid_gid())  # another user's
        assert jit._private_temp_dir() is None


def test_no_writable_folder_at_all_turns_the_cache_off(monkeypatch):
    monkeypatch.setattr(jit.numba.config, "CACHE_DIR", "")
    monkeypatch.setattr(jit, "_writable_dir", lambda path: False)
    monkeypatch.setattr(jit, "_private_temp_dir", lambda: None)
    monkeypatch.setattr(jit, "KERNEL", dict(jit.KERNEL))
    monkeypatch.setattr(jit, "KERNEL_FMA", dict(jit.KERNEL_FMA))
    caching, note = jit._choose_cache()
    assert not caching and not jit.KERNEL["cache"] and not jit.KERNEL_FMA["cache"]
    assert note.startswith("no writable cache directory for compiled kernels: they compile on every run")


def test_a_writable_numba_cache_dir_of_the_user_wins(tmp_path, monkeypatch):
    monkeypatch.setattr(jit.numba.config, "CACHE_DIR", str(tmp_path / "mine"))
    assert jit._choose_cache() == (True, None)
    assert jit.numba.config.CACHE_DIR == str(tmp_path / "mine")


# --- an output folder this user cannot write: refused before any work --------------------------------


@pytest.mark.slow
@pytest.mark.needs_root
@pytest.mark.needs_setpriv
def test_an_unwritable_output_folder_is_refused_before_any_work(world, tmp_path):
    """Every command that writes, run by ``nobody`` into a folder it cannot write: one line naming the folder,
    exit 1, nothing written, and no kernel compiled (its private kernel cache stays empty): the folder is
    tried before the inputs are worked on (a cage or a deform found it only after all their work)."""
    python = _nobody_python()
    v, f = star_cage(8)
    x = inside_ball_points(np.random.default_rng(8), 60, 0.5)
    inputs = world / "inputs"
    inputs.mkdir()
    write_mesh(inputs / "cage.obj", v, f)
    write_mesh(inputs / "points.ply", x, np.zeros((0, 3), np.int64))
    (inputs / "square.txt").write_text("0 0\n1 0\n1 1\n0 1\n")
    np.save(inputs / "points2d.npy", x[:, :2] * 0.5 + 0.5)  # inside the unit square
    gcdeform.bind_file(inputs / "points.ply", inputs / "cage.obj", inputs / "b.npz")
    for p in inputs.iterdir():
        p.chmod(0o444)
    read_only = world / "ro"
    read_only.mkdir(mode=0o555)
    read_only.chmod(0o555)
    cache = world / "cache"
    cache.mkdir()
    os.chown(cache, *_uid_gid())
    source = pathlib.Path(gcdeform.__file__).resolve().parent.parent
    env = dict(PATH="/usr/bin:/bin", HOME="/nonexistent", LANG="C.UTF-8", NUMBA_CACHE_DIR=str(cache),
               PYTHONPATH=os.pathsep.join([str(source)] + _site_dirs()))
    i, ro = inputs, read_only
    jobs = {
        "bind": ["bind", i / "points.ply", i / "cage.obj", "-o", ro / "b.npz"],
        "bind zarr": ["bind", i / "points.ply", i / "cage.obj", "-o", ro / "b.zarr"],
        "deform": ["deform", i / "points.ply", i / "cage.obj", i / "cage.obj", "-o", ro / "o.ply"],
        "apply": ["apply", i / "b.npz", i / "cage.obj", "-o", ro / "o.ply"],
        "report": ["report", i / "b.npz", i / "cage.obj", "--per-vertex", ro / "pv.npz"],
        "compare": ["compare", i / "points.ply", i / "cage.obj", i / "cage.obj", "--plot", ro / "k.png"],
        "cage": ["cage", i / "points.ply", "-o", ro / "c.obj"],
    }
    for name, args in jobs.items():
        r = subprocess.run(NOBODY + [python, "-m", "gcdeform", *map(str, args)], env=env, cwd="/",
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 1, (name, r.stderr)
        assert r.stderr.startswith("gcdeform: error: ") and r.stderr.count("\n") == 1, (name, r.stderr)
        assert f"output folder {ro} is not writable" in r.stderr, (name, r.stderr)
        assert not list(cache.rglob("*")), (name, "compiled kernels before refusing")
    assert not list(ro.iterdir())
