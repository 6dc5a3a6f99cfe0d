"""Helpers shared by the test modules: paths, a tiny valid spec, YAML and CSV files, the
arguments that point a command at a local target. Fixtures stay in ``conftest.py``."""

from __future__ import annotations

import csv
import textwrap
from pathlib import Path

import yaml

#: the source tree the tests run from (a checkout or an unpacked source archive)
ROOT = Path(__file__).resolve().parents[1]
#: the tests' own data files
DATA = ROOT / "tests" / "data"

#: a valid, fast hysteresis spec (a 5x5 mesh, 0.2 s at 2 kHz)
TINY_SPEC = {
    "schema_version": 1,
    "name": "tiny",
    "kind": "hysteresis",
    "seed": 3,
    "sim": {"fs": 2000.0, "duration": 0.2},
    "model": {"type": "preisach", "n": 5, "density": "random"},
    "input": {
        "type": "sine",
        "amplitude": 2.5,
        "offset": 2.5,
        "frequency": 10.0,
        "phase": -1.5707963267948966,
        "clip": [0.0, 5.0],
    },
}


def write_yaml(path: Path, data) -> Path:
    """Write ``data`` (a mapping, or YAML text, dedented) to ``path``; returns ``path``."""
    text = data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False)
    path.write_text(textwrap.dedent(text) if isinstance(data, str) else text)
    return path


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """A CSV file's header row and its other rows."""
    with path.open() as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def target_args(tp) -> list[str]:
    """The CLI arguments that point a command at the local target ``tp``
    (a :class:`msmctl.backends.msmtarget.LocalTarget`)."""
    return ["--backend", "udp", "--target", tp.address, "--key-file", str(tp.key_file)]
