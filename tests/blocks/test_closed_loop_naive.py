"""The closed-loop kernel against :func:`naive.naive_closed_loop`, the loop written out in
plain Python from the documented equations, on short runs in each mode."""

from __future__ import annotations

import numpy as np
import pytest
from naive import NaiveRelayModel, naive_closed_loop

from msmctl.blocks.feedforward import Feedforward
from msmctl.blocks.hysteresis import Preisach
from msmctl.blocks.loop import OUTPUT_NAMES, Controller, Plant, run_closed_loop
from msmctl.blocks.lti import actuator_coefficients, sensor_filter_coefficients
from msmctl.blocks.pi import DiscretePI
from msmctl.blocks.sensor import Sensor

FS = 2000.0
N = 400
DELAY = 4  # the actuator's 2 ms at 2 kHz
KP, KI = 11279.0, 306138.0  # eq. 3.3
#: displacement scale of the Preisach plants below (m): outputs span 0 .. 2 STROKE
STROKE = 1.1e-4
#: agreement asked for, relative to a signal's scale (its largest magnitude): the kernel
#: and the reference differ only in rounding (state space vs difference equation, the fast
#: Preisach evaluator vs the relay sum), orders of magnitude below this
RTOL = 1e-9


def _preisach(seed):
    return Preisach.grid(n=12, density="random", seed=seed, scale=STROKE, offset=STROKE)


def _case(
    mode,
    *,
    hysteresis,
    ff_seed=None,
    K=1e6,
    substeps=1,
    limits=(0.0, 5.0),
    q=0.0,
    r=None,
    noise_std=0.0,
):
    """Run one configuration through the kernel and the reference; returns both."""
    t = np.arange(N) / FS
    r = STROKE + 0.8 * STROKE * np.sin(2 * np.pi * 5.0 * t) if r is None else r
    noise = np.random.default_rng(7).normal(0.0, noise_std, N) if noise_std else np.zeros(N)
    u_lo, u_hi = limits
    g_tf = actuator_coefficients(normalised=hysteresis is not None)
    f_tf = sensor_filter_coefficients(10.0)
    plant_model = None if hysteresis is None else _preisach(hysteresis)
    ff_model = None if ff_seed is None else _preisach(ff_seed)
    plant = Plant(plant_model, g_tf, DELAY / FS, FS)
    ff = None if ff_model is None else Feedforward(ff_model, K, FS, substeps, u_lo, u_hi)
    pi = DiscretePI(KP, KI, FS, u_lo, u_hi) if mode != "feedforward" else None
    ctrl = Controller(mode, Sensor(fs=FS, filter_hz=10.0), pi, ff, FS, u_lo, u_hi)
    sig, done = run_closed_loop(plant, ctrl, r, noise, q)
    assert done == N
    ref = naive_closed_loop(
        r,
        noise,
        mode=mode,
        fs=FS,
        plant_tf=g_tf,
        delay=DELAY,
        filter_tf=f_tf,
        plant_model=None if plant_model is None else NaiveRelayModel.of(plant_model),
        kp=KP if pi else 0.0,
        ki=KI if pi else 0.0,
        ff_model=None if ff_model is None else NaiveRelayModel.of(ff_model),
        K=K,
        substeps=substeps,
        u_lo=u_lo,
        u_hi=u_hi,
        q=q,
    )
    return sig, ref


def _assert_close(sig, ref):
    for name in OUTPUT_NAMES:
        scale = max(np.max(np.abs(ref[name])), 1e-300)
        np.testing.assert_allclose(sig[name], ref[name], rtol=0, atol=RTOL * scale, err_msg=name)


def test_feedback_on_the_linear_plant():
    sig, ref = _case("feedback", hysteresis=None, r=np.full(N, 1e-4))
    _assert_close(sig, ref)
    assert np.ptp(ref["u"]) > 0.1  # the PI moved the current


def test_feedback_on_a_preisach_plant_with_noise_and_quantisation():
    sig, ref = _case("feedback", hysteresis=1, noise_std=8e-6, q=1e-7)
    _assert_close(sig, ref)
    assert np.any(ref["y_meas"] != ref["x"])


def test_feedback_anti_windup_at_narrowed_current_limits():
    # a reference beyond the plant's stroke: the PI runs into u_hi and must stop integrating
    sig, ref = _case("feedback", hysteresis=1, limits=(0.5, 4.5), r=np.full(N, 3 * STROKE))
    _assert_close(sig, ref)
    at_limit = ref["u"] == 4.5
    assert at_limit.sum() > N // 4 and ref["u"].min() >= 0.5
    # held integrator: while saturated with e > 0, u_fb changes only through kp e
    assert np.all(sig["u_fb"] + sig["u_ff"] >= sig["u"] - 1e-12)


def test_feedforward_alone():
    sig, ref = _case("feedforward", hysteresis=1, ff_seed=2, K=1e6)
    _assert_close(sig, ref)
    assert np.all(ref["u_fb"] == 0.0) and np.ptp(ref["u_ff"]) > 1.0


@pytest.mark.parametrize("substeps,K", [(1, 1e6), (4, 1e7)])
def test_feedback_and_feedforward(substeps, K):
    sig, ref = _case("both", hysteresis=1, ff_seed=2, K=K, substeps=substeps, noise_std=8e-6)
    _assert_close(sig, ref)
    assert np.ptp(ref["u_fb"]) > 0.0 and np.ptp(ref["u_ff"]) > 1.0


def test_the_reference_is_not_trivially_equal():
    # the comparison can fail: a different PI gain in the reference moves every signal
    sig, _ = _case("feedback", hysteresis=None, r=np.full(N, 1e-4))
    other = naive_closed_loop(
        np.full(N, 1e-4),
        np.zeros(N),
        mode="feedback",
        fs=FS,
        plant_tf=actuator_coefficients(),
        delay=DELAY,
        filter_tf=sensor_filter_coefficients(10.0),
        kp=KP * 1.01,
        ki=KI,
    )
    with pytest.raises(AssertionError):
        _assert_close(sig, other)
