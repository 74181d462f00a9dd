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

# The main job: the service (HTTP on 127.0.0.1:8000, zenoh in peer mode), embedded defaults.
run: setup
	$(BIN)/boxgrasp serve

test: setup-test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

bench: setup-test
	for name in mvbb decompose plan views pauses scene quality stereo service scale; do \
		$(BIN)/python bench/page.py $$name || exit 1; done

lint: setup-test
	$(BIN)/ruff check .
