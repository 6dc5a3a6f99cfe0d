# The hosted gate: lint and the format check, the docs build, the test suite on each
# supported Python, and the suite at the lowest numba and numpy that pyproject.toml allows.
# Every job runs a make target, so a developer runs the same commands locally (make lint,
# make docs, make test); tests/test_ci_config.py checks that this file keeps these jobs.
name: CI

on:
  push:
    branches: [main]
  pull_request:
  workflow_dispatch:

concurrency:
  group: ci-${{ github.ref }}
  cancel-in-progress: true

permissions:
  contents: read

env:
  PIP_DISABLE_PIP_VERSION_CHECK: "1"
  # the Makefile makes .venv with this interpreter (the one actions/setup-python put first)
  PYTHON: python

jobs:
  lint:
    name: lint (ruff check, ruff format --check)
    runs-on: ubuntu-latest
    timeout-minutes: 20
    env:
      PIP_CONSTRAINT: ${{ github.workspace }}/.github/constraints/lint.txt
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: pyproject.toml
      - name: make lint
        run: make lint

  docs:
    name: docs (mkdocs build --strict)
    runs-on: ubuntu-latest
    timeout-minutes: 20
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: pyproject.toml
      - name: make docs
        run: make docs

  test:
    name: make test (Python ${{ matrix.python-version }})
    runs-on: ubuntu-latest
    timeout-minutes: 60
    strategy:
      fail-fast: false
      matrix:
        python-version: ["3.11", "3.12"]
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: ${{ matrix.python-version }}
          cache: pip
          cache-dependency-path: pyproject.toml
      - name: C toolchain and OpenSSL headers for msmtarget
        run: sudo apt-get update && sudo apt-get install -y gcc make libssl-dev
      - name: make test
        run: make test

  lowest:
    name: make test at the lowest numba and numpy
    runs-on: ubuntu-latest
    timeout-minutes: 60
    env:
      PIP_CONSTRAINT: ${{ github.workspace }}/.github/constraints/lowest.txt
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: |
            pyproject.toml
            .github/constraints/lowest.txt
      - name: C toolchain and OpenSSL headers for msmtarget
        run: sudo apt-get update && sudo apt-get install -y gcc make libssl-dev
      - name: make test
        run: make test
      - name: the versions it ran at
        if: always()
        run: .venv/bin/python -c "import numba, numpy; print('numba', numba.__version__, 'numpy', numpy.__version__)"
