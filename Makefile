# The two commands the README opens with: `make run` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: setup setup-test run test bench lint

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/pip install --quiet -e .

setup-test: $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'

# The main job. Until the service lands (issue 5) it plans pre-grasps for the shipped sample.
run: setup
	$(BIN)/boxgrasp plan

test: setup-test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

bench: setup-test
	$(BIN)/python bench/mvbb.py --json bench/results/mvbb.json
	$(BIN)/python bench/decompose.py --json bench/results/decompose.json

lint: setup-test
	$(BIN)/ruff check .
