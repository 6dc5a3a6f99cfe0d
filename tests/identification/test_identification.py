"""Identification: recursive (plain and through the sensor path), NNLS and KP fits."""

from __future__ import annotations

import numpy as np
import pytest
from naive import naive_filter, naive_preisach, naive_recursive_identify, naive_relays

from msmctl.blocks.hysteresis import KP, Preisach
from msmctl.blocks.hysteresis.preisach import grid_thresholds
from msmctl.build import make_path
from msmctl.identification import (
    FilteredPreisachIdentifier,
    KPFit,
    LinearPath,
    PreisachNNLS,
    RecursivePreisachIdentifier,
    RelayIndex,
    filtered_relay_regressors,
    relay_states,
)
from msmctl.identification.measurement import measure
from msmctl.identification.recursive import ident_step
from msmctl.identification.relays import switch_relays
from msmctl.kinds.metrics import validate

FS = 2000.0


def level_input(alpha, beta, n, rng, lo=0.0, hi=5.0):
    """Random input over the cells between distinct thresholds (and both saturations), so
    every relay combination the Preisach plane allows is visited."""
    lv = np.unique(np.round(np.concatenate([alpha, beta]), 9))
    levels = np.concatenate([[lo], 0.5 * (lv[:-1] + lv[1:]), [hi]])
    return rng.choice(levels, n)


@pytest.fixture()
def small():
    rng = np.random.default_rng(7)
    model = Preisach.grid(5, 0.001, 4.99, density="random", seed=3)
    return model, rng


def test_range_scan_switching_matches_naive_relays():
    rng = np.random.default_rng(0)
    a, b = grid_thresholds(7, 0.001, 4.99)
    # exact thresholds, repeats and continuous values
    u = np.concatenate(
        [
            rng.uniform(-0.5, 5.5, 300),
            rng.choice(np.concatenate([a, b]), 300),
            np.repeat(rng.uniform(0, 5, 50), 3),
        ]
    )
    rng.shuffle(u)
    ref = naive_relays(a, b, u)
    idx = RelayIndex(a, b)
    state = -np.ones(a.size)
    ib = np.zeros(a.size, dtype=np.int64)
    sg = np.zeros(a.size)
    prev = u[0]
    for k, x in enumerate(u):
        before = state.copy()
        n = switch_relays(*idx.arrays(), state, prev, x, k == 0, ib, sg)
        prev = x
        np.testing.assert_array_equal(state, ref[k])
        changed = np.flatnonzero(state != before)
        assert sorted(ib[:n].tolist()) == changed.tolist()
        np.testing.assert_array_equal(sg[:n], state[ib[:n]])
    np.testing.assert_array_equal(relay_states(a, b, u), ref.astype(np.int8))


def test_recursive_identifier_equals_naive_reference(small):
    model, rng = small
    u = rng.uniform(0.0, 5.0, 800)
    y = naive_preisach(model.alpha, model.beta, model.weights, u, offset=0.2)
    est = RecursivePreisachIdentifier(model.alpha, model.beta).fit(u, y)
    ref = naive_recursive_identify(model.alpha, model.beta, u, y)
    np.testing.assert_allclose(est.weights_, ref, rtol=0, atol=1e-13)


def test_recursive_converges_to_known_weights_n5(small):
    model, rng = small
    u = level_input(model.alpha, model.beta, 20000, rng)
    model.reset()
    y = 0.3 + model.apply(u)
    est = RecursivePreisachIdentifier(model.alpha, model.beta, true_weights=model.weights)
    est.fit(u, y)
    assert np.max(np.abs(est.weights_ - model.weights)) < 1e-6
    assert est.offset_ == pytest.approx(0.3, abs=1e-6)
    assert est.n_unswitched_ == 0
    # the weight error decreases and the differential error vanishes at the end
    assert est.weight_error_[-1] < 1e-3 * est.weight_error_[0]
    assert np.max(np.abs(est.diff_error_[-2000:])) < 1e-9


def test_partial_fit_equals_fit_and_kernel_step(small):
    model, rng = small
    u = rng.uniform(0.0, 5.0, 3000)
    model.reset()
    y = model.apply(u)
    whole = RecursivePreisachIdentifier(model.alpha, model.beta).fit(u, y)
    parts = RecursivePreisachIdentifier(model.alpha, model.beta)
    for chunk in np.array_split(np.arange(u.size), 7):
        parts.partial_fit(u[chunk], y[chunk])
    np.testing.assert_array_equal(whole.weights_, parts.weights_)
    np.testing.assert_array_equal(whole.diff_error_, parts.diff_error_)
    # the kernel-level step a closed-loop kernel would call
    k = RecursivePreisachIdentifier(model.alpha, model.beta)
    arr = k.kernel_arrays()
    for uk, yk in zip(u, y, strict=True):
        ident_step(*arr.values(), uk, yk)
    np.testing.assert_array_equal(k.weights_, whole.weights_)


def test_nnls_recovers_known_weights_and_counts_unswitched(small):
    model, rng = small
    u = level_input(model.alpha, model.beta, 3000, rng)
    model.reset()
    y = -0.1 + model.apply(u)
    est = PreisachNNLS(model.alpha, model.beta, step=1).fit(u, y)
    np.testing.assert_allclose(est.weights_, model.weights, atol=1e-9)
    assert est.offset_ == pytest.approx(-0.1, abs=1e-9)
    assert est.n_unswitched_ == 0
    # an input below 2.6 A never switches the relays with alpha above it
    u2 = np.clip(u, 0.0, 2.6)
    est2 = PreisachNNLS(model.alpha, model.beta, step=1).fit(u2, model.apply(u2))
    assert est2.n_unswitched_ == int(np.sum(model.alpha > 2.6))


def _naive_blocks(fs):
    from scipy.signal import ss2tf

    from msmctl.blocks.lti import DiscreteLTI, actuator_tf, sensor_filter_tf

    out = []
    for tf in (actuator_tf(normalised=True), sensor_filter_tf(10.0)):
        d = DiscreteLTI(tf, fs)
        b, a = ss2tf(d.A, d.B[:, None], d.C[None, :], np.array([[d.D]]))
        out.append((b[0], a))
    return out


def test_hammerstein_regressors_equal_filtering_the_model_output(small):
    model, rng = small
    u = np.clip(np.cumsum(rng.normal(0, 0.05, 4000)) + 2.5, 0, 5)
    path = make_path(FS, dynamics=True, filter_hz=10.0)
    phi = filtered_relay_regressors(model.alpha, model.beta, u, path)
    w = rng.uniform(0, 1, model.alpha.size)
    y_model = naive_preisach(model.alpha, model.beta, w, u, offset=0.0)
    ref = naive_filter(_naive_blocks(FS), 4, y_model)
    np.testing.assert_allclose(phi @ w, ref, rtol=0, atol=1e-9)
    # subsampled rows are the same rows
    phi5 = filtered_relay_regressors(model.alpha, model.beta, u, path, step=5)
    np.testing.assert_allclose(phi5, phi[::5], rtol=0, atol=1e-13)
    # and the simulated measurement chain agrees with the identifier's path
    m = Preisach(model.alpha, model.beta, w)
    np.testing.assert_allclose(
        measure(m, u, FS, dynamics=True, filter_hz=10.0)["y"], phi @ w, rtol=0, atol=1e-12
    )


def test_linear_path_validation():
    with pytest.raises(ValueError, match="delay"):
        LinearPath((), delay=-1)
    with pytest.raises(ValueError, match="path"):
        FilteredPreisachIdentifier([1.0], [0.0], path=None)


def test_filtered_identifier_converges_in_amplitude_where_naive_does_not(small):
    model, rng = small
    from msmctl.signals import smoothed_random, time_vector

    u = level_input(model.alpha, model.beta, 400, rng)
    u = np.repeat(u, 100)  # hold each level 50 ms: the filter sees every switch settle
    u = np.concatenate([u, smoothed_random(time_vector(FS, 20000), 0, 5, 0.2, 3.0, FS, rng)])
    meas = measure(model, u, FS, dynamics=True, filter_hz=10.0)
    path = make_path(FS, dynamics=True, filter_hz=10.0)
    good = FilteredPreisachIdentifier(
        model.alpha, model.beta, path, gain=0.5, true_weights=model.weights
    ).fit(u, meas["y"])
    naive = RecursivePreisachIdentifier(model.alpha, model.beta).fit(u, meas["y"])
    u_val = smoothed_random(time_vector(FS, 10000), 0, 5, 0.3, 2.0, FS, rng)
    v_good = validate(good.to_model(), model, u_val)
    v_naive = validate(naive.to_model(), model, u_val)
    assert v_good["val_nrmse"] < 0.01
    assert v_naive["val_nrmse"] > 0.1
    assert good.weight_error_[-1] < 0.05 * good.weight_error_[0]
    # amplitude: the identified loop spans the true one
    good_out = good.to_model().apply(u_val)
    model.reset()
    assert np.ptp(good_out) == pytest.approx(np.ptp(model.apply(u_val)), rel=0.02)


def test_identified_model_reloads_bit_identical(small):
    model, rng = small
    u = rng.uniform(0, 5, 2000)
    model.reset()
    est = RecursivePreisachIdentifier(model.alpha, model.beta).fit(u, model.apply(u))
    m = est.to_model()
    ds, attrs = m.to_arrays()
    m2 = Preisach.from_arrays(ds, attrs)
    m.reset()
    np.testing.assert_array_equal(m.apply(u), m2.apply(u))
    np.testing.assert_array_equal(m.apply(u[::-1]), m2.apply(u[::-1]))


def test_kp_fit_recovers_a_known_kp_model():
    true = KP(
        np.array([2.5, 4.2]),
        np.array([0.8, 2.9]),
        np.array([4e-5, 6e-5]),
        np.array([0.3, 0.2]),
        offset=1e-4,
    )
    t = np.arange(6000) / FS
    u = 2.5 - 2.5 * np.cos(2 * np.pi * 1.0 * t) * np.linspace(1.0, 0.6, t.size)
    true.reset()
    y = true.apply(u)
    start = KP(
        np.array([2.4, 4.1]),
        np.array([0.9, 3.0]),
        np.array([3e-5, 7e-5]),
        np.array([0.25, 0.25]),
        offset=1e-4,
    )
    fit = KPFit(start=start, step=5, max_nfev=300).fit(u, y)
    assert fit.cost_ < 1e-7
    np.testing.assert_allclose(fit.model_.alpha, true.alpha, atol=1e-3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"alpha": [1.0, 0.0], "beta": [0.0, 1.0]}, "alpha >= beta"),
        ({"alpha": [1.0], "beta": [0.0, 0.5]}, "beta"),
        ({"alpha": [1.0], "beta": [0.0], "gain": 0.0}, "gain"),
    ],
)
def test_bad_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RecursivePreisachIdentifier(**kwargs)


def test_bad_data_raise(small):
    model, _ = small
    est = RecursivePreisachIdentifier(model.alpha, model.beta)
    with pytest.raises(ValueError, match="u:"):
        est.fit([0.0, np.nan], [0.0, 0.0])
    with pytest.raises(ValueError, match="y:"):
        est.fit([0.0, 1.0], [0.0])


def test_nnls_merging_identical_histories_gives_the_same_fit(small):
    from msmctl.identification import relay_groups

    model, rng = small
    # a sine between 1.5 and 3.5 A: relays in the same cells share their histories
    t = np.arange(4000) / FS
    u = 2.5 - 1.0 * np.cos(2 * np.pi * 2.0 * t) * np.linspace(1.0, 0.3, t.size)
    model.reset()
    y = 0.2 + model.apply(u)
    rep, group, sw = relay_groups(model.alpha, model.beta, u)
    ref = naive_relays(model.alpha, model.beta, u)
    for i in range(model.alpha.size):  # each relay behaves as its group's representative
        np.testing.assert_array_equal(ref[:, i], ref[:, rep[group[i]]])
    assert rep.size < model.alpha.size
    a = PreisachNNLS(model.alpha, model.beta, step=1, merge=True).fit(u, y)
    b = PreisachNNLS(model.alpha, model.beta, step=1, merge=False).fit(u, y)
    assert a.n_columns_ < b.n_columns_ and a.n_unswitched_ == b.n_unswitched_
    np.testing.assert_allclose(a.predict(u), b.predict(u), rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.predict(u), y, rtol=0, atol=1e-9)


def test_refine_relays_keeps_the_mesh_and_adds_fine_patches_around_weighted_relays():
    from msmctl.identification import refine_relays

    alpha = np.array([3.0, 3.0, 2.0])
    beta = np.array([1.0, 2.0, 1.0])
    a, b = refine_relays(alpha, beta, np.array([1.0, 0.0, 0.0]), spacing=1.0, subdivisions=2)
    assert np.all(b <= a)
    mesh = {(3.0, 1.0), (3.0, 2.0), (2.0, 1.0)}
    # a 5x5 patch at 0.5 A around (3, 1) only: the other relays carry no weight
    patch = {(3.0 + i / 2, 1.0 + j / 2) for i in range(-2, 3) for j in range(-2, 3)}
    got = set(zip(a.tolist(), b.tolist(), strict=True))
    assert got == mesh | {(x, z) for x, z in patch if z <= x}


def test_refined_nnls_finds_off_mesh_thresholds_the_coarse_mesh_cannot():
    from msmctl.blocks.hysteresis import Preisach
    from msmctl.blocks.hysteresis.preisach import grid_thresholds
    from msmctl.identification import PreisachNNLS, RefinedPreisachNNLS

    # two relays whose thresholds lie between the nodes of a 6-node mesh on 0..5 A
    true = Preisach([3.3, 4.3], [1.1, 2.4], [0.6, 0.4])
    rng = np.random.default_rng(4)
    levels = rng.uniform(0.0, 5.0, 400)
    u = np.repeat(levels, 20)
    y = true.apply(u)
    a, b = grid_thresholds(6, 0.0, 5.0)
    coarse = PreisachNNLS(a, b, step=1).fit(u, y)
    fine = RefinedPreisachNNLS(a, b, step=1, subdivisions=10).fit(u, y)
    u_val = np.repeat(rng.uniform(0.0, 5.0, 200), 10)

    def err(est):
        m = est.to_model()
        true.reset()
        return np.sqrt(np.mean((m.apply(u_val) - true.apply(u_val)) ** 2))

    assert fine.n_relays > coarse.n_relays
    assert err(fine) < 0.1 * err(coarse)


def test_regressors_flushed_and_at_rest_skipped_are_bit_identical(small):
    # long holds: each relay's filter decays through the subnormals, then sits at rest
    model, rng = small
    lv = level_input(model.alpha, model.beta, 12, rng)
    u = np.repeat(lv, 3000)
    path = make_path(FS, dynamics=True, filter_hz=10.0)
    exact = filtered_relay_regressors(model.alpha, model.beta, u, path, step=3, flush=0.0)
    fast = filtered_relay_regressors(model.alpha, model.beta, u, path, step=3)
    assert exact.tobytes() == fast.tobytes()
    out = np.empty((exact.shape[1], exact.shape[0])).T  # any layout
    filtered_relay_regressors(model.alpha, model.beta, u, path, step=3, out=out)
    assert np.array_equal(out, exact)


def test_nnls_qr_reduction_solves_the_same_problem(small):
    model, rng = small
    u = np.clip(np.cumsum(rng.normal(0, 0.05, 6000)) + 2.5, 0, 5)
    path = make_path(FS, dynamics=True, filter_hz=10.0)
    y = measure(model, u, FS, dynamics=True, filter_hz=10.0, noise_std=1e-3, seed=2)["y"]
    fits = [
        PreisachNNLS(model.alpha, model.beta, path=path, step=5, solver=s).fit(u, y)
        for s in ("qr", "direct")
    ]
    np.testing.assert_allclose(fits[0].weights_, fits[1].weights_, rtol=0, atol=1e-9)
    assert fits[0].offset_ == pytest.approx(fits[1].offset_, abs=1e-9)
    assert fits[0].residual_rms_ == pytest.approx(fits[1].residual_rms_, rel=1e-9)
    with pytest.raises(ValueError, match="solver"):
        PreisachNNLS(model.alpha, model.beta, solver="lu")


def test_refined_nnls_reports_its_four_stages_and_fits_the_same():
    from msmctl.identification import RefinedPreisachNNLS
    from msmctl.kinds import EXPERIMENTS
    from msmctl.resources import resolve_spec_path
    from msmctl.spec import load_runs

    # the estimator: four stages in order, and the callback changes no weight
    alpha, beta = grid_thresholds(8, 0.001, 4.99)
    t = np.linspace(0.0, 40.0, 4000)
    u = np.clip(2.5 + 2.4 * np.sin(t) * np.linspace(0.2, 1.0, t.size), 0.0, 5.0)
    y = naive_relays(alpha, beta, u) @ np.random.default_rng(0).random(alpha.size)
    heard: list[tuple[int, int]] = []
    quiet = RefinedPreisachNNLS(alpha, beta, step=5).fit(u, y)
    told = RefinedPreisachNNLS(alpha, beta, step=5).fit(u, y, lambda d, n: heard.append((d, n)))
    assert heard == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert np.array_equal(quiet.weights_, told.weights_)
    # the run: the Fig. 4.8 refined fit (shortened) reports them before validation
    run = next(
        iter(
            load_runs(
                resolve_spec_path("experiments/thesis/fig4_8_actuator.yaml"),
                [
                    "sim.duration=4",
                    "validation.duration=1",
                    "identifier.mesh.n=6",
                    "grid={identifier: [{method: nnls, refine: 2, step: 20, mesh: {n: 6}}]}",
                ],
            )
        )
    )
    seen: list[tuple[int, int]] = []
    EXPERIMENTS[run.spec.kind](run.spec, progress=lambda d, n: seen.append((d, n)))
    assert seen == [(1, 5), (2, 5), (3, 5), (4, 5), (4, 5), (1, 1)]


def test_bvls_gives_the_same_weights_on_any_blas_thread_count():
    # a reproduce run (pool workers, one BLAS thread) and a plain run (two) must store the
    # same model; unguarded, this 8000 x 400 problem differs in the last bits between one
    # and two OpenBLAS threads on a 2-core machine (measured), as the refined fit did
    from threadpoolctl import threadpool_limits

    from msmctl.identification.nnls import _bvls

    rng = np.random.default_rng(0)
    m, k = 8000, 400
    A = rng.standard_normal((m, k))
    x_true = np.abs(rng.standard_normal(k)) * (rng.random(k) < 0.3)
    X = np.asfortranarray(np.column_stack([A, A @ x_true + 0.1 * rng.standard_normal(m)]))
    lb, ub = np.zeros(k), np.full(k, np.inf)
    xs = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            xs.append(_bvls(X.copy(order="F"), lb, ub, "direct")[0])
    assert xs[0].tobytes() == xs[1].tobytes()
    assert np.max(np.abs(xs[0] - x_true)) < 0.05  # and it solves the problem
