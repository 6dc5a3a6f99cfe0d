"""The ``hysteresis`` experiment kind: open-loop response of a model (section 2.3)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from msmctl.backends.paramset import open_loop
from msmctl.backends.sim import run_open_loop
from msmctl.build import build_model
from msmctl.kinds.on_target import Link, log_signals, run_on_link, target_metrics
from msmctl.kinds.recorded import Log, read_log
from msmctl.safety import RATED_CURRENT
from msmctl.signals import generate, time_vector
from msmctl.store import RunResult

Progress = Callable[[int, int], None]


def run_hysteresis(
    spec: Any, *, progress: Progress | None = None, link: Link | None = None
) -> RunResult:
    """Open-loop response of a hysteresis model to an input signal (thesis section 2.3).

    Signals: ``t`` (s), ``u`` (the input's units), ``y`` (the model's output units).
    Metrics: sample count, input and output ranges, final output, relay count (Preisach),
    wall time and real-time factor of the model evaluation. On the ``udp`` backend the
    input current drives the actuator through msmtarget and ``y`` is the laser reading
    (m): the measured hysteresis loop (:func:`open_loop_on_target`). With a recorded
    ``measurement`` the loop is read from its file (:func:`recorded_loop`).
    """

    if getattr(spec, "measurement", None) is not None:
        return recorded_loop(spec, progress=progress)
    model = build_model(spec.model, seed=spec.seed)
    n = spec.sim.n_samples
    fs = spec.sim.fs
    u = generate(spec.input, fs, n, seed=spec.seed, stream=1)
    if link is not None:
        return open_loop_on_target(u, fs, link, progress=progress)
    # compile (or load from cache) on a throw-away copy, so wall time is evaluation only
    build_model(spec.model, seed=spec.seed).apply(u[:2])
    start = time.perf_counter()
    out = run_open_loop(model, u, fs, progress=progress)
    wall = time.perf_counter() - start
    k = out.n_done
    metrics = loop_metrics(u[:k], out.y, fs)
    metrics["wall_time_s"] = wall
    if wall > 0 and k:
        metrics["realtime_factor"] = (k / fs) / wall
    relays = getattr(model, "alpha", None)
    if relays is not None:
        metrics["n_relays"] = int(np.size(relays))
    units = getattr(model, "output_units", "m")
    return RunResult(
        signals={
            "t": (time_vector(fs, n)[:k], "s"),
            "u": (u[:k], spec.input.units),
            "y": (out.y, units),
        },
        metrics=metrics,
        model=model,
        status=out.status,
        message=out.message,
    )


def load_loop(spec: Any, shown: str | None = None) -> Log:
    """The recorded loop of a hysteresis spec (``measurement: {from: FILE, t, u, y}``),
    read and checked as identification's recorded data is
    (:func:`msmctl.kinds.recorded.read_log`)."""
    m = spec.measurement
    return read_log(
        m.from_,
        {"t": m.t, "u": m.u, "y": m.y},
        spec.sim.fs,
        key="measurement",
        shown=shown,
        max_samples=spec.sim.n_samples,
    )


def check(spec: Any, shown: str) -> list[str]:
    """Before the run: a recorded loop is read and checked (bad data: one line, nothing
    written); no warnings."""
    if getattr(spec, "measurement", None) is not None:
        load_loop(spec, shown)
    return []


def recorded_loop(spec: Any, *, progress: Progress | None = None) -> RunResult:
    """A hysteresis loop recorded elsewhere: the file's ``t`` (s), ``u`` (A), ``y`` (m) and
    :func:`loop_metrics` of them, with ``measurement_source``, ``measurement_file``,
    ``measurement_sha256``, ``measurement_rate_hz`` and ``lost_samples``."""
    log = load_loop(spec)
    s = log.signals
    metrics: dict[str, Any] = loop_metrics(s["u"], s["y"], spec.sim.fs)
    m = spec.measurement
    metrics.update(
        measurement_source=log.source,
        measurement_file=str(m.from_),
        measurement_sha256=m.sha256 or "",
        measurement_rate_hz=log.rate_hz,
        lost_samples=log.lost,
    )
    if progress is not None:
        progress(1, 1)
    return RunResult(
        signals={"t": (s["t"], "s"), "u": (s["u"], "A"), "y": (s["y"], "m")}, metrics=metrics
    )


def loop_metrics(u: np.ndarray, y: np.ndarray, fs: float) -> dict[str, float | str]:
    """The metrics of an open-loop response: sample count, duration (s), the input's and
    the output's ranges and the final output."""
    k = int(y.size)
    metrics: dict[str, float | str] = {"n_samples": k, "duration_s": k / fs}
    if k:
        metrics.update(
            u_min=float(u[:k].min()),
            u_max=float(u[:k].max()),
            y_min=float(y.min()),
            y_max=float(y.max()),
            y_pp=float(y.max() - y.min()),
            y_final=float(y[-1]),
        )
    return metrics


def open_loop_on_target(
    u: np.ndarray,
    fs: float,
    link: Link,
    limits: tuple[float, float] = RATED_CURRENT,
    *,
    progress: Progress | None = None,
) -> RunResult:
    """Drive msmtarget open loop with the current ``u`` (A), clamped to ``limits``, and
    record the readings.

    The target reads tick ``k`` before it applies ``u[k]``, so the plant's answer to
    ``u[k]`` is the reading of tick ``k + 1``: the run has one tick more than ``u``, and
    ``y[k]`` is that reading (m), as the simulation's ``y[k] = H(u[k])``. Signals ``t``
    (s), ``u`` (A, as applied), ``y`` (m) and the target's per-tick diagnostics; metrics
    as in simulation plus ``target_*``.
    """
    ticks = np.append(u, u[-1]) if u.size else u
    blob = open_loop(ticks, fs=fs, u_lo=limits[0], u_hi=limits[1], **link.policy(fs))
    run, target = run_on_link(link, blob, progress=progress)
    recs = run.records
    k = max(recs.size - 1, 0)
    y = np.ascontiguousarray(recs["y_meas"][1:], dtype=np.float64)
    u_applied = np.ascontiguousarray(recs["u"][:k], dtype=np.float64)
    signals = log_signals(recs[:k], fs, open_loop=True)
    keep = {"t": signals["t"], "u": (u_applied, "A"), "y": (y, "m")}
    keep.update(
        {name: signals[name] for name in ("tick_wake_latency", "tick_exec_time", "target_flags")}
    )
    metrics = loop_metrics(u_applied, y, fs)
    metrics.update(target_metrics(run, target))
    return RunResult(
        signals=keep,
        metrics=metrics,
        status=run.status,
        message=run.message,
        after_store=run.discard,
    )
