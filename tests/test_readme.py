"""Every example of the README runs, as written, against the installed gcdeform: the command-line block
from the repository's folder layout (fixtures/, outputs in out/), the Python blocks in the same place."""

import importlib.util
import os
import pathlib
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def blocks(section, language):
    """The fenced ``language`` blocks of the README's ``## section``."""
    text = README.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    parts = text.split(f"```{language}\n")[1:]
    return [p.split("```", 1)[0] for p in parts]


def commands(block):
    """Shell lines, continuations joined, comments dropped: each an argv."""
    return [shlex.split(line, comments=True) for line in block.replace("\\\n", " ").splitlines() if line.strip()]


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    (tmp_path / "fixtures").symlink_to(ROOT / "fixtures")
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_command_line_examples_run(workdir):
    (block,) = blocks("Command line", "sh")
    argvs = commands(block)
    assert len(argvs) >= 8 and all(a[0] == "gcdeform" for a in argvs)
    exe = pathlib.Path(sys.executable).with_name("gcdeform")
    for argv in argvs:
        r = subprocess.run([str(exe), *argv[1:]], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, (argv, r.stderr)
    assert (workdir / "out" / "arm.npz").is_file() and len(list((workdir / "out").glob("f*.ply"))) == 24


@pytest.mark.parametrize("index", range(3))
def test_the_library_examples_run(workdir, index):
    code = blocks("Library", "python")
    assert len(code) == 3
    env = {}
    exec(compile(code[index], f"README.md (Library, block {index + 1})", "exec"), env)  # noqa: S102
    if index == 0:
        assert env["r"].ok and os.path.isfile("out/cube.npz")
    if index == 1:  # what its comments say: a similarity reproduced, s_j all 2, a similarity's K = 1
        import numpy as np

        assert np.allclose(env["y"], 2 * env["x"] + 1) and np.allclose(env["s"], 2)
        assert np.allclose(env["m"]["conformal"], 1)
    if index == 2:
        assert env["r"].ok and os.path.isfile("out/posed.ply")


# ---------------------------------------------------------------------------------------------- Fitting a pose

@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """The section's two blocks run as written, in order, in a folder laid out as the repository's (no shell:
    the pattern of fit's targets is quoted, fit expands it): the (argv, stdout, stderr) of each line."""
    d = tmp_path_factory.mktemp("fitreadme")
    (d / "fixtures").symlink_to(ROOT / "fixtures")
    (d / "out").mkdir()
    exe = pathlib.Path(sys.executable).with_name("gcdeform")
    blocks_ = blocks("Fitting a pose", "sh")
    assert len(blocks_) == 2
    runs = []
    for block in blocks_:
        for argv in commands(block):
            assert argv[0] in ("gcdeform", "mkdir"), argv
            cmd = [str(exe), *argv[1:]] if argv[0] == "gcdeform" else argv
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=d)
            assert r.returncode == 0, (argv, r.stderr)
            runs.append((argv, r.stdout, r.stderr))
    return d, runs


def near(value, figure, rel=0.1):
    """A figure as the README rounds it, within 10%: a change that moves it further must update the README."""
    return value == pytest.approx(figure, rel=rel)


def test_the_fit_examples_run(fitted):
    d, runs = fitted
    assert [a[:2] for a, *_ in runs].count(["gcdeform", "fit"]) == 2
    for name in ("arm.npz", "sleeve.npz", "new_pose.obj", "sleeve_new.ply", "cage_anim.npy"):
        assert (d / "out" / name).is_file(), name
    assert len(list((d / "out" / "anim").glob("f*.ply"))) == 24 == len(list((d / "out" / "replay").glob("f*.ply")))


def test_the_retargeting_figures(fitted):
    import json

    import numpy as np

    from gcdeform.fitting import DEFAULT_REGULARIZE, Surface
    from gcdeform.io import read_mesh

    d, runs = fitted
    (doc,) = [json.loads(out) for argv, out, _ in runs if argv[:2] == ["gcdeform", "fit"] and "--json" in argv]
    (frame,) = doc["frames"]
    assert doc["schema"] == "gcdeform.fit/1" and frame["converged"] and frame["regularize"] == DEFAULT_REGULARIZE
    assert near(frame["rms"], 1.2e-3) and near(frame["max"], 6.6e-3) and near(frame["unreachable"], 4.2e-4)

    # the sleeve against the one tools/make_fit_examples.py would make from the new body
    spec = importlib.util.spec_from_file_location("make_fit_examples", ROOT / "tools" / "make_fit_examples.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    arm, new = read_mesh(str(ROOT / "fixtures/arm/arm.obj")), read_mesh(str(ROOT / "fixtures/arm/arm_new.obj"))
    size = tool.bounding_diagonal(arm.vertices)
    _, _, s = tool.frame(arm.vertices)
    rebuilt, _ = tool.sleeve(new.vertices, arm.faces, s, size)
    moved = read_mesh(str(d / "out" / "sleeve_new.ply")).vertices
    unmoved = read_mesh(str(ROOT / "fixtures/arm/arm_sleeve.obj")).vertices
    err = np.linalg.norm(moved - rebuilt, axis=1) / size
    assert near(float(np.sqrt(np.mean(err**2))), 3.0e-3) and near(float(err.max()), 8.0e-3)
    assert near(float(np.sqrt(np.mean(np.sum((unmoved - rebuilt) ** 2, axis=1)))) / size, 0.16)
    for body, sleeve, closest in ((new.vertices, moved, 0.005), (arm.vertices, unmoved, 0.01)):
        q, m, dist = Surface(body, arm.faces).closest(sleeve)
        assert (np.einsum("ij,ij->i", sleeve - q, m) > 0).all()  # outside the skin
        assert near(float(dist.min()) / size, closest) and near(float(dist.mean()) / size, 0.01)

    # report's tables: conformal p95, no inverted vertex
    tables = [out for argv, out, _ in runs if argv[:2] == ["gcdeform", "report"]]
    for table, p95 in zip(tables, (1.35, 1.26), strict=True):
        row = next(line.split() for line in table.splitlines() if line.split()[:1] == ["conformal"])
        assert float(row[4]) == pytest.approx(p95, abs=0.005) and ": 0 inverted vertices" in table


def test_the_animation_figures(fitted):
    import re

    import numpy as np

    from gcdeform.io import read_mesh

    d, runs = fitted
    out = d / "out"
    stack = np.load(out / "cage_anim.npy")
    frames, replayed = sorted((out / "anim").glob("f*.ply")), sorted((out / "replay").glob("f*.ply"))
    first = read_mesh(str(frames[0])).vertices
    assert stack.shape == (24, 58, 3) and stack[0].size == 174 and first.size == 6267
    assert (out / "cage_anim.npy").stat().st_size == 33_536
    assert near(sum(p.stat().st_size for p in frames) / 1e6, 3.7, rel=0.02) and 24 * first.nbytes == 1_203_264
    (fit,) = [err for argv, _, err in runs if argv[:2] == ["gcdeform", "fit"] and "--json" not in argv]
    steps = [int(n) for n in re.findall(r"(\d+) steps", fit)]
    assert len(steps) == 24 and max(steps) <= 4 and steps.count(0) >= 12
    size = float(np.linalg.norm(np.ptp(read_mesh(str(ROOT / "fixtures/arm/arm.obj")).vertices, axis=0)))
    worst = max(float(np.linalg.norm(read_mesh(str(a)).vertices - read_mesh(str(b)).vertices, axis=1).max())
                for a, b in zip(frames, replayed, strict=True))
    assert worst <= 1e-13 * size


# ---------------------------------------------------------------------------------------------- Point caches

def test_the_point_cache_examples_run(workdir):
    """The block as written: a 73-frame PC2 and USD stage of the arm from the Blender-exported cage
    animation, and a report of four of its frames, labelled by the file's frames."""
    (block,) = blocks("Point caches and Blender", "sh")
    exe = pathlib.Path(sys.executable).with_name("gcdeform")
    out = []
    for argv in commands(block):
        assert argv[0] == "gcdeform", argv
        r = subprocess.run([str(exe), *argv[1:]], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, (argv, r.stderr)
        out.append(r.stdout)
    from gcdeform.io.cache import read_point_cache

    assert read_point_cache(workdir / "out" / "arm_anim.pc2").positions.shape == (73, 2089, 3)
    assert (workdir / "out" / "arm_anim.usdc").is_file()
    assert [f"arm_cage_anim.pc2[{k}] (frame {k + 1})" in out[-1] for k in (0, 24, 48, 72)] == [True] * 4
