import pathlib
import sys

# the test helpers (cages.py, quadrature.py) live beside the tests
sys.path.insert(0, str(pathlib.Path(__file__).parent))

# tests/blender/ holds scripts that Blender runs (they import bpy): not modules for pytest to import
collect_ignore = ["blender"]

# Hypothesis profiles (tests/test_properties.py, the fuzz targets): "ci", the default, short and
# deterministic (a fixed seed: the same examples every run); "long" for `make fuzz`, selected by
# HYPOTHESIS_PROFILE=long, random and 20x the examples. Tests scale their own example counts by
# settings().max_examples / 100 (see test_properties.EXAMPLES).
# Their example database is the repository's .hypothesis/, from whatever folder the tests run (Hypothesis
# would make one in the working folder).
try:
    import os

    os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY",
                          str(pathlib.Path(__file__).resolve().parents[1] / ".hypothesis"))
    from hypothesis import HealthCheck, settings

    _quiet = [HealthCheck.too_slow, HealthCheck.data_too_large]
    settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True, max_examples=100,
                              suppress_health_check=_quiet)
    settings.register_profile("long", derandomize=False, deadline=None, print_blob=True, max_examples=2000,
                              suppress_health_check=_quiet)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
except ImportError:  # hypothesis is a test extra; the tests that need it skip
    pass

import pytest  # noqa: E402

import facilities  # noqa: E402


@pytest.fixture(params=["plain", "compiled"])
def path(request):
    """A small problem's test on both paths: gcdeform.plain (numpy, which problems this small take) and the
    compiled kernels (gcdeform.plain.compiled_only, as a big job). ``pytestmark =
    pytest.mark.usefixtures("path")`` runs a whole module so."""
    from gcdeform.plain import compiled_only, plain_only

    with (plain_only if request.param == "plain" else compiled_only)():
        yield request.param


@pytest.fixture
def compiled():
    """The compiled kernels, whatever the problem's size (gcdeform.plain.compiled_only): for a module that
    tests a kernel through its entry points, whose plain path test_plain holds to it."""
    from gcdeform.plain import compiled_only

    with compiled_only():
        yield


#: The modules that test the compiled kernels' arithmetic: marked ``kernels``, which CI also runs with
#: numba compiling for a generic CPU (``make test-kernels-generic``; ``make test-portable`` runs the
#: whole suite under every variant, see tools/portable.py).
KERNEL_TESTS = {
    "test_bilinear", "test_bilinear_cages", "test_checksum", "test_deformation_rows", "test_distance",
    "test_exterior", "test_green2d", "test_green3d", "test_intersections", "test_jacobian", "test_metrics",
    "test_mvc", "test_normals", "test_plain", "test_polygons", "test_properties", "test_scale_and_outside",
    "test_simdmath",
}  # not test_streaming: its arithmetic is test_deformation_rows' and test_checksum's, the rest I/O and RSS


#: The docstrings' examples that take seconds (a cage generated): marked ``slow`` like the tests
SLOW_DOCTESTS = {"gcdeform.cagegen", "gcdeform.cagegen.generate_cage", "gcdeform.pipeline.cages.cage_file"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.stem in KERNEL_TESTS:
            item.add_marker(pytest.mark.kernels)
        if isinstance(item, pytest.DoctestItem) and item.name in SLOW_DOCTESTS:
            item.add_marker(pytest.mark.slow)


@pytest.hookimpl(tryfirst=True)  # before the test's fixtures
def pytest_runtest_setup(item):
    """A test marked ``needs_root``, ``needs_node``, ... skips where the machine lacks it, and fails under
    ``CI=true`` (tests/facilities.py)."""
    facilities.check_markers(item)


# ----------------------------------------------------------------------------- the Khronos glTF-Validator

import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402

from facilities import require  # noqa: E402

_VALIDATE = """
const fs = require("fs");
const validator = require("gltf-validator");
validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])))
  .then((r) => console.log(JSON.stringify(r.issues)))
  .catch((e) => { console.error(String(e)); process.exit(2); });
"""


@pytest.fixture(scope="session")
def gltf_validator():
    """The Khronos glTF-Validator (npm ``gltf-validator``), installed once into a cache folder; its tests are
    marked ``needs_node`` (skipped without node and npm, failed under CI=true: tests/facilities.py)."""
    require(shutil.which("node") is not None and shutil.which("npm") is not None,
            "needs node and npm (the Khronos glTF-Validator runs on node)")
    root = os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "gcdeform-tests", "gltfv")
    if not os.path.isdir(os.path.join(root, "node_modules", "gltf-validator")):
        os.makedirs(root, exist_ok=True)
        r = subprocess.run(["npm", "install", "--prefix", root, "--no-audit", "--no-fund", "gltf-validator"],
                           capture_output=True, text=True, timeout=300)
        tail = (r.stderr.strip().splitlines() or [""])[-1]
        require(r.returncode == 0, f"npm cannot install the Khronos glTF-Validator (offline?): {tail}")
    script = os.path.join(root, "validate.js")
    with open(script, "w") as fh:
        fh.write(_VALIDATE)

    def validate(path):
        r = subprocess.run(["node", script, str(path)], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "NODE_PATH": os.path.join(root, "node_modules")})
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)
    return validate
