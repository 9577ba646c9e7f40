"""What the machine must offer some tests: root, node/npm, setpriv and a user ``nobody``, a tmpfs mount,
Blender.

A test that needs one is marked (``@pytest.mark.needs_root``, ``needs_node``, ``needs_setpriv``,
``needs_mount``, ``needs_blender``: registered in pyproject.toml, checked before the test by
tests/conftest.py) or, for what only the attempt tells (``npm install`` of the validator, ``mount``
itself), calls :func:`require`. Where the facility is missing the test skips with the reason, and
pytest's summary lists it (``-rs``); under ``CI=true`` it fails instead: CI must not pass by skipping
what it was meant to run.

Skips about the platform rather than a missing client (no /dev/full, no 80-bit long double, no
pseudo-terminal, a file system without sparse files) stay plain ``pytest.skip`` with a reason.
"""

import importlib
import os
import shutil

import pytest


def ci_from(environ):
    """Whether the environment says CI: ``CI=true`` (or 1, yes), which GitHub Actions, GitLab CI and most others
    set; ``.ci/run`` does not: ``CI=true .ci/run`` there."""
    return environ.get("CI", "").strip().lower() in ("1", "true", "yes")


CI = ci_from(os.environ)


def require(condition, reason):
    """Go on if ``condition`` holds; else skip the test (or the module, at its top) with ``reason``, or under
    ``CI=true`` fail it."""
    if condition:
        return
    if CI:
        pytest.fail(f"CI=true and the machine lacks what this test needs: {reason}", pytrace=False)
    try:  # the summary names the test's line, as for a skipif mark, rather than this one
        skipped = pytest.skip.Exception(reason, allow_module_level=True, _use_item_location=True)
    except TypeError:  # a pytest without that keyword
        skipped = pytest.skip.Exception(reason, allow_module_level=True)
    raise skipped


def require_module(name):
    """:func:`pytest.importorskip` that fails under ``CI=true`` (a test extra missing from CI's install)."""
    try:
        return importlib.import_module(name)
    except ImportError as e:
        require(False, f"needs the Python package {name} ({e})")


def _nobody():
    import grp
    import pwd

    try:
        pwd.getpwnam("nobody"), grp.getgrnam("nogroup")
    except KeyError:
        return False
    return True


def is_root():
    return hasattr(os, "geteuid") and os.geteuid() == 0


#: marker -> (whether the machine has it, the reason to skip when not); checked in order
FACILITIES = {
    "needs_root": (is_root, "needs root"),
    "needs_node": (lambda: shutil.which("node") is not None and shutil.which("npm") is not None,
                   "needs node and npm (the Khronos glTF-Validator runs on node)"),
    "needs_setpriv": (lambda: shutil.which("setpriv") is not None and _nobody(),
                      "needs setpriv and a user nobody / group nogroup to run as an unprivileged user"),
    "needs_mount": (lambda: shutil.which("mount") is not None and shutil.which("umount") is not None,
                    "needs mount and umount (a tmpfs)"),
    "needs_blender": (lambda: shutil.which(os.environ.get("BLENDER", "blender")) is not None,
                      "needs Blender (Debian's blender; its Mesh Cache modifier reads PC2 and MDD)"),
}


def check_markers(item):
    """:func:`require` each facility the test ``item`` is marked with."""
    for name, (present, reason) in FACILITIES.items():
        if item.get_closest_marker(name) is not None:
            require(present(), reason)
