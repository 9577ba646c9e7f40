"""Every example of the README runs, as written, against the installed gcdeform: the command-line block
from the repository's folder layout (fixtures/, outputs in out/), the Python blocks in the same place."""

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
