import pathlib
import sys

# the test helpers (cages.py, quadrature.py) live beside the tests
sys.path.insert(0, str(pathlib.Path(__file__).parent))

# Hypothesis profiles (tests/test_properties.py, the fuzz targets): "ci", the default, short and
# deterministic (a fixed seed: the same examples every run); "long" for `make fuzz`, selected by
# HYPOTHESIS_PROFILE=long, random and 20x the examples. Tests scale their own example counts by
# settings().max_examples / 100 (see test_properties.EXAMPLES).
try:
    import os

    from hypothesis import HealthCheck, settings

    _quiet = [HealthCheck.too_slow, HealthCheck.data_too_large]
    settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True, max_examples=100,
                              suppress_health_check=_quiet)
    settings.register_profile("long", derandomize=False, deadline=None, print_blob=True, max_examples=2000,
                              suppress_health_check=_quiet)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
except ImportError:  # hypothesis is a test extra; the tests that need it skip
    pass
