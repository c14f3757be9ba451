# The two commands a user needs: `make demo` and `make test`. Each sets up what is missing first,
# with the exact versions of requirements.lock (see the README's "Reproducible set-up").
VENV ?= .venv
PY := $(VENV)/bin/python
# the lock's tool, in its own environment, pinned so that `make lock` is reproducible too
UV_VERSION := 0.13.15
LOCK_PYTHON ?= 3.11

.PHONY: demo test test-large test-gpu-sim test-latest lock bench bench-quick devices setup

setup:
	@CLISAR_VENV=$(VENV) bash scripts/setup.sh

demo: setup
	@$(VENV)/bin/clisar demo --out out/demo --force

test: setup
	@$(PY) -m pytest -q -m "not large" tests

test-large: setup
	@$(PY) -m pytest -q -m large tests

# the GPU code paths (VkFFT, local-memory NUFFT spreading, GPU work-group layouts) on Oclgrind, a
# simulated GPU checking every access, data race and uninitialised value (scripts/gpu-sim.sh)
test-gpu-sim: setup
	@CLISAR_VENV=$(VENV) bash scripts/gpu-sim.sh

# the suite against the newest releases pyproject.toml's ranges allow, in .venv-latest: drift
# shows here before it reaches the lock
test-latest:
	@CLISAR_VENV=.venv-latest CLISAR_DEPS=latest bash scripts/setup.sh
	@.venv-latest/bin/python -c "import numpy, scipy, pyopencl, finufft; print('[clisar test-latest] numpy', numpy.__version__, 'scipy', scipy.__version__, 'pyopencl', pyopencl.VERSION_TEXT, 'finufft', finufft.__version__)"
	@CLISAR_DEPS=latest .venv-latest/bin/python -m pytest -q -m "not large" tests

# requirements.lock anew: the newest releases in pyproject.toml's ranges, with hashes, for
# CPython $(LOCK_PYTHON) on Linux; then `make test` installs and tests them
lock:
	@test -x .venv-lock/bin/uv || { python3 -m venv .venv-lock && .venv-lock/bin/python -m pip install -q "uv==$(UV_VERSION)" 2>&1 | grep -v "is ignored" || true; }
	@{ echo "# The exact versions, with their hashes, that \`make test\` passes with: scripts/setup.sh installs"; \
	   echo "# them into .venv. pyproject.toml keeps the ranges. Regenerate with \`make lock\` (then run"; \
	   echo "# \`make test\`); \`make test-latest\` tests the newest releases without this file."; \
	   echo "# lock-python: $(LOCK_PYTHON)"; \
	   .venv-lock/bin/uv pip compile pyproject.toml --extra all --extra test --extra bench --upgrade \
	     --python-version $(LOCK_PYTHON) --generate-hashes --no-header --quiet; } > requirements.lock.new
	@mv requirements.lock.new requirements.lock
	@echo "wrote requirements.lock ($$(grep -c '^[a-z]' requirements.lock) packages); run make test"

bench: setup
	@$(PY) -m bench

bench-quick: setup
	@$(PY) -m bench --suite all --quick

devices: setup
	@$(VENV)/bin/clisar devices
