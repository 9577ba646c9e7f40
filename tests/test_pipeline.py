"""The pipeline API (files in, result objects out) and the CLI behaviour built on it:
error classes and exit codes, gate messages, closed pipes, JSON schemas."""

import json
import subprocess

import numpy as np
import pytest

import gcdeform
from gcdeform import pipeline
from gcdeform.errors import (
    BindFileError,
    CageError,
    GcdeformError,
    MeshIOError,
    OptionError,
    PointsOnCageError,
    PointsOutsideCageError,
    PoseError,
)
from gcdeform.io import write_mesh

from cages import star_cage
from test_cli import ARM, ARM_CAGE, ARM_POSE, FIX, gcdeform_cmd

FIX_SPOT = FIX / "spot" / "spot.obj"


class Recorder(pipeline.Events):
    def __init__(self):
        self.warnings, self.bars = [], []

    def warning(self, message):
        self.warnings.append(message)

    def progress(self, total, desc, unit):
        self.bars.append([desc, total, unit, 0])
        bar = self.bars[-1]

        def update(done):
            bar[3] = done
        return update


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipe")
    r = gcdeform.bind_file(ARM, ARM_CAGE, d / "arm.npz")
    return d, r


def test_every_error_is_a_gcdeform_error():
    for cls in (BindFileError, CageError, MeshIOError, OptionError, PointsOnCageError, PointsOutsideCageError,
                PoseError):
        assert issubclass(cls, GcdeformError)


def test_bind_and_apply_return_results_and_print_nothing(arm, tmp_path, capsys):
    d, r = arm
    assert (r.points, r.cage_vertices, r.cage_faces, r.dim, r.kind) == (2089, 58, 112, 3, "green")
    a = gcdeform.apply_files(r.output, [ARM_CAGE, ARM_POSE], tmp_path / "{stem}.npy")
    assert [p.rsplit("/", 1)[-1] for p in a.outputs] == ["arm_cage.npy", "arm_cage_pose1.npy"]
    rest = gcdeform.io.read_mesh(ARM).vertices
    diag = np.linalg.norm(np.ptp(rest, axis=0))
    assert np.abs(np.load(tmp_path / "arm_cage.npy") - rest).max() <= 1e-12 * diag
    assert np.abs(np.load(tmp_path / "arm_cage_pose1.npy") - rest).max() > 0.01 * diag
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


def test_apply_reports_progress_per_pose(arm, tmp_path):
    d, r = arm
    ev = Recorder()
    poses = np.stack([gcdeform.io.read_mesh(ARM_CAGE).vertices] * 12)
    np.save(tmp_path / "poses.npy", poses)
    a = gcdeform.apply_files(r.output, [tmp_path / "poses.npy"], tmp_path / "p{index}.npy", events=ev)
    assert len(a.outputs) == 12
    assert ev.bars == [["apply", 12, "pose", 12]]  # 12 poses x 2089 points is worth a bar


def test_report_gates_are_results_not_prints(arm):
    d, r = arm
    rep = gcdeform.report_files(r.output, [ARM_CAGE, ARM_POSE], max_distortion=1.2, no_inversions=True)
    kmax = [c["metrics"]["conformal"]["max"] for c in rep.doc["cages"]]
    assert kmax[0] < 1.2 < kmax[1]  # the rest cage passes, the pose fails
    assert [(f.cage, f.gate) for f in rep.gate_failures] == [(str(ARM_POSE), "max_distortion")]
    assert rep.gate_failures[0].value == kmax[1] and rep.gate_failures[0].threshold == 1.2
    assert rep.doc["cages"][0]["gates"] == {"max_distortion": True, "no_inversions": True}
    assert not rep.ok


def test_check_files_schema_and_all_points_on_the_cage(tmp_path):
    v, f = gcdeform.unit_cube()
    write_mesh(tmp_path / "cube.obj", v, f)
    np.save(tmp_path / "on.npy", np.array([[0.5, 0.5, 0.0], [1.0, 0.3, 0.2], [0.0, 0.0, 0.0]]))
    c = gcdeform.check_files(tmp_path / "cube.obj", mesh=tmp_path / "on.npy")
    assert c.doc["schema"] == "gcdeform.check/1" and c.doc["on_surface"] == 3 and c.doc["min_clearance"] is None
    r = gcdeform_cmd("check", tmp_path / "cube.obj", tmp_path / "on.npy")  # was: internal error (TypeError)
    assert r.returncode == 0 and "internal error" not in r.stderr and "on the cage surface" in r.stdout


def test_info_json_has_a_schema(arm):
    d, r = arm
    assert gcdeform.info_file(r.output).as_dict()["schema"] == "gcdeform.info/1"
    doc = json.loads(gcdeform_cmd("info", r.output, "--json").stdout)
    assert doc["schema"] == "gcdeform.info/1" and doc["points"] == 2089


def test_library_messages_name_no_flags_and_the_cli_adds_them(tmp_path):
    v, f = star_cage(7)
    write_mesh(tmp_path / "cage.obj", v, f)
    np.save(tmp_path / "far.npy", np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]]))
    with pytest.raises(PointsOutsideCageError) as e:
        gcdeform.bind_file(tmp_path / "far.npy", tmp_path / "cage.obj", tmp_path / "b.npz")
    assert "--" not in str(e.value) and e.value.count == 1 and list(e.value.indices) == [1]
    r = gcdeform_cmd("bind", tmp_path / "far.npy", tmp_path / "cage.obj", "-o", tmp_path / "b.npz")
    assert r.returncode == 1 and "--exit-faces" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    write_mesh(tmp_path / "inv.obj", v, f[:, ::-1])
    with pytest.raises(CageError) as e:
        gcdeform.bind_file(tmp_path / "far.npy", tmp_path / "inv.obj", tmp_path / "b.npz")
    assert "--" not in str(e.value) and e.value.reason == "inverted"
    r = gcdeform_cmd("bind", tmp_path / "far.npy", tmp_path / "inv.obj", "-o", tmp_path / "b.npz")
    assert r.returncode == 1 and "--fix-orientation" in r.stderr


def test_an_unexpected_exception_is_an_internal_error_with_exit_70(tmp_path, monkeypatch):
    """A bug (here a numpy ValueError planted in the kernel path) is not 'bad input'."""
    from click.testing import CliRunner

    from gcdeform.cli import main

    v, f = star_cage(7)
    write_mesh(tmp_path / "cage.obj", v, f)
    np.save(tmp_path / "p.npy", np.zeros((3, 3)))

    def broken(*a, **k):
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setattr("gcdeform.binders.Binder.__call__", broken)
    monkeypatch.delenv("GCDEFORM_DEBUG", raising=False)
    args = ["bind", str(tmp_path / "p.npy"), str(tmp_path / "cage.obj"), "-o", str(tmp_path / "b.npz")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 70 and "internal error: ValueError" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["--debug"] + args)
    assert r.exit_code == 70 and "Traceback" in r.output
    assert not (tmp_path / "b.npz").exists()


def test_failed_gates_are_named_on_stderr(arm):
    d, r = arm
    out = gcdeform_cmd("report", r.output, ARM_CAGE, ARM_POSE, "--json", "--max-distortion", "1.2", "-q")
    assert out.returncode == 3
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and str(ARM_POSE) in lines[0] and "--max-distortion 1.2" in lines[0]
    kmax = json.loads(out.stdout)["cages"][1]["metrics"]["conformal"]["max"]
    assert f"{kmax:.6g}" in lines[0]


@pytest.mark.slow
def test_a_closed_stdout_exits_141_for_report_too(tmp_path):
    v, f = star_cage(9)
    write_mesh(tmp_path / "cage.obj", v, f)
    np.save(tmp_path / "pts.npy", np.random.default_rng(9).normal(size=(50, 3)) * 0.1)
    assert gcdeform_cmd("bind", tmp_path / "pts.npy", tmp_path / "cage.obj", "-o", tmp_path / "b.npz").returncode == 0
    np.save(tmp_path / "poses.npy", np.stack([v] * 1500))  # ~1.8 MB of JSON: more than any pipe holds
    exe = gcdeform_cmd("--version").args[0]
    cmd = [exe] if not exe.endswith("python") else [exe, "-m", "gcdeform"]
    p = subprocess.Popen(cmd + ["report", str(tmp_path / "b.npz"), str(tmp_path / "poses.npy"), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.read(10)
    p.stdout.close()
    err = p.stderr.read()
    assert p.wait(timeout=300) == 141, err
    assert err == b""


def test_compare_refuses_mvc_on_a_2d_cage_before_any_work(tmp_path):
    (tmp_path / "sq.txt").write_text("0 0\n1 0\n1 1\n0 1\n")
    np.save(tmp_path / "pts.npy", np.array([[0.5, 0.5], [0.2, 0.3]]))
    with pytest.raises(OptionError, match="3D cages only"):
        gcdeform.compare_files(tmp_path / "pts.npy", tmp_path / "sq.txt", [tmp_path / "sq.txt"])
    r = gcdeform_cmd("compare", tmp_path / "pts.npy", tmp_path / "sq.txt", tmp_path / "sq.txt")
    assert r.returncode == 1 and "--coords green" in r.stderr and "binding" not in r.stderr
    c = gcdeform.compare_files(tmp_path / "pts.npy", tmp_path / "sq.txt", [tmp_path / "sq.txt"], kinds="green")
    assert c.doc["poses"][0]["kinds"]["green"]["metrics"]["conformal"]["max"] == pytest.approx(1.0)


@pytest.mark.parametrize("content", [b"junk, not numpy\n", b"\x93NUMPY\x01\x00garbage"])
def test_a_bad_npy_is_named_as_such(tmp_path, content):
    (tmp_path / "junk.npy").write_bytes(content)
    v, f = star_cage(7)
    write_mesh(tmp_path / "cage.obj", v, f)
    r = gcdeform_cmd("bind", tmp_path / "junk.npy", tmp_path / "cage.obj", "-o", tmp_path / "b.npz")
    assert r.returncode == 1 and "junk.npy" in r.stderr and "allow_pickle" not in r.stderr
    assert ".npy" in r.stderr


def test_check_cage_and_mesh_through_the_cli(tmp_path):
    r = gcdeform_cmd("check", ARM_CAGE, ARM, "--json")
    doc = json.loads(r.stdout)
    assert r.returncode == 0 and doc["ok"] and doc["outside"] == 0 and doc["inside_fraction"] == 1.0
    v = gcdeform.io.read_mesh(ARM).vertices
    np.save(tmp_path / "more.npy", np.vstack([v, v.max(axis=0) + 1.0]))
    r = gcdeform_cmd("check", ARM_CAGE, tmp_path / "more.npy")
    assert r.returncode == 1 and "1 of 2090 mesh vertices lie outside" in r.stdout and "--exit-faces" in r.stdout


def test_obj_polyline_2d_cage_through_the_cli(tmp_path):
    (tmp_path / "sq.obj").write_text("v 0 0 0\nv 2 0 0\nv 2 2 0\nv 0 2 0\nl 1 2 3 4 1\n")
    (tmp_path / "big.obj").write_text("v 0 0 0\nv 4 0 0\nv 4 4 0\nv 0 4 0\nl 1 2 3 4 1\n")
    pts = np.array([[0.5, 0.5, 0.0], [1.5, 1.0, 0.0]])
    np.save(tmp_path / "pts.npy", pts)
    assert gcdeform_cmd("bind", tmp_path / "pts.npy", tmp_path / "sq.obj", "-o", tmp_path / "b.npz").returncode == 0
    r = gcdeform_cmd("apply", tmp_path / "b.npz", tmp_path / "big.obj", "-o", tmp_path / "o.npy")
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(np.load(tmp_path / "o.npy")[:, :2], 2 * pts[:, :2], atol=1e-12)


@pytest.mark.slow
def test_a_cold_jit_cache_is_announced_once(tmp_path):
    import os

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    exe = gcdeform_cmd("--version").args[0]
    cmd = [exe] if not exe.endswith("python") else [exe, "-m", "gcdeform"]
    args = ["bind", str(ARM), str(ARM_CAGE), "-o", str(tmp_path / "a.npz")]
    # the arm's bind and apply are small jobs: computed in numpy (gcdeform.plain), nothing compiles, from an
    # empty cache too; said when a kernel compiles, not when a module has one this command never runs
    for job in (args, ["apply", str(tmp_path / "a.npz"), str(ARM_CAGE), "-o", str(tmp_path / "o.npy")]):
        first = subprocess.run(cmd + job, capture_output=True, text=True, env=env, timeout=600)
        assert first.returncode == 0 and "compiling" not in first.stderr, first.stderr
    assert not list((tmp_path / "cache").rglob("*.nbi"))
    # a 2D bind of more than PLAIN_MAX_PAIRS point-edge pairs compiles its kernel: said once, then never
    from gcdeform.constants import PLAIN_MAX_PAIRS

    square, pts = tmp_path / "square.txt", tmp_path / "p2.npy"
    square.write_text("0 0\n1 0\n1 1\n0 1\n")
    np.save(pts, np.random.default_rng(0).uniform(0.1, 0.9, (PLAIN_MAX_PAIRS // 4 + 1, 2)))
    job = ["bind", str(pts), str(square), "-o", str(tmp_path / "b2.npz")]
    first = subprocess.run(cmd + job, capture_output=True, text=True, env=env, timeout=600)
    second = subprocess.run(cmd + job, capture_output=True, text=True, env=env, timeout=600)
    assert first.returncode == 0 and second.returncode == 0
    assert first.stderr.count("compiling kernels") == 1 and "compiling" not in second.stderr


def test_check_shows_progress_over_the_self_intersection_test(tmp_path):
    import trimesh

    ico = trimesh.creation.icosphere(5)  # 20,480 faces: long enough to deserve a bar
    write_mesh(tmp_path / "ico.obj", ico.vertices, ico.faces)
    ev = Recorder()
    c = gcdeform.check_files(tmp_path / "ico.obj", events=ev)
    assert c.ok and not any(x.code == "self-intersecting" for x in c.findings)
    assert [b[0] for b in ev.bars] == ["self-intersections"] and ev.bars[0][3] == ev.bars[0][1] > 0


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1e-150, 1e-100, 1e100, 1e150])
def test_bind_and_apply_reproduce_at_any_scale_with_no_warning(tmp_path, scale):
    m, c = gcdeform.io.read_mesh(ARM), gcdeform.io.read_mesh(ARM_CAGE)
    write_mesh(tmp_path / "arm.obj", m.vertices * scale, m.faces)
    write_mesh(tmp_path / "cage.obj", c.vertices * scale, c.faces)
    r = gcdeform_cmd("bind", tmp_path / "arm.obj", tmp_path / "cage.obj", "-o", tmp_path / "b.npz", "-q")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    r = gcdeform_cmd("apply", tmp_path / "b.npz", tmp_path / "cage.obj", "-o", tmp_path / "rest.npy", "-q")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    rest = m.vertices * scale
    diag = np.linalg.norm(np.ptp(rest, axis=0))
    assert np.abs(np.load(tmp_path / "rest.npy") - rest).max() <= 1e-12 * diag
    r = gcdeform_cmd("check", tmp_path / "cage.obj", tmp_path / "arm.obj", "--json", "-q")
    doc = json.loads(r.stdout)
    assert r.returncode == 0 and doc["ok"] and r.stderr == ""
    assert doc["min_clearance"] / diag == pytest.approx(json.loads(gcdeform_cmd("check", ARM_CAGE, ARM, "--json")
                                                                   .stdout)["min_clearance"] / (diag / scale))


def test_a_huge_inverted_cage_is_still_found_inverted(tmp_path):
    v, f = star_cage(7)
    write_mesh(tmp_path / "inv.obj", v * 1e300, f[:, ::-1])
    r = gcdeform_cmd("check", tmp_path / "inv.obj", "--json", "-q")
    doc = json.loads(r.stdout)
    assert r.returncode == 1 and [x["code"] for x in doc["findings"] if x["level"] == "error"] == ["inverted"]
    assert r.stderr == ""


@pytest.mark.slow
def test_outside_points_name_the_mesh_file_and_check_reads_positions_only(tmp_path):
    r = gcdeform_cmd("bind", FIX_SPOT, ARM_CAGE, "-o", tmp_path / "x.npz", "--merge")
    line = r.stderr.strip().splitlines()[-1]  # after the warning that --merge dropped the UVs
    assert r.returncode == 1 and line.startswith(f"gcdeform: error: {FIX_SPOT}: ") and "--exit-faces auto" in line
    r = gcdeform_cmd("check", ARM_CAGE, FIX_SPOT, "--json", "-q")  # UV seams do not matter to check
    doc = json.loads(r.stdout)
    assert r.returncode == 1 and doc["mesh_vertices"] == 2930 and doc["outside"] > 0


@pytest.mark.slow
def test_the_compile_notice_names_only_kernels_that_run(tmp_path):
    """A warm 3D check never says 'compiling' again (it once waited for the unused 2D distance kernel)."""
    gcdeform_cmd("check", ARM_CAGE, ARM)
    for args in ((ARM_CAGE,), (ARM_CAGE, ARM)):
        r = gcdeform_cmd("check", *args)
        assert r.returncode == 0 and "compiling" not in r.stderr


def test_the_compile_notice_is_for_gcdeform_kernels_of_a_running_call():
    import gc

    import numba

    import gcdeform.kernels.jit  # noqa: F401  (the listener)
    from gcdeform.kernels.notice import disarm
    from gcdeform.pipeline._run import Events, Run

    class Told(Events):
        def __init__(self):
            self.notices = []

        def notice(self, message):
            self.notices.append(message)

    def kernel(module):
        def f(x):
            return x + 1

        f.__module__ = module  # whose code numba compiles, as the event tells it
        return numba.njit(f)  # no cache: every new one compiles

    told = Told()
    run = Run(told)
    kernel("someone.else")(1)
    assert told.notices == []  # another library's compile is not ours to announce
    kernel("gcdeform.kernels.fake")(1)
    kernel("gcdeform.kernels.fake")(2)
    assert len(told.notices) == 1 and "compiling kernels" in told.notices[0]  # once
    disarm()
    again = Run(told)
    del again
    gc.collect()
    kernel("gcdeform.kernels.fake")(1)  # the call that armed it is gone
    assert len(told.notices) == 1
    run2 = Run(told)
    disarm()  # a call that has returned
    kernel("gcdeform.kernels.fake")(1)
    assert len(told.notices) == 1 and run2 is not None and run is not None


def test_library_messages_name_arguments_and_the_cli_names_flags(tmp_path):
    # a bilinear cage with exit faces: the library says quads='split4', the command line --quads split4
    v, q = gcdeform.unit_cube(quads=True)
    write_mesh(tmp_path / "quads.obj", v, q)
    np.save(tmp_path / "p.npy", np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5]]))
    with pytest.raises(gcdeform.OptionError) as e:
        gcdeform.bind_file(tmp_path / "p.npy", tmp_path / "quads.obj", tmp_path / "b.npz", exit_faces="auto",
                           quads="bilinear")
    assert "quads='split4'" in str(e.value) and "--" not in str(e.value)
    r = gcdeform_cmd("bind", tmp_path / "p.npy", tmp_path / "quads.obj", "--exit-faces", "auto", "--quads", "bilinear",
                     "-o", tmp_path / "b.npz")
    assert r.returncode == 1 and "--quads split4" in r.stderr and "quads='" not in r.stderr


def test_mean_value_coordinates_refuse_exit_faces(tmp_path):
    v, f = gcdeform.unit_cube()
    write_mesh(tmp_path / "cube.obj", v, f)
    np.save(tmp_path / "p.npy", np.array([[0.5, 0.5, 0.5]]))
    with pytest.raises(gcdeform.OptionError, match="Green Coordinates only"):
        gcdeform.bind_file(tmp_path / "p.npy", tmp_path / "cube.obj", tmp_path / "b.npz", kind="mvc", exit_faces=[0])
    assert not (tmp_path / "b.npz").exists()
