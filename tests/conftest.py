"""Shared fixtures: a tiny valid spec and a CliRunner helper."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from msmctl.cli.app import app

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
