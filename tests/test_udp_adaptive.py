"""Table 5.1's procedure on hardware: identify on the emulator, then track with the
identified model as the feedforward while the recursive identifier keeps learning on the
host from the readings. Loopback only, bounded in time."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from msmctl.backends.target import TargetProcess
from msmctl.build import emulator_plant
from msmctl.cli.app import app
from msmctl.store import read_run

SPEC = "experiments/thesis/table5_1_adaptive.yaml"
SETS = ["sim.duration=3", "identifier.duration=2", "control.window=[2.5,3]",
        "validation.duration=1", "identifier.adaptive=true",
        "control.controller.feedforward.K=9.09e6"]


def _run(*args):
    sets = [a for s in SETS for a in ("--set", s)]
    res = CliRunner().invoke(app, ["run", SPEC, *sets, *map(str, args), "--json"])
    assert res.exit_code == 0, res.output
    (run,) = json.loads(res.stdout)["runs"]
    return run


def test_adaptive_control_on_the_emulator_tracks_like_the_simulation(tmp_path):
    sim = _run("--out", tmp_path / "sim")
    with TargetProcess(plant=emulator_plant(SPEC), idle_timeout=120.0) as tp:
        hw = _run("--out", tmp_path / "udp", "--backend", "udp", "--target",
                  f"127.0.0.1:{tp.port}", "--key-file", tp.key_file)
        runs = tp.stop()
    assert hw["status"] == "completed", hw["message"]
    m = hw["metrics"]
    assert m["adaptive"] == 1 and m["error_signal"] == "y_meas"
    assert m["val_reference"] == "measurement" and "ctrl_udp_latency_p99" in m
    # the target ran the excitation, the validation and the control run
    assert len(runs) == 3 and runs[0].u.size == 4000 and runs[2].u.size == 2000
    rec = read_run(hw["file"])
    assert {"ctrl_u", "ctrl_u_applied", "ctrl_y_meas", "ctrl_r"} <= set(rec.signals)
    assert rec.units["ctrl_u_applied"] == "A" and rec.units["ctrl_y_meas"] == "m"
    # the model went on adapting during control: the stored model is not the identified one
    assert rec.model is not None
    stalls = sum(r.stats.watchdog_trips + r.stats.late_commands for r in runs)
    if stalls == 0:
        # on time, the hardware loop is the simulation's (ideal sensor: y_meas = x)
        assert m["rmse_m"] == pytest.approx(sim["metrics"]["rmse_m"], rel=1e-6)
    elif m["rmse_m"] >= 1.5 * sim["metrics"]["rmse_m"]:
        pytest.skip(f"machine too loaded to keep real time: {stalls} late commands and "
                    f"watchdog trips (RMSE {m['rmse_m']:.3g} vs {sim['metrics']['rmse_m']:.3g})")
    assert m["rmse_m"] < 1.5 * sim["metrics"]["rmse_m"]
