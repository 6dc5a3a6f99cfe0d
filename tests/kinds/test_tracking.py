"""The tracking kind end to end: thesis specs, stored metrics recomputed from stored signals."""

import json

import numpy as np
import pytest
from helpers import ROOT
from typer.testing import CliRunner

from msmctl.cli.app import app
from msmctl.store import read_run

THESIS = ROOT / "experiments" / "thesis"


def run_spec(spec, out, *sets):
    args = ["run", str(spec), "--out", str(out), "--json"]
    for s in sets:
        args += ["--set", s]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)["runs"]


def recompute(path):
    rec = read_run(path)
    sig = rec.signals
    m = rec.metrics
    t = sig["t"]
    fs = 1.0 / (t[1] - t[0])
    sel = (t >= m["window_t0_s"] - 1e-12) & (t <= m["window_t1_s"] + 1e-12)
    e = sig["r"][sel] - sig["x"][sel]
    return rec, {
        "mse_m2": np.mean(e**2),
        "rmse_m": np.sqrt(np.mean(e**2)),
        "max_abs_error_m": np.max(np.abs(e)),
        "energy_A2s": np.sum(sig["u"] ** 2) / fs,
    }


@pytest.fixture(scope="module")
def table5_3(tmp_path_factory):
    """The thesis spec of Table 5.3, unchanged (50 s runs at 2 kHz)."""
    return run_spec(THESIS / "table5_3_tracking.yaml", tmp_path_factory.mktemp("t53"))


def test_feedforward_beats_feedback_on_both_sines(table5_3):
    rmse = {
        (r["params"]["controller.mode"], r["params"]["reference"]["label"]): r["metrics"]["rmse_m"]
        for r in table5_3
    }
    for ref in ("sine0.22mm", "sine0.1mm"):
        assert rmse[("feedforward", ref)] < rmse[("feedback", ref)]


def test_stored_metrics_equal_what_a_reader_recomputes(table5_3):
    for run in table5_3:
        rec, again = recompute(run["file"])
        assert rec.status == "completed"
        for key, value in again.items():
            assert rec.metrics[key] == pytest.approx(value, rel=1e-12), key
        assert rec.metrics["window_t0_s"] == 46.0 and rec.metrics["window_t1_s"] == 48.0
        units = rec.units
        assert units["u"] == "A" and units["x"] == "m" and units["t"] == "s"
        assert all(units.values())


def test_high_gain_feedforward_is_flagged_not_refused(tmp_path):
    runs = run_spec(
        THESIS / "table5_2_tuning.yaml",
        tmp_path,
        "sim.duration=2",
        "window=[1, 2]",
        "grid={controller.feedforward.K: [1.0e6, 1.0e7]}",
        "controller.mode=feedforward",
    )
    flags = {
        r["params"]["controller.feedforward.K"]: r["metrics"]["ff_beyond_stability_limit"]
        for r in runs
    }
    assert flags == {1.0e6: 0, 1.0e7: 1}
    flagged = next(r for r in runs if r["params"]["controller.feedforward.K"] == 1.0e7)
    assert flagged["status"] == "completed" and "stability limit" in flagged["message"]
    assert read_run(flagged["file"]).metrics["ff_beyond_stability_limit"] == 1


def test_stored_config_reproduces_a_tracking_run_bit_for_bit(tmp_path):
    (first,) = run_spec(
        THESIS / "fig5_8_slope.yaml",
        tmp_path / "a",
        "sim.duration=1",
        "window=[0.5, 1]",
        "grid={controller.mode: [both]}",
    )
    rec = read_run(first["file"])
    spec = tmp_path / "again.yaml"
    spec.write_text(rec.config_text)
    (second,) = run_spec(spec, tmp_path / "b")
    again = read_run(second["file"])
    for name, values in rec.signals.items():
        assert np.array_equal(values, again.signals[name]), name


def test_feedforward_on_a_linear_plant_needs_a_model(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "name: s\nkind: tracking\nsim: {duration: 0.1}\n"
        "plant: {include: plant/linear_G.yaml}\ncontroller: {mode: feedforward}\n"
        "reference: {type: step, units: m, level: 1.0e-4}\n"
    )
    res = CliRunner().invoke(app, ["run", str(spec), "--out", str(tmp_path)])
    assert res.exit_code in (1, 2)
    assert "feedforward" in res.stderr
