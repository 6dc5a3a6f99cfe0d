"""PI by Bode synthesis (eq. 3.2-3.3) and the discrete PI with anti-windup."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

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
from msmctl.design import design_pi, loop_margins
from msmctl.thesis import ACTUATOR_DELAY_S

FS = 2000.0
G, F = actuator_tf(), sensor_filter_tf(10.0)


@pytest.fixture(scope="module")
def thesis_design():
    return design_pi(G, F)


# -- design -------------------------------------------------------------------------------
def test_defaults_reproduce_eq_3_3(thesis_design):
    d = thesis_design
    assert d.kp == pytest.approx(11279.0, rel=5e-3)
    assert d.ki == pytest.approx(306138.0, rel=5e-3)


def test_ten_pi_rad_s_reproduces_eq_3_3_to_its_printed_digits():
    # the thesis's "31.4 rad/s (5 Hz)" is 2 pi 5 = 10 pi: it matches to 5 significant digits
    d = design_pi(G, F, bandwidth=10 * math.pi)
    assert d.kp == pytest.approx(11279.0, rel=1e-4)
    assert d.ki == pytest.approx(306138.0, rel=1e-5)


def test_measured_crossover_and_margins_match_the_request(thesis_design):
    d = thesis_design
    assert d.crossover_rad_s == pytest.approx(31.4, rel=1e-6)
    assert d.phase_margin_deg == pytest.approx(80.0, abs=1e-6)
    assert 10.0 < d.gain_margin_db < 30.0


def test_closed_form_satisfies_eq_3_2_directly(thesis_design):
    d, w = thesis_design, 31.4
    s = 1j * w
    loop = (d.kp + d.ki / s) * complex(G(s)) * complex(F(s)) * np.exp(-s * ACTUATOR_DELAY_S)
    assert abs(loop) == pytest.approx(1.0, rel=1e-12)
    assert math.pi + np.angle(loop) == pytest.approx(math.radians(80.0), abs=1e-12)


def test_margins_cross_check_with_pade(thesis_design):
    d = thesis_design
    pade = control.tf(*control.pade(ACTUATOR_DELAY_S, 8))
    gm, pm, _, wpc, wgc, _ = control.stability_margins(d.tf() * G * F * pade)
    assert wgc == pytest.approx(d.crossover_rad_s, rel=1e-4)
    assert pm == pytest.approx(d.phase_margin_deg, abs=0.01)
    assert 20 * math.log10(gm) == pytest.approx(d.gain_margin_db, abs=0.01)
    assert wpc > d.crossover_rad_s


def test_loop_margins_equal_python_control_without_delay():
    loop_tf = control.tf([5000.0, 2e5], [1.0, 0.0]) * G * F
    wc, pm, gm = loop_margins(lambda w: _eval(loop_tf, w), 30.0)
    gm_ref, pm_ref, _, _, wgc_ref, _ = control.stability_margins(loop_tf)
    assert wc == pytest.approx(wgc_ref, rel=1e-6)
    assert pm == pytest.approx(pm_ref, abs=1e-4)
    assert gm == pytest.approx(20 * math.log10(gm_ref), abs=1e-4)


def _eval(tf, w):
    return np.array([complex(tf(1j * x)) for x in np.atleast_1d(w)])


def test_no_filter_and_no_delay_change_the_gains():
    base = design_pi(G, F)
    # without F the loop lags only 6 deg at 31.4 rad/s: 80 deg is out of a PI's reach
    nof = design_pi(G, None, phase_margin_deg=85.0)
    nod = design_pi(G, F, delay=0.0)
    assert nof.crossover_rad_s == pytest.approx(31.4, rel=1e-6)
    assert nof.phase_margin_deg == pytest.approx(85.0, abs=1e-6)
    assert nod.phase_margin_deg == pytest.approx(80.0, abs=1e-6)
    assert nod.kp != base.kp and nod.ki != base.ki
    # a first-order plant, no delay, no filter: the phase never reaches -180 deg
    first = design_pi(control.tf([10.0], [1.0, 10.0]), None, delay=0.0, bandwidth=20.0)
    assert first.phase_margin_deg == pytest.approx(80.0, abs=1e-6)
    assert math.isinf(first.gain_margin_db)


def test_infeasible_design_is_refused_with_reason():
    # above ~62.8 rad/s G F already lags more than 100 deg: no PI can give 80 deg
    with pytest.raises(ValueError, match="bandwidth.*no PI reaches 80 deg"):
        design_pi(G, F, bandwidth=100.0)
    with pytest.raises(ValueError, match=r"between 84.0 and 174.0 deg"):
        design_pi(G, None)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"bandwidth": 0.0}, "bandwidth"),
        ({"bandwidth": float("nan")}, "bandwidth"),
        ({"phase_margin_deg": -5.0}, "phase_margin_deg"),
        ({"phase_margin_deg": 200.0}, "phase_margin_deg"),
        ({"delay": -1e-3}, "delay"),
    ],
)
def test_bad_arguments_name_themselves(kwargs, key):
    with pytest.raises(ValueError, match=key):
        design_pi(G, F, **kwargs)


# -- discrete PI -----------------------------------------------------------------------------
def test_pi_step_is_forward_euler_without_limits():
    kp, ki, ts = 2.0, 30.0, 1e-3
    state = np.zeros(1)
    e = np.sin(np.arange(100) * 0.2)
    got = [pi_step(kp, ki, ts, -np.inf, np.inf, state, v, 0.0) for v in e]
    integ = np.concatenate([[0.0], np.cumsum(ki * ts * e)[:-1]])
    assert np.allclose(got, kp * e + integ, rtol=0, atol=1e-14)


def test_pi_step_conditional_integration_on_total_current():
    kp, ki, ts = 1.0, 10.0, 0.01
    st = np.array([0.5])
    # total 4.8 + 1.0 * 0.2 + 0.5 = 5.5 > 5 and e > 0: hold
    assert pi_step(kp, ki, ts, 0.0, 5.0, st, 0.2, 4.8) == pytest.approx(0.7)
    assert st[0] == 0.5
    # same total without feedforward is inside the range: integrate
    pi_step(kp, ki, ts, 0.0, 5.0, st, 0.2, 0.0)
    assert st[0] == pytest.approx(0.52)
    # above the limit but the error pulls back: integrate (unwinding)
    st[0] = 6.0
    pi_step(kp, ki, ts, 0.0, 5.0, st, -0.1, 0.0)
    assert st[0] == pytest.approx(5.99)
    # below the low limit and e < 0: hold
    st[0] = -1.0
    pi_step(kp, ki, ts, 0.0, 5.0, st, -0.1, 0.0)
    assert st[0] == -1.0
    assert saturate(7.0, 0.0, 5.0) == 5.0 and saturate(-1.0, 0.0, 5.0) == 0.0
    assert saturate(2.5, 0.0, 5.0) == 2.5


def test_discrete_pi_validates():
    assert DiscretePI(1.0, 2.0, FS).new_state().tolist() == [0.0]
    with pytest.raises(ValueError, match="kp"):
        DiscretePI(-1.0, 2.0, FS)
    with pytest.raises(ValueError, match="u_lo"):
        DiscretePI(1.0, 2.0, FS, u_lo=5.0, u_hi=0.0)


# -- closed loop on the linear plant -----------------------------------------------------------
def simulate_loop(design, r, aw_limits=(0.0, 5.0), limits=(0.0, 5.0)):
    """Discrete loop r -> PI -> limit -> delay -> G -> F -> y, with the step functions.

    ``aw_limits`` are the limits the PI's anti-windup sees; ``limits`` the actuator's.
    """
    g, f = DiscreteLTI(G, FS), DiscreteLTI(F, FS)
    xg, xf, st = g.new_state(), f.new_state(), np.zeros(1)
    buf, pos = DelayLine(ACTUATOR_DELAY_S, FS).new_state()
    n = r.size
    x, y, u, integ = (np.empty(n) for _ in range(4))
    for k in range(n):
        x[k] = lti_output(g.C, 0.0, xg, 0.0)
        y[k] = lti_step(f.A, f.B, f.C, f.D, xf, x[k])
        u_fb = pi_step(
            design.kp, design.ki, 1.0 / FS, aw_limits[0], aw_limits[1], st, r[k] - y[k], 0.0
        )
        u[k] = saturate(u_fb, limits[0], limits[1])
        integ[k] = st[0]
        lti_update(g.A, g.B, xg, delay_step(buf, pos, u[k]))
    return x, y, u, integ


def test_discrete_closed_loop_matches_continuous_with_pade(thesis_design):
    d = thesis_design
    t = np.arange(int(0.6 * FS)) / FS
    r = np.full(t.size, 1e-4)  # 0.1 mm step at t = 0
    x, y, u, _ = simulate_loop(d, r, aw_limits=(-np.inf, np.inf), limits=(-np.inf, np.inf))
    # state space throughout: a high-order Pade in polynomial form is ill-conditioned
    pade = control.ss(control.tf(*control.pade(ACTUATOR_DELAY_S, 6)))
    z = control.feedback(control.ss(d.tf()) * control.ss(G) * pade, control.ss(F))  # r -> x
    zy = control.feedback(control.ss(d.tf()) * control.ss(G) * pade * control.ss(F), 1)
    _, x_ref = control.step_response(z, t)
    _, y_ref = control.step_response(zy, t)  # r -> filtered measurement
    # ZOH, the filter's and the integrator's discretisation add about one sample of lag
    # (0.5 ms at 2 kHz); measured 1.3 % (x) and 0.7 % (y) of the step
    assert np.max(np.abs(x - 1e-4 * x_ref)) <= 0.02 * 1e-4
    assert np.max(np.abs(y - 1e-4 * y_ref)) <= 0.012 * 1e-4
    # it settles to the reference (integral action) ...
    assert x[-1] == pytest.approx(1e-4, rel=1e-3)
    assert y[-1] == pytest.approx(1e-4, rel=1e-3)
    # ... with the designed bandwidth: the loop L = R G F closes on y, whose 63 % rise time
    # is about 1 / w_a; the true x, ahead of the filter, rises faster and overshoots
    t63 = t[np.argmax(y >= (1 - math.exp(-1)) * 1e-4)]
    assert 0.7 / 31.4 < t63 < 1.5 / 31.4
    assert np.max(y) < 1.01e-4
    assert np.all(u > 0.0)  # the thesis's 0..5 A limits would not have bitten


def _discrete_freqresp(sys, w):
    z = np.exp(1j * w / FS)
    n = sys.order
    return sys.C @ np.linalg.solve(z * np.eye(n) - sys.A, sys.B) + sys.D


def test_discrete_implementation_crossover_within_one_percent(thesis_design):
    d = thesis_design
    g, f = DiscreteLTI(G, FS), DiscreteLTI(F, FS)
    ts = 1.0 / FS

    def loop(ws):
        out = []
        for w in np.atleast_1d(ws):
            z = np.exp(1j * w * ts)
            r = d.kp + d.ki * ts / (z - 1.0)  # forward-Euler PI of pi_step
            out.append(r * _discrete_freqresp(g, w) * z**-4 * _discrete_freqresp(f, w))
        return np.array(out)

    wc, pm, gm = loop_margins(loop, 31.4, decades=1.5, points_per_decade=200)
    assert wc == pytest.approx(31.4, rel=0.01)
    assert pm == pytest.approx(80.0, abs=2.0)
    assert gm > 10.0


def test_anti_windup_bounds_integrator_and_speeds_recovery(thesis_design):
    d = thesis_design
    t = np.arange(int(3.0 * FS)) / FS
    # 0.6 mm is beyond the 5 A stroke (0.42 mm): saturated for 1 s, then a reachable 0.2 mm
    r = np.where(t < 1.0, 6e-4, 2e-4)
    x_aw, _, u_aw, i_aw = simulate_loop(d, r)
    x_nw, _, u_nw, i_nw = simulate_loop(d, r, aw_limits=(-np.inf, np.inf))
    assert np.all((u_aw >= 0.0) & (u_aw <= 5.0))
    assert np.max(u_aw[(t > 0.5) & (t < 1.0)]) == 5.0  # really saturated
    assert np.max(np.abs(i_aw)) < 6.0  # held near the limit
    assert np.max(np.abs(i_nw)) > 20.0  # wound up

    def recovery(x):
        outside = np.abs(x - 2e-4) > 0.05 * 2e-4
        last = np.flatnonzero(outside)[-1]
        return t[last] - 1.0

    rec_aw, rec_nw = recovery(x_aw), recovery(x_nw)
    assert rec_aw < 0.5 * rec_nw
    assert rec_aw < 0.3
