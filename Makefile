# The two commands a user needs: `make demo` and `make test`. Each sets up what is missing first.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test test-large bench devices setup

setup:
	@bash scripts/setup.sh

demo: setup
	@$(VENV)/bin/clisar demo --out out/demo --force

test: setup
	@$(PY) -m pytest -q -m "not large" tests

test-large: setup
	@$(PY) -m pytest -q -m large tests

bench: setup
	@for b in echo noise imaging geometry target; do $(PY) bench/$$b.py || exit 1; done

devices: setup
	@$(VENV)/bin/clisar devices
