# Two commands do all the set-up on a fresh machine with Python 3.11, gcc, make and
# OpenSSL's headers (Debian: apt-get install gcc make libssl-dev):
#   make run   -> .venv, install, run the thesis experiments on the simulation backend
#   make test  -> .venv, install with dev extras, build msmtarget, run the test suite
# make target builds msmtarget, the C real-time target (target/build/); comedilib's headers
# (apt-get install libcomedi-dev) add its comedi I/O backend, and nothing needs them.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
STAMP_DEV := $(VENV)/.installed-dev

.PHONY: run test test-fast target hardware lint bench clean docs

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

# msmtarget, warning-free with -std=c11 -Wall -Wextra -Werror
target:
	$(MAKE) -C target

# thesis section 5.4 on hardware: TARGET=host:port (and KEY=key file) for a rig running
# msmtarget; without TARGET a local msmtarget per spec simulates the spec's plant
TARGET ?=
KEY ?=
hardware: $(STAMP)
	$(BIN)/msmctl reproduce --backend udp $(if $(TARGET),--target $(TARGET)) $(if $(KEY),--key-file $(KEY))

# make test runs the suite in two phases, both always, and fails if either failed:
#  1. every test not marked realtime, on TEST_WORKERS processes (pytest-xdist; whole files
#     to one process, so a file's numba kernels compile once);
#  2. the realtime tests (tests/backends/test_udp*.py, tests/target/test_target*.py:
#     msmtarget at 2 kHz on loopback) alone, with nothing else running.
# Before them msmtarget and its sanitizer build are made (skipped, with the reason, where
# there is no C compiler or no OpenSSL headers: those tests then skip too).
# Both phases, every xdist worker and every child process (CLI runs, the target emulator)
# share one numba disk cache, so each kernel variant compiles once per suite, not once per
# process. NUMBA_CACHE_DIR set by the user wins.
# PYTEST_OPTS go to both, e.g. make test PYTEST_OPTS='-x --durations=20'
TEST_WORKERS ?= 2
PYTEST_OPTS ?=
PYTEST := $(BIN)/python -m pytest -q $(PYTEST_OPTS)

test: $(STAMP_DEV)
	@if command -v $${CC:-cc} >/dev/null && [ -f /usr/include/openssl/hmac.h ]; then \
		$(MAKE) -s -C target all asan || exit 1; \
	else echo "make test: no C compiler or no OpenSSL headers: msmtarget's tests skip"; fi
	@status=0; \
	export NUMBA_CACHE_DIR="$${NUMBA_CACHE_DIR:-$(CURDIR)/.pytest_cache/numba}" MSMCTL_NUMBA_CACHE=1; \
	echo "$(PYTEST) -n $(TEST_WORKERS) --dist loadfile -m 'not realtime'"; \
	$(PYTEST) -n $(TEST_WORKERS) --dist loadfile -m 'not realtime' || [ $$? -eq 5 ] || status=1; \
	echo "$(PYTEST) -m realtime"; \
	$(PYTEST) -m realtime || [ $$? -eq 5 ] || status=1; \
	exit $$status

# the development loop: what make test runs in parallel, less the tests marked slow (over
# ~20 s each on 2 cores) and the realtime ones. Its length is set by numba's compiles
# (benchmarks/RESULTS.md, "make test")
test-fast: $(STAMP_DEV)
	@export NUMBA_CACHE_DIR="$${NUMBA_CACHE_DIR:-$(CURDIR)/.pytest_cache/numba}" MSMCTL_NUMBA_CACHE=1; \
	$(PYTEST) -n $(TEST_WORKERS) --dist loadfile -m 'not slow and not realtime'

# what CI's lint job runs (.github/workflows/ci.yml), and the pre-commit hooks
lint: $(STAMP_DEV)
	$(BIN)/ruff check msmctl tests benchmarks
	$(BIN)/ruff format --check msmctl tests benchmarks

# the docs site (docs/, mkdocs.yml) into site/; --strict: any warning (a broken link, a
# docstring mkdocstrings cannot read) fails the build, as tests/test_docs.py checks
docs: $(STAMP_DEV)
	$(BIN)/mkdocs build --strict --site-dir site

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_preisach.py

clean:
	rm -rf $(VENV) results/*/ .pytest_cache
	$(MAKE) -C target clean
