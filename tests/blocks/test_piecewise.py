"""The actuator's staircase hysteresis (Appendix B.2): levels, thresholds, flat inner loops."""

from __future__ import annotations

import numpy as np
import pytest
from naive import naive_piecewise

from msmctl.blocks.hysteresis import PiecewiseActuator
from msmctl.blocks.hysteresis._kernels import KIND_PIECEWISE

UM = 1e-6
FS = 2000.0


def _triangle(f=0.1, amp=5.0, fs=FS):
    """One period 0 -> amp -> 0 of a triangle, sampled at fs."""
    t = np.arange(int(round(fs / f)) + 1) / fs
    return amp * (1.0 - np.abs(2.0 * f * t - 1.0))


def test_rising_levels():
    m = PiecewiseActuator()
    u = np.array([0.0, 2.0, 2.1, 2.13, 2.16, 3.0, 3.45, 3.475, 3.5, 4.0, 4.68, 4.77, 5.0])
    want = np.array([0, 0, 0, 34, 68, 68, 68, 105, 142, 142, 142, 220, 220]) * UM
    np.testing.assert_allclose(m.apply(u), want, rtol=0, atol=1e-12)
    assert m.kind == KIND_PIECEWISE and m.output_units == "m"


def test_falling_levels():
    m = PiecewiseActuator()
    m.apply([5.0])
    u = np.array([4.0, 3.18, 3.155, 3.13, 2.5, 1.8, 1.77, 1.74, 1.0, 0.55, 0.525, 0.5, 0.0])
    want = np.array([220, 220, 182, 144, 144, 144, 107, 70, 70, 70, 35, 0, 0]) * UM
    np.testing.assert_allclose(m.apply(u), want, rtol=0, atol=1e-12)


def test_envelopes_and_d_above_r():
    m = PiecewiseActuator()
    u = np.linspace(-1, 6, 7001)
    assert np.all(m.falling(u) >= m.rising(u))
    assert m.rising(5.0) == pytest.approx(220 * UM) and m.falling(0.0) == 0.0


def test_inner_loops_are_flat_and_reversal_holds():
    m = PiecewiseActuator()
    m.apply(np.linspace(0, 3.0, 301))  # on the first plateau of the rising curve
    y = m.apply(np.concatenate([np.linspace(3.0, 0.8, 200), np.linspace(0.8, 3.4, 200)]))
    np.testing.assert_array_equal(y, 68 * UM)
    m.reset()
    m.apply(np.linspace(0, 5.0, 501))
    y = m.apply(np.concatenate([np.linspace(5.0, 2.0, 300), np.linspace(2.0, 4.6, 300)]))
    # falls along D to the 144 um plateau, then rises flat until R catches up
    assert y[299] == pytest.approx(144 * UM)
    np.testing.assert_array_equal(y[299:], y[299])
    # a small reversal on a ramp holds the output
    m.reset()
    y = m.apply([0.0, 2.13, 2.12, 2.11, 2.13, 2.14])
    np.testing.assert_allclose(y, np.array([0, 34, 34, 34, 34, 45.333333333333]) * UM, atol=1e-15)


def test_triangle_0p1hz_5a():
    u = _triangle()
    m = PiecewiseActuator()
    y = m.apply(u)
    np.testing.assert_allclose(y, naive_piecewise(m.rise_u, m.rise_y, m.fall_u, m.fall_y, u))
    du = 5.0 / (FS / 0.1 / 2)  # input step per sample
    top = int(np.argmax(u))
    up_u, up_y = u[: top + 1], y[: top + 1]
    dn_u, dn_y = u[top:], y[top:]
    assert y[0] == 0.0 and y[top] == pytest.approx(220 * UM) and y[-1] == 0.0
    # rising: leaves each level at the ramp start, reaches the next at the ramp end
    for start, end, lo, hi in [(2.1, 2.16, 0, 68), (3.45, 3.5, 68, 142), (4.68, 4.77, 142, 220)]:
        assert up_u[np.argmax(up_y > lo * UM + 1e-12)] == pytest.approx(start, abs=1.01 * du)
        assert up_u[np.argmax(up_y >= hi * UM - 1e-12)] == pytest.approx(end, abs=1.01 * du)
    for start, end, hi, lo in [(3.18, 3.13, 220, 144), (1.8, 1.74, 144, 70), (0.55, 0.5, 70, 0)]:
        assert dn_u[np.argmax(dn_y < hi * UM - 1e-12)] == pytest.approx(start, abs=1.01 * du)
        assert dn_u[np.argmax(dn_y <= lo * UM + 1e-12)] == pytest.approx(end, abs=1.01 * du)
    # the plateaus in between
    for a, b, level in [(2.2, 3.4, 68), (3.55, 4.6, 142)]:
        sel = (up_u > a) & (up_u < b)
        np.testing.assert_allclose(up_y[sel], level * UM, rtol=0, atol=1e-15)
    for a, b, level in [(1.85, 3.1, 144), (0.6, 1.7, 70)]:
        sel = (dn_u > a) & (dn_u < b)
        np.testing.assert_allclose(dn_y[sel], level * UM, rtol=0, atol=1e-15)


def test_rate_independence_and_state():
    m = PiecewiseActuator()
    # the same path (reversals at multiples of 10 samples) at 2 kHz and at 200 Hz
    fine = np.concatenate([_triangle(), _triangle(amp=3.3)[1:]])
    coarse = fine[::10].copy()
    yc = m.apply(coarse)
    m.reset()
    yf = m.apply(fine)
    np.testing.assert_allclose(yf[::10], yc, rtol=0, atol=1e-15)
    m.reset()
    parts = np.concatenate([m.apply(fine[:1234]), m.apply(fine[1234:])])
    np.testing.assert_array_equal(parts, yf)
    assert m.output == yf[-1]


def test_custom_and_round_trip():
    m = PiecewiseActuator(
        rise_thresholds=(1.0, 2.0),
        rise_levels=(1e-4,),
        fall_thresholds=(0.5, 1.0),
        fall_levels=(1e-4,),
    )
    np.testing.assert_allclose(m.apply([1.5, 2.0, 0.75, 0.0]), [5e-5, 1e-4, 5e-5, 0.0], atol=1e-18)
    d = PiecewiseActuator()
    d2 = PiecewiseActuator.from_arrays(*d.to_arrays())
    u = _triangle(fs=500.0)
    np.testing.assert_array_equal(d.apply(u), d2.apply(u))


def test_bad_input():
    with pytest.raises(ValueError, match="rise_thresholds"):
        PiecewiseActuator(rise_thresholds=(2.1, 2.16, 3.5, 3.45, 4.68, 4.77))
    with pytest.raises(ValueError, match="rise_thresholds"):
        PiecewiseActuator(rise_thresholds=(2.1, 2.16))
    with pytest.raises(ValueError, match="fall_levels"):
        PiecewiseActuator(fall_levels=(70e-6, 60e-6, 220e-6))
    with pytest.raises(ValueError, match="fall_thresholds"):  # D below R
        PiecewiseActuator(fall_thresholds=(2.5, 2.55, 2.74, 2.8, 3.13, 3.18))
    with pytest.raises(ValueError, match="u:"):
        PiecewiseActuator().apply([1.0, np.nan])
