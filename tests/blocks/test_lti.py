"""Linear blocks: continuous models vs the thesis, discretisation vs python-control."""

from __future__ import annotations

import control
import numpy as np
import pytest

from msmctl.blocks.lti import (
    DelayLine,
    DiscreteLTI,
    actuator_physical_parameters,
    actuator_tf,
    delay_samples,
    delay_step,
    lti_output,
    lti_step,
    lti_update,
    sensor_filter_tf,
)
from msmctl.errors import SpecError
from msmctl.thesis import ACTUATOR_DELAY_S

FS = 2000.0


def test_physical_parameters_match_eq_2_6():
    p = actuator_physical_parameters(mass=0.0015)
    # thesis rounds omega_n to 737 rad/s and zeta to 0.5 before quoting k and d
    assert p["k"] == pytest.approx(815.78, rel=2e-4)
    assert p["d"] == pytest.approx(1.1069, rel=2e-4)
    assert p["omega_n"] == pytest.approx(737.0, rel=1e-3)
    assert p["zeta"] == pytest.approx(0.5, abs=1e-3)


def test_physical_parameters_rebuild_the_denominator():
    m = 0.002
    p = actuator_physical_parameters(mass=m)
    den = actuator_tf().den[0][0]
    assert np.allclose([1.0, p["d"] / m, p["k"] / m], den / den[0], rtol=1e-12)
    assert 2 * p["zeta"] * p["omega_n"] == pytest.approx(p["d"] / m, rel=1e-12)


def test_physical_parameters_reject_bad_input():
    with pytest.raises(ValueError, match="mass"):
        actuator_physical_parameters(mass=-1.0)
    with pytest.raises(ValueError, match="second-order"):
        actuator_physical_parameters(tf=sensor_filter_tf() * control.tf([1], [1, 1]))


def test_normalised_actuator_has_unit_dc_gain_and_same_poles():
    g, gn = actuator_tf(), actuator_tf(normalised=True)
    assert float(control.dcgain(gn)) == pytest.approx(1.0, rel=1e-14)
    assert float(control.dcgain(g)) == pytest.approx(45.57 / 5.439e5, rel=1e-14)
    assert np.allclose(np.sort_complex(g.poles()), np.sort_complex(gn.poles()))


def test_sensor_filter_is_double_pole_at_cutoff():
    f = sensor_filter_tf(10.0)
    wg = 2 * np.pi * 10
    assert np.allclose(f.poles(), [-wg, -wg], rtol=1e-6)
    # |F(j w_g)| = 1/2 for (1 + s/w_g)^-2
    assert abs(complex(f(1j * wg))) == pytest.approx(0.5, rel=1e-12)
    with pytest.raises(ValueError, match="cutoff_hz"):
        sensor_filter_tf(0.0)


def _delayed_step_reference(tf, n, delay):
    """python-control's continuous step response of tf * exp(-delay s) at the samples."""
    t = np.arange(n) / FS
    _, y = control.step_response(tf, t)
    shift = int(round(delay * FS))
    return np.concatenate([np.zeros(shift), y[: n - shift]])


def test_zoh_actuator_with_4_sample_delay_matches_continuous_step():
    n = 400  # 0.2 s: well past settling of G
    g = DiscreteLTI(actuator_tf(), FS)
    d = delay_samples(ACTUATOR_DELAY_S, FS)
    assert d == 4
    buf, pos = DelayLine(ACTUATOR_DELAY_S, FS).new_state()
    x = g.new_state()
    y = np.array([lti_step(g.A, g.B, g.C, g.D, x, delay_step(buf, pos, 1.0)) for _ in range(n)])
    ref = _delayed_step_reference(actuator_tf(), n, ACTUATOR_DELAY_S)
    assert np.max(np.abs(y - ref)) <= 1e-9 * np.max(np.abs(ref))
    assert np.all(y[:5] == 0.0)  # 4 samples of delay + 1 of a strictly proper ZOH block
    assert y[5] > 0.0


def test_zoh_filter_matches_continuous_step_and_forced_response():
    n = 600
    f = DiscreteLTI(sensor_filter_tf(10.0), FS)
    t = np.arange(n) / FS
    u = np.where(t >= 0.01, 1.0, 0.0) - np.where(t >= 0.15, 0.5, 0.0)  # steps at sample times
    y = f.simulate(u)
    # forced_response interpolates its input linearly between samples, so it is exact for a
    # constant input from t = 0; the two later steps are superposed shifted copies of it
    _, s = control.forced_response(sensor_filter_tf(10.0), t, np.ones(n))
    k1, k2 = 20, 300
    ref = np.zeros(n)
    ref[k1:] += s[: n - k1]
    ref[k2:] -= 0.5 * s[: n - k2]
    assert np.max(np.abs(y - ref)) <= 1e-10


def test_tustin_matches_python_control_sample_system():
    tf = actuator_tf()
    ours = DiscreteLTI(tf, FS, method="tustin")
    theirs = control.sample_system(tf, 1.0 / FS, method="tustin")
    u = np.sin(np.arange(300) * 0.05)
    _, ref = control.forced_response(theirs, np.arange(300) / FS, u)
    y = ours.simulate(u)
    assert np.max(np.abs(y - ref)) <= 1e-10 * np.max(np.abs(ref))
    assert ours.D != 0.0  # Tustin gives feedthrough


def test_pure_gain_and_first_order():
    g = DiscreteLTI(control.tf([3.0], [2.0]), FS)
    # blocks are zero-padded to the kernels' second order: a gain has no live state
    assert g.order == 0 and g.D == 1.5
    assert g.A.shape == (2, 2) and not g.A.any() and not g.B.any() and not g.C.any()
    x = g.new_state()
    assert lti_step(g.A, g.B, g.C, g.D, x, 2.0) == 3.0
    # first order a/(s+a) under ZOH: y[k+1] = e^{-aTs} y[k] + (1 - e^{-aTs}) u[k]
    a = 50.0
    p = DiscreteLTI(control.tf([a], [1.0, a]), FS)
    y = p.simulate(np.ones(50))
    q = np.exp(-a / FS)
    assert np.allclose(y, 1.0 - q ** np.arange(50), rtol=0, atol=1e-13)


def test_third_order_is_refused_with_the_reason():
    tf = actuator_tf() * control.tf([100.0], [1.0, 100.0])
    with pytest.raises(ValueError, match="order 3"):
        DiscreteLTI(tf, FS)


def test_first_order_is_padded_without_changing_its_response():
    a = 50.0
    p = DiscreteLTI(control.tf([a], [1.0, a]), FS)
    assert p.order == 1 and p.A.shape == (2, 2) and p.A[1, 1] == 0.0 and p.B[1] == 0.0
    y = p.simulate(np.ones(50))
    assert np.allclose(y, 1.0 - np.exp(-a / FS) ** np.arange(50), rtol=0, atol=1e-13)
    assert p.dc_gain() == pytest.approx(1.0, rel=1e-12)


def test_new_state_steady_state_and_dc_gain():
    g = DiscreteLTI(actuator_tf(), FS)
    x = g.new_state(u0=2.0)
    y = g.simulate(np.full(20, 2.0), x)
    assert np.allclose(y, 2.0 * 45.57 / 5.439e5, rtol=1e-10)
    assert g.dc_gain() == pytest.approx(45.57 / 5.439e5, rel=1e-10)


def test_discrete_lti_rejects_bad_input():
    with pytest.raises(ValueError, match="fs"):
        DiscreteLTI(actuator_tf(), 0.0)
    with pytest.raises(ValueError, match="method"):
        DiscreteLTI(actuator_tf(), FS, method="euler")
    with pytest.raises(ValueError, match="improper"):
        DiscreteLTI(control.tf([1.0, 0.0, 0.0], [1.0, 1.0]), FS)
    with pytest.raises(ValueError, match="continuous"):
        DiscreteLTI(control.tf([1.0], [1.0, 0.5], 0.001), FS)
    with pytest.raises(ValueError, match="single-input"):
        DiscreteLTI(control.tf([[[1.0], [1.0]]], [[[1.0, 1.0], [1.0, 2.0]]]), FS)


@pytest.mark.parametrize(
    ("delay", "fs", "n"),
    [
        (0.002, 2000.0, 4),
        (0.0, 2000.0, 0),
        (0.003, 2000.0, 6),
        (0.002, 10000.0, 20),
        (1e-3, 1e3, 1),
    ],
)
def test_delay_samples_whole(delay, fs, n):
    assert delay_samples(delay, fs) == n


def test_delay_samples_refuses_fractions_with_clear_message():
    with pytest.raises(
        SpecError,
        match=r"delay 0.0013 s is not a whole number of samples "
        r"at fs = 2000 Hz",
    ) as exc:
        delay_samples(0.0013, 2000.0, key="plant.dynamics.delay")
    assert exc.value.key == "plant.dynamics.delay"
    assert "plant.dynamics.delay" in str(exc.value)
    with pytest.raises(SpecError, match="delay"):
        delay_samples(-0.001, 2000.0)
    with pytest.raises(SpecError, match="fs"):
        delay_samples(0.002, 0.0)


@pytest.mark.parametrize("d", [0, 1, 4, 7])
def test_delay_step_shifts_by_d(d):
    u = np.arange(1.0, 21.0)
    buf, pos = np.zeros(d), np.zeros(1, dtype=np.int64)
    out = np.array([delay_step(buf, pos, v) for v in u])
    ref = np.concatenate([np.zeros(d), u[: u.size - d]])
    assert np.array_equal(out, ref)


def test_delay_line_initial_value():
    buf, pos = DelayLine(0.002, FS).new_state(u0=1.5)
    assert [delay_step(buf, pos, 0.0) for _ in range(5)] == [1.5, 1.5, 1.5, 1.5, 0.0]


def test_output_and_update_split_equals_step():
    g = DiscreteLTI(actuator_tf(), FS)
    x1, x2 = g.new_state(), g.new_state()
    u = np.sin(np.arange(50) * 0.3)
    for v in u:
        y1 = lti_step(g.A, g.B, g.C, g.D, x1, v)
        y2 = lti_output(g.C, g.D, x2, v)
        lti_update(g.A, g.B, x2, v)
        assert y1 == y2
    assert np.array_equal(x1, x2)
