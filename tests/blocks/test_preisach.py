"""Preisach model: relay rule, fast evaluator vs relay loop vs naive Python, and the
Preisach properties (wiping out, congruency, rate independence)."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from naive import naive_preisach, naive_relays

from msmctl._numba import njit
from msmctl.blocks.hysteresis import KP, PiecewiseActuator, Preisach
from msmctl.blocks.hysteresis._kernels import (
    KIND_PREISACH_FAST,
    KIND_PREISACH_RELAY,
    hyst_step,
    relay_step,
)

TOL = 1e-12


def _pair(n=8, density="random", seed=0, **kw):
    fast = Preisach.grid(n=n, density=density, seed=seed, evaluator="fast", **kw)
    relay = Preisach.grid(n=n, density=density, seed=seed, evaluator="relay", **kw)
    return fast, relay


def _inputs(draw, thresholds, size):
    """Inputs mixing exact thresholds, their float neighbours, repeats and random values."""
    th = np.asarray(thresholds)
    lo, hi = float(th.min()), float(th.max())
    exact = st.sampled_from(th.tolist())
    near = exact.map(lambda t: float(np.nextafter(t, np.inf)))
    below = exact.map(lambda t: float(np.nextafter(t, -np.inf)))
    free = st.floats(lo - 1.0, hi + 1.0, allow_nan=False)
    xs = draw(st.lists(st.one_of(exact, near, below, free), min_size=1, max_size=size))
    reps = draw(st.lists(st.integers(1, 3), min_size=len(xs), max_size=len(xs)))
    return np.repeat(np.array(xs), reps)


# --- relay rule -----------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.float64, np.int8])
def test_relay_rule_at_and_around_thresholds(dtype):
    a, b = 3.0, 1.0
    alpha, beta = np.array([a]), np.array([b])
    cases = [
        # (start state, input, expected)
        (-1, np.nextafter(a, -np.inf), -1),
        (-1, a, 1),  # x >= alpha switches up, at equality
        (1, np.nextafter(b, np.inf), 1),
        (1, b, -1),  # x <= beta switches down, at equality
        (1, 2.0, 1),  # in between: keep
        (-1, 2.0, -1),
        (1, -10.0, -1),
        (-1, 10.0, 1),
    ]
    for s0, x, want in cases:
        state = np.array([s0], dtype=dtype)
        relay_step(alpha, beta, state, float(x))
        assert state[0] == want, (s0, x)
    # alpha == beta == x: the down test comes first (min outermost in eq. 2.14)
    state = np.array([1], dtype=dtype)
    relay_step(np.array([2.0]), np.array([2.0]), state, 2.0)
    assert state[0] == -1


def test_relay_step_matches_naive_on_a_random_set():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 5, (2, 40))
    alpha, beta = pts.max(axis=0), pts.min(axis=0)
    u = np.concatenate([rng.uniform(-0.5, 5.5, 200), alpha[:20], beta[:20]])
    state = -np.ones(40)
    want = naive_relays(alpha, beta, u)
    for k, x in enumerate(u):
        relay_step(alpha, beta, state, x)
        np.testing.assert_array_equal(state, want[k])


# --- evaluators agree -----------------------------------------------------------------------
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(1, 12),
    density=st.sampled_from(["uniform", "random", "gaussian"]),
    seed=st.integers(0, 2**16),
    lo=st.sampled_from([0.001, 0.0, -1.3]),
    hi=st.sampled_from([4.99, 5.0, 0.7]),
    data=st.data(),
)
def test_fast_matches_relay_loop_on_grids(n, density, seed, lo, hi, data):
    fast, relay = _pair(n, density, seed, lo=lo, hi=hi)
    u = _inputs(data.draw, np.concatenate([fast.alpha, fast.beta]), 60)
    yf, yr = fast.apply(u), relay.apply(u)
    np.testing.assert_allclose(yf, yr, rtol=0, atol=TOL)
    np.testing.assert_array_equal(fast.state, relay.state)


@settings(max_examples=100, deadline=None)
@given(
    pairs=st.lists(
        # unevenly spaced values, so the rank search takes the binary-search path
        st.tuples(
            st.sampled_from([0.5, 1.0, 1.7, 2.0, 3.1]), st.sampled_from([0.5, 0.9, 2.5, 3.1])
        ),
        min_size=1,
        max_size=15,
    ),
    seed=st.integers(0, 2**16),
    data=st.data(),
)
def test_fast_matches_naive_on_any_relay_set(pairs, seed, data):
    # non-grid sets with duplicate relays, shared thresholds and alpha == beta
    alpha = np.array([max(p) for p in pairs])
    beta = np.array([min(p) for p in pairs])
    w = np.random.default_rng(seed).normal(size=alpha.size)  # signed weights are fine
    m = Preisach(alpha, beta, w, scale=2.5, offset=-0.25)
    assert m.evaluator == "fast"
    u = _inputs(data.draw, np.concatenate([alpha, beta]), 40)
    want = naive_preisach(alpha, beta, w, u, scale=2.5, offset=-0.25)
    np.testing.assert_allclose(m.apply(u), want, rtol=0, atol=TOL)
    np.testing.assert_array_equal(m.state, naive_relays(alpha, beta, u)[-1])


def test_relay_loop_matches_naive_with_given_state():
    rng = np.random.default_rng(5)
    m0 = Preisach.grid(n=6, density="random", seed=1)
    s0 = rng.choice([-1.0, 1.0], m0.alpha.size)
    m = Preisach(m0.alpha, m0.beta, m0.weights, state=s0)
    assert m.evaluator == "relay"
    u = rng.uniform(-1, 6, 100)
    want = naive_preisach(m0.alpha, m0.beta, m0.weights, u, state=s0)
    np.testing.assert_allclose(m.apply(u), want, rtol=0, atol=TOL)
    np.testing.assert_array_equal(m.state, naive_relays(m0.alpha, m0.beta, u, s0)[-1])


def test_large_grid_fast_matches_relay_and_plain_sum():
    fast, relay = _pair(n=60, density="random", seed=2)
    rng = np.random.default_rng(0)
    u = np.concatenate([rng.uniform(0, 5, 300), 2.5 + 2.5 * np.sin(np.linspace(0, 20, 500))])
    yf = fast.apply(u)
    np.testing.assert_allclose(yf, relay.apply(u), rtol=0, atol=TOL)
    # with scale 1 and offset 0 the output is the plain sum over relays
    np.testing.assert_allclose(yf[-1], fast.weights @ fast.state, rtol=0, atol=TOL)


# --- Preisach properties --------------------------------------------------------------------
@pytest.mark.parametrize("evaluator", ["fast", "relay"])
def test_wiping_out(evaluator):
    m = Preisach.grid(n=20, density="random", seed=4, evaluator=evaluator)
    # the inner loop (3, 2, 2.8, 2.2) is wiped out once the input exceeds 3 again
    y1 = m.apply([4.0, 1.0, 3.0, 2.0, 2.8, 2.2, 3.2, 1.7])
    st1 = m.state
    m.reset()
    y2 = m.apply([4.0, 1.0, 3.2, 1.7])
    assert y1[-1] == pytest.approx(y2[-1], abs=TOL)
    np.testing.assert_array_equal(st1, m.state)
    # a new global maximum erases every earlier history
    rng = np.random.default_rng(1)
    tail = np.array([4.6, 0.8, 3.3, 1.9, 2.7])
    m.reset()
    ya = m.apply(np.concatenate([rng.uniform(1, 4, 50), tail]))[-tail.size :]
    m.reset()
    yb = m.apply(np.concatenate([rng.uniform(0.5, 4.5, 50), tail]))[-tail.size :]
    np.testing.assert_allclose(ya, yb, rtol=0, atol=TOL)


@pytest.mark.parametrize("evaluator", ["fast", "relay"])
def test_congruency_of_minor_loops(evaluator):
    m = Preisach.grid(n=25, density="random", seed=7, evaluator=evaluator)
    loop = np.concatenate([np.linspace(1.0, 3.0, 41), np.linspace(3.0, 1.0, 41)[1:]])
    cycles = np.tile(loop, 2)
    y1 = m.apply(np.concatenate([[4.8, 0.2, 3.9], cycles]))[3:]
    m.reset()
    y2 = m.apply(np.concatenate([[4.2, 0.6, 3.5, 0.9], cycles]))[4:]
    # different histories put the loops at different heights ...
    assert abs(y1[0] - y2[0]) > 1e-3
    # ... but with the same extrema they have the same shape
    np.testing.assert_allclose(y1 - y1[0], y2 - y2[0], rtol=0, atol=TOL)


def _refine(u):
    """Insert the midpoint between neighbours: the same path sampled twice as fast."""
    fine = np.empty(2 * u.size - 1)
    fine[0::2] = u
    fine[1::2] = 0.5 * (u[:-1] + u[1:])
    return fine


@pytest.mark.parametrize("evaluator", ["fast", "relay"])
def test_rate_independence(evaluator):
    m = Preisach.grid(n=15, density="random", seed=9, evaluator=evaluator)
    knots = [0.0, 4.0, 1.0, 3.0, 2.0, 5.0, 0.5, 2.5]
    coarse = np.concatenate([np.linspace(a, b, 23)[:-1] for a, b in pairwise(knots)])
    fine = _refine(_refine(coarse))
    yc = m.apply(coarse)
    m.reset()
    yf = m.apply(fine)
    np.testing.assert_allclose(yf[::4], yc, rtol=0, atol=TOL)


@pytest.mark.parametrize("evaluator", ["fast", "relay"])
def test_state_carries_over_and_reset(evaluator):
    m = Preisach.grid(n=10, density="uniform", evaluator=evaluator)
    u = 2.5 + 2.4 * np.sin(np.linspace(0, 13, 400)) * np.linspace(1, 0.2, 400)
    whole = m.apply(u)
    m.reset()
    parts = np.concatenate([m.apply(u[:137]), m.apply(u[137:300]), m.apply(u[300:])])
    np.testing.assert_array_equal(whole, parts)
    m.reset()
    np.testing.assert_array_equal(m.state, -np.ones(m.alpha.size))
    np.testing.assert_array_equal(m.apply(u), whole)


def test_scale_offset_and_saturation():
    m = Preisach.grid(n=9, density="random", seed=1, scale=1e-4, offset=1.1e-4)
    y = m.apply([-1.0, 6.0, -1.0])
    np.testing.assert_allclose(y, [1e-5, 2.1e-4, 1e-5], rtol=0, atol=1e-18)


@pytest.mark.parametrize(
    "make",
    [
        lambda: Preisach.grid(n=17, density="random", seed=3),
        lambda: Preisach.grid(n=9, density="gaussian", evaluator="relay"),
        lambda: PiecewiseActuator(),
        lambda: KP.actuator_staircase(),
    ],
)
def test_hyst_step_inside_njit_with_two_instances(make):
    # the closed loop calls hyst_step per sample, on two instances with their own state;
    # apply() may use a fused loop: both must give the same bits
    @njit
    def run_two(kind, pf, pi, sf1, si1, sf2, si2, u, out1, out2):
        for j in range(u.shape[0]):
            out1[j] = hyst_step(kind, pf, pi, sf1, si1, u[j])
            out2[j] = hyst_step(kind, pf, pi, sf2, si2, 5.0 - u[j])

    m = make()
    rng = np.random.default_rng(8)
    u = np.concatenate([np.linspace(0, 5, 50), rng.uniform(0, 5, 300), [2.5] * 3])
    o1, o2 = np.empty(u.size), np.empty(u.size)
    sf1, si1 = m.initial_state()
    sf2, si2 = m.initial_state()
    run_two(m.kind, *m.kernel_params(), sf1, si1, sf2, si2, u, o1, o2)
    np.testing.assert_array_equal(o1, m.apply(u))
    np.testing.assert_array_equal(sf1, m.state_f)
    np.testing.assert_array_equal(si1, m.state_i)
    m.reset()
    np.testing.assert_array_equal(o2, m.apply(5.0 - u))


# --- construction ---------------------------------------------------------------------------
def test_grid_follows_appendix_a1():
    n, lo, hi = 4, 0.001, 4.99
    m = Preisach.grid(n=n, lo=lo, hi=hi, density="uniform")
    a, b = np.linspace(hi, lo, n), np.linspace(lo, hi, n)
    pairs = [(a[i], b[j]) for i in range(n) for j in range(n - i)]
    np.testing.assert_array_equal(m.alpha, [p[0] for p in pairs])
    np.testing.assert_array_equal(m.beta, [p[1] for p in pairs])
    assert (m.n, m.lo, m.hi, m.alpha.size) == (4, lo, hi, 10)
    assert m.kind == KIND_PREISACH_FAST
    np.testing.assert_allclose(m.weights, 0.1, rtol=1e-15)


def test_densities():
    r1 = Preisach.grid(n=35, density="random", seed=11)
    r2 = Preisach.grid(n=35, density="random", seed=11)
    np.testing.assert_array_equal(r1.weights, r2.weights)
    assert r1.weights.sum() == pytest.approx(1.0, abs=1e-12)
    # uniform in [1e-9, 1] before normalising: about uniform on [0, 2/L] after it
    assert r1.weights.min() > 0 and r1.weights.max() * 630 < 2.2
    assert np.std(r1.weights * 630) == pytest.approx(1 / np.sqrt(3), rel=0.1)
    assert not np.array_equal(r1.weights, Preisach.grid(n=35, seed=12).weights)
    g = Preisach.grid(n=21, density="gaussian", centre=(3.0, 1.5), width=0.4)
    assert g.weights.sum() == pytest.approx(1.0, abs=1e-12)
    i = int(np.argmax(g.weights))
    assert abs(g.alpha[i] - 3.0) < 0.25 and abs(g.beta[i] - 1.5) < 0.25
    w = np.arange(1.0, 16.0)
    e = Preisach.grid(n=5, density=w)
    np.testing.assert_array_equal(e.weights, w)


def test_evaluator_choice():
    m = Preisach.grid(n=3)
    assert m.evaluator == "fast"
    r = Preisach(m.alpha, m.beta, m.weights, evaluator="relay")
    assert r.kind == KIND_PREISACH_RELAY and r.n is None
    s = np.ones(m.alpha.size)
    assert Preisach(m.alpha, m.beta, m.weights, state=s).evaluator == "relay"
    with pytest.raises(ValueError, match="evaluator"):
        Preisach(m.alpha, m.beta, m.weights, state=s, evaluator="fast")
    with pytest.raises(ValueError, match="evaluator"):
        Preisach(m.alpha, m.beta, m.weights, evaluator="quick")


@pytest.mark.parametrize("evaluator", ["fast", "relay"])
def test_arrays_round_trip_bit_identical(evaluator):
    m = Preisach.grid(n=12, density="random", seed=5, scale=2e-4, offset=1e-4, evaluator=evaluator)
    u = np.random.default_rng(2).uniform(0, 5, 300)
    y = m.apply(u)
    ds, attrs = m.to_arrays()
    assert set(ds) == {"alpha", "beta", "weights", "state"}
    assert attrs["model"] == "preisach" and attrs["evaluator"] == evaluator
    m2 = Preisach.from_arrays(ds, attrs)
    assert (m2.n, m2.lo, m2.hi, m2.scale, m2.offset) == (12, 0.001, 4.99, 2e-4, 1e-4)
    np.testing.assert_array_equal(m2.apply(u), y)
    r = Preisach(m.alpha, m.beta, m.weights, evaluator="relay")
    m3 = Preisach.from_arrays(*r.to_arrays())
    assert m3.n is None and m3.lo is None


def test_bad_input_names_the_argument():
    m = Preisach.grid(n=4)
    a, b, w = m.alpha, m.beta, m.weights
    with pytest.raises(ValueError, match="beta"):
        Preisach([1.0, 2.0], [1.5, 2.5], [1.0, 1.0])
    with pytest.raises(ValueError, match="weights"):
        Preisach(a, b, w[:-1])
    with pytest.raises(ValueError, match="beta"):
        Preisach(a, b[:-1], w)
    with pytest.raises(ValueError, match="alpha"):
        Preisach([np.inf], [0.0], [1.0])
    with pytest.raises(ValueError, match="beta"):
        Preisach([1.0], [np.nan], [1.0])
    with pytest.raises(ValueError, match="state"):
        Preisach(a, b, w, state=np.zeros(a.size))
    for bad_n in (0, -3, 2.5):
        with pytest.raises(ValueError, match="n:"):
            Preisach.grid(n=bad_n)
    with pytest.raises(ValueError, match="lo, hi"):
        Preisach.grid(lo=3.0, hi=1.0)
    with pytest.raises(ValueError, match="density"):
        Preisach.grid(density="triangular")
    with pytest.raises(ValueError, match="density"):
        Preisach.grid(n=3, density=np.ones(5))
    with pytest.raises(ValueError, match="width"):
        Preisach.grid(n=3, density="gaussian", width=-1.0)
    for evaluator in ("fast", "relay"):
        mm = Preisach.grid(n=4, evaluator=evaluator)
        with pytest.raises(ValueError, match="u:"):
            mm.apply([1.0, np.nan])
        with pytest.raises(ValueError, match="u:"):
            mm.apply(np.ones((2, 2)))


def test_diagonal_rounding_is_accepted():
    # linspace(hi, lo) and linspace(lo, hi) differ by an ulp on the diagonal for some n
    m = Preisach.grid(n=8)
    assert np.any(m.beta > m.alpha)
    assert np.max(m.beta - m.alpha) < 1e-14


@pytest.mark.parametrize("density", ["random", "gaussian", "uniform"])
def test_fast_tables_built_in_place_equal_the_numpy_construction(density):
    # np.unique ranks, np.add.at, two cumsum, concatenate: the tables as first written
    m = Preisach.grid(40, density=density, seed=5)
    avals, ia = np.unique(m.alpha, return_inverse=True)
    bvals, ib = np.unique(m.beta, return_inverse=True)
    cell = np.zeros((avals.size + 1, bvals.size + 1))
    np.add.at(cell, (ia + 1, ib + 1), m.weights)
    table = cell.cumsum(axis=0).cumsum(axis=1)
    pf, _ = m.kernel_params()
    assert pf[5:].tobytes() == np.concatenate([table.ravel(), avals, bvals]).tobytes()
    assert np.array_equal(m._ranks[0], ia) and np.array_equal(m._ranks[1], ib)
    # the mesh is handed over without a copy, and stays read-only
    assert not (m.alpha.flags.writeable or m.beta.flags.writeable or m.weights.flags.writeable)


def test_relay_params_name_the_kernel_layout():
    # RelayParams is the one place that knows where the relay evaluator keeps its parts;
    # its views are the kernel's parameters, so a weight written there changes the output
    m = Preisach.grid(n=6, density="random", seed=2, scale=2.0, offset=0.5, evaluator="relay")
    p = m.relay_params()
    assert p.n == m.alpha.size and p.scale == 2.0 and p.offset == 0.5
    np.testing.assert_array_equal(p.alpha, m.alpha)
    np.testing.assert_array_equal(p.beta, m.beta)
    np.testing.assert_array_equal(p.weights, m.weights)
    pf = m.kernel_params()[0]
    assert p.weights_index == pf.size - m.alpha.size
    assert pf[p.offset_index] == 0.5
    u = np.linspace(0.0, 5.0, 40)
    y0 = m.apply(u)
    m.reset()
    p.weights[:] *= 3.0
    p.offset = 1.5
    np.testing.assert_allclose(m.apply(u), 1.5 + 3.0 * (y0 - 0.5), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="relay"):
        Preisach.grid(n=6, evaluator="fast").relay_params()
