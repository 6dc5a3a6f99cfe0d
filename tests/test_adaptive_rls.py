"""Adaptive compensation of the actuator with the online NNLS identifier (issue 14, item 2):
the host's adaptive loop (one identifier sample per period, hand-overs at the same samples)
is the simulation's, sample for sample; the gate hands over only weights that predicted
better; and the chunked closed loop is the one-call closed loop."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from msmctl.blocks.loop import run_closed_loop
from msmctl.blocks.sensor import measure
from msmctl.build import build_model
from msmctl.errors import SpecError
from msmctl.identification.rls import R_ECAND2, R_EPUB2, R_NCD, R_NCDS, R_NGATE
from msmctl.kinds import identification as ident
from msmctl.kinds.adaptive import RLSAdaptiveHost, ff_weights
from msmctl.spec import load_runs

SPEC = Path("experiments/thesis/adaptive_actuator.yaml")
#: the spec at reduced size: 2.5 s of identification (refined after 1.5 s), 1.5 s of control
REDUCED = {
    "identifier": {"duration": 2.5, "refine_after": 1.5, "adapt_every": 0.05},
    "sim": {"duration": 4.0},
    "control": {"window": [3.5, 4.0]},
    "validation": {"duration": 1.0},
}


def reduced_spec(tmp_path: Path, reference: int = 0, step_at: float | None = None,
                 **identifier) -> Path:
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


def _adaptive_run(tmp_path: Path, reference: int = 0, step_at: float | None = None,
                  **identifier):
    (run,) = load_runs(reduced_spec(tmp_path, reference, step_at, **identifier))
    return run.spec


def _identified(spec):
    """The identification phase of ``spec`` as run_simulated does it: (true, u, estimator)."""
    true = build_model(spec.model, seed=spec.seed)
    u = ident.excitation_input(spec)
    chain = ident._chain(spec)
    opts, _, mesh = ident._settings(spec)
    res = ident.identify(
        true,
        u,
        spec.sim.fs,
        "rls",
        dynamics=chain["dynamics"],
        noise_std=float(spec.sensor.noise_std),
        filter_hz=chain["filter_hz"],
        grid=mesh,
        seed=spec.seed + 7919,
        options=opts,
        delay_s=chain["delay_s"],
        g_tf=chain["g_tf"],
    )
    return true, u, res["estimator"]


def _sim_and_host(spec, process: bool):
    """The spec's control phase in simulation and on the host, each from its own copy of
    the identified estimator: ``(model, kernel, sim_est, on_host, controller, r, every,
    sent)``."""
    true, u, est = _identified(spec)
    model = est.to_model()
    sim_est = copy.deepcopy(est)
    kernel = ident.control_phase(spec, true, model, sim_est, u.size)
    assert kernel["status"] == "completed"
    on_host = copy.deepcopy(est)
    controller, r, every, sent = _host_loop(spec, true, model, on_host, u.size,
                                            process=process)
    return model, kernel, sim_est, on_host, controller, r, every, sent


def _host_loop(spec, true, model, estimator, n: int, lost=frozenset(), process=False):
    """The adaptive host stepped against the plant as the emulator steps it (the same
    noise), skipping the samples in ``lost`` as a lost SAMPLE datagram would; returns
    ``(controller, r, every, sent currents)``."""
    plant, controller, _, r, _ = ident._control_blocks(spec, true, model, n)
    controller.ff.model = ident._relay_copy(model)
    controller.reset()
    every, gate_on, verify, delay = ident._adapt_settings(spec)
    host = RLSAdaptiveHost(controller, estimator, every, gate_on, verify=verify,
                           process=process, delay=delay)
    host.reset()
    noise = controller.sensor.noise(r.size, seed=spec.seed + 104729)
    q = float(spec.sensor.quantisation)
    sent = np.zeros(r.size)
    applied = 0.0
    # as run_udp calls it: the work ahead (with a delay) after each command, and once first
    if host.prepare is not None:
        host.prepare(0, r[0])
    for k in range(r.size):
        if k > 0:
            plant.advance(applied)
        if k in lost:
            continue
        host.applied(applied)
        u_k, _ = host.step(k, r[k], measure(plant.output(), noise[k], q))
        applied = min(max(u_k, controller.u_lo), controller.u_hi)
        sent[k] = applied
        if host.prepare is not None and k + 1 < r.size:
            host.prepare(k + 1, r[k + 1])
    host.close()
    return controller, r, every, sent


@pytest.mark.parametrize("gate,process,delay", [(True, False, None), (False, False, None),
                                               (True, True, None), (False, False, 0.004),
                                               (False, True, 0.004), (True, True, 0.01)])
def test_the_host_side_rls_loop_reproduces_the_simulation_bit_for_bit(gate, process, delay,
                                                                       tmp_path):
    # process: the identifier in a child process (shared-memory ring), not a thread;
    # delay: each decision in use adapt_delay s after its point (the host does not wait;
    # from 10 ms on the child polls relaxed, never spinning)
    spec = _adaptive_run(tmp_path, adapt_gate=gate, adapt_delay=delay)
    model, kernel, sim_est, on_host, controller, r, every, sent = _sim_and_host(spec, process)
    gate_on = ident._adapt_settings(spec)[1]
    u_kernel = kernel["signals"]["u"][0]
    assert np.ptp(u_kernel) > 1.0  # the loop tracked something
    np.testing.assert_array_equal(sent, u_kernel)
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
    d = ident._adapt_settings(spec)[3]
    taken = np.flatnonzero(kernel["signals"]["handed_over"][0])
    assert np.all(taken % every == d)
    applied = [b for b in range(every, r.size, every) if b + d < r.size]
    if gate_on:
        assert 0 < taken.size <= sim_est.accepted_
    else:
        assert taken.size == len(applied)


@pytest.mark.parametrize("process", [False, True])
def test_the_host_holds_where_the_simulation_holds_on_a_step(process, tmp_path):
    # the 0.2 mm step, its edge in the control run (2.5-4 s): no hand-over while the
    # reference is held, an offer at the point after the edge; the host tells held from
    # moved windows as the simulation does, bit for bit
    spec = _adaptive_run(tmp_path, reference=2, step_at=3.02, adapt_gate=False,
                         adapt_delay=0.004)
    assert spec.control.reference.type == "step"
    _, kernel, sim_est, on_host, controller, r, every, sent = _sim_and_host(spec, process)
    np.testing.assert_array_equal(sent, kernel["signals"]["u"][0])
    np.testing.assert_array_equal(ff_weights(controller), kernel["model"].weights)
    # the windows in which the reference moved: one per edge inside the control run
    windows = r[: (r.size - 1) // every * every].reshape(-1, every)  # each before a point
    moved = int(np.sum(windows.max(axis=1) > windows.min(axis=1)))
    assert moved == 1
    assert on_host.offers_ == sim_est.offers_ == moved


def test_a_point_on_the_last_sample_is_taken_as_in_simulation(tmp_path):
    # with the work ahead (a delay), the last sample's pair and point are settled by
    # close(): no prepare follows the last command
    (run,) = load_runs(reduced_spec(tmp_path, adapt_gate=False, adapt_delay=0.004),
                       ["sim.duration=4.0005"])
    _, kernel, sim_est, on_host, _, r, every, sent = _sim_and_host(run.spec, False)
    assert (r.size - 1) % every == 0  # a point on the last sample
    np.testing.assert_array_equal(sent, kernel["signals"]["u"][0])
    assert on_host.offers_ == sim_est.offers_ == r.size // every


def test_a_lost_datagram_at_a_hand_over_point_does_not_skip_the_point(tmp_path):
    # on UDP a SAMPLE can be lost: the host then never steps that k. A point that falls on
    # it is taken at the next sample received (CI once counted 12 offers for 14 points)
    spec = _adaptive_run(tmp_path)
    true, u, est = _identified(spec)
    every = ident._adapt_settings(spec)[0]
    _, r, _, _ = _host_loop(spec, true, est.to_model(), est, u.size,
                            lost={2 * every, 5 * every})
    assert est.offers_ == r.size // every - (r.size % every == 0)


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
        plant, controller, _, r, _ = ident._control_blocks(spec, true, model, u.size)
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
        out = ident.control_phase(spec, true, est.to_model(), est, u.size)
        assert out["status"] == "completed"
        runs[delay] = out["signals"]["u"][0], est.offers_
    every, _, _, d = ident._adapt_settings(spec)
    assert d == 20
    (u0, offers0), (u1, offers1) = runs[None], runs[0.01]
    np.testing.assert_array_equal(u0[: every], u1[: every])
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
    assert str(err.value) == ("spec.yaml: identifier.adapt_delay: expected fewer samples "
                              "than adapt_every (2 at 2000 Hz), got 2")


def test_a_late_decision_goes_in_use_when_it_is_there_and_the_loop_does_not_wait(tmp_path):
    # wait=False (hardware): the child stopped across the first point + delay (as a vCPU
    # taken away for a moment), the host steps on with the weights in use and takes the
    # decision at the first sample after it arrived; the point counts as late
    import os
    import signal
    import time

    spec = _adaptive_run(tmp_path, adapt_gate=False, adapt_delay=0.004)
    true, u, est = _identified(spec)
    model = est.to_model()
    plant, controller, _, r, _ = ident._control_blocks(spec, true, model, u.size)
    controller.ff.model = ident._relay_copy(model)
    controller.reset()
    every, gate_on, verify, delay = ident._adapt_settings(spec)
    host = RLSAdaptiveHost(controller, est, every, gate_on, process=True, delay=delay,
                           wait=False)
    host.reset()
    pid = host._ip._proc.pid
    resume = every + delay + 5
    first_change = None
    applied = 0.0
    try:
        for k in range(2 * every - 1):
            if k == every - 1:
                os.kill(pid, signal.SIGSTOP)
            if k == resume:
                os.kill(pid, signal.SIGCONT)
                time.sleep(0.2)  # the child decides meanwhile
            if k > 0:
                plant.advance(applied)
            before = ff_weights(controller).copy()
            host.applied(applied)
            u_k, _ = host.step(k, r[k], plant.output())
            applied = min(max(u_k, controller.u_lo), controller.u_hi)
            if first_change is None and not np.array_equal(before, ff_weights(controller)):
                first_change = k
    finally:
        os.kill(pid, signal.SIGCONT)
        host.close()
    assert host.late_ == 1
    assert first_change == resume  # not at every + delay, where the child was stopped
    assert est.offers_ == 1 and est.accepted_ == 1
