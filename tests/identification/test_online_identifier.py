"""The online recursive NNLS identifier through the measurement path (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest

from msmctl.blocks.hysteresis import Preisach
from msmctl.build import make_path, mesh_thresholds
from msmctl.identification import (
    LinearPath,
    RecursiveNNLSIdentifier,
    filtered_relay_regressors,
)
from msmctl.identification.measurement import fig4_8_inputs, validation_input
from msmctl.kinds.identify import identify
from msmctl.kinds.metrics import validate
from msmctl.resources import experiments_dir
from msmctl.spec.compose import load_runs


def test_normal_equations_match_the_explicit_regression():
    # the lazily accumulated normal equations equal Phi^T Phi and Phi^T y of the
    # filtered on-state regressors, row for row
    fs = 2000.0
    rng = np.random.default_rng(0)
    a, b = mesh_thresholds({"n": 8})
    u = np.clip(np.cumsum(rng.normal(0, 0.05, 3000)) + 2.5, 0, 5)
    y = rng.normal(0, 1, u.size)
    path = make_path(fs, True, 10.0)
    est = RecursiveNNLSIdentifier(a, b, path, step=5, cd_steps=0, tol=1e-14).fit(u, y)
    R, rhs = est.normal_equations()
    phi = 0.5 * (filtered_relay_regressors(a, b, u, path) + path.dc_gain())
    X = np.column_stack([phi, np.full(u.size, path.dc_gain())])[::5]
    assert np.allclose(R, X.T @ X, rtol=1e-9, atol=1e-6)
    assert np.allclose(rhs, X.T @ y[::5], rtol=1e-9, atol=1e-6)


def _fir_from_rest(a, x):
    """FIR ``a`` along axis 0 of ``x``, the signal resting at its first row before."""
    pad = np.concatenate([np.repeat(x[:1], a.size - 1, axis=0), x])
    return sum(a[m] * pad[a.size - 1 - m : pad.shape[0] - m] for m in range(a.size))


def test_whitened_normal_equations_match_the_explicit_regression():
    # prefilter "sensor": F's denominator times a sum over each row's samples, applied to
    # the measurement and to the on-state regressors through the path alike
    fs = 2000.0
    rng = np.random.default_rng(1)
    a, b = mesh_thresholds({"n": 8})
    u = np.clip(np.cumsum(rng.normal(0, 0.05, 3000)) + 2.5, 0, 5)
    y = rng.normal(0, 1, u.size)
    path = make_path(fs, True, 10.0)
    assert path.noise_whitener.size == 3  # F is second order
    est = RecursiveNNLSIdentifier(
        a, b, path, step=5, cd_steps=0, tol=1e-14, prefilter="sensor"
    ).fit(u, y)
    pre = np.convolve(path.noise_whitener, np.ones(5))
    np.testing.assert_array_equal(est.prefilter, pre)
    R, rhs = est.normal_equations()
    phi = 0.5 * (filtered_relay_regressors(a, b, u, path) + path.dc_gain())
    X = np.column_stack([_fir_from_rest(pre, phi), np.full(u.size, pre.sum() * path.dc_gain())])[
        ::5
    ]
    yw = _fir_from_rest(pre, y)[::5]
    assert np.allclose(R, X.T @ X, rtol=1e-8, atol=1e-9 * np.abs(R).max())
    assert np.allclose(rhs, X.T @ yw, rtol=1e-8, atol=1e-9 * np.abs(rhs).max())


def test_fig4_8_online_data_is_fig4_8_actuator_data():
    # same plant, sensor, excitation and validation as the offline Fig. 4.8 spec
    d = experiments_dir() / "thesis"
    on = load_runs(d / "fig4_8_online.yaml")[0].spec
    off = load_runs(d / "fig4_8_actuator.yaml")[0].spec
    for key in ("seed", "sim", "model", "plant", "sensor", "excitation", "validation"):
        assert getattr(on, key) == getattr(off, key), key
    assert on.identifier.method == "rls"


def test_fig4_8_online_val_rmse_below_5um():
    """Fig. 4.8 data (noise and filter on): measured 4.80 um on the held-out input."""
    from msmctl.kinds.identification import run_identification_spec

    spec = load_runs(experiments_dir() / "thesis" / "fig4_8_online.yaml")[0].spec
    res = run_identification_spec(spec)
    assert res.metrics["val_rmse_m"] <= 5e-6
    assert res.metrics["n_relays"] > 630  # refined online


@pytest.mark.parametrize("refine", [None])
def test_hidden_gaussian_n50_on_n35_mesh(refine):
    """A Gaussian-density n = 50 plant (not on the n = 35 mesh), G + delay + laser noise +
    10 Hz filter, 20 s triangle + 30 s random: measured val_nrmse 0.016."""
    fs = 2000.0
    true = Preisach.grid(50, 0.001, 4.99, density="gaussian")
    u = fig4_8_inputs(fs, 3, 30.0)["rich"]
    res = identify(
        true,
        u,
        fs,
        {"method": "rls", "mesh": {"n": 35}, "refine": refine},
        dynamics=True,
        noise_std=8e-6,
        filter_hz=10.0,
        seed=11,
    )
    m = validate(res["model"], true, validation_input(u, fs, 20.0))
    assert m["val_nrmse"] < 0.02


def test_online_is_causal_and_partial_fit_continues():
    fs = 2000.0
    true = Preisach.grid(20, 0.001, 4.99, density="gaussian")
    u = fig4_8_inputs(fs, 1, 10.0)["rich"]
    y = true.apply(u)
    a, b = mesh_thresholds({"n": 20})
    path = LinearPath()  # no dynamics, no filter
    whole = RecursiveNNLSIdentifier(a, b, path).fit(u, y)
    parts = RecursiveNNLSIdentifier(a, b, path).fit(u[:7001], y[:7001])
    w_mid = parts.weights_.copy()
    parts.partial_fit(u[7001:], y[7001:])
    assert np.array_equal(whole.weights_, parts.weights_)
    assert not np.array_equal(w_mid, parts.weights_)
    assert np.all(whole.weights_ >= 0)
    m = validate(whole.to_model(), true, validation_input(u, fs, 10.0))
    assert m["val_nrmse"] < 0.02
