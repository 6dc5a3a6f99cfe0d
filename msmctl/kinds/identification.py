"""The ``identification`` experiment kind (thesis ch. 4; Table 5.1 with a ``control``
phase): a measurement from one of three sources, one identification
(:func:`msmctl.kinds.identify.identify_measured`), a validation.

* simulation (:func:`run_simulated`): the true ``model`` measured through ``plant.dynamics``
  and the ``sensor`` (:mod:`msmctl.identification.measurement`), validated against the true
  ``H(u)``;
* recorded data (:func:`run_recorded`): a measurement file, validated on its held-out tail
  or a second file;
* the target (:func:`run_on_target`): the excitation drives msmtarget open loop, validated
  against a second run.

The control phase is :mod:`msmctl.kinds.control_phase`; validation metrics are
:mod:`msmctl.kinds.metrics`; figures live in :mod:`msmctl.report.figures`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from msmctl.backends.paramset import open_loop
from msmctl.blocks.sensor import Sensor
from msmctl.build import build_model
from msmctl.errors import SpecError
from msmctl.identification import RecursiveNNLSIdentifier, RecursivePreisachIdentifier
from msmctl.identification.measurement import (
    measure,
    measured_validation,
    through_chain,
    validation_input,
)
from msmctl.kinds.control_phase import (
    adapt_settings,
    adaptive_estimator,
    control_on_target,
    control_phase,
)
from msmctl.kinds.identify import (
    current_limits,
    excitation_input,
    identify,
    identify_measured,
    spec_chain,
    spec_path,
)
from msmctl.kinds.metrics import validate_output, validation_metrics
from msmctl.kinds.on_target import Link, keep_phase, run_on_link, target_metrics
from msmctl.kinds.recorded import Recorded, fill_lost, lost_problem, read_recorded
from msmctl.signals import inner_reversals
from msmctl.spec.schema import IdentificationExperiment
from msmctl.store import RunResult

Spec = IdentificationExperiment


def run_identification_spec(spec: Spec, *, progress=None, link: Link | None = None) -> RunResult:
    """Run an ``identification`` spec (thesis ch. 4; Table 5.1 with a ``control`` phase).

    Three sources of the measurement, one identification (:func:`identify_measured`):

    * simulation (:func:`run_simulated`): the true ``model`` measured through
      ``plant.dynamics`` and the ``sensor``, validated against the true ``H(u)``;
    * hardware (``link`` given, :func:`run_on_target`): the excitation drives the target,
      validated against a second measured run;
    * recorded data (``measurement: {from: FILE}``, :func:`run_recorded`), validated
      against a held-out part of the measurement or a second file.

    Parameters
    ----------
    spec : IdentificationExperiment
        The validated spec.
    progress : callable, optional
        ``progress(done, total)``.
    link : msmctl.backends.udp.Link, optional
        The hardware link (``--backend udp``); None on the simulation backend.

    Returns
    -------
    RunResult
        ``model`` is the identified model (after the control phase if it adapted).

    Raises
    ------
    SpecError
        A recorded measurement on the udp backend, or bad recorded data.
    """
    if spec.measurement is not None:
        if link is not None:
            raise SpecError(
                "a recorded measurement is identified on the host; run it without --backend udp",
                key="measurement",
            )
        return run_recorded(spec, progress=progress)
    if link is not None:
        return run_on_target(spec, link, progress=progress)
    return run_simulated(spec, progress=progress)


def _method_metrics(spec: Spec) -> dict[str, Any]:
    """The identifier's method and mesh size (a method with a mesh), for the metrics."""
    ids = spec.identifier
    mesh = getattr(ids, "mesh", None)
    return {"method": ids.method, **({} if mesh is None else {"mesh_n": mesh.n})}


def run_simulated(spec: Spec, *, progress=None) -> RunResult:
    """An identification spec on the simulation backend.

    The true ``model`` is driven by the concatenated excitation (clamped to
    ``plant.current_limits``), measured through ``plant.dynamics`` (null: none; normalised
    to unit DC gain) and the ``sensor`` (noise, quantisation, filter), identified with
    ``identifier`` (its settings that are set; the others take the estimator's defaults)
    and validated against the true ``H(u)`` on :func:`validation_input`.

    Metrics: ``val_reference = "true_model"``; ``val_nrmse``; ``val_rmse_m`` (m) for a
    metre-scale true model, else ``val_rmse`` in the model's units (``output_units`` says
    which); ``val_meas_rmse_m`` (``val_meas_rmse``): the identified model through the chain
    against a simulated measurement of the validation input, as the hardware and recorded
    runs validate; ``n_relays``, ``n_unswitched``; ``diff_error_rms_first_s`` / ``_last_s``
    (online methods); with a control phase, the tracking metrics of :func:`control_phase`
    (``mse_m2`` for a metre model, else ``mse`` in the model's units squared).

    Signals: ``t`` (s), ``u`` (A), ``x_h`` = H(u), ``y`` (measurement), ``y_model`` (the
    identified model on ``u``), ``diff_error`` (online methods), all in the model's units;
    with a control phase also ``ctrl_*`` (see :func:`control_phase`).
    """

    start = time.perf_counter()
    fs = spec.sim.fs
    true = build_model(spec.model, seed=spec.seed)
    units = getattr(true, "output_units", "m")
    _check_control_phase_length(spec)
    lo, hi = current_limits(spec)
    u = np.clip(excitation_input(spec), lo, hi)
    chain = spec_chain(spec)
    res = _simulated_fit(spec, true, u, chain, progress)
    model = res["model"]
    metrics: dict[str, Any] = {
        **_method_metrics(spec),
        "output_units": units,
        "excitation_s": u.size / fs,
        "val_reference": "true_model",
    }
    metrics.update(res["metrics"])
    u_val = validation_input(u, fs, spec.validation.duration, spec.validation.seed)
    metrics.update(validation_metrics(model, true, u_val, units))
    metrics.update(_simulated_measured_validation(spec, true, model, u_val, chain, units))
    signals = {"t": (np.arange(u.size) / fs, "s"), "u": (u, "A")}
    for name in ("x_h", "y", "y_model", "diff_error", "weight_error"):
        if name in res["signals"]:
            signals[name] = (res["signals"][name], units)
    status, message = "completed", ""
    if spec.control is not None:
        ctrl = _simulated_control(spec, true, res, u.size, u_val, units)
        signals.update(ctrl["signals"])
        metrics.update(ctrl["metrics"])
        status, message, model = ctrl["status"], ctrl["message"], ctrl["model"]
    metrics["wall_time_s"] = time.perf_counter() - start
    if progress is not None:
        progress(1, 1)
    return RunResult(signals=signals, metrics=metrics, model=model, status=status, message=message)


def _check_control_phase_length(spec: Spec) -> None:
    """Refuse a control phase without room: it follows ``identifier.duration`` seconds of
    identification inside ``sim.duration``."""
    ids = spec.identifier
    if spec.control is None:
        return
    if ids.duration is None:
        raise SpecError(
            "a control phase needs the identification phase's length", key="identifier.duration"
        )
    if ids.duration >= spec.sim.duration:
        raise SpecError(
            f"expected identifier.duration < sim.duration "
            f"({spec.sim.duration:g} s), got {ids.duration:g}",
            key="identifier.duration",
        )


def _simulated_fit(
    spec: Spec, true: Any, u: np.ndarray, chain: dict[str, Any], progress
) -> dict[str, Any]:
    """:func:`identify` on the true model's simulated measurement of ``u`` through
    ``chain``; ``progress`` counts the fit's own stages (as it reports them: NNLS 2,
    refined 4, else 1), then the validation and the control phase."""
    tail = 1 if spec.control is None else 2  # validation, and the control phase
    fit_steps = [1]

    def fit_progress(done: int, total: int) -> None:
        fit_steps[0] = total
        progress(done, total + tail)

    res = identify(
        true,
        u,
        spec.sim.fs,
        spec.identifier,
        dynamics=chain["dynamics"],
        noise_std=float(spec.sensor.noise_std),
        filter_hz=chain["filter_hz"],
        seed=spec.seed + 7919,
        delay_s=chain["delay_s"],
        g_tf=chain["g_tf"],
        quantisation=float(spec.sensor.quantisation),
        progress=fit_progress if progress is not None else None,
    )
    if progress is not None:
        progress(fit_steps[0], fit_steps[0] + tail)
    return res


def _simulated_control(
    spec: Spec, true: Any, res: dict[str, Any], n_ident: int, u_val: np.ndarray, units: str
) -> dict[str, Any]:
    """The control phase after a simulated identification (:func:`control_phase`, the
    result ``res`` of :func:`identify` in the feedforward): its signals as ``ctrl_*``, its
    metrics (with ``identifier.adaptive``, also ``final_*``: the adapted model validated
    against the true one), ``model``, ``status`` and ``message``."""
    adaptive = getattr(spec.identifier, "adaptive", False)
    est = res["estimator"] if adaptive else None
    if adaptive and not isinstance(est, (RecursivePreisachIdentifier, RecursiveNNLSIdentifier)):
        raise SpecError(
            "identifier.adaptive: the adaptive mode needs the plain recursive "
            "identifier (method recursive, plant.dynamics null, "
            "sensor.filter_hz null) or method rls",
            key="identifier.adaptive",
        )
    ctrl = control_phase(spec, true, res["model"], est, n_ident)
    metrics = dict(ctrl["metrics"])
    if adaptive:
        final = validation_metrics(ctrl["model"], true, u_val, units)
        metrics.update({f"final_{k}": v for k, v in final.items()})
    return {
        "signals": {f"ctrl_{name}": (v, un) for name, (v, un) in ctrl["signals"].items()},
        "metrics": metrics,
        "model": ctrl["model"],
        "status": ctrl["status"],
        "message": ctrl["message"],
    }


def _simulated_measured_validation(
    spec: Spec, true: Any, model: Any, u_val: np.ndarray, chain: dict[str, Any], units: str
) -> dict[str, float]:
    """``val_meas_rmse_m`` (``val_meas_rmse`` for a unit-scale model) and
    ``val_meas_nrmse``: the validation input measured on the simulated plant (noise drawn
    with the validation's seed) against the identified model through the same chain,
    the comparison a hardware or recorded run makes (without the true model)."""
    meas = measure(
        true,
        u_val,
        spec.sim.fs,
        noise_std=float(spec.sensor.noise_std),
        seed=spec.validation.seed + 7919,
        quantisation=float(spec.sensor.quantisation),
        **chain,
    )
    v = measured_validation(model, u_val, meas["y"], spec.sim.fs, chain)
    name = "val_meas_rmse_m" if units == "m" else "val_meas_rmse"
    return {name: v["val_rmse"], "val_meas_nrmse": v["val_nrmse"]}


# ---------------------------------------------------------------------------------------
# identification from measured data: recorded files and hardware
# ---------------------------------------------------------------------------------------


def identify_from_data(
    spec: Spec,
    u: np.ndarray,
    y: np.ndarray,
    val: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    t: np.ndarray | None = None,
    val_t: np.ndarray | None = None,
) -> tuple[dict[str, tuple[np.ndarray, str]], dict[str, Any], Any]:
    """Identify a model from a measurement alone and validate it against measured data.

    The identification is :func:`identify_measured` through the spec's path (plant.dynamics
    G, its delay and the sensor filter F); the validation compares the identified model's
    output through the same chain (:func:`measured_validation`) with the measurement.

    Parameters
    ----------
    spec : IdentificationExperiment
        Its identifier, plant.dynamics, sensor.filter_hz and validation are used.
    u, y : numpy.ndarray
        Current (A) and measurement (m, after the path), at ``sim.fs``.
    val : (u_val, y_val), optional
        A second measurement to validate on. Without it the last ``validation.duration``
        seconds of ``u, y`` are held out: the model is fitted on the samples before, then
        driven by the whole record (its memory sees the history) and compared on the tail.
    t, val_t : numpy.ndarray, optional
        Time stamps (s) to store (default ``k / fs``).

    Returns
    -------
    signals : dict
        ``t`` (s), ``u`` (A), ``y``, ``y_model`` (the model on u), ``y_path`` (the model
        through the chain, comparable to ``y``), ``diff_error`` (online methods), all m;
        with ``val`` also ``val_t``, ``val_u``, ``val_y``, ``val_y_path``.
    metrics : dict
        ``val_reference = "measurement"``, ``val_rmse_m`` (= ``val_meas_rmse_m``),
        ``val_nrmse``, ``val_max_abs_m``, ``val_p2p_m``, ``fit_rmse_m`` (the model through the
        chain on the samples it was fitted to), ``excitation_s``, ``validation_s`` and the
        method's own metrics.
    model : HysteresisModel
        The identified model.
    """
    fs = spec.sim.fs
    ids = spec.identifier
    n_fit = u.size - (0 if val is not None else hold_out_samples(spec, u.size))
    chain = spec_chain(spec)
    res = identify_measured(u[:n_fit], y[:n_fit], fs, ids, path=spec_path(spec))
    model = res["model"]
    metrics: dict[str, Any] = {
        **_method_metrics(spec),
        "output_units": "m",
        "excitation_s": n_fit / fs,
        "val_reference": "measurement",
    }
    metrics.update(res["metrics"])
    if val is None:
        v = measured_validation(model, u, y, fs, chain, start=n_fit)
        y_path = v["y_path"]
        metrics["validation_s"] = (u.size - n_fit) / fs
    else:
        v = measured_validation(model, val[0], val[1], fs, chain)
        y_path = through_chain(model, u, fs, chain)
        metrics["validation_s"] = val[0].size / fs
    fit = y_path[:n_fit] - y[:n_fit]
    metrics["fit_rmse_m"] = float(np.sqrt(np.mean(fit**2)))
    metrics.update(
        val_rmse_m=v["val_rmse"],
        val_meas_rmse_m=v["val_rmse"],
        val_rmse=v["val_rmse"],
        val_nrmse=v["val_nrmse"],
        val_max_abs_m=v["val_max_abs"],
        val_p2p_m=v["val_p2p"],
    )
    model.reset()
    signals = {
        "t": (np.arange(u.size) / fs if t is None else t, "s"),
        "u": (u, "A"),
        "y": (y, "m"),
        "y_model": (model.apply(u), "m"),
        "y_path": (y_path, "m"),
    }
    if "diff_error" in res["signals"]:
        signals["diff_error"] = (res["signals"]["diff_error"], "m")
    if val is not None:
        signals.update(
            val_t=(np.arange(val[0].size) / fs if val_t is None else val_t, "s"),
            val_u=(val[0], "A"),
            val_y=(val[1], "m"),
            val_y_path=(v["y_path"], "m"),
        )
    return signals, metrics, model


def hold_out_samples(spec: Spec, n: int, shown: str | None = None) -> int:
    """Samples at the end of an ``n``-sample measurement held out for validation (the last
    ``validation.duration`` s); refuses a hold-out that leaves too little to identify."""
    fs = spec.sim.fs
    n_val = int(round(spec.validation.duration * fs))
    if n - n_val < max(2, int(round(0.5 * fs))):
        raise SpecError(
            f"expected a held-out validation shorter than the measurement "
            f"({n / fs:g} s) by at least 0.5 s, got {spec.validation.duration:g} "
            f"s (or validate on a second file: validation.from)",
            file=shown,
            key="validation.duration",
        )
    return n_val


def load_recorded(spec: Spec, shown: str | None = None) -> tuple[Recorded, Recorded | None]:
    """The recorded measurement of a spec and its validation file (None: held out).

    Raises
    ------
    SpecError
        Bad data (see :func:`msmctl.kinds.recorded.read_recorded`) or a hold-out too long.
    """
    m = spec.measurement
    cols = {"t": m.t, "u": m.u, "y": m.y}
    rec = read_recorded(
        m.from_, cols, spec.sim.fs, key="measurement", shown=shown, max_samples=spec.sim.n_samples
    )
    val = None
    v = spec.validation
    if v.from_ is not None:
        val = read_recorded(
            v.from_, {"t": v.t, "u": v.u, "y": v.y}, spec.sim.fs, key="validation", shown=shown
        )
    else:
        hold_out_samples(spec, rec.u.size, shown)
    return rec, val


def check(spec: Spec, shown: str) -> list[str]:
    """What can be known before an identification run: a recorded measurement (and
    validation file) is read and checked. Returns warnings: an excitation (or recorded
    current) that turns back only at the ends of its range (:func:`excitation_warning`)."""
    if getattr(spec.identifier, "adaptive", False) and spec.identifier.method == "rls":
        adapt_settings(spec, shown)  # a delay that rounds to a whole window: refused now
    if getattr(spec, "measurement", None) is not None:
        rec, val = load_recorded(spec, shown)
        # the samples the fit sees (as identify_from_data holds out the validation tail)
        n_fit = rec.u.size - (0 if val is not None else hold_out_samples(spec, rec.u.size))
        u, key = rec.u[:n_fit], "measurement"
    else:
        lo, hi = current_limits(spec)
        u, key = np.clip(excitation_input(spec), lo, hi), "excitation"
    note = excitation_warning(u)
    return [] if note is None else [f"{shown}: {key}: {note}"]


def excitation_warning(u: np.ndarray) -> str | None:
    """Why the current ``u`` (A) cannot identify a Preisach model beyond its major loop, or
    None: it never turns back inside its range (:func:`msmctl.signals.inner_reversals`),
    so it fixes the weights' sums along the loop's two branches but not how they spread
    over the Preisach plane, and the fit is one of many that match the record equally
    well (records that differ in a few held samples can give the same fit residual and
    validation errors far apart)."""
    if u.size < 3 or inner_reversals(u) > 0:
        return None
    return (
        f"the current turns back only at the ends of its range ({float(np.min(u)):g}.."
        f"{float(np.max(u)):g} A): it traces the major loop alone, which does not fix "
        f"how the weights spread over the Preisach plane, so the fit is one of many "
        f"equally good ones; add reversals inside the range (e.g. a smoothed_random "
        f"segment)"
    )


def run_recorded(spec: Spec, *, progress=None) -> RunResult:
    """Identify from a recorded measurement (``measurement: {from: FILE}``).

    The file's current and position (see :mod:`msmctl.kinds.recorded`) go through
    :func:`identify_from_data`; validation on its last ``validation.duration`` s or on the
    file ``validation.from``. Metrics add ``measurement_source`` (``csv``, ``hdf5``,
    ``run:<kind>``), ``measurement_samples``, ``measurement_rate_hz`` and ``lost_samples``
    (readings a udp run file lost on the wire, interpolated).
    """
    start = time.perf_counter()
    rec, val = load_recorded(spec)
    signals, metrics, model = identify_from_data(
        spec,
        rec.u,
        rec.y,
        None if val is None else (val.u, val.y),
        t=rec.t,
        val_t=None if val is None else val.t,
    )
    metrics.update(
        measurement_source=rec.source,
        measurement_samples=int(rec.u.size),
        measurement_rate_hz=rec.rate_hz,
        lost_samples=rec.lost,
    )
    if val is not None:
        metrics["val_lost_samples"] = val.lost
    metrics["wall_time_s"] = time.perf_counter() - start
    if progress is not None:
        progress(1, 1)
    return RunResult(signals=signals, metrics=metrics, model=model)


def record_on_target(
    u: np.ndarray, spec: Spec, link: Link, progress=None, phase: str = "excitation"
) -> dict[str, Any]:
    """Drive msmtarget with the current ``u`` (A) open loop and make its log a
    measurement: the sensor filter F applied on the host (as the simulated measurement
    applies it), and with ``plant.dynamics: null`` the readings moved one sample earlier
    (the target reads ``H(u_{k-1})`` at tick k). A log cut short (a fault) is refused;
    NaN readings (none in a whole log) would be interpolated by
    :func:`msmctl.kinds.recorded.fill_lost` within its limits.

    Returns
    -------
    dict
        ``u`` (A, as applied), ``y`` (m, filtered and aligned), ``y_meas`` (m, the raw
        reading), ``t`` (s), ``metrics`` (``target_*``, ``lost_samples``,
        ``lost_longest_gap``, ``u_not_as_sent``), ``status`` and ``message`` (why it cannot
        be used).
    """
    fs = spec.sim.fs
    lo, hi = current_limits(spec)
    blob = open_loop(u, fs=fs, u_lo=lo, u_hi=hi, **link.policy(fs))
    run, target = run_on_link(link, blob, progress=progress)
    recs = run.records
    metrics = target_metrics(run, target)
    out = {
        "u": np.ascontiguousarray(recs["u"], dtype=np.float64),
        "y_meas": np.ascontiguousarray(recs["y_meas"], dtype=np.float64),
        "t": np.arange(recs.size, dtype=np.float64) / fs,
        "metrics": metrics,
        "status": run.status,
        "message": run.message,
        "u_applied": np.ascontiguousarray(recs["u"], dtype=np.float64),
        "h": np.ascontiguousarray(recs["h"], dtype=np.float64),
    }
    # the next phase needs the target free: the log is kept by the host from here on
    keep_phase(link, run, blob, phase)
    res = out
    if res["status"] != "completed":
        return out
    if out["y_meas"].size != u.size:
        return {
            **out,
            "status": "failed",
            "message": f"the target sent {out['y_meas'].size} of {u.size} samples",
        }
    try:
        y, lost, longest = fill_lost(out["y_meas"])
    except ValueError as exc:
        return {**out, "status": "failed", "message": str(exc)}
    out["metrics"].update(lost_samples=lost, lost_longest_gap=longest)
    problem = lost_problem(y.size, lost, longest, fs)
    if problem is not None:
        return {**out, "status": "failed", "message": problem}
    if spec.sensor.filter_hz is not None:
        sens = Sensor(fs=fs, filter_hz=spec.sensor.filter_hz)
        # F at rest under the first displacement, as the simulated measurement starts:
        # the true one where the target knows it (its sim I/O), else the first reading
        x0 = float(recs["x"][0]) if recs.size and np.isfinite(recs["x"][0]) else float(y[0])
        y = sens.measure(y, seed=0, state=sens.new_state(x0))[1]
    u_applied = out["u"]
    out["metrics"]["u_not_as_sent"] = int(np.count_nonzero(u_applied != u))
    if spec.plant.dynamics is None:
        y, u_applied = y[1:], u_applied[:-1]
    return {
        **out,
        "y": y,
        "u": u_applied,
        "t": out["t"][: u_applied.size],
        "h": out["h"][: u_applied.size],
    }


def run_on_target(spec: Spec, link: Link, *, progress=None) -> RunResult:
    """Identify on hardware: the excitation (clamped to ``plant.current_limits``) drives
    the target open loop, the model is identified from the measurement alone
    (:func:`identify_from_data`), and :func:`validation_input` is a second run on the
    target, compared with the model through the chain (``val_reference =
    "measurement"``).

    Signals as :func:`identify_from_data`, plus ``y_meas`` and ``val_y_meas`` (m, the raw
    readings, NaN where lost); metrics add the excitation run's ``udp_*``,
    ``lost_samples``, ``lost_longest_gap`` and the validation run's ``val_udp_*``,
    ``val_lost_samples``, ``val_lost_longest_gap``.
    """
    start = time.perf_counter()
    lo, hi = current_limits(spec)
    u = np.clip(excitation_input(spec), lo, hi)
    exc = record_on_target(u, spec, link)
    if progress is not None:
        progress(1, 3)
    if exc["status"] != "completed":
        return _target_failure(exc, "excitation")
    # the intended excitation, as in simulation (what was applied may differ slightly)
    u_val = validation_input(u, spec.sim.fs, spec.validation.duration, spec.validation.seed)
    val = record_on_target(u_val, spec, link, phase="validation")
    if progress is not None:
        progress(2, 3)
    if val["status"] != "completed":
        res = _target_failure(val, "validation")
        res.signals.update({f"exc_{k}": v for k, v in _raw_signals(exc).items()})
        return res
    signals, metrics, model = identify_from_data(
        spec, exc["u"], exc["y"], (val["u"], val["y"]), t=exc["t"], val_t=val["t"]
    )
    signals["y_meas"] = (exc["y_meas"], "m")
    signals["val_y_meas"] = (val["y_meas"], "m")
    truth = np.isfinite(exc["h"]).all() and np.isfinite(val["h"]).all()
    if truth:
        # the target's I/O knows H(u) (msmtarget's sim): validate against it, as the
        # simulation validates against the true model; the measured validation stays too
        signals["x_h"] = (exc["h"], "m")
        metrics["model_rmse_on_excitation"] = float(
            np.sqrt(np.mean((signals["y_model"][0] - exc["h"]) ** 2))
        )
        metrics.update(
            val_meas_nrmse=metrics["val_nrmse"],
            val_reference="true_model",
            **validate_output(model, val["u"], val["h"]),
        )
    metrics.update(exc["metrics"])
    metrics.update({f"val_{k}": v for k, v in val["metrics"].items()})
    status, message = "completed", ""
    if spec.control is not None:
        # Table 5.1 on hardware: the identified model in the feedforward, on the target
        est = adaptive_estimator(spec, exc["u"], exc["y"])
        ctrl = control_on_target(spec, model, est, u.size, link)
        for name, (v, un) in ctrl["signals"].items():
            signals[f"ctrl_{name}"] = (v, un)
        metrics.update(
            {f"ctrl_{k}" if k.startswith("udp_") else k: v for k, v in ctrl["metrics"].items()}
        )
        status, message = ctrl["status"], ctrl["message"]
        model = ctrl["model"]
        if est is not None and truth:
            metrics.update(
                {f"final_{k}": v for k, v in validate_output(model, val["u"], val["h"]).items()}
            )
    metrics["wall_time_s"] = time.perf_counter() - start
    if progress is not None:
        progress(1, 1)
    return RunResult(signals=signals, metrics=metrics, model=model, status=status, message=message)


def _raw_signals(rec: dict[str, Any]) -> dict[str, tuple[np.ndarray, str]]:
    return {"t": (rec["t"], "s"), "u": (rec["u"], "A"), "y_meas": (rec["y_meas"], "m")}


def _target_failure(rec: dict[str, Any], what: str) -> RunResult:
    """The run result of a target run that cannot be identified from: its raw signals,
    its metrics, status failed (or the run's own, e.g. interrupted)."""
    status = rec["status"] if rec["status"] != "completed" else "failed"
    if status not in ("failed", "interrupted", "diverged"):
        status = "failed"
    return RunResult(
        signals=_raw_signals(rec),
        metrics=dict(rec["metrics"]),
        status=status,
        message=f"{what} run on the target: {rec['message'] or status}",
    )
