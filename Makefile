# gcdeform developer tasks. `make install` makes .venv; every other target uses it.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: install test bench demo clean

$(BIN)/gcdeform: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,plot]'
	@touch $@

install: $(BIN)/gcdeform

test: install
	$(BIN)/python -m pytest

bench: install
	$(BIN)/python bench/bench.py

demo: install
	$(BIN)/python bench/../fixtures/demo.py

clean:
	rm -rf $(VENV) build *.egg-info out
