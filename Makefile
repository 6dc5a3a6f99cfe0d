# Two commands do all the set-up on a fresh machine with only Python 3.11:
#   make run   -> .venv, install, run the thesis experiments on the simulation backend
#   make test  -> .venv, install with dev extras, run the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
STAMP_DEV := $(VENV)/.installed-dev

.PHONY: run test hardware lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml setup.py | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(STAMP_DEV): pyproject.toml setup.py | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP) $@

run: $(STAMP)
	$(BIN)/msmctl reproduce

# thesis section 5.4 on hardware: a local emulator per spec, started by the command
# (a real rig: .venv/bin/msmctl reproduce --backend udp --target HOST:PORT --key-file F)
hardware: $(STAMP)
	$(BIN)/msmctl reproduce --backend udp

# make test runs the suite in two phases, both always, and fails if either failed:
#  1. every test not marked realtime, on TEST_WORKERS processes (pytest-xdist; whole files
#     to one process, so a file's numba kernels compile once);
#  2. the realtime tests (tests/test_udp*.py, tests/test_target*.py: the target emulator
#     at 2 kHz, which falls silent under CPU contention) alone, with nothing else running.
# Both phases, every xdist worker and every child process (CLI runs, the target emulator)
# share one numba disk cache, so each kernel variant compiles once per suite, not once per
# process (the realtime phase: 147 s -> 109 s from a cold cache). NUMBA_CACHE_DIR set by
# the user wins.
# PYTEST_OPTS go to both, e.g. make test PYTEST_OPTS='-x --durations=20'
TEST_WORKERS ?= 2
PYTEST_OPTS ?=
PYTEST := $(BIN)/python -m pytest -q $(PYTEST_OPTS)

test: $(STAMP_DEV)
	@status=0; \
	export NUMBA_CACHE_DIR="$${NUMBA_CACHE_DIR:-$(CURDIR)/.pytest_cache/numba}" MSMCTL_NUMBA_CACHE=1; \
	echo "$(PYTEST) -n $(TEST_WORKERS) --dist loadfile -m 'not realtime'"; \
	$(PYTEST) -n $(TEST_WORKERS) --dist loadfile -m 'not realtime' || [ $$? -eq 5 ] || status=1; \
	echo "$(PYTEST) -m realtime"; \
	$(PYTEST) -m realtime || [ $$? -eq 5 ] || status=1; \
	exit $$status

lint: $(STAMP_DEV)
	$(BIN)/ruff check msmctl tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_preisach.py

clean:
	rm -rf $(VENV) results/*/ .pytest_cache
