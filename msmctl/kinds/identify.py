"""One identification: the identifier spec's estimator fitted to a measurement, and the
metrics every identification run records.

:func:`identify_measured` is what every source of a measurement (simulation, a recorded
file, the target) calls; :func:`identify` first simulates the measurement of a known model
(:func:`msmctl.identification.measurement.measure`). :func:`spec_chain`,
:func:`excitation_input` and :func:`current_limits` read the parts of an identification
spec the kind's phases share.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic import TypeAdapter

from msmctl.build import dynamics_tf, make_path
from msmctl.identification import LinearPath
from msmctl.identification.measurement import measure
from msmctl.safety import check_current_limits
from msmctl.signals import generate
from msmctl.spec.identifier import IdentifierSpec
from msmctl.spec.schema import IdentificationExperiment
from msmctl.thesis import ACTUATOR_DELAY_S

_IDENTIFIER: TypeAdapter = TypeAdapter(IdentifierSpec)
Progress = Callable[[int, int], None]


def as_identifier(identifier: IdentifierSpec | str | dict[str, Any]) -> IdentifierSpec:
    """An identifier spec from itself, a method name or a mapping of its settings."""
    if isinstance(identifier, str):
        identifier = {"method": identifier}
    return _IDENTIFIER.validate_python(identifier)


def identify(
    true_model: Any,
    excitation_u: np.ndarray,
    fs: float = 2000.0,
    identifier: IdentifierSpec | str | dict[str, Any] = "recursive",
    *,
    dynamics: bool = False,
    noise_std: float = 0.0,
    filter_hz: float | None = None,
    seed: int = 0,
    delay_s: float = ACTUATOR_DELAY_S,
    g_tf: Any = None,
    quantisation: float = 0.0,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Identify a hysteresis model from a simulated measurement of ``true_model``.

    Parameters
    ----------
    true_model : HysteresisModel
        The plant's hysteresis (its weights are used only for the weight-error history).
    excitation_u : array_like
        Input (A).
    fs : float
        Sampling rate (Hz).
    identifier : IdentifierSpec, str or dict
        The method and its settings (:mod:`msmctl.spec.identifier`); a name alone takes
        the method's defaults.
    dynamics, noise_std, filter_hz, seed, delay_s, g_tf, quantisation
        Measurement chain (see :func:`~msmctl.identification.measurement.measure`); the
        estimator's path is built from the same dynamics, delay and filter.
    progress : callable, optional
        ``progress(done, total)`` of the fit's stages.

    Returns
    -------
    dict
        ``signals`` (u, x_h, y, y_model, diff_error, weight_error), ``metrics``
        (n_relays, n_unswitched, model_rmse_on_excitation, ...), ``model`` (the identified
        HysteresisModel), ``estimator``.
    """
    ident = as_identifier(identifier)
    u = np.ascontiguousarray(excitation_u, dtype=np.float64)
    meas = measure(
        true_model,
        u,
        fs,
        dynamics=dynamics,
        noise_std=noise_std,
        filter_hz=filter_hz,
        seed=seed,
        delay_s=delay_s,
        g_tf=g_tf,
        quantisation=quantisation,
    )
    path = make_path(fs, dynamics, filter_hz, delay_s, g_tf)
    res = identify_measured(
        u,
        meas["y"],
        fs,
        ident,
        path=path,
        true_weights=_true_weights(true_model, ident),
        progress=progress,
    )
    res["signals"] = {"u": u, "x_h": meas["x_h"], **res["signals"]}
    res["metrics"]["model_rmse_on_excitation"] = float(
        np.sqrt(np.mean((res["signals"]["y_model"] - meas["x_h"]) ** 2))
    )
    return res


def _true_weights(true_model: Any, identifier: IdentifierSpec) -> np.ndarray | None:
    """The true model's weights (times its scale) where it is a Preisach model on the
    identifier's own mesh (for the weight-error history), else None."""
    mesh = getattr(identifier, "mesh", None)
    if (
        mesh is None
        or getattr(true_model, "alpha", None) is None
        or not hasattr(true_model, "weights")
    ):
        return None
    alpha, beta = mesh.thresholds()
    if np.array_equal(true_model.alpha, alpha) and np.array_equal(true_model.beta, beta):
        return np.asarray(true_model.weights) * float(getattr(true_model, "scale", 1.0))
    return None


def identify_measured(
    u: np.ndarray,
    y: np.ndarray,
    fs: float,
    identifier: IdentifierSpec | str | dict[str, Any] = "recursive",
    *,
    path: LinearPath | None = None,
    true_weights: np.ndarray | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Identify a hysteresis model from a measurement alone: current ``u`` (A) in,
    measurement ``y`` (m, or the model's units) out, through the known linear ``path``.

    Parameters
    ----------
    u, y : array_like
        Current (A) and measurement, one sample each per period.
    fs : float
        Sampling rate (Hz).
    identifier : IdentifierSpec, str or dict
        See :func:`identify`; its ``build(path, fs)`` makes the estimator.
    path : LinearPath or None
        What lies between the hysteresis and ``y`` (:func:`msmctl.build.make_path`).
    true_weights : numpy.ndarray, optional
        Known true weights on the mesh (simulation only), for ``weight_error``.
    progress : callable, optional
        See :func:`identify`.

    Returns
    -------
    dict
        ``signals`` (y, y_model = the identified model on ``u``, diff_error and
        weight_error where the estimator has them), ``metrics``, ``model``, ``estimator``.
    """
    ident = as_identifier(identifier)
    u = np.ascontiguousarray(u, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    est = ident.build(path, fs, true_weights=true_weights).fit(u, y, progress)
    signals = {"y": y}
    metrics = _fit_metrics(est)
    diff = getattr(est, "diff_error_", None)
    if diff is not None:
        signals["diff_error"] = diff
        tail = diff[-max(1, int(fs)) :]
        metrics["diff_error_rms_last_s"] = float(np.sqrt(np.mean(tail**2)))
        head = diff[1 : 1 + int(fs)]
        metrics["diff_error_rms_first_s"] = float(np.sqrt(np.mean(head**2)))
    werr = getattr(est, "weight_error_", None)
    if werr is not None:
        signals["weight_error"] = werr
        metrics["weight_error_final"] = float(werr[-1])
    model = est.to_model()
    model.reset()
    signals["y_model"] = model.apply(u)
    return {"signals": signals, "metrics": metrics, "model": model, "estimator": est}


def _fit_metrics(est: Any) -> dict[str, float]:
    """What a fitted estimator reports of its fit, for the run's metrics: the coarse
    mesh's size (a refined fit), the fit's residual (offline fits), the optimiser's
    evaluations (KP), the relays and those the data never switched (Preisach)."""
    metrics: dict[str, float] = {}
    if hasattr(est, "coarse_"):
        metrics["n_relays_coarse"] = float(est.coarse_.n_relays)
    if hasattr(est, "residual_rms_"):
        metrics["fit_residual_rms"] = est.residual_rms_
    if hasattr(est, "nfev_"):
        metrics["kp_nfev"] = float(est.nfev_)
    if hasattr(est, "n_unswitched_"):
        metrics["n_relays"] = float(est.n_relays)
        metrics["n_unswitched"] = float(est.n_unswitched_)
    return metrics


def spec_chain(spec: IdentificationExperiment) -> dict[str, Any]:
    """The measurement chain of a spec as :func:`~msmctl.identification.measurement.measure`'s
    keywords: ``dynamics``, ``filter_hz``, ``delay_s``, ``g_tf``."""
    dyn = spec.plant.dynamics
    g_tf, delay_s = dynamics_tf(dyn) if dyn is not None else (None, 0.0)
    return {
        "dynamics": dyn is not None,
        "filter_hz": spec.sensor.filter_hz,
        "delay_s": delay_s,
        "g_tf": g_tf,
    }


def spec_path(spec: IdentificationExperiment) -> LinearPath | None:
    """The estimator's path of a spec: the same chain as :func:`spec_chain` (None: none)."""
    c = spec_chain(spec)
    return make_path(spec.sim.fs, c["dynamics"], c["filter_hz"], c["delay_s"], c["g_tf"])


def current_limits(spec: IdentificationExperiment) -> tuple[float, float]:
    """The spec's coil current limits (A), checked within the rated range."""
    return check_current_limits(*spec.plant.current_limits, key="plant.current_limits")


def excitation_input(spec: IdentificationExperiment) -> np.ndarray:
    """The excitation of an identification spec: its segments concatenated.

    Each segment lasts ``identifier.duration`` when the spec has a control phase (the
    identification phase of Table 5.1), else ``sim.duration``; segment ``i`` draws from
    the run's random stream ``1 + i``.
    """
    fs = spec.sim.fs
    dur = (
        spec.identifier.duration
        if spec.control is not None and spec.identifier.duration is not None
        else spec.sim.duration
    )
    n = int(round(dur * fs))
    return np.concatenate(
        [
            generate(seg, fs, n, seed=spec.seed, stream=1 + i)
            for i, seg in enumerate(spec.excitation)
        ]
    )
