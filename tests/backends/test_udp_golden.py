"""Golden traces: ``--backend udp`` against msmtarget's ``sim`` I/O stores the same signals
and metrics as ``--backend sim``, bit for bit, for every kind (issue: the loop runs on the
target). The target is the AddressSanitizer/UBSan build; its overrun policy here never
disarms (this VM's hypervisor stalls a thread for up to ~10 ms now and then, which a real
rig's policy would act on but which changes no sample of a record).

Identification runs are compared with a noise-free sensor: msmtarget's simulated plant
draws one noise stream (the spec's seed) for every run it serves, while the simulation
draws its validation and control phases from seeds of their own; the excitation phase, the
one the model is identified from, matches with the laser's noise too
(``test_a_noisy_excitation_is_measured_bit_for_bit``).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from helpers import ROOT

from msmctl.backends.msmtarget import LocalTarget, missing_toolchain
from msmctl.backends.udp import Link
from msmctl.build import plant_file_for_spec
from msmctl.runner.execute import execute, prepare
from msmctl.store import read_run

pytestmark = pytest.mark.skipif(
    missing_toolchain() is not None, reason=f"msmtarget cannot be built: {missing_toolchain()}"
)

#: metrics that time the machine, not the run, and ``n_relays``: the size of the spec's
#: model, which the simulation evaluates and a rig does not (it measures its actuator)
TIMING = ("wall_time_s", "realtime_factor", "n_relays")
THESIS = "experiments/thesis"


def _arrays(rec) -> dict[str, np.ndarray]:
    return {k: np.asarray(v[0] if isinstance(v, tuple) else v) for k, v in rec.signals.items()}


def run_both(spec: str, sets: list[str], tmp_path, select: str | None = None):
    """Run the spec's runs (those whose label contains ``select``) on both backends;
    returns ``[(sim record, udp record)]``."""
    sim_runs = [r for r in prepare(spec, sets, "sim") if select is None or select in r.label]
    udp_runs = [r for r in prepare(spec, sets, "udp") if select is None or select in r.label]
    execute(spec, sets, tmp_path / "sim", runs=sim_runs, backend="sim", lock=False)
    with LocalTarget(plant_file_for_spec(spec, sets=sets), sanitized=True) as tp:
        link = Link(tp.address, str(tp.key_file), overrun_max_row_s=0.0)
        done = execute(
            spec, sets, tmp_path / "udp", runs=udp_runs, backend="udp", link=link, lock=False
        )
        err = tp.stderr()
    assert tp.proc.returncode == 0, err[-2000:]
    assert "runtime error" not in err and "AddressSanitizer" not in err, err[-2000:]
    assert [o.status for o in done.runs] == ["completed"] * len(udp_runs), [
        o.message for o in done.runs
    ]
    pairs = []
    for o in done.runs:
        udp = read_run(o.file, load_model=False)
        sim = read_run(next((tmp_path / "sim").glob(f"*-{o.config_hash[:8]}.h5")), load_model=False)
        pairs.append((sim, udp))
    return pairs


def assert_same(sim, udp) -> None:
    """Every signal and metric of the simulation, the same bits on the target."""
    a, b = _arrays(sim), _arrays(udp)
    missing = sorted(set(a) - set(b))
    assert not missing, f"signals missing from the udp run: {missing}"
    differ = [
        k for k in a if a[k].shape != b[k].shape or not np.array_equal(a[k], b[k], equal_nan=True)
    ]
    assert not differ, f"signals differ: {differ}"
    bad = {
        k: (v, udp.metrics.get(k))
        for k, v in sim.metrics.items()
        if k not in TIMING
        and udp.metrics.get(k) != v
        and not (isinstance(v, float) and np.isnan(v) and np.isnan(udp.metrics.get(k)))
    }
    assert not bad, f"metrics differ: {bad}"


def test_table_5_3_six_runs_are_the_simulation_bit_for_bit(tmp_path):
    # shortened to 1 s (the 2 s: the same loop, half the wall time of the suite)
    pairs = run_both(
        f"{THESIS}/table5_3_tracking.yaml", ["sim.duration=1", "window=[0.5, 1.0]"], tmp_path
    )
    assert len(pairs) == 6
    for sim, udp in pairs:
        assert_same(sim, udp)
        assert udp.metrics["error_signal"] == "x"
        assert udp.metrics["target_io"] == "sim"
        assert udp.metrics["target_log_lossless"] == 1


def test_a_hysteresis_spec_measures_the_models_loop_bit_for_bit(tmp_path):
    ((sim, udp),) = run_both(
        f"{THESIS}/fig2_9_hysteresis.yaml", ["sim.duration=2"], tmp_path, select="input=sine"
    )
    assert_same(sim, udp)


SHORT = [
    "sim.duration=3",
    "identifier.duration=1.5",
    "validation.duration=0.5",
    "sensor.noise_std=0",
    "control.window=[2.5, 3.0]",
]


def _adaptive_spec(tmp_path) -> str:
    """adaptive_actuator.yaml with the rls points refined after 1 s of their 1.5 s (an
    override cannot say it: the nnls point takes no ``refine_after``)."""
    data = yaml.safe_load((ROOT / THESIS / "adaptive_actuator.yaml").read_text())
    for point in data["grid"]["identifier"]:
        if point.get("method", "recursive") == "rls":
            point["refine_after"] = 1.0
    out = tmp_path / "adaptive_actuator.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(out)


@pytest.mark.parametrize("label", ["offline", "online", "adaptive"])
def test_identification_with_a_control_phase_is_the_simulation_bit_for_bit(label, tmp_path):
    """nnls (offline), rls (online) and the adaptive rls run with SWAPs 10 ms after their
    points: excitation, validation and the control phase, each a run on the target."""
    ((sim, udp),) = run_both(
        _adaptive_spec(tmp_path), SHORT, tmp_path, select=f"identifier={label}_reference=sine0.22mm"
    )
    assert_same(sim, udp)
    a, b = read_run(sim.path).model, read_run(udp.path).model
    assert np.array_equal(a.weights, b.weights) and a.offset == b.offset
    if label == "adaptive":
        assert udp.metrics["adapt_late_points"] == 0
        assert np.count_nonzero(_arrays(udp)["ctrl_handed_over"]) >= 1  # a SWAP happened
        assert udp.metrics["target_swaps"] >= 1 and udp.metrics["target_swaps_late"] == 0


def test_a_noisy_excitation_is_measured_bit_for_bit(tmp_path):
    spec = f"{THESIS}/fig4_8_online.yaml"
    sets = ["sim.duration=2", "validation.duration=1"]
    ((sim, udp),) = run_both(spec, sets, tmp_path)
    a, b = _arrays(sim), _arrays(udp)
    for name in ("u", "x_h", "y", "y_model", "diff_error"):  # the identification phase
        assert np.array_equal(a[name], b[name]), name
    ma, mb = read_run(sim.path).model, read_run(udp.path).model
    assert np.array_equal(ma.weights, mb.weights) and ma.offset == mb.offset
