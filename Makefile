# Quickstart: `make demo` sets everything up and runs the demo; `make test` sets up and runs the tests.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test setup lint bench clean

$(BIN)/eagc: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@# byte-compiled once here: every process a run spawns imports these modules again
	$(BIN)/python -m compileall -q agents coordinator eagc plant_sim recordings topology wire
	touch $(BIN)/eagc

setup: $(BIN)/eagc

demo: setup
	$(BIN)/eagc demo

test: setup
	$(BIN)/python -m pytest -q

lint: setup
	$(BIN)/ruff check .

bench: setup
	$(BIN)/python bench/run.py
	$(BIN)/python bench/distributed.py

clean:
	rm -rf $(VENV) runs .pytest_cache
