"""Krasnosel'skii-Pokrovskii model: zero width is the relay, limits, ramps, staircase fit."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from naive import naive_kp, naive_preisach

from msmctl.blocks.hysteresis import KP, PiecewiseActuator, Preisach
from msmctl.blocks.hysteresis._kernels import KIND_KP

UM = 1e-6


@settings(max_examples=80, deadline=None)
@given(
    pairs=st.lists(
        st.tuples(st.sampled_from([0.5, 1.0, 2.2, 3.0]), st.sampled_from([0.5, 1.5, 3.0])),
        min_size=1,
        max_size=6,
    ),
    seed=st.integers(0, 2**16),
    picks=st.lists(st.integers(0, 100), min_size=1, max_size=40),
)
def test_zero_width_is_the_relay(pairs, seed, picks):
    alpha = np.array([max(p) for p in pairs])
    beta = np.array([min(p) for p in pairs])
    w = np.random.default_rng(seed).uniform(-1, 1, alpha.size)
    # inputs on and off the thresholds, including alpha == beta == x
    pool = np.concatenate([alpha, beta, [0.0, 0.7, 1.2, 2.6, 3.5]])
    u = pool[np.array(picks) % pool.size]
    kp = KP(alpha, beta, w, np.zeros(alpha.size), offset=0.3)
    relay = Preisach(alpha, beta, w, offset=0.3, evaluator="relay")
    y = kp.apply(u)
    np.testing.assert_allclose(y, relay.apply(u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(y, naive_preisach(alpha, beta, w, u, offset=0.3), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(kp.state, relay.state)


def test_single_operator_ramps_and_limits():
    kp = KP([3.0], [1.0], [0.5], [0.4], offset=1.0)
    # rising from -1: ramp from 2.6 to 3.0
    u = np.array([0.0, 2.6, 2.7, 2.8, 3.0, 4.0])
    np.testing.assert_allclose(
        kp.apply(u), 1.0 + 0.5 * np.array([-1, -1, -0.5, 0, 1, 1]), atol=1e-12
    )
    # falling from +1: flat to 1.4, ramp down to 1.0
    u = np.array([2.0, 1.4, 1.3, 1.2, 1.0, -5.0])
    np.testing.assert_allclose(
        kp.apply(u), 1.0 + 0.5 * np.array([1, 1, 0.5, 0, -1, -1]), atol=1e-12
    )
    # an inner reversal on the rising ramp holds the output until the ramp is met again
    kp.reset()
    y = kp.apply([2.8, 2.0, 2.7, 2.8, 2.9])
    np.testing.assert_allclose(y, 1.0 + 0.5 * np.array([0, 0, 0, 0, 0.5]), atol=1e-12)
    assert kp.kind == KIND_KP and kp.size == 1


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_matches_naive_and_stays_in_limits(seed):
    rng = np.random.default_rng(seed)
    m = 4
    beta = rng.uniform(0, 3, m)
    widths = rng.uniform(0, 1, m) * (rng.random(m) > 0.3)
    alpha = beta + widths + rng.uniform(0, 2, m)
    w = rng.uniform(-1, 1, m)
    kp = KP(alpha, beta, w, widths, offset=0.2)
    u = np.concatenate([rng.uniform(-1, 6, 150), alpha, beta, alpha - widths / 2])
    y = kp.apply(u)
    np.testing.assert_allclose(y, naive_kp(alpha, beta, w, widths, u, offset=0.2), atol=1e-12)
    bound = np.abs(w).sum()
    assert np.all(np.abs(y - 0.2) <= bound + 1e-12)
    assert np.all(np.abs(kp.state) <= 1.0)
    # saturation: above every alpha all +1, below every beta all -1
    assert kp.apply([10.0])[0] == pytest.approx(0.2 + w.sum(), abs=1e-12)
    assert kp.apply([-10.0])[0] == pytest.approx(0.2 - w.sum(), abs=1e-12)


def test_rate_independence_and_state():
    kp = KP.actuator_staircase()
    knots = [0.0, 5.0, 2.0, 4.0, 1.0, 3.6, 0.0]
    fine = np.concatenate([np.linspace(a, b, 401)[:-1] for a, b in pairwise(knots)])
    coarse = fine[::8].copy()
    yf = kp.apply(fine)
    kp.reset()
    np.testing.assert_allclose(kp.apply(coarse), yf[::8], rtol=0, atol=1e-15)
    kp.reset()
    np.testing.assert_array_equal(np.concatenate([kp.apply(fine[:77]), kp.apply(fine[77:])]), yf)


def test_actuator_staircase_approximates_the_piecewise_model():
    kp = KP.actuator_staircase()
    assert kp.size == 3 and kp.to_vector().size == 12
    t = np.arange(20001) / 2000.0
    u = 5.0 * (1.0 - np.abs(0.2 * t - 1.0))  # 0.1 Hz triangle, 0..5..0 A
    y_kp, y_pw = kp.apply(u), PiecewiseActuator().apply(u)
    assert y_kp[0] == pytest.approx(0.0, abs=1e-15) and y_kp[10000] == pytest.approx(220 * UM)
    # plateaus within about 1 um, ramps within the width mismatch
    rising = np.arange(u.size) <= 10000
    for a, b, up in [(2.3, 3.3, True), (3.6, 4.6, True), (1.9, 3.0, False), (0.7, 1.6, False)]:
        sel = (u > a) & (u < b) & (rising == up)
        assert np.max(np.abs(y_kp[sel] - y_pw[sel])) < 1.5 * UM
    assert np.max(np.abs(y_kp - y_pw)) < 12 * UM


def test_vector_and_arrays_round_trip():
    kp = KP.actuator_staircase()
    v = kp.to_vector()
    kp2 = KP.from_vector(v, offset=kp.offset)
    u = np.linspace(0, 5, 300) ** 1.1 % 5
    np.testing.assert_array_equal(kp.apply(u), kp2.apply(u))
    np.testing.assert_array_equal(v[:3], kp.alpha)
    kp3 = KP.from_arrays(*kp.to_arrays())
    kp.reset()
    np.testing.assert_array_equal(kp.apply(u), kp3.apply(u))


def test_bad_input():
    with pytest.raises(ValueError, match="widths"):
        KP([3.0], [1.0], [1.0], [-0.1])
    with pytest.raises(ValueError, match="beta"):
        KP([3.0], [2.8], [1.0], [0.5])  # beta + width > alpha
    with pytest.raises(ValueError, match="weights"):
        KP([3.0, 4.0], [1.0, 2.0], [1.0], [0.1, 0.1])
    with pytest.raises(ValueError, match="alpha"):
        KP([np.nan], [1.0], [1.0], [0.1])
    with pytest.raises(ValueError, match="v:"):
        KP.from_vector(np.ones(7))
    with pytest.raises(ValueError, match="u:"):
        KP.actuator_staircase().apply([np.inf])
