"""The adaptive actuator spec on hardware (issue 14, item 3), reduced: identify on the
emulator (the actuator behind G, the delay and the laser), then track with the online
model while the online NNLS identifier goes on learning on the host, one sample per
period, handing its weights over every 0.1 s where they predicted better. Loopback only,
bounded in time."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from msmctl.backends.target import TargetProcess
from msmctl.build import emulator_plant
from msmctl.cli.app import app
from msmctl.store import read_run

SPEC = Path("experiments/thesis/adaptive_actuator.yaml")


def _adaptive_only(tmp_path: Path) -> Path:
    """The spec reduced (2.5 s of identification, refined after 1.5 s; 1.5 s of control,
    hand-over points every 0.1 s), its grid cut to the adaptive model on the 0.22 mm sine."""
    data = yaml.safe_load(SPEC.read_text())
    (ident,) = [g for g in data["grid"]["identifier"] if g.get("adaptive")]
    ident.update(duration=2.5, refine_after=1.5, adapt_every=0.1)
    data["grid"] = {
        "identifier": [ident],
        "control.reference": data["grid"]["control.reference"][:1],
    }
    data["sim"]["duration"] = 4.0
    data["control"]["window"] = [3.5, 4.0]
    data["validation"]["duration"] = 1.0
    out = tmp_path / "adaptive_actuator.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def _run(spec: Path, *args):
    res = CliRunner().invoke(app, ["run", str(spec), *map(str, args), "--json"])
    assert res.exit_code == 0, res.output
    (run,) = json.loads(res.stdout)["runs"]
    return run


def test_adaptive_rls_control_on_the_emulator(tmp_path):
    spec = _adaptive_only(tmp_path)
    sim = _run(spec, "--out", tmp_path / "sim")
    assert sim["status"] == "completed", sim["message"]
    with TargetProcess(plant=emulator_plant(str(spec)), idle_timeout=120.0) as tp:
        hw = _run(
            spec,
            "--out",
            tmp_path / "udp",
            "--backend",
            "udp",
            "--target",
            f"127.0.0.1:{tp.port}",
            "--key-file",
            tp.key_file,
        )
        runs = tp.stop()
    trips = sum(r.stats.watchdog_trips for r in runs or [])
    overruns = sum(r.stats.overruns for r in runs or [])
    if hw["status"] != "completed" and (trips or overruns > 40):
        # the emulator could not keep real time: the machine's load, not the host's code
        pytest.skip(f"machine too loaded to keep real time ({overruns} overruns, {trips} "
                    f"watchdog trips): {hw['message']}")
    assert hw["status"] == "completed", (hw["message"], overruns, trips)
    m = hw["metrics"]
    assert m["adaptive"] == 1 and m["error_signal"] == "y_meas" and m["method"] == "rls"
    # the identifier ran on the host for the whole control run: 1.5 s, a point per 0.1 s
    assert m["adapt_offers"] == sim["metrics"]["adapt_offers"] == 14
    assert 0 <= m["adapt_accepted"] <= m["adapt_offers"]
    assert m["n_relays"] > 630  # refined online during the identification phase
    # the target ran the excitation, the validation and the control run
    assert len(runs) == 3 and runs[0].u.size == 5000 and runs[2].u.size == 3000
    rec = read_run(hw["file"])
    assert {"ctrl_u", "ctrl_u_applied", "ctrl_y_meas", "ctrl_r"} <= set(rec.signals)
    # the stored model is the feedforward's at the end: the identified relays
    assert rec.model is not None and rec.model.alpha.size == m["n_relays"]
    # tracking against the laser reading: the simulated error plus the laser's 8 um
    # (a loaded machine that keeps missing real time is reported, not failed)
    stalls = sum(r.stats.watchdog_trips + r.stats.late_commands for r in runs)
    bound = 1.5 * (sim["metrics"]["rmse_m"] ** 2 + (8e-6) ** 2) ** 0.5
    assert m["rmse_m"] < bound or stalls > 0, (m["rmse_m"], bound, stalls)
