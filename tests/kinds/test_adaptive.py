"""Adaptive compensation of the actuator with the online NNLS identifier: the host's side of
an adaptive run on msmtarget (:class:`TargetHandOvers`: it learns from telemetry batches of
any size and SWAPs each hand-over for its point + delay) is the simulation's, sample for
sample, here against a stand-in target that runs the same kernel without a wire (the wire
itself: tests/backends/test_udp_golden.py); the gate hands over only weights that predicted better;
and the chunked closed loop is the one-call closed loop."""

from __future__ import annotations

import copy
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml

from msmctl.backends.protocol import record_dtype
from msmctl.blocks.loop import run_closed_loop
from msmctl.build import build_model
from msmctl.errors import SpecError
from msmctl.identification.rls import R_ECAND2, R_EPUB2, R_NCD, R_NCDS, R_NGATE
from msmctl.kinds import control_phase as cp
from msmctl.kinds import identification as ident
from msmctl.kinds.adaptive import TargetHandOvers, ff_weights
from msmctl.kinds.identify import excitation_input, identify, spec_chain
from msmctl.spec import load_runs

SPEC = Path("experiments/thesis/adaptive_actuator.yaml")
#: the spec at reduced size: 2.5 s of identification (refined after 1.5 s), 1.5 s of control
REDUCED = {
    "identifier": {"duration": 2.5, "refine_after": 1.5, "adapt_every": 0.05},
    "sim": {"duration": 4.0},
    "control": {"window": [3.5, 4.0]},
    "validation": {"duration": 1.0},
}


def reduced_spec(
    tmp_path: Path, reference: int = 0, step_at: float | None = None, **identifier
) -> Path:
    """The spec reduced, its grid cut to the adaptive model on one reference (the grid's
    ``reference``-th: 0 the 0.22 mm sine, 2 the 0.2 mm step, its edge at ``step_at`` s)."""
    data = yaml.safe_load(SPEC.read_text())
    (ident_block,) = [g for g in data["grid"]["identifier"] if g.get("adaptive")]
    ident_block.update({**REDUCED["identifier"], **identifier})
    data["grid"] = {
        "identifier": [ident_block],
        "control.reference": data["grid"]["control.reference"][reference : reference + 1],
    }
    if step_at is not None:
        data["grid"]["control.reference"][0]["time"] = step_at
    for key in ("sim", "control", "validation"):
        data[key].update(REDUCED[key])
    out = tmp_path / "adaptive_actuator.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def _adaptive_run(tmp_path: Path, reference: int = 0, step_at: float | None = None, **identifier):
    (run,) = load_runs(reduced_spec(tmp_path, reference, step_at, **identifier))
    return run.spec


def _identified(spec):
    """The identification phase of ``spec`` as run_simulated does it: (true, u, estimator)."""
    true = build_model(spec.model, seed=spec.seed)
    u = excitation_input(spec)
    chain = spec_chain(spec)
    res = identify(
        true,
        u,
        spec.sim.fs,
        spec.identifier,
        dynamics=chain["dynamics"],
        noise_std=float(spec.sensor.noise_std),
        filter_hz=chain["filter_hz"],
        seed=spec.seed + 7919,
        delay_s=chain["delay_s"],
        g_tf=chain["g_tf"],
    )
    return true, u, res["estimator"]


def _sim_and_host(spec, seed: int = 0):
    """The spec's control phase in simulation and through the host's side of an adaptive
    target run, each from its own copy of the identified estimator: ``(model, kernel,
    sim_est, on_host, controller, r, every, run)``."""
    true, u, est = _identified(spec)
    model = est.to_model()
    sim_est = copy.deepcopy(est)
    kernel = cp.control_phase(spec, true, model, sim_est, u.size)
    assert kernel["status"] == "completed"
    on_host = copy.deepcopy(est)
    controller, r, every, run = _host_loop(spec, true, model, on_host, u.size, seed=seed)
    return model, kernel, sim_est, on_host, controller, r, every, run


class _Reply:
    data = bytes(8)


class _StandInSession:
    """What :class:`TargetHandOvers` asks of a session: SWAPs staged (then applied by
    :func:`_host_loop` at their sample) and FETCHes from the log."""

    def __init__(self, log, staged):
        self.log, self.staged, self._parts = log, staged, []

    def request(self, kind, payload):
        swap_id, part, parts, index, count, at = struct.unpack_from("<IHHIIQ", payload)
        self._parts.append((index, np.frombuffer(payload[24:], "<f8").copy()))
        if part + 1 == parts:
            self.staged.append((at, self._parts))
            self._parts = []
        return _Reply()

    def fetch(self, n, timeout=0.0, first=0):
        return self.log[first : first + n].copy()


def _host_loop(
    spec, true, model, estimator, n: int, lost=frozenset(), seed: int = 0, most: int | None = None
):
    """The host's side against a stand-in target: the kernel runs in telemetry batches of
    1..delay (or ``most``) samples (random, ``seed``), a staged SWAP is applied at its
    sample, and the
    batches numbered in ``lost`` never reach the host (it fetches them). Returns
    ``(host controller, r, every, target's signals with 'late')``."""
    plant, controller, _, r, _ = cp.control_blocks(spec, true, model, n)
    controller.ff.model = cp.relay_copy(model)
    controller.reset()
    every, gate_on, verify, delay = cp.adapt_settings(spec)
    host = TargetHandOvers(
        controller, estimator, r.size, every, gate_on, verify=verify, delay=delay
    )
    host.GAP_S = 0.0
    target = copy.deepcopy(controller)  # the parameter set: after the first hand-over
    noise = controller.sensor.noise(r.size, seed=spec.seed + 104729)
    q = float(spec.sensor.quantisation)
    log = np.zeros(r.size, dtype=record_dtype())
    staged: list = []
    sess = _StandInSession(log, staged)
    rng = np.random.default_rng(seed)
    parts, late, k, batch = [], 0, 0, 0
    while k < r.size:
        for item in [s for s in staged if s[0] <= k]:
            for index, values in item[1]:
                target.mpf[index : index + values.size] = values
            late += int(item[0] != k)
            staged.remove(item)
        c = min(
            r.size,
            k + int(rng.integers(1, (most or max(delay, 1)) + 1)),
            min([s[0] for s in staged if s[0] > k], default=r.size),
        )
        sig, d = run_closed_loop(plant, target, r[k:c], noise[k:c], q)
        assert d == c - k
        parts.append(sig)
        for name in ("r", "u", "y"):
            log[name][k:c] = sig[name]
        log["k"][k:c] = np.arange(k, c)
        if batch not in lost:
            host.records(log[k:c])
        host.work(sess)
        k, batch = c, batch + 1
    run = {name: np.concatenate([p[name] for p in parts]) for name in ("u", "y_model")}
    run.update(late=late, diff_error=host.diff_error, handed_over=host.decided)
    return controller, r, every, run


@pytest.mark.parametrize(
    "gate,delay,seed", [(True, 0.004, 0), (False, 0.004, 1), (True, 0.01, 2), (False, 0.01, 3)]
)
def test_the_host_side_of_an_adaptive_target_run_is_the_simulation_bit_for_bit(
    gate, delay, seed, tmp_path
):
    spec = _adaptive_run(tmp_path, adapt_gate=gate, adapt_delay=delay)
    model, kernel, sim_est, on_host, controller, r, every, run = _sim_and_host(spec, seed)
    gate_on = cp.adapt_settings(spec)[1]
    u_kernel = kernel["signals"]["u"][0]
    assert np.ptp(u_kernel) > 1.0  # the loop tracked something
    assert run["late"] == 0
    np.testing.assert_array_equal(run["u"], u_kernel)
    np.testing.assert_array_equal(run["y_model"], kernel["signals"]["y_model"][0])
    np.testing.assert_array_equal(run["diff_error"], kernel["signals"]["diff_error"][0])
    np.testing.assert_array_equal(run["handed_over"], kernel["signals"]["handed_over"][0])
    np.testing.assert_array_equal(ff_weights(controller), kernel["model"].weights)
    assert on_host.offers_ == sim_est.offers_ == r.size // every - (r.size % every == 0)
    assert on_host.accepted_ == sim_est.accepted_
    if gate_on:
        assert sim_est.accepted_ < sim_est.offers_
    else:
        assert sim_est.accepted_ == sim_est.offers_
        # every hand-over put the learning weights in use: they moved
        assert not np.array_equal(kernel["model"].weights, model.weights)
    # each hand-over in use from its point + delay (the last point's maybe past the end)
    d = cp.adapt_settings(spec)[3]
    taken = np.flatnonzero(kernel["signals"]["handed_over"][0])
    assert np.all(taken % every == d)
    applied = [b for b in range(every, r.size, every) if b + d < r.size]
    if gate_on:
        assert 0 < taken.size <= sim_est.accepted_
    else:
        assert taken.size == len(applied)


def test_the_host_holds_where_the_simulation_holds_on_a_step(tmp_path):
    # the 0.2 mm step, its edge in the control run (2.5-4 s): no hand-over while the
    # reference is held, an offer at the point after the edge; the host tells held from
    # moved windows as the simulation does, bit for bit
    spec = _adaptive_run(tmp_path, reference=2, step_at=3.02, adapt_gate=False, adapt_delay=0.004)
    assert spec.control.reference.type == "step"
    _, kernel, sim_est, on_host, controller, r, every, run = _sim_and_host(spec)
    np.testing.assert_array_equal(run["u"], kernel["signals"]["u"][0])
    np.testing.assert_array_equal(ff_weights(controller), kernel["model"].weights)
    # the windows in which the reference moved: one per edge inside the control run
    windows = r[: (r.size - 1) // every * every].reshape(-1, every)  # each before a point
    moved = int(np.sum(windows.max(axis=1) > windows.min(axis=1)))
    assert moved == 1
    assert on_host.offers_ == sim_est.offers_ == moved


def test_a_point_on_the_last_sample_is_taken_as_in_simulation(tmp_path):
    (run,) = load_runs(
        reduced_spec(tmp_path, adapt_gate=False, adapt_delay=0.004), ["sim.duration=4.0005"]
    )
    _, kernel, sim_est, on_host, _, r, every, out = _sim_and_host(run.spec)
    assert (r.size - 1) % every == 0  # a point on the last sample
    np.testing.assert_array_equal(out["u"], kernel["signals"]["u"][0])
    assert on_host.offers_ == sim_est.offers_


def test_lost_telemetry_is_fetched_and_no_point_is_skipped(tmp_path):
    # telemetry is lossy: batches that never arrive are fetched from the target's log, so
    # every point is still taken, on the same samples as in simulation
    spec = _adaptive_run(tmp_path, adapt_delay=0.004)
    true, u, est = _identified(spec)
    sim_est = copy.deepcopy(est)
    kernel = cp.control_phase(spec, true, est.to_model(), sim_est, u.size)
    # a lost batch is seen as a hole when the next arrives: batches of at most half the
    # delay leave the fetch time before the SWAP is due
    d = cp.adapt_settings(spec)[3]
    _, r, every, run = _host_loop(
        spec, true, est.to_model(), est, u.size, lost=set(range(3, 1000, 7)), most=d // 2
    )
    assert est.offers_ == sim_est.offers_ == r.size // every - (r.size % every == 0)
    assert run["late"] == 0
    np.testing.assert_array_equal(run["u"], kernel["signals"]["u"][0])


def test_the_gate_hands_over_only_better_predictions(tmp_path):
    # offer() compares the rows' squared one-step-ahead errors of the learning weights with
    # those of the weights in use, accumulated by the kernel since the last offer
    spec = _adaptive_run(tmp_path)
    _, u, est = _identified(spec)
    est.start_adapting(gate=True, skip=0)
    w0, c0 = est.published()
    est.mem_[R_ECAND2], est.mem_[R_EPUB2], est.mem_[R_NGATE] = 2.0, 1.0, 5.0
    assert not est.offer()
    np.testing.assert_array_equal(est.published()[0], w0)
    assert est.published()[1] == c0
    est._theta[:-1] += 1e-7  # learning weights that differ
    est.mem_[R_ECAND2], est.mem_[R_EPUB2], est.mem_[R_NGATE] = 1.0, 2.0, 5.0
    assert not est.offer(margin=0.6)  # 1 < (1 - 0.6) * 2 fails
    est.mem_[R_ECAND2], est.mem_[R_EPUB2], est.mem_[R_NGATE] = 1.0, 2.0, 5.0
    assert est.offer(margin=0.4)
    np.testing.assert_array_equal(est.published()[0], 0.5 * est._theta[:-1])
    assert est.mem_[R_NGATE] == 0.0 and est.mem_[R_ECAND2] == 0.0


def test_the_gate_accumulates_the_weights_in_use_errors_independently(tmp_path):
    # with the learning weights equal to those in use (no coordinate steps), both
    # accumulated errors are the same numbers
    spec = _adaptive_run(tmp_path)
    true, u, est = _identified(spec)
    est.mem_[R_NCD] = est.mem_[R_NCDS] = 0.0  # no coordinate steps
    est.start_adapting(gate=True, skip=0)

    rng = np.random.default_rng(0)
    uu = np.clip(2.5 + np.cumsum(rng.normal(0, 0.01, 4000)), 0, 5)
    est.partial_fit(uu, rng.normal(0, 1e-5, uu.size) + 1e-4)
    assert est.mem_[R_NGATE] > 100
    assert est.mem_[R_ECAND2] == pytest.approx(est.mem_[R_EPUB2], rel=1e-9)


def test_a_chunked_closed_loop_is_the_one_call_loop(tmp_path):
    # run_adaptive_rls runs the closed-loop kernel a chunk at a time: every state carries
    spec = _adaptive_run(tmp_path)
    true, u, est = _identified(spec)
    model = est.to_model()
    outs = []
    for chunks in (1, 7):
        plant, controller, _, r, _ = cp.control_blocks(spec, true, model, u.size)
        noise = controller.sensor.noise(r.size, seed=1)
        parts = []
        for idx in np.array_split(np.arange(r.size), chunks):
            sig, done = run_closed_loop(plant, controller, r[idx], noise[idx])
            assert done == idx.size
            parts.append(sig["u"])
        outs.append(np.concatenate(parts))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_a_delayed_hand_over_changes_the_loop_only_from_its_point_plus_the_delay(tmp_path):
    # the same decisions (made on the same samples), each in use delay samples later: the
    # current equals the undelayed run's up to the first hand-over point + delay, then not
    runs = {}
    for delay in (None, 0.01):
        spec = _adaptive_run(tmp_path, adapt_gate=False, adapt_delay=delay)
        true, u, est = _identified(spec)
        out = cp.control_phase(spec, true, est.to_model(), est, u.size)
        assert out["status"] == "completed"
        runs[delay] = out["signals"]["u"][0], est.offers_
    every, _, _, d = cp.adapt_settings(spec)
    assert d == 20
    (u0, offers0), (u1, offers1) = runs[None], runs[0.01]
    np.testing.assert_array_equal(u0[:every], u1[:every])
    assert not np.array_equal(u0[every : every + d], u1[every : every + d])
    assert offers0 == offers1


@pytest.mark.parametrize("delay", [0.05, 0.2])
def test_a_delay_of_a_whole_window_or_more_is_refused_by_the_spec(delay, tmp_path):
    with pytest.raises(SpecError, match="adapt_delay: expected less than adapt_every"):
        _adaptive_run(tmp_path, adapt_delay=delay)  # adapt_every 0.05 s


def test_a_delay_that_rounds_to_a_whole_window_is_refused_before_the_run(tmp_path):
    # 0.9 ms < 1 ms, but both are 2 samples at 2 kHz
    spec = _adaptive_run(tmp_path, adapt_delay=0.0009, adapt_every=0.001)
    with pytest.raises(SpecError) as err:
        ident.check(spec, "spec.yaml")
    assert str(err.value) == (
        "spec.yaml: identifier.adapt_delay: expected fewer samples "
        "than adapt_every (2 at 2000 Hz), got 2"
    )
