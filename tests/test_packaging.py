"""The package's metadata: the version is set in one place, gcdeform.__version__ (issue 27, item 3)."""

import importlib.metadata
import pathlib

import pytest

import gcdeform

PYPROJECT = pathlib.Path(__file__).resolve().parents[1] / "pyproject.toml"


def test_the_installed_version_is_gcdeform_version():
    """What pip installed (the distribution's metadata) says the version the package says."""
    assert importlib.metadata.version("gcdeform") == gcdeform.__version__


def test_pyproject_reads_the_version_from_the_package():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    doc = tomllib.loads(PYPROJECT.read_text())
    assert "version" not in doc["project"] and "version" in doc["project"]["dynamic"]
    assert doc["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "gcdeform.__version__"}
