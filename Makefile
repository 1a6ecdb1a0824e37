# One source of truth for setup, demo, tests and benchmarks (the README and .ci/run call these).
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: setup demo test lint bench

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,bench,service]'
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(VENV)/bin/saferoute demo --out out/demo

lint: setup
	$(VENV)/bin/ruff check shared tests benchmarks
	$(VENV)/bin/ruff format --check shared tests benchmarks
	$(VENV)/bin/mypy

test: lint
	$(PY) -m pytest

bench: setup
	$(PY) benchmarks/planner.py --out benchmarks/planner-results.md
