"""Shared fixtures: a tiny valid spec and a CliRunner helper; the ``realtime`` marker;
faster numba compiles (:mod:`compile_speed`; ``MSMCTL_TEST_COMPILE_SPEED=0`` leaves them
as numba has them)."""

from __future__ import annotations

import fnmatch
import os
import textwrap
from pathlib import Path

import compile_speed
import pytest
import yaml
from typer.testing import CliRunner

from msmctl.cli.app import app

if os.environ.get("MSMCTL_TEST_COMPILE_SPEED", "1") != "0":
    compile_speed.install()

#: a valid, fast hysteresis spec (a 5x5 mesh, 0.2 s at 2 kHz)
TINY_SPEC = {
    "schema_version": 1,
    "name": "tiny",
    "kind": "hysteresis",
    "seed": 3,
    "sim": {"fs": 2000.0, "duration": 0.2},
    "model": {"type": "preisach", "n": 5, "density": "random"},
    "input": {"type": "sine", "amplitude": 2.5, "offset": 2.5, "frequency": 10.0,
              "phase": -1.5707963267948966, "clip": [0.0, 5.0]},
}


#: test files whose tests run against the target emulator in real time (2 kHz): under CPU
#: contention the target falls silent and they fail, so ``make test`` runs them on their own,
#: after the parallel run of the rest (``-m realtime`` / ``-m "not realtime"``)
REALTIME_FILES = ("test_udp*.py", "test_target*.py")


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by marker
def pytest_collection_modifyitems(config, items) -> None:
    """Mark every test of the :data:`REALTIME_FILES` ``realtime``."""
    for item in items:
        if any(fnmatch.fnmatch(item.path.name, pattern) for pattern in REALTIME_FILES):
            item.add_marker(pytest.mark.realtime)


def write_yaml(path: Path, data) -> Path:
    """Write ``data`` (a mapping, or YAML text) to ``path``."""
    text = data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False)
    path.write_text(textwrap.dedent(text) if isinstance(data, str) else text)
    return path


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
