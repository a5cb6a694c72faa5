# Two commands: `make run` and `make test`. Both create .venv on first use.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CONFIG ?= configs/default.toml
# The versions the tests ran on: every install goes through it, so a fresh machine gets the same set.
CONSTRAINTS := constraints.txt

.PHONY: run test test-fast lint typecheck unit bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# torch first: a bare torch requirement would pull a multi-GB CUDA build; 2.13.0 is the CPU wheel on disk.
$(STAMP): pyproject.toml $(CONSTRAINTS) | $(BIN)/python
	$(BIN)/pip install --quiet --constraint $(CONSTRAINTS) torch==2.13.0
	$(BIN)/pip install --quiet --constraint $(CONSTRAINTS) -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/missiond run $(CONFIG)

lint: $(STAMP)
	$(BIN)/ruff check missiond tests benchmarks
	$(BIN)/ruff format --check missiond tests benchmarks
	$(BIN)/hadolint docker/Dockerfile
	$(BIN)/check-jsonschema --builtin-schema vendor.compose-spec docker/compose.yaml

typecheck: $(STAMP)
	$(BIN)/mypy

# Both cores, one worker a test file (a file's module fixtures, such as a real mission, are built once).
unit: $(STAMP)
	$(BIN)/pytest -n 2 --dist loadfile

test: lint typecheck unit

# The inner loop: no real processes or sockets, nothing slow (a minute or two).
test-fast: $(STAMP)
	$(BIN)/pytest -m "not slow and not network" -q

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_gp.py
	$(BIN)/python benchmarks/bench_planning.py

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis
