"""Identification on hardware (issue #11 item 1), against the target emulator on loopback.

The chain: an identification spec runs with ``--backend udp`` (excitation, then the
validation input as a second run), the identified model is stored in the run file, and a
tracking spec uses it with ``{from: run.h5}`` as the feedforward against the emulator. The
validation RMSE on hardware (against the measurement) must be within 1.5x of the same spec
in simulation (its ``val_meas_rmse_m``: the same comparison against a simulated
measurement). Every method identifies from the hardware measurement (the stored run file).
Lost readings are interpolated and counted, or refuse the run.

The excitation reverses inside the loop as well as along it (a triangle, then smoothed
random levels): a triangle alone traces only the major loop, which fixes the weights' sums
along the branches but not how they spread over the Preisach plane, so NNLS picks one of
many equally good fits and a few held samples move the validation RMSE from 2 to 32 um
(measured on the stored hardware data; with this excitation 28 held samples move it by
under 0.01 um).

The emulator runs in real time: 5 s of excitation, 2.1 s of validation, 3 s of tracking.
"""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from msmctl.backends.target import Faults, TargetProcess
from msmctl.build import build_model, dynamics_tf, emulator_plant
from msmctl.cli.app import app
from msmctl.kinds.identification import excitation_input, measure
from msmctl.spec import load_runs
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


def test_the_emulated_plant_reads_what_the_simulation_measures(tmp_path):
    # no wire: the emulator's plant stepped as the target steps it (tick k applies the
    # host's answer to sample k - 1) reads the simulated measurement bit for bit, noise
    # included; on time, hardware and simulation identify from the same data
    path = tmp_path / "ident.yaml"
    path.write_text(IDENT)
    (run,) = load_runs(path)
    spec = run.spec
    plant = emulator_plant(str(path))
    u = np.clip(excitation_input(spec), 0.0, 4.5)
    plant.reset(spec.sim.fs, u.size)
    y = np.array([plant.step(k, u[k - 1] if k else 0.0)[1] for k in range(u.size)])
    g, delay = dynamics_tf(spec.plant.dynamics)
    ref = measure(build_model(spec.model), u, spec.sim.fs, dynamics=True, g_tf=g,
                  delay_s=delay, noise_std=float(spec.sensor.noise_std),
                  seed=spec.seed + 7919)["y_meas"]
    np.testing.assert_array_equal(y, ref)


def _hw(tp: TargetProcess) -> list[str]:
    """The hardware options of a run against ``tp``: its own key, the host's default
    patience (msmctl.safety.HOST_TIMEOUT_PERIODS, 500 ms at 2 kHz)."""
    return ["--backend", "udp", "--target", f"127.0.0.1:{tp.port}", "--key-file",
            str(tp.key_file)]


def _run(*args, code: int | None = 0):
    """One ``msmctl run --json``; its exit status must be ``code`` (None: any)."""
    res = CliRunner().invoke(app, ["run", *map(str, args), "--json"])
    assert code is None or res.exit_code == code, res.output
    (run,) = json.loads(res.stdout)["runs"]
    return run


def _loaded(target_runs) -> str:
    """Why the emulator could not keep real time, or '' if it could."""
    trips = sum(tr.stats.watchdog_trips for tr in target_runs)
    overruns = sum(tr.stats.overruns for tr in target_runs)
    return f"{overruns} overruns, {trips} watchdog trips" if trips or overruns > 40 else ""


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """The identification spec in simulation and on the emulator (two target runs)."""
    root = tmp_path_factory.mktemp("udp_ident")
    spec = root / "ident.yaml"
    spec.write_text(IDENT)
    sim = _run(spec, "--out", root / "sim")
    with TargetProcess(plant=emulator_plant(str(spec)), max_runs=2, idle_timeout=120.0) as tp:
        hw = _run(spec, "--out", root / "udp", *_hw(tp), code=None)
        runs = tp.stop() if hw["status"] != "completed" else tp.join(30.0)
    why = _loaded(runs or [])
    if hw["status"] != "completed" and why:
        pytest.skip(f"machine too loaded to keep real time ({why}): {hw['message']}")
    return root, sim, hw, runs


def test_identification_on_the_emulator_then_tracking_with_the_stored_model(identified):
    root, sim, hw, ident_runs = identified
    assert hw["status"] == "completed", hw["message"]
    m, ms = hw["metrics"], sim["metrics"]
    assert m["val_reference"] == "measurement" and ms["val_reference"] == "true_model"
    assert m["udp_n_received"] == 10000 and m["val_udp_n_received"] == 4200
    # the spec's current limits reached the host: nothing above 4.5 A was sent
    rec = read_run(hw["file"])
    assert rec.signals["u"].max() <= 4.5 and rec.signals["val_u"].max() <= 4.5
    assert rec.units["y_meas"] == "m" and rec.units["y_path"] == "m"
    assert rec.model is not None and rec.model.alpha.size == 78
    # the stored model is the feedforward of a tracking run, in simulation and on hardware
    track = root / "track.yaml"
    track.write_text(TRACK.format(model=hw["file"]))
    tsim = _run(track, "--out", root / "tsim")
    with TargetProcess(plant=emulator_plant(str(track)), max_runs=1,
                       idle_timeout=120.0) as tp:
        thw = _run(track, "--out", root / "tudp", *_hw(tp), code=None)
        track_runs = tp.stop() if thw["status"] != "completed" else tp.join(20.0)
    if thw["status"] != "completed" and _loaded(track_runs):
        pytest.skip(f"machine too loaded to keep real time ({_loaded(track_runs)}): "
                    f"{thw['message']}")
    assert thw["status"] == "completed", thw["message"]
    ratio = m["val_rmse_m"] / ms["val_meas_rmse_m"]
    track_ratio = thw["metrics"]["rmse_m"] / tsim["metrics"]["rmse_m"]
    print(f"val_rmse_m hardware {m['val_rmse_m'] * 1e6:.2f} um, simulation "
          f"{ms['val_meas_rmse_m'] * 1e6:.2f} um (against the true H(u): "
          f"{ms['val_rmse_m'] * 1e6:.2f} um); tracking rmse_m hardware "
          f"{thw['metrics']['rmse_m'] * 1e6:.2f} um, simulation "
          f"{tsim['metrics']['rmse_m'] * 1e6:.2f} um")
    why = _loaded([*ident_runs, *track_runs])
    if (ratio >= 1.5 or track_ratio >= 1.5) and why:
        pytest.skip(f"machine too loaded to keep real time: {why}")
    assert ratio < 1.5
    assert track_ratio < 1.5


@pytest.mark.parametrize("method,extra", [
    ("recursive", ", gain: 0.05, eps: 10.0"),
    ("nnls", ""),
    ("nnls", ", refine: 4, label: nnls_refined"),
    ("kp", ""),
])
def test_every_method_identifies_from_the_hardware_measurement(identified, method, extra,
                                                                tmp_path):
    root, _, hw, _ = identified
    assert hw["status"] == "completed", hw["message"]
    spec = tmp_path / "again.yaml"
    spec.write_text(textwrap.dedent(f"""\
        name: again
        kind: identification
        sim: {{fs: 2000.0, duration: 10.0}}
        plant:
          dynamics: {{num: [45.57], den: [1.0, 737.9, 5.439e5], delay: 0.002}}
        sensor: {{filter_hz: 10.0}}
        identifier: {{method: {method}, mesh: {{n: 12}}{extra}}}
        measurement: {{from: {hw['file']}}}
        validation: {{duration: 1.5}}
    """))
    run = _run(spec, "--out", tmp_path / "out")
    assert run["status"] == "completed", run["message"]
    m = run["metrics"]
    assert m["measurement_source"] == "run:identification"
    assert m["val_reference"] == "measurement" and np.isfinite(m["val_rmse_m"])
    assert read_run(run["file"]).model is not None


SHORT = IDENT.replace("duration: 2.5", "duration: 0.5").replace(
    "{duration: 2.0, seed: 11}", "{duration: 0.5, seed: 11}")


@pytest.mark.parametrize("drop,status", [(0.002, "completed"), (0.05, "failed")])
def test_lost_readings_are_interpolated_and_counted_or_refuse_the_run(tmp_path, drop, status):
    spec = tmp_path / "short.yaml"
    spec.write_text(SHORT)
    with TargetProcess(plant=emulator_plant(str(spec)), faults=Faults(drop=drop, seed=3),
                       max_runs=2, idle_timeout=60.0) as tp:
        run = _run(spec, "--out", tmp_path / "udp", *_hw(tp), code=None)
        runs = tp.stop()
    why = _loaded(runs or [])
    if run["status"] != status and why:
        pytest.skip(f"machine too loaded to keep real time ({why}): {run['message']}")
    assert run["status"] == status, run["message"]
    m = run["metrics"]
    if status == "completed":
        assert m["lost_samples"] == m["udp_lost"] > 0 and m["lost_longest_gap"] >= 1
        y = read_run(run["file"]).signals["y_meas"]
        assert np.isnan(y).sum() == m["lost_samples"]
    else:
        assert "readings lost" in run["message"] and "excitation run" in run["message"]
