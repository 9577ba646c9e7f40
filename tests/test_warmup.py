"""gcdeform warmup: after it, the jobs it warmed compile nothing, in a fresh process, from a fresh cache."""

import os
import subprocess
import sys

import pytest

from gcdeform.errors import OptionError
from gcdeform.warmup import KINDS, warmup


def _python(code, cache):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


@pytest.mark.slow
def test_a_warmed_job_compiles_nothing_in_a_new_process(tmp_path):
    """The 2D kind (the quickest to compile) warmed into an empty cache, where its jobs compile kernels;
    then a new process runs the same jobs on new files and compiles none (numba's compile event never
    fires), and a second warm-up compiles none either."""
    cache = tmp_path / "cache"
    count = ("import pathlib, tempfile\nfrom gcdeform.warmup import _compile_count, _inputs\n"
             "with tempfile.TemporaryDirectory() as d:\n    print(_compile_count('2d', _inputs(pathlib.Path(d))))")
    warm = "from gcdeform.warmup import warmup; print(warmup(['2d'])['2d'][1])"
    assert int(_python(warm, cache)) > 0 and any(cache.rglob("*.nbi"))
    assert _python(count, cache) == "0"
    assert _python(warm, cache) == "0"


def test_unknown_kinds_are_refused():
    with pytest.raises(OptionError, match="unknown warm-up kind"):
        warmup(["bind", "nonsense"])
    assert {k for k, common in KINDS.items() if common} >= {"bind", "apply", "deform", "report", "check"}
