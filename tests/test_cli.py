"""The command line, through click's CliRunner and through real subprocesses."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

import gcdeform
from gcdeform import bindfile as schema
from gcdeform.cli import main
from gcdeform.io import read_mesh, write_mesh

from cages import star_cage

FIX = pathlib.Path(__file__).resolve().parents[1] / "fixtures"
ARM, ARM_CAGE, ARM_POSE = FIX / "arm" / "arm.obj", FIX / "arm" / "arm_cage.obj", FIX / "arm" / "arm_cage_pose1.obj"


def run(*args, ok=True):
    r = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    if ok:
        assert r.exit_code == 0, r.output
    return r


def gcdeform_cmd(*args):
    """The installed console script in a real subprocess."""
    exe = pathlib.Path(sys.executable).with_name("gcdeform")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gcdeform"]
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def arm_bind(tmp_path_factory):
    out = tmp_path_factory.mktemp("arm") / "arm.npz"
    run("bind", ARM, ARM_CAGE, "-o", out, "-q")
    return out


@pytest.fixture
def star(tmp_path):
    """A small star cage with points inside, as files."""
    v, f = star_cage(21)
    rng = np.random.default_rng(21)
    pts = rng.normal(size=(300, 3)) * 0.15
    write_mesh(tmp_path / "cage.obj", v, f)
    np.save(tmp_path / "pts.npy", pts)
    return tmp_path, v, f, pts


def test_rest_cage_reproduces_the_arm(arm_bind, tmp_path):
    b = schema.load(arm_bind)
    mesh = read_mesh(ARM)
    assert np.array_equal(b.mesh_vertices, mesh.vertices) and np.array_equal(b.mesh_faces, mesh.faces)
    run("apply", arm_bind, ARM_CAGE, "-o", tmp_path / "rest.ply", "-q")
    out = read_mesh(tmp_path / "rest.ply")
    diag = np.linalg.norm(np.ptp(mesh.vertices, axis=0))
    assert np.abs(out.vertices - mesh.vertices).max() / diag <= 1e-9
    assert np.array_equal(out.faces, mesh.faces)


def test_apply_pose_matches_library(arm_bind, tmp_path):
    b = schema.load(arm_bind)
    pose = read_mesh(ARM_POSE).vertices
    run("apply", arm_bind, ARM_POSE, "-o", tmp_path / "posed.obj", "-q")
    run("apply", arm_bind, ARM_POSE, "-o", tmp_path / "posed.npy", "-q")
    got = read_mesh(tmp_path / "posed.obj").vertices
    assert np.array_equal(got, np.load(tmp_path / "posed.npy"))  # 17 significant digits: exact round trip
    want = gcdeform.deform(b.phi, b.psi, b.cage_vertices, b.cage_faces, pose)
    assert np.abs(got - want).max() <= 1e-13 * np.ptp(want, axis=0).max()  # chunked: the same up to rounding
    assert np.abs(got - b.mesh_vertices).max() > 1.0  # and it did move


def test_info_json(arm_bind):
    d = json.loads(run("info", arm_bind, "--json").stdout)
    assert d["points"] == 2089 and d["cage_vertices"] == 58 and d["cage_faces"] == 112
    assert d["mesh_sha256"] == schema.load(arm_bind).mesh_sha256 and d["dtype"] == "float64"


def test_float32_bind_is_half_size_and_close(arm_bind, tmp_path):
    out = tmp_path / "arm32.npz"
    run("bind", ARM, ARM_CAGE, "-o", out, "--float32", "-q")
    b32, b64 = schema.load(out), schema.load(arm_bind)
    assert b32.phi.dtype == np.float32
    assert np.array_equal(b32.phi, b64.phi.astype(np.float32))
    assert os.path.getsize(out) < 0.6 * os.path.getsize(arm_bind)


def test_point_set_and_npy_stack_with_pattern(star):
    d, v, f, pts = star
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "-q")
    rng = np.random.default_rng(3)
    poses = v[None] + 0.05 * rng.normal(size=(3,) + v.shape)
    np.save(d / "poses.npy", poses)
    run("apply", d / "b.npz", d / "poses.npy", "-o", str(d / "out_{stem}_{index:02d}.npy"), "-q")
    phi, psi = gcdeform.green_coordinates(pts, v, f)
    for k in range(3):
        got = np.load(d / f"out_poses_{k:02d}.npy")
        np.testing.assert_allclose(got, gcdeform.deform(phi, psi, v, f, poses[k]), rtol=0, atol=1e-13)


def test_frames_interpolate(star):
    d, v, f, pts = star
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "-q")
    write_mesh(d / "big.obj", 2.0 * v, f)
    run("apply", d / "b.npz", d / "cage.obj", d / "big.obj", "--frames", 5,
        "-o", str(d / "f{index}.npy"), "-q")
    for k, c in enumerate(np.linspace(1.0, 2.0, 5)):  # the path from v to 2v: uniform scales
        np.testing.assert_allclose(np.load(d / f"f{k}.npy"), c * pts, rtol=0, atol=1e-12)


def test_several_cages_need_a_pattern(star):
    d, v, f, pts = star
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "-q")
    r = run("apply", d / "b.npz", d / "cage.obj", d / "cage.obj", "-o", d / "x.ply", ok=False)
    assert r.exit_code == 1 and "pattern" in r.output
    r = run("apply", d / "b.npz", d / "cage.obj", d / "cage.obj", "-o", str(d / "{stem}.ply"), ok=False)
    assert r.exit_code == 1 and "same file name" in r.output


def test_topology_mismatch_is_named(star):
    d, v, f, pts = star
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "-q")
    f2 = f.copy()
    f2[0] = f2[0, ::-1]  # a reflected face
    write_mesh(d / "other.obj", v, f2)
    r = run("apply", d / "b.npz", d / "other.obj", "-o", d / "x.ply", ok=False)
    assert r.exit_code == 1 and "other.obj" in r.output and "face 0" in r.output and "reflected" in r.output
    f3 = f.copy()
    f3[0] = [f[0, 0], f[0, 1], f[1, 2] if f[1, 2] not in f[0] else f[2, 2]]  # a face the rest cage lacks
    write_mesh(d / "other3.obj", v, f3)
    r = run("apply", d / "b.npz", d / "other3.obj", "-o", d / "x.ply", ok=False)
    assert r.exit_code == 1 and "face 0" in r.output and "not a face of the rest cage" in r.output
    np.save(d / "short.npy", v[:-1])
    r = run("apply", d / "b.npz", d / "short.npy", "-o", d / "x.ply", ok=False)
    assert r.exit_code == 1 and "vertices" in r.output
    assert not (d / "x.ply").exists()


def test_pose_faces_in_another_order_and_rotation_are_the_same_pose(star):
    """Only positions count: faces reordered and each rotated cyclically give the same output."""
    d, v, f, pts = star
    run("bind", d / "pts.npy", d / "cage.obj", "-o", d / "b.npz", "-q")
    rng = np.random.default_rng(5)
    pose = v + 0.05 * rng.normal(size=v.shape)
    write_mesh(d / "pose.obj", pose, f)
    shuffled = np.roll(f[rng.permutation(len(f))], 1, axis=1)
    shuffled[::2] = np.roll(shuffled[::2], 1, axis=1)  # two different rotations
    write_mesh(d / "pose_shuffled.obj", pose, shuffled)
    run("apply", d / "b.npz", d / "pose.obj", "-o", d / "a.npy", "-q")
    run("apply", d / "b.npz", d / "pose_shuffled.obj", "-o", d / "b.npy", "-q")
    assert np.array_equal(np.load(d / "a.npy"), np.load(d / "b.npy"))


@pytest.mark.parametrize("quads", [None, "split4", "fan"])
def test_quad_cage_is_triangulated_consistently(tmp_path, quads):
    # a cube cage with quad faces; the pose is the same file with moved vertices
    v, _ = gcdeform.unit_cube()
    quads_obj = ["f 1 4 3 2", "f 5 6 7 8", "f 1 2 6 5", "f 2 3 7 6", "f 3 4 8 7", "f 4 1 5 8"]

    def write(path, verts):
        path.write_text("\n".join([f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in verts]
                                  + quads_obj) + "\n")

    write(tmp_path / "quad.obj", v)
    write(tmp_path / "quad2.obj", 3.0 * v + 1.0)
    pts = np.random.default_rng(4).uniform(0.1, 0.9, (50, 3))
    np.save(tmp_path / "p.npy", pts)
    opt = ["--quads", quads] if quads else []
    r = run("bind", tmp_path / "p.npy", tmp_path / "quad.obj", "-o", tmp_path / "b.npz", *opt)
    if quads == "fan":  # the fan depends on each face's first corner: said so
        assert "6 of 6 cage faces" in r.output and "split into triangles" in r.output and "split4" in r.output
    elif quads == "split4":  # four triangles per quad around its centre, no note
        assert "6 faces (24 triangles, split4)" in r.output and "split into triangles" not in r.output
    else:  # the default for quads: bilinear patches, nothing split
        assert "6 bilinear quads, 0 triangles" in r.output and "split into triangles" not in r.output
    info = json.loads(run("info", tmp_path / "b.npz", "--json", "--faces").output)
    assert info["split"] == (quads or "bilinear") and info["cage_polygons"] == 6
    assert info["format_version"] == (1 if quads == "fan" else 2)
    per = {"fan": 2, "split4": 4, None: 1}[quads]
    assert [t["polygon"] for t in info["faces"]] == [j for j in range(6) for _ in range(per)]
    run("apply", tmp_path / "b.npz", tmp_path / "quad2.obj", "-o", tmp_path / "y.npy", "-q")
    np.testing.assert_allclose(np.load(tmp_path / "y.npy"), 3.0 * pts + 1.0, rtol=0, atol=1e-12)


def test_outside_vertices_are_an_error(star):
    d, v, f, pts = star
    np.save(d / "out.npy", np.vstack([pts, [[5.0, 0, 0]]]))
    r = run("bind", d / "out.npy", d / "cage.obj", "-o", d / "b.npz", ok=False)
    assert r.exit_code == 1 and "outside" in r.output and "300" in r.output
    assert not (d / "b.npz").exists()


def test_help_everywhere():
    for cmd in ([], ["bind"], ["apply"], ["info"]):
        out = run(*cmd, "--help").output
        assert "Usage" in out and ("Example" in out or not cmd)


@pytest.mark.slow
def test_subprocess_bad_inputs(tmp_path, star):
    d, v, f, pts = star
    cases = [
        ["bind", tmp_path / "missing.obj", d / "cage.obj", "-o", tmp_path / "b.npz"],
        ["bind", d / "pts.npy", d / "cage.obj", "-o", tmp_path / "nodir" / "b.npz"],
        ["apply", d / "cage.obj", d / "cage.obj", "-o", tmp_path / "x.ply"],  # not a bind file
        ["info", d / "pts.npy"],
    ]
    for args in cases:
        r = gcdeform_cmd(*args)
        assert r.returncode == 1, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("gcdeform: error:"), r.stderr
        assert "Traceback" not in r.stderr
    assert not any(tmp_path.glob("b.npz")) and not (tmp_path / "x.ply").exists()
    for usage in (["bind"], ["apply", "x.npz", "a.obj", "--frames", "1", "-o", "y"], ["--bogus"]):
        r = gcdeform_cmd(*usage)  # usage errors: exit 2, also one line
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stderr.startswith("gcdeform: error:") and "--help" in r.stderr


def test_subprocess_end_to_end(tmp_path):
    r = gcdeform_cmd("bind", ARM, ARM_CAGE, "-o", tmp_path / "arm.npz")
    assert r.returncode == 0, r.stderr
    r = gcdeform_cmd("apply", tmp_path / "arm.npz", ARM_POSE, "-o", tmp_path / "arm_posed.ply", "--quiet")
    assert r.returncode == 0 and r.stderr == "" and r.stdout == ""
    assert len(read_mesh(tmp_path / "arm_posed.ply").vertices) == 2089


def test_rest_cage_reproduces_spot_with_its_uvs(tmp_path):
    # a second real mesh: Spot (UV seams, kept per corner), in a cage made from its convex hull grown by 5 %
    import trimesh

    src = FIX / "spot" / "spot.obj"
    spot = read_mesh(src)
    hull = trimesh.convex.convex_hull(spot.vertices)
    centre = spot.vertices.mean(axis=0)
    write_mesh(tmp_path / "cage.ply", centre + 1.05 * (hull.vertices - centre), hull.faces)
    run("bind", src, tmp_path / "cage.ply", "-o", tmp_path / "spot.npz", "-q")
    run("apply", tmp_path / "spot.npz", tmp_path / "cage.ply", "-o", tmp_path / "rest.obj", "-q")
    out = read_mesh(tmp_path / "rest.obj")
    diag = np.linalg.norm(np.ptp(spot.vertices, axis=0))
    assert len(out.vertices) == 2930 and np.array_equal(out.faces, spot.faces)
    assert np.abs(out.vertices - spot.vertices).max() / diag <= 1e-9
    # the vt lines byte for byte, and every face corner's v/vt indices as in the file
    lines = [ln for ln in src.read_bytes().split(b"\n")]
    got = (tmp_path / "rest.obj").read_bytes().split(b"\n")
    assert [ln for ln in got if ln.startswith(b"vt ")] == [ln for ln in lines if ln.startswith(b"vt ")]
    def v_vt(text):  # each corner's v/vt; the output adds /vn, normals recomputed (Spot has none)
        return [[b"/".join(c.split(b"/")[:2]) for c in ln.split()[1:]] for ln in text if ln.startswith(b"f ")]
    assert v_vt(got) == v_vt(lines)


def test_report_on_the_arm_pose(arm_bind, tmp_path):
    d = json.loads(run("report", arm_bind, ARM_POSE, "--json").stdout)
    assert d["schema"] == "gcdeform.report/1" and d["weighting"] == "vertex-area" and d["points"] == 2089
    c = d["cages"][0]
    k = c["metrics"]["conformal"]
    assert 1.0 <= k["min"] <= k["median"] <= k["p95"] <= k["p99"] <= k["max"] < 6.0  # the paper's bound
    assert c["inverted"] == 0 and c["gates"] == {"max_distortion": None, "no_inversions": None}
    # the gates: exit 3 after printing the report
    r = run("report", arm_bind, ARM_POSE, "--max-distortion", (1 + k["max"]) / 2, ok=False)
    assert r.exit_code == 3 and "FAIL" in r.output
    r = run("report", arm_bind, ARM_POSE, "--max-distortion", k["max"] + 0.01, "--no-inversions")
    assert "PASS" in r.output
    # the rest cage: identity
    d = json.loads(run("report", arm_bind, ARM_CAGE, "--json").stdout)
    rest = d["cages"][0]["metrics"]
    assert abs(rest["conformal"]["max"] - 1) <= 1e-9 and abs(rest["det"]["min"] - 1) <= 1e-9


def test_report_outputs_and_finite_differences(arm_bind, tmp_path):
    run("report", arm_bind, ARM_POSE, "-q", "--per-vertex", tmp_path / "pv.npz",
        "--heatmap", tmp_path / "heat.ply", "--vmin", 1, "--vmax", 2, "--plot", tmp_path / "k.png")
    pv = np.load(tmp_path / "pv.npz")
    assert pv["jacobian"].shape == (2089, 3, 3) and pv["singular_values"].shape == (2089, 3)
    heat = read_mesh(tmp_path / "heat.ply")
    assert heat.colors is not None and heat.quality is not None
    np.testing.assert_allclose(heat.quality, pv["conformal"].astype(np.float32))
    assert (tmp_path / "k.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # finite differences of `apply` on offset points, bound as point sets
    mesh = read_mesh(ARM).vertices[::40]
    idx = np.arange(0, 2089, 40)
    h = 1e-4
    cols = []
    for c in range(3):
        ys = []
        for sgn in (1, -1):
            np.save(tmp_path / "p.npy", mesh + sgn * h * np.eye(3)[c])
            run("bind", tmp_path / "p.npy", ARM_CAGE, "-o", tmp_path / "p.npz", "-q")
            run("apply", tmp_path / "p.npz", ARM_POSE, "-o", tmp_path / "y.npy", "-q")
            ys.append(np.load(tmp_path / "y.npy"))
        cols.append((ys[0] - ys[1]) / (2 * h))
    fd = np.stack(cols, axis=-1)
    s_fd = np.linalg.svd(fd, compute_uv=False)
    s = pv["singular_values"][idx]
    assert np.abs(s_fd - np.abs(s)).max() <= 1e-6 * np.abs(s).max()


def test_mvc_bind_apply_report(tmp_path):
    out = tmp_path / "mvc.npz"
    run("bind", ARM, ARM_CAGE, "-o", out, "--coords", "mvc", "-q")
    b = schema.load(out)
    assert b.kind == "mvc" and b.psi.shape == (2089, 0)
    assert json.loads(run("info", out, "--json").stdout)["kind"] == "mvc"
    run("apply", out, ARM_CAGE, "-o", tmp_path / "rest.npy", "-q")
    assert np.abs(np.load(tmp_path / "rest.npy") - b.mesh_vertices).max() <= 1e-9 * 60
    d = json.loads(run("report", out, ARM_POSE, "--json").stdout)
    assert 1.0 <= d["cages"][0]["metrics"]["conformal"]["max"] < 10


def test_compare_on_the_arm(tmp_path):
    r = run("compare", ARM, ARM_CAGE, ARM_POSE, "--json", "--plot", tmp_path / "c.png",
            "--output", str(tmp_path / "{stem}_{kind}.ply"), "-q")
    d = json.loads(r.stdout)
    assert d["schema"] == "gcdeform.compare/1" and d["kinds"] == ["green", "mvc"]
    kinds = d["poses"][0]["kinds"]
    # the point of the comparison: Green Coordinates distort less than mean value coordinates
    assert kinds["green"]["metrics"]["conformal"]["p95"] < kinds["mvc"]["metrics"]["conformal"]["p95"]
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    for kind in ("green", "mvc"):
        assert len(read_mesh(tmp_path / f"arm_cage_pose1_{kind}.ply").vertices) == 2089
    r = run("compare", ARM, ARM_CAGE, ARM_POSE, "--coords", "green,harmonic", ok=False)
    assert r.exit_code == 2 and "harmonic" in r.output


def test_outputs_keep_quads_and_write_through_symlinks(tmp_path):
    (tmp_path / "quad.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 0.5\nv 1 0 0.5\n"
                                       "f 1 2 3 4\nf 1 2 6 5\n")
    v, f = gcdeform.unit_cube()
    write_mesh(tmp_path / "big.obj", 3 * v - 1, f)
    run("bind", tmp_path / "quad.obj", tmp_path / "big.obj", "-o", tmp_path / "q.npz", "-q")
    (tmp_path / "real.obj").write_text("")
    (tmp_path / "link.obj").symlink_to(tmp_path / "real.obj")
    run("apply", tmp_path / "q.npz", tmp_path / "big.obj", "-o", tmp_path / "link.obj", "-q")
    assert (tmp_path / "link.obj").is_symlink()
    out = read_mesh(tmp_path / "real.obj")
    assert [len(p) for p in out.polygons] == [4, 4]  # the quads, not 4 triangles


def test_report_option_checks(arm_bind, tmp_path):
    r = run("report", arm_bind, ARM_POSE, "--vmin", 2, "--vmax", 1, ok=False)
    assert r.exit_code == 2 and "--vmin" in r.output
    r = run("report", arm_bind, ARM_POSE, "--plot", tmp_path / "k.jpg", ok=False)
    assert r.exit_code == 2 and ".png" in r.output and not (tmp_path / "k.jpg").exists()
    r = run("report", arm_bind, ARM_POSE, "--heatmap", tmp_path / "x.ply", "--per-vertex", tmp_path / "x.npz",
            "--plot", tmp_path / "x.png")
    r = run("report", arm_bind, ARM_POSE, "--per-vertex", tmp_path / "y.npz", "--plot", tmp_path / "y.png",
            "--heatmap", tmp_path / "y.npz", ok=False)
    assert r.exit_code == 1 and "two different outputs" in r.output


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
@pytest.mark.parametrize("quiet, columns", [(False, 100), (False, 0), (True, 100)])
def test_progress_bars_show_on_a_terminal(tmp_path, monkeypatch, quiet, columns):
    """A job's bar on a pseudo-terminal (stderr a tty), erased when it ends; none under --quiet. A pty of 0
    columns (``script`` with no terminal above it) still gets bars, 80 columns wide. The bar's delay
    (PROGRESS_DELAY, so that a quick job shows none) set to 0, so that the test does not race it."""
    import fcntl
    import select
    import struct
    import termios

    from gcdeform.cli._common import Console

    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    tty = open(slave, "w", buffering=1)
    monkeypatch.setattr(sys, "stderr", tty)
    try:
        gcdeform.bind_file(ARM, ARM_CAGE, tmp_path / "arm.npz", memory="16MB", events=Console(quiet, delay=0))
        tty.flush()
        seen = b""  # a pty hands the bytes on asynchronously: read until none come for a second
        while select.select([master], [], [], 1.0)[0]:
            seen += os.read(master, 1 << 16)
    finally:
        tty.close()
        os.close(master)
    text = seen.decode(errors="replace")
    if quiet:
        assert text == ""
    else:
        assert "bind:" in text and "/2089 [" in text and "\r" in text, text
        assert (columns or 80) - 2 <= max(len(line) for line in text.split("\r")) <= (columns or 80), text


def test_every_command_is_listed_whole_with_an_example_and_quiet():
    """'gcdeform --help' lists each command's line whole (click cuts a long first sentence, and one with
    'w.r.t.' at its first period), and each command's help has an example and -q."""
    listing = run("--help").stdout.split("Commands:")[1].splitlines()
    rows = {ln.split()[0]: ln for ln in listing if ln.strip()}
    assert set(rows) == set(main.commands) and not any(ln.rstrip().endswith("...") for ln in rows.values())
    for name in main.commands:
        text = run(name, "--help").stdout
        assert "Example" in text and "-q, --quiet" in text, name
