"""Shared fixtures: a tiny valid spec, a CliRunner helper and a local target; the
``realtime`` marker; faster numba compiles (:mod:`compile_speed`;
``MSMCTL_TEST_COMPILE_SPEED=0`` leaves them as numba has them). Helpers that are not
fixtures are in :mod:`helpers`."""

from __future__ import annotations

import fnmatch
import os
from pathlib import Path

import compile_speed
import pytest
from helpers import TINY_SPEC, write_yaml
from typer.testing import CliRunner

from msmctl.cli.app import app

if os.environ.get("MSMCTL_TEST_COMPILE_SPEED", "1") != "0":
    compile_speed.install()

# hardware runs in the tests never disarm on a row of overruns: this VM's hypervisor stalls
# a thread for tens of ms now and then, which a rig's policy must act on but which changes
# no sample of a record (the policy's own test sets it explicitly); child processes inherit
os.environ.setdefault("MSMCTL_OVERRUN_ROW_S", "0")

#: test files (by name, in any folder: tests/backends/test_udp*.py,
#: tests/target/test_target*.py) whose tests run against the target emulator in real time
#: (2 kHz): under CPU contention the host misses the target's heartbeat and they fail, so
#: ``make test`` runs them on their own, after the parallel run of the rest (``-m realtime``
#: / ``-m "not realtime"``)
REALTIME_FILES = ("test_udp*.py", "test_target*.py")


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by marker
def pytest_collection_modifyitems(config, items) -> None:
    """Mark every test of the :data:`REALTIME_FILES` ``realtime``."""
    for item in items:
        if any(fnmatch.fnmatch(item.path.name, pattern) for pattern in REALTIME_FILES):
            item.add_marker(pytest.mark.realtime)


@pytest.fixture
def tiny_spec(tmp_path: Path) -> Path:
    """Path of a valid tiny spec file."""
    return write_yaml(tmp_path / "tiny.yaml", TINY_SPEC)


@pytest.fixture
def cli():
    """``cli(*args)`` runs msmctl in-process and returns click's Result."""
    runner = CliRunner()

    def invoke(*args: str):
        return runner.invoke(app, [str(a) for a in args])

    return invoke


@pytest.fixture
def local_target():
    """``local_target(spec, sets=(), **kw)`` starts msmtarget (the sanitizer build, ``sim``
    I/O with the spec's plant) on 127.0.0.1 and stops it at the end; the test is skipped,
    with the reason, where msmtarget cannot be built (no C compiler or no OpenSSL
    headers)."""
    from msmctl.backends.msmtarget import LocalTarget, missing_toolchain
    from msmctl.build import plant_file_for_spec

    why = missing_toolchain()
    if why:
        pytest.skip(f"msmtarget cannot be built here: {why}")
    started: list = []

    def start(spec, sets=(), n_samples=None, **kw):
        kw.setdefault("sanitized", True)
        tp = LocalTarget(plant_file_for_spec(str(spec), n_samples, sets), **kw)
        started.append(tp)
        return tp

    yield start
    for tp in started:
        tp.close()
