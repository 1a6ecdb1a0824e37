# One source of truth for setup, demo, tests and benchmarks (the README and .ci/run call these).
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

# Debian packages the tests drive, installed only when missing: chromium (the dashboard's
# browser tests; playwright drives it by path and never downloads a browser) and socat (two
# joined pseudo-terminals for the serial-link upload test).
DEBIAN_TOOLS := /usr/bin/chromium /usr/bin/socat

.PHONY: setup demo test lint bench bench-load up

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[all,test,bench,service]'
	touch $@

setup: $(VENV)/.installed $(DEBIAN_TOOLS)

$(DEBIAN_TOOLS):
	apt-get update -qq
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(notdir $@)

# the demo's files and receipt, then the service on the sample area until Ctrl-C
demo: setup
	$(VENV)/bin/saferoute demo --out out/demo
	$(VENV)/bin/saferoute up --dev

# the HTTP service on http://127.0.0.1:8000 with a private Redis, dev mode (no API keys,
# loopback only; Ctrl-C stops it)
up: setup
	$(VENV)/bin/saferoute up --dev

lint: setup
	$(VENV)/bin/ruff check shared services tests benchmarks
	$(VENV)/bin/ruff format --check shared services tests benchmarks
	$(VENV)/bin/mypy

test: lint
	$(PY) -m pytest

bench: setup
	$(PY) benchmarks/planner.py --out benchmarks/planner-results.md

# N concurrent clients against the service (started here on loopback with keys on: its own
# tenant and key, that tenant's limits raised; a plans worker per core), then a 5 000-mission batch
bench-load: setup
	$(PY) benchmarks/load.py
