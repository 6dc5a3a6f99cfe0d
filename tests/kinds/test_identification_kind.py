"""The ``identification`` experiment kind: spec -> run, stored model reuse, control phase,
adaptive loop, figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import write_yaml

from msmctl.blocks.hysteresis import Preisach
from msmctl.blocks.loop import run_closed_loop
from msmctl.errors import SpecError
from msmctl.identification import RecursivePreisachIdentifier
from msmctl.kinds.identification import (
    run_identification_spec,
)
from msmctl.report.figures import plot_density, plot_diff_error, plot_loops
from msmctl.spec import load_runs
from msmctl.store import read_run

FS = 2000.0

#: a tiny identification spec: 5x5 random Preisach, a 4 s sine then 4 s of random levels
IDENT = {
    "schema_version": 1,
    "name": "tiny_ident",
    "kind": "identification",
    "seed": 2,
    "sim": {"fs": FS, "duration": 4.0},
    "model": {"type": "preisach", "n": 5, "density": "random"},
    "plant": {"dynamics": None},
    "sensor": {"noise_std": 0.0, "filter_hz": None},
    "identifier": {"method": "recursive", "mesh": {"n": 5}},
    "excitation": [
        {
            "type": "sine",
            "amplitude": 2.5,
            "offset": 2.5,
            "frequency": 2.0,
            "phase": -1.5707963267948966,
        },
        # levels beyond the range (clipped) reach the extreme thresholds often
        {
            "type": "smoothed_random",
            "low": -0.5,
            "high": 5.5,
            "hold": 0.005,
            "cutoff_hz": 500.0,
            "clip": [0.0, 5.0],
        },
    ],
    "validation": {"duration": 2.0},
}


def _spec(tmp_path, data, sets=()):
    (run,) = load_runs(write_yaml(tmp_path / "s.yaml", data), sets)
    return run.spec


def test_run_identifies_a_known_model_on_the_same_mesh(tmp_path):
    res = run_identification_spec(_spec(tmp_path, IDENT))
    assert res.status == "completed"
    m = res.metrics
    assert m["val_nrmse"] < 1e-4 and m["n_unswitched"] == 0 and m["n_relays"] == 15
    assert m["output_units"] == "1" and "val_rmse_m" not in m  # a unit-scale model
    n = int(8.0 * FS)  # two segments of sim.duration
    units = {k: u for k, (_v, u) in res.signals.items()}
    assert units["t"] == "s" and units["u"] == "A" and units["y_model"] == "1"
    assert all(res.signals[k][0].size == n for k in ("t", "u", "x_h", "y", "y_model", "diff_error"))
    true = Preisach.grid(5, density="random", seed=2)
    np.testing.assert_allclose(res.model.weights, true.weights, atol=3e-4)


def test_filtered_noisy_path_reports_metres_and_refuses_settings_of_other_methods(tmp_path):
    data = {
        **IDENT,
        "model": {"type": "preisach", "n": 5, "density": "random", "scale": 1e-4, "offset": 1e-4},
        "plant": {"dynamics": {}},
        "sensor": {"noise_std": 1e-7, "filter_hz": 10.0},
        "identifier": {"method": "nnls", "mesh": {"n": 5}, "step": 5},
    }
    with pytest.raises(SpecError, match=r"identifier\.gain: unknown key"):
        _spec(tmp_path, {**data, "identifier": {**data["identifier"], "gain": 0.5}})
    res = run_identification_spec(_spec(tmp_path, data))
    m = res.metrics
    assert m["output_units"] == "m" and "ignored_settings" not in m and m["method"] == "nnls"
    assert m["val_rmse_m"] < 1e-6 and m["val_nrmse"] < 0.01  # of a 0.2 mm stroke
    assert res.signals["y"][1] == "m"


def test_stored_identified_model_feeds_a_tracking_spec(cli, tmp_path):
    data = {
        **IDENT,
        "model": {"type": "preisach", "n": 5, "density": "random", "scale": 1e-4, "offset": 1e-4},
    }
    out = cli("run", write_yaml(tmp_path / "id.yaml", data), "--out", tmp_path / "a", "--json")
    assert out.exit_code == 0, out.stderr
    (run,) = json.loads(out.stdout)["runs"]
    rec = read_run(run["file"])
    assert isinstance(rec.model, Preisach) and rec.metrics["val_rmse_m"] < 1e-9
    track = {
        "schema_version": 1,
        "name": "tr",
        "kind": "tracking",
        "seed": 1,
        "sim": {"fs": FS, "duration": 1.0},
        "plant": {"hysteresis": data["model"]},
        "sensor": {"noise_std": 0.0},
        "controller": {
            "mode": "feedforward",
            "feedforward": {"K": 1e6, "model": {"from": run["file"]}},
        },
        "reference": {
            "type": "sine",
            "units": "m",
            "amplitude": 5e-5,
            "offset": 1e-4,
            "frequency": 1.0,
        },
    }
    out = cli("run", write_yaml(tmp_path / "tr.yaml", track), "--out", tmp_path / "b", "--json")
    assert out.exit_code == 0, out.stderr
    (tr,) = json.loads(out.stdout)["runs"]
    assert tr["status"] == "completed"
    trec = read_run(tr["file"])
    np.testing.assert_array_equal(trec.model.weights, rec.model.weights)
    # the same spec feeding forward with the plant's own model tracks as well (not to the
    # bit: on a 5x5 staircase the feedforward limit-cycles between steps, and a 1e-8 m
    # model difference shifts the cycle's phase)
    del track["controller"]["feedforward"]["model"]
    out = cli("run", write_yaml(tmp_path / "own.yaml", track), "--out", tmp_path / "c", "--json")
    (own,) = json.loads(out.stdout)["runs"]
    assert 0.5 < tr["metrics"]["rmse_m"] / own["metrics"]["rmse_m"] < 2.0
    assert tr["metrics"]["rmse_m"] < 5e-5  # vs the reference's 1e-4 m amplitude


CONTROL = {
    **IDENT,
    "sim": {"fs": FS, "duration": 6.0},
    "model": {"type": "preisach", "n": 5, "density": "gaussian", "scale": 1.1e-4, "offset": 1.1e-4},
    "identifier": {"method": "recursive", "mesh": {"n": 5}, "duration": 3.0},
    "excitation": [
        {"type": "smoothed_random", "low": 0.0, "high": 5.0, "hold": 0.1, "cutoff_hz": 8.0}
    ],
    "control": {
        "controller": {"mode": "feedforward", "feedforward": {"K": 1e6}},
        "reference": {
            "type": "sine",
            "units": "m",
            "amplitude": 1e-4,
            "offset": 1.1e-4,
            "frequency": 1.0,
        },
        "window": [4.0, 6.0],
    },
}


def test_control_phase_tracks_with_the_identified_model(tmp_path):
    res = run_identification_spec(_spec(tmp_path, CONTROL))
    assert res.status == "completed", res.message
    m = res.metrics
    assert m["control_start_s"] == 3.0 and m["adaptive"] == 0
    t = res.signals["ctrl_t"][0]
    assert t[0] == 3.0 and t.size == int(3.0 * FS)
    # independent check of the MSE: the window's error from the stored signals
    r, x = res.signals["ctrl_r"][0], res.signals["ctrl_x"][0]
    sel = (t >= 4.0 - 1e-12) & (t <= 6.0 + 1e-12)
    assert m["mse_m2"] == pytest.approx(np.mean((r[sel] - x[sel]) ** 2), rel=1e-12)
    # a 5x5 staircase plant: the error is about one step of the model (~ stroke / 5)
    assert m["rmse_m"] < 4e-5


def test_adaptive_and_fixed_runs_need_valid_settings(tmp_path):
    bad = {**CONTROL, "identifier": {"method": "recursive", "mesh": {"n": 5}}}
    with pytest.raises(SpecError, match="duration"):
        run_identification_spec(_spec(tmp_path, bad))
    bad = {
        **CONTROL,
        "identifier": {**CONTROL["identifier"], "adaptive": True},
        "sensor": {"noise_std": 0.0, "filter_hz": 10.0},
    }
    with pytest.raises(SpecError, match="adaptive"):
        run_identification_spec(_spec(tmp_path, bad))


def _loop_blocks(model, K=1e6):
    from msmctl.blocks.feedforward import Feedforward
    from msmctl.blocks.loop import Controller
    from msmctl.blocks.sensor import Sensor
    from msmctl.build import hysteresis_only_plant as _hysteresis_only_plant

    plant = _hysteresis_only_plant(model, FS)
    ff = Feedforward(
        Preisach(
            model.alpha,
            model.beta,
            model.weights,
            scale=1.0,
            offset=model.offset,
            evaluator="relay",
        ),
        K,
        FS,
    )
    return plant, Controller("feedforward", Sensor(FS, filter_hz=None), None, ff, FS)


def _metre_model(weights=None):
    g = Preisach.grid(5, density="random", seed=1)
    w = g.weights * 1e-4 if weights is None else weights
    return Preisach(g.alpha, g.beta, w, offset=1e-4, evaluator="relay")


def test_adaptive_loop_equals_the_closed_loop_when_the_model_is_exact():
    true = _metre_model()
    r = 1e-4 + 0.8e-4 * np.sin(2 * np.pi * np.arange(4000) / FS)
    plant, ctl = _loop_blocks(true)
    ref, n_ref = run_closed_loop(plant, ctl, r, np.zeros(r.size))
    plant, ctl = _loop_blocks(true)
    est = RecursivePreisachIdentifier(true.alpha, true.beta, offset=1e-4)
    est.kernel_arrays()["w"][:] = true.weights  # a fresh identifier with the exact weights
    sig, n = run_closed_loop(plant, ctl, r, np.zeros(r.size), identifier=est)
    e = sig["diff_error"]
    assert n == n_ref == r.size
    np.testing.assert_allclose(sig["x"], ref["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sig["u"], ref["u"], rtol=0, atol=1e-12)
    assert np.max(np.abs(e)) < 1e-16


def test_adaptive_loop_learns_the_weights_it_feeds_forward():
    true = _metre_model()
    wrong = _metre_model(np.full(true.alpha.size, 1e-4 / 15))
    rng = np.random.default_rng(0)
    # a reference that sweeps the range with reversals at many levels
    levels = rng.uniform(0.1e-4, 1.9e-4, 40)
    r = np.repeat(levels, 200)
    plant, ctl = _loop_blocks(true, K=1e6)
    ctl.ff.model = wrong
    ctl.reset()
    est = RecursivePreisachIdentifier(true.alpha, true.beta, initial_weight=1e-4 / 15, offset=1e-4)
    sig, n = run_closed_loop(plant, ctl, r, np.zeros(r.size), identifier=est)
    assert n == r.size
    L = true.alpha.size
    w = ctl.mpf[2 + 2 * L : 2 + 3 * L]
    np.testing.assert_array_equal(w, est.weights_)  # one array, seen by both
    err0 = np.abs(wrong.weights - true.weights).sum()
    assert np.abs(w - true.weights).sum() < 0.5 * err0
    late = slice(r.size - 2000, None)
    early = slice(0, 2000)
    assert np.mean((r[late] - sig["x"][late]) ** 2) < np.mean((r[early] - sig["x"][early]) ** 2)


def test_adaptive_loop_refuses_a_fast_model():
    true = Preisach.grid(5, density="random", seed=1)
    plant, ctl = _loop_blocks(true)
    ctl.ff.model = true  # fast evaluator
    ctl.reset()
    est = RecursivePreisachIdentifier(true.alpha, true.beta)
    with pytest.raises(ValueError, match="relay"):
        run_closed_loop(plant, ctl, np.zeros(10), np.zeros(10), identifier=est)


def test_plot_functions_write_png_files(tmp_path):
    pytest.importorskip("matplotlib")
    true = Preisach.grid(5, density="random", seed=1)
    ident = Preisach(true.alpha, true.beta, true.weights * 0.9)
    u = np.linspace(0, 5, 200)
    paths = [tmp_path / f"{k}.png" for k in ("density", "diff", "loops")]
    plot_density(true, ident, str(paths[0]))
    plot_diff_error(np.r_[0.0, np.geomspace(1e-2, 1e-9, 199)], FS, str(paths[1]))
    plot_loops(u, true.apply(u), ident.apply(u), str(paths[2]), units="1")
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_draws_loops_differential_error_and_true_vs_identified_density(tmp_path):
    from typer.testing import CliRunner

    from msmctl.cli.app import app
    from msmctl.report import write_report

    spec = write_yaml(tmp_path / "s.yaml", IDENT)
    res = CliRunner().invoke(app, ["run", str(spec), "--out", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    report = write_report(tmp_path / "runs")
    names = {p.name.split("_tiny_ident")[0] for p in report.figures}
    assert {"ident_loops", "ident_diff_error", "ident_density"} <= names
    assert all(p.stat().st_size > 1000 for p in report.figures)
