"""The identification kind's control phase in every controller mode (issue 13, defect 1).

Before the fix, ``control.controller.mode: feedback`` crashed with ``AttributeError:
'NoneType' object has no attribute 'model'`` (the phase read the feedforward's model
after the run, and a feedback controller has none).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import write_yaml

from msmctl.blocks.loop import Controller, run_closed_loop
from msmctl.blocks.pi import DiscretePI
from msmctl.blocks.sensor import Sensor
from msmctl.build import build_model, hysteresis_only_plant
from msmctl.errors import SpecError
from msmctl.kinds.identification import run_identification_spec
from msmctl.spec import load_runs

FS = 2000.0
KP, KI = 2.0e3, 2.0e6  # A/m and A/(m s): a plain, stable PI on a 0.22 mm staircase

SPEC = {
    "schema_version": 1,
    "name": "ctrl_modes",
    "kind": "identification",
    "seed": 3,
    "sim": {"fs": FS, "duration": 4.0},
    "model": {"type": "preisach", "n": 5, "density": "gaussian", "scale": 1.1e-4, "offset": 1.1e-4},
    "plant": {"dynamics": None},
    "sensor": {"noise_std": 0.0, "filter_hz": None},
    "identifier": {"method": "recursive", "mesh": {"n": 5}, "duration": 2.0},
    "excitation": [
        {"type": "smoothed_random", "low": 0.0, "high": 5.0, "hold": 0.1, "cutoff_hz": 8.0}
    ],
    "control": {
        "controller": {"mode": "feedback", "pi": {"kp": KP, "ki": KI}},
        "reference": {
            "type": "sine",
            "units": "m",
            "amplitude": 8e-5,
            "offset": 1.1e-4,
            "frequency": 1.0,
        },
        "window": [3.0, 4.0],
    },
    "validation": {"duration": 2.0},
}


def _spec(tmp_path, data):
    (run,) = load_runs(write_yaml(tmp_path / "s.yaml", data), ())
    return run.spec


def test_feedback_control_phase_runs_and_equals_a_plain_pi_loop(tmp_path):
    spec = _spec(tmp_path, SPEC)
    res = run_identification_spec(spec)
    assert res.status == "completed", res.message
    sig = {k: v for k, (v, _u) in res.signals.items()}
    assert np.all(sig["ctrl_u_ff"] == 0.0)  # no feedforward in mode feedback
    # independent reference: the same PI around the same true hysteresis, built by hand
    true = build_model(spec.model, seed=spec.seed)
    plant = hysteresis_only_plant(true, FS)
    ctl = Controller("feedback", Sensor(FS, filter_hz=None), DiscretePI(KP, KI, FS), None, FS)
    ref, done = run_closed_loop(plant, ctl, sig["ctrl_r"], np.zeros(sig["ctrl_r"].size), 0.0)
    assert done == sig["ctrl_r"].size
    np.testing.assert_allclose(sig["ctrl_x"], ref["x"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(sig["ctrl_u"], ref["u"], rtol=0, atol=1e-12)
    t, r, x = sig["ctrl_t"], sig["ctrl_r"], sig["ctrl_x"]
    sel = (t >= 3.0 - 1e-12) & (t <= 4.0 + 1e-12)
    assert res.metrics["mse_m2"] == pytest.approx(np.mean((r[sel] - x[sel]) ** 2), rel=1e-12)
    # the PI tracks: the error's power is well below the reference's variance (3.2e-9 m^2;
    # measured 3.1e-10 on this 5x5 staircase)
    assert res.metrics["mse_m2"] < 0.3 * 0.5 * 8e-5**2
    # the stored model is the identified one (mode feedforward stores the same weights)
    ff = {
        **SPEC,
        "control": {
            **SPEC["control"],
            "controller": {"mode": "feedforward", "feedforward": {"K": 1e6}},
        },
    }
    res_ff = run_identification_spec(_spec(tmp_path, ff))
    np.testing.assert_array_equal(res.model.weights, res_ff.model.weights)


def test_adaptive_feedback_control_phase_is_a_spec_error(tmp_path):
    data = {**SPEC, "identifier": {**SPEC["identifier"], "adaptive": True}}
    with pytest.raises(SpecError, match="adaptive"):
        run_identification_spec(_spec(tmp_path, data))
