import pathlib
import sys

# the test helpers (cages.py, quadrature.py) live beside the tests
sys.path.insert(0, str(pathlib.Path(__file__).parent))
