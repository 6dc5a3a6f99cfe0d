"""Identification on hardware, against msmtarget on loopback: the excitation and the
validation are each a run on the target, the model is identified from the fetched logs, a
tracking spec uses the stored model ``{from: run.h5}`` as its feedforward on the target
(the same bits as in simulation), and the hardware run file is a recorded measurement for
every method."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from helpers import target_args
from typer.testing import CliRunner

from msmctl.cli.app import app
from msmctl.store import read_run

IDENT = """\
name: udp-ident
kind: identification
seed: 4
sim: {fs: 2000.0, duration: 2.5}
model: {include: hysteresis/actuator_piecewise.yaml}
plant:
  dynamics: {num: [45.57], den: [1.0, 737.9, 5.439e5], delay: 0.002, normalise: true}
  current_limits: [0.0, 4.5]
sensor: {include: sensor/laser.yaml}
identifier: {method: nnls, mesh: {n: 12}}
excitation:
  - {type: triangle, amplitude: 2.5, offset: 2.5, frequency: 0.5,
     phase: -1.5707963267948966, units: A}
  - {type: smoothed_random, low: 0.0, high: 4.5, hold: 0.1, cutoff_hz: 5.0, units: A}
validation: {duration: 2.0, seed: 11}
"""

TRACK = """\
name: udp-ff
kind: tracking
seed: 4
sim: {{fs: 2000.0, duration: 3.0}}
plant: {{include: plant/thesis_actuator.yaml}}
sensor: {{include: sensor/laser.yaml}}
controller:
  mode: feedforward
  feedforward: {{K: 1.0e6, model: {{from: {model}}}}}
reference: {{type: sine, units: m, amplitude: 5.0e-5, offset: 1.0e-4, frequency: 0.5}}
window: [1.0, 3.0]
"""


def _run(spec, *args, code=0):
    res = CliRunner().invoke(app, ["run", str(spec), "--json", *map(str, args)])
    assert code is None or res.exit_code == code, res.output
    (run,) = json.loads(res.stdout)["runs"]
    return run


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """The identification spec in simulation and on the target."""

    from msmctl.backends.msmtarget import LocalTarget, missing_toolchain
    from msmctl.build import plant_file_for_spec

    if missing_toolchain():
        pytest.skip(f"msmtarget cannot be built here: {missing_toolchain()}")
    root = tmp_path_factory.mktemp("ident")
    spec = root / "ident.yaml"
    spec.write_text(IDENT)
    sim = _run(spec, "--out", root / "sim")
    with LocalTarget(plant_file_for_spec(str(spec)), sanitized=True) as tp:
        hw = _run(spec, "--out", root / "udp", *target_args(tp))
    return root, sim, hw


def test_identification_on_the_target_then_tracking_with_the_stored_model(identified, local_target):
    root, sim, hw = identified
    assert hw["status"] == "completed", hw["message"]
    m = hw["metrics"]
    # the target knew the truth (its sim I/O): validated against it, as in simulation
    assert m["val_reference"] == "true_model" == sim["metrics"]["val_reference"]
    assert m["target_io"] == "sim" and m["val_target_io"] == "sim"
    # the spec's current limits reached the target: nothing above 4.5 A was applied
    rec = read_run(hw["file"])
    assert rec.signals["u"].max() <= 4.5 and rec.signals["val_u"].max() <= 4.5
    assert rec.units["y_meas"] == "m" and rec.units["y_path"] == "m"
    assert rec.model is not None and rec.model.alpha.size == 78
    np.testing.assert_array_equal(rec.model.weights, read_run(sim["file"]).model.weights)
    # the stored model is the feedforward of a tracking run, in simulation and on the target
    track = root / "track.yaml"
    track.write_text(TRACK.format(model=hw["file"]))
    tsim = _run(track, "--out", root / "tsim")
    tp = local_target(track)
    thw = _run(track, "--out", root / "tudp", *target_args(tp))
    assert thw["status"] == "completed", thw["message"]
    a, b = read_run(tsim["file"]).signals, read_run(thw["file"]).signals
    for name in ("u", "u_ff", "x", "y_meas"):
        assert np.array_equal(a[name], b[name]), name
    assert thw["metrics"]["rmse_m"] == tsim["metrics"]["rmse_m"]


@pytest.mark.parametrize(
    "method,extra",
    [
        ("recursive", ", gain: 0.05, eps: 10.0"),
        ("nnls", ""),
        ("nnls", ", refine: 4, label: nnls_refined"),
        ("kp", ""),
    ],
)
def test_every_method_identifies_from_the_hardware_measurement(identified, method, extra, tmp_path):
    root, _, hw = identified
    assert hw["status"] == "completed", hw["message"]
    spec = tmp_path / "again.yaml"
    mesh = "" if method == "kp" else ", mesh: {n: 12}"  # KP has no mesh
    spec.write_text(
        textwrap.dedent(f"""\
        name: again
        kind: identification
        sim: {{fs: 2000.0, duration: 10.0}}
        plant:
          dynamics: {{num: [45.57], den: [1.0, 737.9, 5.439e5], delay: 0.002}}
        sensor: {{filter_hz: 10.0}}
        identifier: {{method: {method}{mesh}{extra}}}
        measurement: {{from: {hw["file"]}}}
        validation: {{duration: 1.5}}
    """)
    )
    run = _run(spec, "--out", tmp_path / "out")
    assert run["status"] == "completed", run["message"]
    m = run["metrics"]
    assert m["measurement_source"] == "run:identification"
    assert m["val_reference"] == "measurement" and np.isfinite(m["val_rmse_m"])
    assert read_run(run["file"]).model is not None
