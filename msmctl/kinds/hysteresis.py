"""The ``hysteresis`` experiment kind: open-loop response of a model (section 2.3)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from msmctl.backends.sim import run_open_loop
from msmctl.backends.udp import Link, OpenLoop
from msmctl.build import build_model
from msmctl.safety import RATED_CURRENT
from msmctl.signals import generate, time_vector
from msmctl.store import RunResult

Progress = Callable[[int, int], None]


def run_hysteresis(spec: Any, *, progress: Progress | None = None,
                   link: Link | None = None) -> RunResult:
    """Open-loop response of a hysteresis model to an input signal (thesis section 2.3).

    Signals: ``t`` (s), ``u`` (the input's units), ``y`` (the model's output units).
    Metrics: sample count, input and output ranges, final output, relay count (Preisach),
    wall time and real-time factor of the model evaluation. On the ``udp`` backend the
    input current drives the real actuator and ``y`` is the laser reading (m): the
    measured hysteresis loop.
    """

    model = build_model(spec.model, seed=spec.seed)
    n = spec.sim.n_samples
    fs = spec.sim.fs
    u = generate(spec.input, fs, n, seed=spec.seed, stream=1)
    if link is not None:
        return open_loop_on_target(u, fs, link)
    # compile (or load from cache) on a throw-away copy, so wall time is evaluation only
    build_model(spec.model, seed=spec.seed).apply(u[:2])
    start = time.perf_counter()
    out = run_open_loop(model, u, fs, progress=progress)
    wall = time.perf_counter() - start
    k = out.n_done
    t = time_vector(fs, n)[:k]
    y = out.y
    metrics: dict[str, float | str] = {"n_samples": k, "duration_s": k / fs,
                                       "wall_time_s": wall}
    if k:
        metrics.update(u_min=float(u[:k].min()), u_max=float(u[:k].max()),
                       y_min=float(y.min()), y_max=float(y.max()),
                       y_pp=float(y.max() - y.min()), y_final=float(y[-1]))
    if wall > 0 and k:
        metrics["realtime_factor"] = (k / fs) / wall
    relays = getattr(model, "alpha", None)
    if relays is not None:
        metrics["n_relays"] = int(np.size(relays))
    units = getattr(model, "output_units", "m")
    return RunResult(
        signals={"t": (t, "s"), "u": (u[:k], spec.input.units), "y": (y, units)},
        metrics=metrics, model=model, status=out.status, message=out.message,
    )


def open_loop_on_target(u: np.ndarray, fs: float, link: Link,
                        limits: tuple[float, float] = RATED_CURRENT) -> RunResult:
    """Drive a real-time target with the current ``u`` (A), clamped to ``limits``, and
    record its readings: signals ``t`` (s), ``u`` (A, as sent by the host), ``y`` (the
    laser reading, m) and ``u_applied`` (A, the current the target applied at each tick,
    NaN where the sample was lost); metrics ``udp_*`` from
    :func:`msmctl.backends.udp.run_udp`."""

    res = link.run(u, fs, OpenLoop(), limits)
    sig = {k: np.asarray(v, dtype=np.float64) for k, v in res.signals.items()}
    metrics: dict[str, Any] = {f"udp_{k}": v for k, v in res.metrics.items()}
    y = sig.get("y_meas", np.zeros(0))
    ok = np.isfinite(y)
    metrics["n_samples"] = int(y.size)
    if ok.any():
        metrics.update(y_min=float(y[ok].min()), y_max=float(y[ok].max()),
                       y_pp=float(np.ptp(y[ok])))
    signals = {"t": (sig.get("t", np.zeros(0)), "s"), "u": (sig.get("u", np.zeros(0)), "A"),
               "y": (y, "m"), "u_applied": (sig.get("u_applied", np.zeros(0)), "A")}
    status = {"ok": "completed"}.get(res.status, res.status)
    return RunResult(signals=signals, metrics=metrics, status=status, message=res.reason or "")
