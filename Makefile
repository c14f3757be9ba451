# The two commands a user needs: `make demo` and `make test`. Each sets up what is missing first.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test test-large bench bench-quick devices setup

setup:
	@bash scripts/setup.sh

demo: setup
	@$(VENV)/bin/clisar demo --out out/demo --force

test: setup
	@$(PY) -m pytest -q -m "not large" tests

test-large: setup
	@$(PY) -m pytest -q -m large tests

bench: setup
	@$(PY) -m pip install -q --disable-pip-version-check -e ".[test,bench]" 2>&1 | grep -v "is ignored" || true
	@$(PY) -m bench

bench-quick: setup
	@$(PY) -m bench --suite all --quick

devices: setup
	@$(VENV)/bin/clisar devices
