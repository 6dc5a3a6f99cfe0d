"""`msmctl sweep-k --backend udp`: a K sweep on the one target, run after run, resumed after
a kill, with the coil at 0 A whenever no run drives it. Loopback only, bounded in time."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from msmctl.backends.target import TargetProcess
from msmctl.build import emulator_plant
from msmctl.cli.app import app
from msmctl.runner.execute import cached_outcome, load_runs
from msmctl.store import RunResult, write_run

SETTLE = 0.3
SPEC = f"""\
name: udp-ksweep
kind: tracking
sim: {{fs: 2000, duration: 0.5}}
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
    path = tmp_path / "ksweep.yaml"
    path.write_text(SPEC)
    return path


def _sweep_args(spec, tp, out):
    return ["sweep-k", str(spec), "--k", KS, "--backend", "udp", "--target",
            f"127.0.0.1:{tp.port}", "--key-file", str(tp.key_file), "--out", str(out),
            "--json"]


def _files(out):
    return sorted(p for p in out.glob("*-udp-*.h5") if not p.name.startswith("."))


def test_a_hardware_k_sweep_resumes_after_a_kill_with_the_coil_at_zero(spec, tmp_path):
    out = tmp_path / "out"
    with TargetProcess(plant=emulator_plant(str(spec)), idle_timeout=240.0) as tp:
        proc = subprocess.Popen([sys.executable, "-m", "msmctl", *_sweep_args(spec, tp, out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        t_end = time.monotonic() + 180.0  # a fresh machine compiles the loop first
        while not _files(out) and time.monotonic() < t_end and proc.poll() is None:
            time.sleep(0.05)
        assert _files(out), proc.communicate(timeout=10)
        time.sleep(SETTLE + 0.15)  # into the second run
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        assert len(_files(out)) == 1
        time.sleep(1.5)  # the target ends the orphaned run: its host is gone
        res = CliRunner().invoke(app, _sweep_args(spec, tp, out))
        assert res.exit_code == 0, res.output
        runs = tp.stop()
    doc = json.loads(res.stdout)
    assert [r["cached"] for r in doc["runs"]] == [True, False, False]
    assert all(r["status"] == "completed" for r in doc["runs"])
    assert len(_files(out)) == 3 and all("-udp-" in r["file"] for r in doc["runs"])
    assert doc["best_k"][0]["K"] in (1e5, 1e6, 1e7)
    # the target saw run 1, the killed run 2 (its watchdog set 0 A; the run ends at its
    # length, or after 1 s as host lost), and runs 2 and 3 again
    assert len(runs) == 4, [(r.status, r.u.size) for r in runs]
    killed = runs[1]
    assert killed.status in ("done", "host lost") and killed.stats.watchdog_trips >= 1
    last = np.flatnonzero(killed.u != 0.0)[-1]  # the last current the dead host sent
    assert last < killed.u.size - 5 and np.all(killed.u[last + 1:] == 0.0)
    # the coil rested settle_s between two runs of one sweep
    for a, b in ((runs[2], runs[3]),):
        assert b.started - (a.started + a.u.size / a.fs) >= SETTLE - 0.02


def test_hardware_sweeps_refuse_parallel_workers_and_dask(spec, tmp_path):
    from msmctl.backends.protocol import create_key

    create_key(tmp_path / "k")
    hw = ["--backend", "udp", "--target", "127.0.0.1:9", "--key-file", str(tmp_path / "k")]
    for extra, needle in ((["--workers", "2"], "one run at a time"),
                          (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler")):
        res = CliRunner().invoke(app, ["sweep-k", str(spec), "--k", KS, *hw, *extra,
                                       "--out", str(tmp_path / "o")])
        assert res.exit_code == 2, res.output
        assert needle in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = CliRunner().invoke(app, ["sweep", str(spec), "--backend", "udp", "--out",
                                   str(tmp_path / "o")])
    assert res.exit_code == 2 and "--target" in res.stderr
    assert not list((tmp_path / "o").glob("*.h5"))


def test_resume_takes_a_stored_run_only_from_its_own_backend(spec, tmp_path):
    (run,) = load_runs(spec)
    result = RunResult(signals={"t": (np.zeros(1), "s")}, metrics={}, status="completed")
    path = tmp_path / f"{run.label}-{run.config_hash[:8]}.h5"
    write_run(path, result, config_text=run.yaml_text, config_hash=run.config_hash,
              seed=0, schema_version=1, backend="sim")
    assert cached_outcome(run, tmp_path, backend="sim") is not None
    assert cached_outcome(run, tmp_path, backend="udp") is None
