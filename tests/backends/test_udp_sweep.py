"""`msmctl sweep-k --backend udp`: a K sweep on the one target, run after run, resumed after
the host was killed, with the killed run's samples stored before it is measured anew.
Loopback only, bounded in time."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import target_args, write_yaml
from typer.testing import CliRunner

from msmctl.backends.protocol import create_key
from msmctl.cli.app import app
from msmctl.runner.execute import cached_outcome, load_runs
from msmctl.store import RunResult, read_run, write_run

SETTLE = 0.3
SPEC = f"""\
name: udp-ksweep
kind: tracking
sim: {{fs: 2000, duration: 1.0}}
plant: {{include: plant/thesis_actuator.yaml}}
sensor: {{include: sensor/ideal.yaml}}
controller:
  include: controller/thesis_pi.yaml
  mode: both
reference: {{type: sine, units: m, amplitude: 5.0e-5, offset: 1.0e-4, frequency: 2}}
hardware: {{settle_s: {SETTLE}}}
"""
KS = "1e5,1e6,1e7"


@pytest.fixture
def spec(tmp_path):
    return write_yaml(tmp_path / "ksweep.yaml", SPEC)


def _sweep_args(spec, tp, out):
    return ["sweep-k", str(spec), "--k", KS, *target_args(tp), "--out", str(out), "--json"]


def _files(out):
    return sorted(p for p in out.glob("*-udp-*.h5") if not p.name.startswith("."))


def test_a_hardware_k_sweep_resumes_after_a_kill_and_keeps_the_killed_runs_samples(
    spec, tmp_path, local_target
):
    tp = local_target(spec)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "msmctl", *_sweep_args(spec, tp, out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    t_end = time.monotonic() + 180.0  # a fresh machine compiles the loop first
    while tp.stderr().count("run start") < 2 and time.monotonic() < t_end and proc.poll() is None:
        time.sleep(0.02)
    time.sleep(0.3)  # into the second run
    proc.kill()
    proc.wait(10)
    assert len(_files(out)) == 1
    res = CliRunner().invoke(app, _sweep_args(spec, tp, out))
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert [r["cached"] for r in doc["runs"]] == [True, False, False]
    assert all(r["status"] == "completed" for r in doc["runs"])
    assert len(_files(out)) == 3 and all("-udp-" in r["file"] for r in doc["runs"])
    assert doc["best_k"][0]["K"] in (1e5, 1e6, 1e7)
    # the killed run: its samples up to the target's ramp to 0 A, stored before the rerun
    (kept,) = (out / "recovered").glob("*.h5")
    rec = read_run(kept)
    assert rec.status == "interrupted" and rec.signals["u"][-1] == 0.0
    assert 0 < rec.signals["u"].size < 2000
    assert rec.attrs["config_hash"] == doc["runs"][1]["config_hash"]
    # the target ran: run 1, the killed run 2, runs 2 and 3 again; the coil rested
    # settle_s before each run after the first of a command
    assert tp.stderr().count("run start") == 4
    assert "HOST_LOST" in tp.stderr()


def test_hardware_sweeps_refuse_parallel_workers_and_dask(spec, tmp_path):
    create_key(tmp_path / "k")
    hw = ["--backend", "udp", "--target", "127.0.0.1:9", "--key-file", str(tmp_path / "k")]
    for extra, needle in (
        (["--workers", "2"], "one run at a time"),
        (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler"),
    ):
        res = CliRunner().invoke(
            app, ["sweep-k", str(spec), "--k", KS, *hw, *extra, "--out", str(tmp_path / "o")]
        )
        assert res.exit_code == 2, res.output
        assert needle in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = CliRunner().invoke(
        app, ["sweep", str(spec), "--backend", "udp", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2 and "--target" in res.stderr
    assert not list((tmp_path / "o").glob("*.h5"))


def test_resume_takes_a_stored_run_only_from_its_own_backend(spec, tmp_path):
    (run,) = load_runs(spec)
    result = RunResult(signals={"t": (np.zeros(1), "s")}, metrics={}, status="completed")
    path = tmp_path / f"{run.label}-{run.config_hash[:8]}.h5"
    write_run(
        path,
        result,
        config_text=run.yaml_text,
        config_hash=run.config_hash,
        seed=0,
        schema_version=1,
        backend="sim",
    )
    assert cached_outcome(run, tmp_path, backend="sim") is not None
    assert cached_outcome(run, tmp_path, backend="udp") is None
