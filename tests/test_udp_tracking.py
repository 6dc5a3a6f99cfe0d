"""`msmctl run --backend udp`: the same tracking spec against the target emulator on loopback."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from msmctl.backends.target import TargetProcess
from msmctl.build import emulator_plant
from msmctl.cli.app import app
from msmctl.store import read_run

SPEC = """\
name: udp-tracking
kind: tracking
sim: {fs: 2000, duration: 2}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/ideal.yaml}
controller: {include: controller/thesis_pi.yaml}
reference: {type: sine, units: m, amplitude: 5.0e-5, offset: 1.0e-4, frequency: 0.5}
window: [1.0, 2.0]
"""


@pytest.fixture
def spec(tmp_path):
    path = tmp_path / "udp.yaml"
    path.write_text(SPEC)
    return path


def _hw(tp: TargetProcess) -> list[str]:
    """The hardware options of a run against ``tp`` (its own key, a patient host)."""
    return ["--backend", "udp", "--target", f"127.0.0.1:{tp.port}", "--key-file",
            str(tp.key_file), "--timeout-periods", "400"]


def _run(*args):
    res = CliRunner().invoke(app, ["run", *map(str, args), "--json"])
    assert res.exit_code == 0, res.output
    (run,) = json.loads(res.stdout)["runs"]
    return run


def test_tracking_spec_runs_unchanged_against_the_emulator(spec, tmp_path):
    sim = _run(spec, "--out", tmp_path / "sim")
    with TargetProcess(plant=emulator_plant(str(spec)), max_runs=1, idle_timeout=120.0) as tp:
        hw = _run(spec, "--out", tmp_path / "udp", *_hw(tp))
        (tr,) = tp.join(20.0)
    assert hw["status"] == "completed", hw["message"]
    m = hw["metrics"]
    assert m["error_signal"] == "y_meas" and m["udp_lost"] == 0
    stats = tr.stats
    if m["rmse_m"] >= 1.5 * sim["metrics"]["rmse_m"] and (stats.watchdog_trips or
                                                          stats.overruns > 40):
        pytest.skip(f"machine too loaded to keep real time: {stats.overruns} overruns")
    assert m["rmse_m"] < 1.5 * sim["metrics"]["rmse_m"]
    # the run file holds the hardware run's signals with units, and the metrics recompute
    rec = read_run(hw["file"])
    t, r, y = (rec.signals[k] for k in ("t", "r", "y_meas"))
    assert rec.units["u"] == "A" and rec.units["y_meas"] == "m"
    sel = (t >= 1.0) & (t <= 2.0) & np.isfinite(y)
    assert np.sqrt(np.mean((r[sel] - y[sel]) ** 2)) == pytest.approx(m["rmse_m"], rel=1e-12)
    assert np.all((rec.signals["u"] >= 0.0) & (rec.signals["u"] <= 5.0))


def test_no_target_gives_a_failed_run_not_a_traceback(spec, tmp_path):
    from msmctl.backends.protocol import create_key

    create_key(tmp_path / "k")
    # nothing listens on this loopback port: START is never answered
    res = CliRunner().invoke(app, ["run", str(spec), "--backend", "udp", "--target",
                                   "127.0.0.1:9", "--start-timeout", "0.5", "--out",
                                   str(tmp_path), "--json", "--key-file", str(tmp_path / "k")])
    assert res.exit_code == 1
    (run,) = json.loads(res.stdout)["runs"]
    assert run["status"] == "failed"


@pytest.mark.parametrize("args,needle", [
    (["--backend", "udp"], "--target"),
    (["--backend", "udp", "--target", "nowhere"], "HOST:PORT"),
    (["--backend", "udp", "--target", "127.0.0.1:9", "--key-file", "/nonexistent/k"],
     "no key file"),
    (["--backend", "tcp"], "backend"),
    (["--set", "plant.current_limits=[0, 6]"], "rated range"),
])
def test_bad_hardware_arguments_and_unsafe_limits_are_refused(spec, tmp_path, args, needle):
    res = CliRunner().invoke(app, ["run", str(spec), "--out", str(tmp_path), *args])
    assert res.exit_code == 2
    assert needle in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.h5"))


HYSTERESIS_SPEC = """\
name: h
kind: hysteresis
sim: {fs: 2000, duration: 0.5}
model: {type: piecewise}
input: {type: triangle, amplitude: 2.5, offset: 2.5, frequency: 2, phase: -1.5707963267948966}
"""


def test_hysteresis_spec_measures_the_loop_on_the_emulator(tmp_path):
    from msmctl.blocks.hysteresis import PiecewiseActuator

    spec = tmp_path / "h.yaml"
    spec.write_text(HYSTERESIS_SPEC)
    with TargetProcess(plant=emulator_plant(str(spec)), max_runs=1, idle_timeout=120.0) as tp:
        run = _run(spec, "--out", tmp_path / "udp", *_hw(tp))
        (tr,) = tp.join(20.0)
    assert run["status"] == "completed", run["message"]
    rec = read_run(run["file"])
    u, y = rec.signals["u"], rec.signals["y"]
    assert rec.units["u"] == "A" and rec.units["y"] == "m"
    # the emulated plant reads H(u) one sample later: the measured loop is the model's
    expected = PiecewiseActuator().apply(u)
    if tr.stats.late_commands == 0 and run["metrics"]["udp_lost"] == 0:
        np.testing.assert_allclose(y[1:], expected[:-1], rtol=0, atol=1e-12)
    assert run["metrics"]["y_max"] == pytest.approx(220e-6, rel=1e-6)


def test_default_emulator_plant_is_the_thesis_actuator():
    from msmctl.backends.target import make_plant
    from msmctl.blocks.hysteresis import PiecewiseActuator

    plant = make_plant(None)
    assert isinstance(plant.plant.hysteresis, PiecewiseActuator)
    assert plant.noise == pytest.approx(8e-6) and plant.plant.fs == 2000.0
    assert plant.plant.delay.n == 4 and plant.plant.G.dc_gain() == pytest.approx(1.0)
