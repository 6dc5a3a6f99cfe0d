"""The control phase of an identification run (thesis Table 5.1): track ``control.reference``
with the identified model as the feedforward, in simulation (:func:`control_phase`) or on
msmtarget (:func:`control_on_target`), optionally adapting the model while the loop runs.

The loop's blocks come from a tracking spec over the same plant, sensor and controller,
validated like any tracking spec (:func:`tracking_spec`): the coil is limited to the
identification spec's ``plant.current_limits``.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from pydantic import ValidationError

from msmctl.backends.paramset import from_controller
from msmctl.blocks.feedforward import Feedforward
from msmctl.blocks.hysteresis import Preisach, RelayParams
from msmctl.blocks.loop import run_closed_loop
from msmctl.build import build_blocks, build_model, hysteresis_only_plant
from msmctl.errors import SpecError
from msmctl.identification import RecursiveNNLSIdentifier
from msmctl.kinds.adaptive import TargetHandOvers, run_adaptive_rls
from msmctl.kinds.identify import spec_path
from msmctl.kinds.metrics import tracking_metrics
from msmctl.kinds.on_target import Link, keep_phase, log_signals, run_on_link, target_metrics
from msmctl.signals import generate
from msmctl.spec.identifier import RecursiveSpec
from msmctl.spec.schema import (
    DynamicsSpec,
    IdentificationExperiment,
    PlantSpec,
    TrackingExperiment,
)


def adaptive_estimator(spec: IdentificationExperiment, u: np.ndarray, y: np.ndarray) -> Any:
    """With ``identifier.adaptive``, the identifier in the state the identification phase
    left it (fitted again on the same data, with the same settings: the same arithmetic
    as the fit that gave the model); else None.

    Raises
    ------
    SpecError
        ``method: recursive`` through a path: the loop adapts the plain identifier only.
    """
    ids = spec.identifier
    if not getattr(ids, "adaptive", False):
        return None
    path = spec_path(spec)
    if isinstance(ids, RecursiveSpec) and path is not None:
        raise SpecError(
            "identifier.adaptive: the adaptive mode needs the plain recursive "
            "identifier (method recursive, plant.dynamics null, "
            "sensor.filter_hz null)",
            key="identifier.adaptive",
        )
    return ids.build(path, spec.sim.fs).fit(u, y)


def control_phase(
    spec: IdentificationExperiment, true: Any, model: Any, estimator: Any, n_ident: int
) -> dict[str, Any]:
    """Track ``control.reference`` with the identified ``model`` as the feedforward.

    The run covers ``sim.duration``; the first ``n_ident`` samples were the identification
    phase, so control runs from ``t = n_ident / fs`` on a fresh plant (the true hysteresis
    after ``plant.dynamics``; null: the hysteresis alone, one sample of delay), and the
    ``control.window`` is in the run's time. With ``estimator`` (the plain recursive
    identifier, ``identifier.adaptive: true``), the closed loop keeps identifying
    the feedforward's weights in place while it runs.

    Returns
    -------
    dict
        ``signals`` (t, r, u, u_ff, x, y_meas, y_model, and diff_error when adaptive),
        ``metrics`` (tracking metrics with ``mse_m2``/``rmse_m`` for a metre model, else
        ``mse``/``rmse`` in its units), ``model`` (the feedforward's model after the run),
        ``status``, ``message``.
    """

    fs = spec.sim.fs
    ctl = spec.control
    plant, controller, info, r, units = control_blocks(spec, true, model, n_ident)
    noise = (
        controller.sensor.noise(r.size, seed=spec.seed + 104729)
        if controller.sensor.noise_std > 0
        else np.zeros(r.size)
    )
    q = float(spec.sensor.quantisation)
    extra: dict[str, np.ndarray] = {}
    if estimator is not None and controller.ff is None:
        raise SpecError(
            "identifier.adaptive: the adaptive mode adapts the feedforward's "
            "model; control.controller.mode feedback has none",
            key="identifier.adaptive",
        )
    if estimator is None:
        sig, done = run_closed_loop(plant, controller, r, noise, q)
        # mode feedback has no feedforward: the identified model is unchanged
        final = controller.ff.model if controller.ff is not None else model
    elif isinstance(estimator, RecursiveNNLSIdentifier):
        # the online NNLS through the path: hand-overs every identifier.adapt_every s
        controller.ff.model = relay_copy(model)
        controller.reset()
        every, gate, verify, delay = adapt_settings(spec)
        sig, done = run_adaptive_rls(
            plant, controller, r, noise, q, estimator, every, gate, verify=verify, delay=delay
        )
        final = _ff_model(controller, model)
        extra["diff_error"] = sig["diff_error"]
        extra["handed_over"] = sig["handed_over"]
        info = {
            **info,
            **_adapt_info(every, gate, delay, fs),
            "adapt_offers": estimator.offers_,
            "adapt_accepted": estimator.accepted_,
            "adapt_reverted": estimator.reverted_,
        }
    else:
        controller.ff.model = relay_copy(model)
        controller.reset()
        sig, done = run_closed_loop(plant, controller, r, noise, q, identifier=estimator)
        final = _ff_model(controller, model)
        extra["diff_error"] = sig["diff_error"]
    t = n_ident / fs + np.arange(sig["r"].size) / fs
    m = tracking_metrics(
        t, sig["r"], sig["x"], sig["u"], fs, tuple(ctl.window) if ctl.window else None
    )
    if units != "m":
        m = {
            k.replace("_m2", "").replace("_m", "") if k.startswith(("mse", "rmse", "max")) else k: v
            for k, v in m.items()
        }
    metrics = {**info, **m, "adaptive": int(estimator is not None), "control_start_s": n_ident / fs}
    status, message = "completed", ""
    if done < r.size:
        status = "diverged"
        message = f"non-finite or runaway state at t = {t[-1] if t.size else 0.0:.6g} s"
    message = _stability_note(info, message)
    signals = {
        "t": (t, "s"),
        "r": (sig["r"], units),
        "u": (sig["u"], "A"),
        "u_ff": (sig["u_ff"], "A"),
        "x": (sig["x"], units),
        "y_meas": (sig["y_meas"], units),
        "y_model": (sig["y_model"], units),
    }
    signals.update({k: (v, units) for k, v in extra.items()})
    return {
        "signals": signals,
        "metrics": metrics,
        "model": final,
        "status": status,
        "message": message,
    }


def adapt_settings(
    spec: IdentificationExperiment, shown: str | None = None
) -> tuple[int, bool, float | None, int]:
    """``(every, gate, verify, delay)`` of the adaptive rls identifier: samples between
    hand-overs (``identifier.adapt_every`` s, default 1 s), whether the gate is on, the
    margin of the check of each hand-over by the tracking error (None: no check), and the
    samples from a point to its decision's use (``identifier.adapt_delay`` s, default 0)."""
    ids = spec.identifier
    fs = spec.sim.fs
    every = max(1, int(round((1.0 if ids.adapt_every is None else ids.adapt_every) * fs)))
    delay = int(round((ids.adapt_delay or 0.0) * fs))
    if delay >= every:
        raise SpecError(
            f"expected fewer samples than adapt_every ({every} at {fs:g} Hz), got {delay}",
            file=shown,
            key="identifier.adapt_delay",
        )
    return every, bool(ids.adapt_gate), ids.adapt_verify, delay


def _adapt_info(every: int, gate: bool, delay: int, fs: float) -> dict[str, float]:
    """The adaptive settings a run's metrics record; ``adapt_delay_s`` only with a delay,
    so the metrics of specs without the key stay as they were."""
    info = {"adapt_delay_s": delay / fs} if delay else {}
    return {**info, "adapt_every_s": every / fs, "adapt_gate": int(gate)}


def relay_copy(model: Any) -> Preisach:
    """The identified model, relay-evaluated at scale 1: the form the adaptive loop adapts
    in place (its weights in output units)."""
    return Preisach(
        model.alpha, model.beta, model.weights, scale=1.0, offset=model.offset, evaluator="relay"
    )


def _ff_model(controller: Any, model: Any) -> Preisach:
    """The feedforward's model after an adaptive run: the identified relays, the weights
    the loop ended with."""
    relays = RelayParams(controller.mpf, controller.mpi)
    return Preisach(
        model.alpha, model.beta, relays.weights.copy(), scale=1.0, offset=float(relays.offset)
    )


def _stability_note(info: dict[str, Any], message: str) -> str:
    if info.get("ff_beyond_stability_limit"):
        note = (
            f"feedforward loop gain K*h*s = {info['ff_loop_gain']:.3g} is beyond the "
            f"stability limit {info['ff_stability_limit']:g}: expect oscillation"
        )
        return f"{message}; {note}" if message else note
    return message


def tracking_spec(spec: IdentificationExperiment) -> TrackingExperiment:
    """The tracking spec of an identification spec's control phase, validated: its plant
    (the true ``model`` after ``plant.dynamics``, normalised unless told otherwise, within
    ``plant.current_limits``), sensor, controller, reference and window. Its feedforward's
    model is the plant's own: :func:`control_blocks` puts the identified one in its place.
    ``plant.dynamics: null`` gives the default G here, for the PI design only: the control
    plant is then the hysteresis alone.

    Raises
    ------
    SpecError
        The control phase is not a valid tracking spec (key under ``control``).
    """
    ctl = spec.control
    dyn = spec.plant.dynamics
    if dyn is not None:  # identification's convention: normalised unless told otherwise
        dyn = dyn.model_copy(update={"normalise": dyn.normalise is not False})
    data = {
        "schema_version": spec.schema_version,
        "name": spec.name,
        "kind": "tracking",
        "seed": spec.seed,
        "sim": spec.sim.model_dump(),
        "plant": PlantSpec(
            hysteresis=spec.model,
            dynamics=dyn if dyn is not None else DynamicsSpec(),
            current_limits=spec.plant.current_limits,
        ),
        "sensor": spec.sensor,
        "reference": ctl.reference,
        "window": ctl.window,
        "controller": ctl.controller.model_copy(
            update={"feedforward": ctl.controller.feedforward.model_copy(update={"model": None})}
        ),
    }
    try:
        return TrackingExperiment.model_validate(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in err["loc"])
        raise SpecError(
            f"the control phase is not a valid tracking loop: {where}: {err['msg']}", key="control"
        ) from None


def _feedforward_model(model: Any) -> Any:
    """A fresh copy of the identified model for the feedforward (the run keeps its own)."""
    if isinstance(model, Preisach):
        return Preisach(
            model.alpha.copy(),
            model.beta.copy(),
            model.weights.copy(),
            scale=model.scale,
            offset=model.offset,
        )
    out = copy.deepcopy(model)
    out.reset()
    return out


def control_blocks(
    spec: IdentificationExperiment, true: Any, model: Any, n_ident: int
) -> tuple[Any, Any, dict[str, Any], np.ndarray, str]:
    """The control phase's plant, controller (the identified ``model`` as the
    feedforward), info, reference (the samples after ``n_ident``) and output units."""
    fs = spec.sim.fs
    n = spec.sim.n_samples
    ctl = spec.control
    units = getattr(true, "output_units", "m")
    r = generate(ctl.reference, fs, n, seed=spec.seed, stream=101)[n_ident:]
    tspec = tracking_spec(spec)
    plant, controller, info = build_blocks(tspec)
    if controller.ff is not None:
        ffs = tspec.controller.feedforward
        ff = Feedforward(
            _feedforward_model(model),
            ffs.K,
            fs,
            ffs.substeps,
            controller.ff.u_lo,
            controller.ff.u_hi,
        )
        controller.ff = ff
        controller.reset()
        gain = ff.loop_gain()
        info.update(
            ff_max_slope=ff.max_slope(),
            ff_loop_gain=gain,
            ff_beyond_stability_limit=int(gain > info["ff_stability_limit"]),
        )
    plant.hysteresis = true
    if spec.plant.dynamics is None:
        plant = hysteresis_only_plant(true, fs)
    else:
        plant.reset()
    return plant, controller, info, r, units


def control_on_target(
    spec: IdentificationExperiment, model: Any, estimator: Any, n_ident: int, link: Link
) -> dict[str, Any]:
    """:func:`control_phase` on msmtarget: the same controller compiled into a parameter
    set and run on the target; with ``estimator`` (``method: rls``) the identifier keeps
    learning on the host from the telemetry and hands its weights over by SWAP
    (:class:`~msmctl.kinds.adaptive.TargetHandOvers`).

    Returns the same dict as :func:`control_phase`, with the log's signals (``x`` where
    the target knows it, its ``sim`` I/O; the metrics then on ``r - x``, else on the
    reading ``y_meas``: ``error_signal`` says which) and the ``target_*`` metrics. The
    plain recursive identifier (``method: recursive``) adapts at every sample, inside the
    loop, which the target does not run: refused.
    """
    fs = spec.sim.fs
    ctl = spec.control
    true = build_model(spec.model, seed=spec.seed)  # only to build the blocks' shapes
    _, controller, info, r, units = control_blocks(spec, true, model, n_ident)
    host = None
    if estimator is not None:
        if controller.ff is None:
            raise SpecError(
                "identifier.adaptive: the adaptive mode adapts the feedforward's "
                "model; control.controller.mode feedback has none",
                key="identifier.adaptive",
            )
        if not isinstance(estimator, RecursiveNNLSIdentifier):
            raise SpecError(
                "identifier.adaptive: on the udp backend the adaptive mode needs "
                "method rls (hand-overs by SWAP); method recursive adapts inside "
                "the loop at every sample, which msmtarget does not run",
                key="identifier.adaptive",
            )
        controller.ff.model = relay_copy(model)
        controller.reset()
        every, gate, verify, delay = adapt_settings(spec)
        host = TargetHandOvers(
            controller, estimator, r.size, every, gate, verify=verify, delay=delay
        )
        info = {**info, **_adapt_info(every, gate, delay, fs)}
    else:
        controller.reset()
    blob = from_controller(controller, r, **link.policy(fs))
    run, target = run_on_link(link, blob, on_records=host and host.records, work=host and host.work)
    keep_phase(link, run, blob, "control")
    recs = run.records
    sig = {k: v for k, (v, _) in log_signals(recs, fs).items()}
    t = n_ident / fs + sig["t"]
    error = "x" if recs.size and np.isfinite(sig["x"]).all() else "y_meas"
    m = tracking_metrics(
        t, sig["r"], sig[error], sig["u"], fs, tuple(ctl.window) if ctl.window else None
    )
    if units != "m":
        m = {
            k.replace("_m2", "").replace("_m", "") if k.startswith(("mse", "rmse", "max")) else k: v
            for k, v in m.items()
        }
    metrics = {
        **info,
        **m,
        "adaptive": int(estimator is not None),
        "control_start_s": n_ident / fs,
        "error_signal": error,
        **target_metrics(run, target),
    }
    final = controller.ff.model if controller.ff is not None else model
    extra: dict[str, np.ndarray] = {}
    if host is not None:
        swapped = (recs["flags"] & 2) != 0
        k = recs.size
        metrics.update(
            adapt_offers=estimator.offers_,
            adapt_accepted=estimator.accepted_,
            adapt_reverted=estimator.reverted_,
            adapt_late_points=int(np.count_nonzero((host.decided[:k] != 0) & ~swapped)),
        )
        final = _ff_model(controller, model)
        extra = {"diff_error": host.diff_error[:k], "handed_over": host.decided[:k]}
    signals = {
        "t": (t, "s"),
        "r": (sig["r"], units),
        "u": (sig["u"], "A"),
        "u_ff": (sig["u_ff"], "A"),
        "x": (sig["x"], units),
        "y_meas": (sig["y_meas"], units),
        "y_model": (sig["y_model"], units),
    }
    signals.update({k: (v, units) for k, v in extra.items()})
    for name in ("tick_wake_latency", "tick_exec_time"):
        signals[name] = (sig[name], "s")
    return {
        "signals": signals,
        "metrics": metrics,
        "model": final,
        "status": run.status,
        "message": _stability_note(info, run.message),
    }
