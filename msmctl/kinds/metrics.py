"""Metrics of runs: tracking MSE/RMSE/energy (eq. 5.1) and identification validation."""

from __future__ import annotations

import numpy as np


def tracking_metrics(
    t: np.ndarray,
    r: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    fs: float,
    window: tuple[float, float] | None,
) -> dict[str, float]:
    """MSE (m^2), RMSE (m), max |error| (m) of ``r - x`` over ``window``; energy (A^2 s).

    The window is closed, ``t0 <= t <= t1`` (the thesis's [46, 48] s); ``None`` means the
    whole run. Energy is eq. 5.1, ``sum u^2 / fs`` over every sample.
    """
    t0, t1 = (
        (float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0)
        if window is None
        else window
    )
    sel = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    out = {
        "window_t0_s": float(t0),
        "window_t1_s": float(t1),
        "window_samples": int(sel.sum()),
        "energy_A2s": float(np.sum(u * u) / fs),
    }
    if sel.any():
        e = r[sel] - x[sel]
        mse = float(np.mean(e * e))
        out.update(mse_m2=mse, rmse_m=float(np.sqrt(mse)), max_abs_error_m=float(np.max(np.abs(e))))
    else:
        out.update(mse_m2=float("nan"), rmse_m=float("nan"), max_abs_error_m=float("nan"))
    return out


def validate(identified, true_model, u_val: np.ndarray) -> dict[str, float]:
    """Compare an identified model with the true hysteresis on a held-out input.

    Both models are reset and driven by ``u_val``; no dynamics, no noise.

    Returns
    -------
    dict
        ``val_rmse`` (output units), ``val_nrmse`` (RMSE / peak-to-peak of the true output),
        ``val_rmse_m`` (the same as ``val_rmse``, named for models in metres),
        ``val_max_abs`` and ``val_p2p``.
    """
    u = np.ascontiguousarray(u_val, dtype=np.float64)
    true_model.reset()
    return validate_output(identified, u, true_model.apply(u))


def validate_output(identified, u_val: np.ndarray, y_true: np.ndarray) -> dict[str, float]:
    """:func:`validate` against the true hysteresis output ``y_true`` on ``u_val`` itself
    (as a simulated target reports it), the identified model reset first."""
    identified.reset()
    err = identified.apply(np.ascontiguousarray(u_val, dtype=np.float64)) - y_true
    rmse = float(np.sqrt(np.mean(err**2)))
    p2p = float(np.ptp(y_true))
    return {
        "val_rmse": rmse,
        "val_nrmse": rmse / p2p if p2p > 0 else float("nan"),
        "val_rmse_m": rmse,
        "val_max_abs": float(np.max(np.abs(err))),
        "val_p2p": p2p,
    }


def validation_metrics(model, true, u_val, units: str) -> dict[str, float]:
    v = validate(model, true, u_val)
    if units != "m":  # a unit-scale model: no metres to report
        v.pop("val_rmse_m")
    return v
