"""Start-up stays light: ``msmctl --help``, ``msmctl version`` and ``msmctl validate`` on a
tracking spec import neither numba nor scipy.optimize, matplotlib or h5py (each is imported
by the layer that uses it, kernels are made at their first use, and the values a check
derives from a spec alone come from the disk cache once computed).

Each command runs in a fresh interpreter that prints the heavy modules it ended up with;
the assertion is on modules, never on time.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from helpers import ROOT

SPEC = ROOT / "experiments" / "thesis" / "table5_3_tracking.yaml"
HEAVY = (
    "numba",
    "scipy.optimize",
    "scipy.linalg",
    "scipy.signal",
    "control",
    "matplotlib",
    "h5py",
    "dask",
    "distributed",
)

RUNNER = """
import json, sys
sys.argv = ["msmctl", *json.loads(sys.argv[1])]
from msmctl.cli.app import main
try:
    main()
except SystemExit:
    pass
print(json.dumps(sorted(m for m in HEAVY if m in sys.modules)), file=sys.stderr)
""".replace("HEAVY", repr(HEAVY))


def _heavy_after(args: list[str], env: dict[str, str]) -> list[str]:
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER, json.dumps(args)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    last = proc.stderr.strip().splitlines()[-1]
    return json.loads(last)


@pytest.fixture
def env(tmp_path) -> dict[str, str]:
    """A private cache root (numba's cache and the derived values), so the test sees a
    first run and a second."""
    out = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    out.pop("NUMBA_CACHE_DIR", None)
    out.pop("MSMCTL_NUMBA_CACHE", None)
    return out


@pytest.mark.parametrize("args", [["--help"], ["version"], ["run", "--help"]])
def test_help_and_version_import_nothing_heavy(args, env):
    assert _heavy_after(args, env) == []


@pytest.mark.slow  # compiles from a cold cache
def test_validate_a_tracking_spec_imports_nothing_heavy_once_its_values_are_cached(env):
    # the first check computes the PI design, its margins, G's discretisation and the
    # plant's stroke and stores them; every later check reads them back
    _heavy_after(["validate", str(SPEC)], env)
    assert _heavy_after(["validate", str(SPEC)], env) == []
    assert _heavy_after(["validate", str(SPEC), "--set", "sim.duration=2"], env) == []
