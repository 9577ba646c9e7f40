"""The docstrings' examples run from any working folder, not only from the repository's root (where
``make test`` collects them, ``--doctest-modules``): none reads a path relative to the working folder (the
example's files come from :func:`gcdeform.data.example`) or leaves a file in it."""

import pathlib
import re
import subprocess
import sys

import pytest

import gcdeform

pytestmark = pytest.mark.slow  # a second pytest over the whole package, ~15 s


def test_the_doctests_pass_from_another_folder(tmp_path):
    package = pathlib.Path(gcdeform.__file__).resolve().parent
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-o", "addopts=",
                        "--doctest-modules", "-q", "-rfE", str(package)],
                       cwd=elsewhere, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    passed = re.search(r"(\d+) passed", r.stdout)
    assert passed and int(passed.group(1)) >= 50, r.stdout[-2000:]  # the package's examples, not none
    assert not re.search(r"\d+ (failed|error|skipped)", r.stdout), r.stdout[-2000:]
    assert not list(elsewhere.iterdir()), "a doctest wrote into the working folder"
