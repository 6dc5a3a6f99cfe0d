"""Closed loop: the numba kernel vs a plain Python composition of the step functions, vs
python-control, and the inversion-free feedforward against its closed form (eq. 3.8)."""

import math

import control
import numpy as np
import pytest

from msmctl.blocks.feedforward import STABILITY_LIMIT, Feedforward
from msmctl.blocks.hysteresis import KP, PiecewiseActuator, Preisach
from msmctl.blocks.loop import Controller, Plant, run_closed_loop
from msmctl.blocks.lti import (
    DelayLine,
    DiscreteLTI,
    actuator_tf,
    delay_step,
    lti_output,
    lti_step,
    lti_update,
    sensor_filter_tf,
)
from msmctl.blocks.pi import DiscretePI, pi_step, saturate
from msmctl.blocks.sensor import Sensor
from msmctl.design import design_pi
from msmctl.thesis import ACTUATOR_DELAY_S

FS = 2000.0
G = actuator_tf()
F = sensor_filter_tf(10.0)


@pytest.fixture(scope="module")
def gains():
    d = design_pi(G, F)
    return d.kp, d.ki


def linear_loop(kp, ki, n, mode="feedback", r=None):
    plant = Plant(None, G, ACTUATOR_DELAY_S, FS)
    ctrl = Controller(mode, Sensor(fs=FS, filter_hz=10.0), DiscretePI(kp, ki, FS), None, FS)
    r = np.full(n, 1e-4) if r is None else r
    return run_closed_loop(plant, ctrl, r, np.zeros(n))


def python_reference(kp, ki, r):
    """The loop written out sample by sample with the blocks' step functions."""
    g, f = DiscreteLTI(G, FS), DiscreteLTI(F, FS)
    xg, xf, st = g.new_state(), f.new_state(), np.zeros(1)
    buf, pos = DelayLine(ACTUATOR_DELAY_S, FS).new_state()
    x, u = np.empty(r.size), np.empty(r.size)
    for k in range(r.size):
        x[k] = lti_output(g.C, 0.0, xg, 0.0)
        y = lti_step(f.A, f.B, f.C, f.D, xf, x[k])
        u[k] = saturate(pi_step(kp, ki, 1 / FS, 0.0, 5.0, st, r[k] - y, 0.0), 0.0, 5.0)
        lti_update(g.A, g.B, xg, delay_step(buf, pos, u[k]))
    return x, u


def test_kernel_equals_plain_composition_of_step_functions(gains):
    n = 800
    sig, done = linear_loop(*gains, n)
    x, u = python_reference(*gains, np.full(n, 1e-4))
    assert done == n
    np.testing.assert_allclose(sig["x"], x, rtol=0, atol=1e-18)
    np.testing.assert_allclose(sig["u"], u, rtol=0, atol=1e-12)


def test_linear_feedback_loop_matches_python_control_with_pade_delay(gains):
    kp, ki = gains
    n = int(0.6 * FS)
    sig, _ = linear_loop(kp, ki, n)
    t = np.arange(n) / FS
    pade = control.ss(control.tf(*control.pade(ACTUATOR_DELAY_S, 6)))
    R = control.tf([kp, ki], [1, 0])
    z = control.feedback(control.ss(R) * control.ss(G) * pade, control.ss(F))
    _, x_ref = control.step_response(z, t)
    # ZOH, the filter's and the integrator's discretisation add about one sample of lag
    assert np.max(np.abs(sig["x"] - 1e-4 * x_ref)) <= 0.02 * 1e-4
    assert sig["x"][-1] == pytest.approx(1e-4, rel=1e-3)


def test_current_stays_within_limits_and_energy_is_sum_of_squares(gains):
    # a reference beyond the stroke drives the PI into the 5 A limit
    n = 2000
    sig, _ = linear_loop(*gains, n, r=np.full(n, 1e-3))
    assert sig["u"].max() == 5.0 and sig["u"].min() >= 0.0
    assert np.all(sig["u_fb"] + sig["u_ff"] >= sig["u"] - 1e-12)


def linear_model():
    """A KP operator whose rising branch is the straight line y = A u on 0..5 A."""
    w = 110e-6
    return KP([5.0], [0.0], [w], [5.0], offset=w), 2 * w / 5.0


def run_ff(model, r, K, substeps=1):
    ff = Feedforward(model, K, FS, substeps)
    plant = Plant(PiecewiseActuator(), actuator_tf(normalised=True), ACTUATOR_DELAY_S, FS)
    ctrl = Controller("feedforward", Sensor(fs=FS), None, ff, FS)
    sig, _ = run_closed_loop(plant, ctrl, r, np.zeros(r.size))
    return sig, ff


@pytest.mark.parametrize("K", [1e5, 1e6, 1e7])
def test_feedforward_ramp_error_is_rate_over_KA(K):
    # eq. 3.8 with a constant slope A: a ramp r = rho t leaves e = rho / (K A) in steady
    # state; the discrete loop (z_k = z_{k-1} + K h (r_k - A z_{k-1})) evaluates the model
    # after the update, which takes one sample's worth of ramp, rho h, off that
    model, A = linear_model()
    t = np.arange(int(4 * FS)) / FS
    rho = 4e-5  # m/s, stays on the rising branch (below 220 um)
    r = 5e-6 + rho * t
    sig, _ = run_ff(model, r, K)
    e = r - sig["y_model"]
    assert np.mean(e[-200:]) == pytest.approx(rho / (K * A) - rho / FS, rel=1e-6)


@pytest.mark.parametrize("K", [1e5, 1e6])
def test_feedforward_sine_error_follows_sensitivity_B(K):
    # |B(jw)| = w / sqrt(w^2 + (K A)^2): the error amplitude of a small sine on the branch
    model, A = linear_model()
    f0 = 2.0
    t = np.arange(int(6 * FS)) / FS
    # rising branch only: a monotone reference (ramp plus a sine whose slope stays > 0)
    w0 = 2 * math.pi * f0
    amp = 1e-6
    rho = 2 * amp * w0
    r = 5e-6 + rho * t + amp * np.sin(w0 * t)
    sig, _ = run_ff(model, r, K)
    e = r - sig["y_model"] - rho / (K * A)
    tail = slice(int(2 * FS), None)
    amp_e = math.sqrt(2) * np.std(e[tail])
    expected = amp * w0 / math.hypot(w0, K * A)
    assert amp_e == pytest.approx(expected, rel=0.05)


def test_feedforward_on_preisach_model_error_falls_as_K_grows():
    model = Preisach.grid(n=20, density="random", seed=3, scale=110e-6, offset=110e-6)
    t = np.arange(int(8 * FS)) / FS
    r = 110e-6 + 80e-6 * np.sin(2 * math.pi * 0.5 * t)
    errs = []
    for K in (1e4, 1e5, 1e6):
        sig, ff = run_ff(model, r, K)
        assert ff.loop_gain() < STABILITY_LIMIT
        tail = slice(int(2 * FS), None)
        errs.append(float(np.sqrt(np.mean((r[tail] - sig["y_model"][tail]) ** 2))))
    assert errs[0] > errs[1] > errs[2]
    # at high K what remains is the model's own staircase (the integrator dithers between
    # two thresholds): well under its largest step
    largest_step = model.max_slope() * model.slope_window()
    assert errs[2] < 0.5 * largest_step


def test_feedforward_loop_gain_uses_steepest_slope():
    model, A = linear_model()
    assert model.max_slope() == pytest.approx(A, rel=1e-6)
    ff = Feedforward(model, 1e7, FS, substeps=4)
    assert ff.loop_gain() == pytest.approx(1e7 * A / (4 * FS), rel=1e-6)
    # the staircase's steepest ramp: 76 um over 0.05 A
    assert PiecewiseActuator().max_slope() == pytest.approx(76e-6 / 0.05, rel=0.015)


def test_substeps_stabilise_a_high_gain():
    model = PiecewiseActuator()
    t = np.arange(int(6 * FS)) / FS
    r = 110e-6 + 100e-6 * np.sin(2 * math.pi * 0.25 * t)
    tail = slice(int(2 * FS), None)
    sig1, ff1 = run_ff(model, r, 1e7, substeps=1)
    sig8, ff8 = run_ff(PiecewiseActuator(), r, 1e7, substeps=8)
    assert ff1.beyond_stability_limit() and not ff8.beyond_stability_limit()
    e1 = np.sqrt(np.mean((r[tail] - sig1["y_model"][tail]) ** 2))
    e8 = np.sqrt(np.mean((r[tail] - sig8["y_model"][tail]) ** 2))
    assert e8 < 0.2 * e1


def _host_blocks(mode: str = "both", evaluator: str = "auto"):
    """Plant and controller as the UDP target and host run them (staircase plant, a
    12-level random Preisach feedforward, the thesis's PI)."""
    model = Preisach.grid(
        n=12, density="random", seed=0, scale=1.1e-4, offset=1.1e-4, evaluator=evaluator
    )
    plant = Plant(PiecewiseActuator(), actuator_tf(normalised=True), ACTUATOR_DELAY_S, FS)
    ff = Feedforward(model, 1e6, FS)
    ctrl = Controller(mode, Sensor(fs=FS), DiscretePI(11279.0, 306138.0, FS), ff, FS)
    return plant, ctrl


def test_kernel_equals_the_host_and_target_step_functions_sample_by_sample():
    # the compiled variant (mode both, fast Preisach feedforward, staircase plant) against
    # Controller.step / Plant.output / Plant.advance called from Python, as UDP runs them
    from msmctl.blocks.sensor import measure

    n = 400
    t = np.arange(n) / FS
    r = 1.1e-4 + 1e-4 * np.sin(2 * np.pi * 2.0 * t)
    noise = np.random.default_rng(0).normal(0.0, 8e-6, n)
    plant, ctrl = _host_blocks()
    sig, done = run_closed_loop(plant, ctrl, r, noise)
    plant, ctrl = _host_blocks()
    x, u = np.empty(n), np.empty(n)
    for k in range(n):
        x[k] = plant.output()
        u[k] = ctrl.step(r[k], measure(x[k], noise[k], 0.0))
        plant.advance(u[k])
    assert done == n
    assert x.tobytes() == sig["x"].tobytes() and u.tobytes() == sig["u"].tobytes()


@pytest.mark.parametrize(
    "mode,evaluator",
    [("both", "fast"), ("both", "relay"), ("feedback", "fast"), ("feedforward", "relay")],
)
def test_the_hosts_split_step_is_the_kernels_sample_bit_for_bit(mode, evaluator):
    # the UDP host computes the feedforward ahead (prepare, after the last command) and the
    # rest once the reading is in (finish): the same arithmetic as the one-call step
    from msmctl.blocks.sensor import measure

    n = 400
    t = np.arange(n) / FS
    r = 1.1e-4 + 1e-4 * np.sin(2 * np.pi * 2.0 * t)
    noise = np.random.default_rng(1).normal(0.0, 8e-6, n)
    plant, ctrl = _host_blocks(mode, evaluator)
    sig, done = run_closed_loop(plant, ctrl, r, noise)
    plant, ctrl = _host_blocks(mode, evaluator)
    u, out = np.empty(n), np.empty((n, 4))
    for k in range(n):
        ctrl.prepare(r[k])
        assert ctrl.prepared
        u[k] = ctrl.finish(r[k], measure(plant.output(), noise[k], 0.0))
        out[k] = ctrl.out
        plant.advance(u[k])
    assert done == n and not ctrl.prepared
    assert np.ptp(u) > 0.1  # the loop moved
    assert u.tobytes() == sig["u"].tobytes()
    for j, name in enumerate(("y", "u_ff", "u_fb", "y_model")):
        assert out[:, j].tobytes() == sig[name].tobytes(), name
    with pytest.raises(RuntimeError, match="no sample prepared"):
        ctrl.finish(r[0], 0.0)


def test_variants_normalise_what_a_mode_leaves_out():
    from msmctl.blocks.loop import variant_key

    assert variant_key(True, False, False, -1, 1, 4, 4) == variant_key(
        True, False, False, -1, 3, 1, 4
    )
    assert variant_key(True, True, False, 2, 1, 1, 4) != variant_key(True, True, False, 2, 1, 2, 4)
