# gcdeform developer tasks. `make install` makes .venv; every other target uses it.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: install lint test test-fast test-kernels-generic test-portable bench bench-scale demo fuzz docs clean

$(BIN)/gcdeform: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	@touch $@

install: $(BIN)/gcdeform

# the docs extra (Sphinx and its extensions), into the same .venv
$(VENV)/.docs-installed: pyproject.toml $(BIN)/gcdeform
	$(BIN)/pip install --quiet -e '.[docs]'
	@touch $@

# the linter (ruff: pyflakes, pycodestyle, bugbear, numpy, import order) and the type checker (mypy) on
# the public modules; both configured in pyproject.toml, both in .pre-commit-config.yaml too
$(VENV)/.lint-installed: pyproject.toml $(BIN)/gcdeform
	$(BIN)/pip install --quiet -e '.[lint]'
	@touch $@

lint: $(VENV)/.lint-installed
	$(BIN)/ruff check .
	$(BIN)/mypy

# one worker per core; a test module's tests stay together (its fixtures are built once)
test: install
	$(BIN)/python -m pytest -n auto --dist loadscope

# the same without the tests marked slow (cage generation, peak memory, Dask clusters, fresh processes that
# compile): under a minute on 2 cores once the kernels are cached (a first run compiles them)
test-fast: install
	$(BIN)/python -m pytest -n auto --dist loadscope -m 'not slow'

# the kernel tests with numba compiling for a generic CPU of this architecture (no AVX, no FMA): CI runs it;
# the tests of the plain-numpy paths alone are left out (no numba in them), not their comparisons (test_plain)
test-kernels-generic: install
	$(BIN)/python tools/portable.py --kernels --only numba:generic -- -k 'not plain or test_plain'

# the whole suite under other CPUs' arithmetic: numba compiling for every target this CPU can run,
# numpy's SIMD dispatch narrowed (see tools/portable.py; ~40 min on 2 cores with a cold cache)
test-portable: install
	$(BIN)/python tools/portable.py

bench: install
	$(BIN)/python bench/bench.py

# whole commands on big problems: peak memory and time (needs ~10 GB of disk, ~15 minutes)
bench-scale: install
	$(BIN)/python bench/bench_scale.py

# the property tests with the long Hypothesis profile (random, 20x the examples), then every reader
# and the bind-file loader fuzzed for FUZZ_SECONDS each (FUZZ_TARGETS=ply,obj to choose; see
# fuzz/__init__.py); shrunk crashers go to findings/, exit 1 if any defect
FUZZ_SECONDS ?= 600
FUZZ_TARGETS ?=
fuzz: install
	HYPOTHESIS_PROFILE=long $(BIN)/python -m pytest -p no:cacheprovider -q tests/test_properties.py
	$(BIN)/python -m fuzz --seconds $(FUZZ_SECONDS) --targets '$(FUZZ_TARGETS)' --findings findings

demo: install
	@mkdir -p out
	$(BIN)/gcdeform bind fixtures/arm/arm.obj fixtures/arm/arm_cage.obj -o out/arm.npz
	$(BIN)/gcdeform apply out/arm.npz fixtures/arm/arm_cage_pose1.obj -o out/arm_pose1.ply
	$(BIN)/gcdeform apply out/arm.npz fixtures/arm/arm_cage.obj fixtures/arm/arm_cage_pose1.obj \
		--frames 5 -o 'out/arm_frame{index:02d}.ply'
	@echo "demo outputs: out/arm.npz (bind), out/arm_pose1.ply (pose), out/arm_frame00..04.ply (animation)"

# the documentation site (docs/, Sphinx): HTML in docs/_build/html, every warning an error
docs: $(VENV)/.docs-installed
	$(BIN)/sphinx-build -W --keep-going -q -b html docs docs/_build/html

clean:
	rm -rf $(VENV) build *.egg-info out docs/_build docs/api/generated docs/api/_groups.rst
