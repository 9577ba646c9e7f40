"""The optional dependencies (issue 27, item 1): each extra's feature fails with one error naming the extra
when its package is missing, and nothing else imports them.

A missing package is simulated by ``sys.modules[name] = None`` (``import name`` then raises
ModuleNotFoundError), in this process through ``monkeypatch`` or in a subprocess for the command line.
"""

import io
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from gcdeform.errors import GcdeformError, MissingDependencyError

ARM = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "arm"
MESH, CAGE, POSE = ARM / "arm.obj", ARM / "arm_cage.obj", ARM / "arm_cage_pose1.obj"
OPTIONAL = ("skimage", "matplotlib", "zarr", "dask", "distributed", "pxr")

CAGE_MSG = "cage generation needs scikit-image: pip install 'gcdeform[cage]'"
PLOTS_MSG = "drawing plots and heatmaps needs matplotlib: pip install 'gcdeform[plots]'"
ZARR_MSG = "reading or writing a Zarr bind store (.zarr) needs zarr: pip install 'gcdeform[zarr]'"
DASK_MSG = "running on a Dask cluster needs dask and distributed: pip install 'gcdeform[dask]'"
USD_WRITE_MSG = "writing USD caches (.usdc, .usda, .usd) needs usd-core: pip install 'gcdeform[usd]'"
USD_READ_MSG = "reading USD files needs usd-core: pip install 'gcdeform[usd]'"


def _missing(monkeypatch, *names):
    for name in names:
        monkeypatch.setitem(sys.modules, name, None)


def _raises(call, message, extra, module):
    with pytest.raises(MissingDependencyError) as info:
        call()
    e = info.value
    assert str(e) == message and isinstance(e, GcdeformError)
    assert (e.extra, e.module, e.reason) == (extra, module, "missing_dependency")


def _cage_calls():
    import trimesh

    from gcdeform.cagegen import generate_cage, make_grid, offset_surface

    s = trimesh.creation.icosphere(1)
    grid = make_grid(s.vertices, 0.1)
    field = -np.ones(grid.shape)
    return [lambda: generate_cage(s.vertices, s.faces, max_faces=100), lambda: offset_surface(grid, field)]


def _plots_calls():
    from gcdeform.analysis import plots

    values = [np.linspace(1.0, 2.0, 50)]
    return [lambda: plots.colormap(values[0], 1.0, 2.0),
            lambda: plots.plot_report(io.BytesIO(), ["a"], values, None),
            lambda: plots.plot_comparison(io.BytesIO(), ["a"], {"green": values}, None)]


def _zarr_calls(tmp_path):
    from gcdeform.bindfile.zarr_reader import open_zarr
    from gcdeform.bindfile.zarr_writer import ZarrStoreWriter, write_block

    return [lambda: ZarrStoreWriter(tmp_path / "b.zarr"), lambda: open_zarr(tmp_path / "b.zarr"),
            lambda: write_block(str(tmp_path / "b.zarr"), "phi", 0, np.zeros((1, 1)))]


def _usd_calls(tmp_path):
    from gcdeform.io.usd import UsdCacheWriter, read_usd_animation

    (tmp_path / "cage.usda").write_text("#usda 1.0\n")  # read: refused for want of usd-core, not for the file
    return [lambda: UsdCacheWriter(tmp_path / "a.usdc", points=3, frames=1),
            lambda: read_usd_animation(tmp_path / "cage.usda", 3)]


def _dask_calls():
    from gcdeform.distributed import connect

    def run():
        with connect("local:1"):
            pass

    return [run]


@pytest.mark.parametrize("extra, blocked, module, message", [
    ("cage", ["skimage"], "skimage", CAGE_MSG),
    ("plots", ["matplotlib"], "matplotlib", PLOTS_MSG),
    ("zarr", ["zarr"], "zarr", ZARR_MSG),
    ("dask", ["distributed"], "distributed", DASK_MSG),
    ("dask", ["dask"], "dask", DASK_MSG),
    ("usd", ["pxr"], "pxr", None),
])
def test_each_extras_feature_without_its_package_names_the_extra(extra, blocked, module, message, monkeypatch,
                                                                 tmp_path):
    calls = {"cage": _cage_calls, "plots": _plots_calls, "zarr": lambda: _zarr_calls(tmp_path),
             "dask": _dask_calls, "usd": lambda: _usd_calls(tmp_path)}[extra]()  # imported before the package goes
    _missing(monkeypatch, *blocked)
    for call, said in zip(calls, [USD_WRITE_MSG, USD_READ_MSG] if extra == "usd" else [message] * len(calls),
                          strict=True):
        _raises(call, said, extra, module)
    assert [p.name for p in tmp_path.iterdir()] == (["cage.usda"] if extra == "usd" else [])  # nothing written


def test_a_package_that_fails_to_import_says_why(monkeypatch, tmp_path):
    """Installed but broken (one of its own dependencies missing): the extra's message, and the import's error."""
    from gcdeform._optional import require

    (tmp_path / "halfinstalled.py").write_text("import no_such_dependency_of_halfinstalled\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    _raises(lambda: require("halfinstalled", extra="cage", what="cage generation"),
            "cage generation needs halfinstalled: pip install 'gcdeform[cage]' (importing halfinstalled failed: "
            "No module named 'no_such_dependency_of_halfinstalled')", "cage", "halfinstalled")
    assert require("numpy", extra="none", what="arrays") is np


def test_the_command_line_says_it_in_one_line(monkeypatch, tmp_path):
    """report --plot, report --heatmap, compare --plot, bind to a .zarr store and apply on a cluster: one line,
    exit 1, no output."""
    from gcdeform.cli import main

    def run(*args):
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)

    assert run("bind", MESH, CAGE, "-o", tmp_path / "a.npz", "-q").exit_code == 0
    _missing(monkeypatch, *OPTIONAL)
    for args, message in [
        (("report", tmp_path / "a.npz", POSE, "--plot", tmp_path / "r.png"), PLOTS_MSG),
        (("report", tmp_path / "a.npz", POSE, "--heatmap", tmp_path / "h.ply"), PLOTS_MSG),
        (("compare", MESH, CAGE, POSE, "--plot", tmp_path / "c.png"), PLOTS_MSG),
        (("bind", MESH, CAGE, "-o", tmp_path / "a.zarr"), ZARR_MSG),
        (("apply", tmp_path / "a.npz", POSE, "-o", tmp_path / "p.ply", "--scheduler", "local:1"), DASK_MSG),
        (("apply", tmp_path / "a.npz", POSE, "-o", tmp_path / "p.usdc"), USD_WRITE_MSG),
    ]:
        r = run(*args, "-q")
        assert r.exit_code == 1, (args, r.output)
        assert r.stderr == f"gcdeform: error: {message}\n", (args, r.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]


def test_gcdeform_cage_without_scikit_image_in_a_subprocess(tmp_path):
    """``python -m gcdeform cage`` with scikit-image blocked before gcdeform is imported."""
    out = tmp_path / "cage.obj"
    code = ("import runpy, sys; sys.modules['skimage'] = None; "
            f"sys.argv = ['gcdeform', 'cage', {str(MESH)!r}, '-o', {str(out)!r}]; "
            "runpy.run_module('gcdeform', run_name='__main__')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr
    assert r.stderr == f"gcdeform: error: {CAGE_MSG}\n"
    assert not out.exists()


def test_import_and_the_main_commands_import_no_optional_package(tmp_path):
    """``import gcdeform``, and bind, apply, report, info and check on the command line, in a fresh process:
    none of the extras' packages is imported (so none is needed)."""
    out = str(tmp_path)
    code = f"""
import sys
import gcdeform
seen = []
def optional():
    return sorted(m for m in sys.modules if m.split(".")[0] in {OPTIONAL!r})
seen.append(("import", optional()))
from gcdeform.cli import main
for args in (["bind", {str(MESH)!r}, {str(CAGE)!r}, "-o", {out!r} + "/a.npz"],
             ["apply", {out!r} + "/a.npz", {str(POSE)!r}, "-o", {out!r} + "/p.ply"],
             ["report", {out!r} + "/a.npz", {str(POSE)!r}, "--json"],
             ["info", {out!r} + "/a.npz"],
             ["check", {str(CAGE)!r}]):
    try:
        main(args + ["-q"] if args[0] in ("bind", "apply") else args)
    except SystemExit as e:
        assert e.code == 0, (args, e.code)
    seen.append((args[0], optional()))
print(seen, file=sys.stderr)
print(all(not mods for _, mods in seen))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "True", r.stderr
