"""Under ``--scheduler local:N`` the workers share gcdeform's terminal: what libraries warn or log in a task
is held back like the rest (:mod:`gcdeform.cli._noise`), not printed by the worker process."""

import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

from facilities import require_module

require_module("distributed")

pytestmark = pytest.mark.slow  # a cluster of worker processes

ROOT = pathlib.Path(__file__).resolve().parents[1]
ARM = ROOT / "fixtures" / "arm"


def test_worker_warnings_and_log_records_are_held_back(tmp_path):
    # A task that warns and logs as numpy and trimesh do; imported by the workers by name.
    (tmp_path / "noisy_tasks.py").write_text(textwrap.dedent("""
        import logging
        import warnings

        from gcdeform import distributed

        _task = distributed._positions_task

        def noisy_positions_task(*args):
            warnings.warn("worker noise", RuntimeWarning)
            logging.getLogger("trimesh").warning("worker record")
            return _task(*args)

        distributed._positions_task = noisy_positions_task
    """))
    (tmp_path / "run.py").write_text("import noisy_tasks\nfrom gcdeform.cli import main\n"
                                     "if __name__ == '__main__':\n    main(prog_name='gcdeform')\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]), GCDEFORM_DEBUG="")
    r = subprocess.run([sys.executable, str(tmp_path / "run.py"), "deform", ARM / "arm.obj", ARM / "arm_cage.obj",
                        ARM / "arm_cage_pose1.obj", "-o", tmp_path / "out.ply", "--scheduler", "local:1"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert all(ln.startswith(("gcdeform: ", "deformed ")) for ln in lines), r.stderr
    held = [ln for ln in lines if "held back" in ln]
    assert len(held) == 1 and "RuntimeWarning: worker noise" in held[0], r.stderr
    assert (tmp_path / "out.ply").is_file()
