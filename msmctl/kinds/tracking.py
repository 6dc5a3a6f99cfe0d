"""The ``tracking`` experiment kind: position control of the actuator (thesis ch. 3 and 5).

Config -> blocks (:class:`msmctl.blocks.loop.Plant`, :class:`~msmctl.blocks.loop.Controller`)
-> one run
of the closed-loop kernel on the simulation backend (or of the same loop on msmtarget)
-> signals and metrics:

* ``mse_m2`` / ``rmse_m`` / ``max_abs_error_m`` of ``r - x`` over ``window`` (the true
  displacement in simulation; on hardware, where ``x`` is unknown, the laser reading
  ``y_meas``; the metric ``error_signal`` says which),
* ``energy_A2s`` = sum of ``u^2 dt`` over the whole run (eq. 5.1),
* the feedforward's loop gain ``K h s_max`` and whether it is beyond the discrete
  stability limit (2): such runs are flagged, not refused.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from msmctl.backends.paramset import from_controller
from msmctl.blocks.loop import SIGNAL_UNITS, allocate_outputs, run_closed_loop
from msmctl.build import build_blocks, design_gains, margins, model_stroke
from msmctl.design import WARN_PHASE_MARGIN_DEG, stability_problem
from msmctl.errors import SpecError
from msmctl.kinds.logged import check_tracking_log, run_tracking_log
from msmctl.kinds.metrics import tracking_metrics
from msmctl.kinds.on_target import Link, log_signals, run_on_link, target_metrics
from msmctl.signals import generate
from msmctl.store import RunResult

#: samples of a run's first chunk: enough to time the kernel, short enough to be a small
#: share of any run
FIRST_CHUNK = 4_096
#: kernel seconds between two progress reports (and Ctrl-C checks): long enough that a
#: report's fixed cost is a negligible share of it, short enough for a prompt Ctrl-C
PROGRESS_S = 0.2


def next_chunk(samples: int, seconds: float) -> int:
    """The next chunk's samples from the last one's (``samples`` in ``seconds``): about
    :data:`PROGRESS_S` of kernel time, growing at most 16-fold a chunk (a first chunk timed
    too short to trust does not make the next one run for minutes)."""
    if seconds <= 0.0:
        return samples * 16
    return max(FIRST_CHUNK, min(samples * 16, int(samples * PROGRESS_S / seconds)))


def run_tracking(
    spec: Any, *, progress=None, link: Link | None = None, shown: str | None = None
) -> RunResult:
    """Run a tracking spec on the simulation backend, or on hardware through ``link``;
    a spec with a recorded ``measurement`` is read from its log instead
    (:func:`msmctl.kinds.logged.run_tracking_log`)."""

    if getattr(spec, "measurement", None) is not None:
        return run_tracking_log(spec, progress=progress)
    fs = spec.sim.fs
    n = spec.sim.n_samples
    r = generate(spec.reference, fs, n, seed=spec.seed, stream=1)
    plant, controller, info = build_blocks(spec, shown=shown)
    if link is not None:
        return _run_on_target(spec, r, controller, info, link, progress)

    noise = (
        controller.sensor.noise(n, seed=spec.seed + 7919)
        if controller.sensor.noise_std > 0
        else np.zeros(n)
    )
    q = float(spec.sensor.quantisation)
    # load (or compile) the kernel variant first, timed apart as load_s; reset after
    t0 = time.perf_counter()
    run_closed_loop(plant, controller, r[:2], noise[:2], q)
    load_s = time.perf_counter() - t0
    plant.reset()
    controller.reset()
    # every output once at full length, its pages taken before the loop: the chunks are
    # written in place, nothing is allocated or copied per chunk
    out = allocate_outputs(n)
    status, message = "completed", ""
    kernel_s = 0.0
    done = 0
    chunk = FIRST_CHUNK
    try:
        while done < n:
            stop = min(done + chunk, n)
            t0 = time.perf_counter()
            _, k = run_closed_loop(
                plant, controller, r[done:stop], noise[done:stop], q, out=out, offset=done
            )
            dt = time.perf_counter() - t0
            kernel_s += dt
            if k < stop - done:
                at = done + k
                status, message = "diverged", f"non-finite or runaway state at t = {at / fs:.6g} s"
                done = at
                break
            chunk = next_chunk(stop - done, dt)
            done = stop
            if progress is not None:
                progress(done, n)
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted at t = {done / fs:.6g} s"
    signals = {k: v[:done] for k, v in out.items()}
    signals["r"] = r[:done]
    signals["t"] = np.arange(done) / fs
    metrics: dict[str, Any] = dict(info)
    metrics.update(
        tracking_metrics(
            signals["t"],
            signals["r"],
            signals["x"],
            signals["u"],
            fs,
            tuple(spec.window) if spec.window else None,
        )
    )
    metrics.update(
        error_signal="x",
        n_samples=int(done),
        realtime_factor=done / fs / kernel_s if kernel_s > 0 else float("nan"),
    )
    if info.get("ff_beyond_stability_limit"):
        note = (
            f"feedforward loop gain K*h*s = {info['ff_loop_gain']:.3g} is beyond the "
            f"stability limit {info['ff_stability_limit']:g}: expect oscillation"
        )
        message = f"{message}; {note}" if message else note
    model = controller.ff.model if controller.ff is not None else None
    return RunResult(
        signals={k: (v, SIGNAL_UNITS[k]) for k, v in signals.items()},
        metrics=metrics,
        model=model,
        status=status,
        message=message,
        timing={"kernel_s": kernel_s, "load_s": load_s},
    )


def _run_on_target(spec, r, controller, info, link: Link, progress=None) -> RunResult:
    """The same run on msmtarget: the loop compiled into a parameter set, run there, and
    its log stored under the simulation's signal names.

    The metrics are :func:`tracking_metrics` of the log: on the error ``r - x`` where the
    target knows the true displacement (its ``sim`` I/O), else on the laser reading
    ``y_meas`` (``error_signal`` says which), with the same window and energy rules.
    """
    fs = spec.sim.fs
    controller.reset()
    blob = from_controller(controller, r, **link.policy(fs))
    run, target = run_on_link(link, blob, progress=progress)
    signals = log_signals(run.records, fs)
    sig = {k: v for k, (v, _) in signals.items()}
    error = "x" if run.records.size and np.isfinite(sig["x"]).all() else "y_meas"
    metrics: dict[str, Any] = dict(info)
    metrics.update(
        tracking_metrics(
            sig["t"],
            sig["r"],
            sig[error],
            sig["u"],
            fs,
            tuple(spec.window) if spec.window else None,
        )
    )
    metrics.update(error_signal=error, n_samples=int(run.records.size))
    metrics.update(target_metrics(run, target))
    message = run.message
    if info.get("ff_beyond_stability_limit"):
        note = (
            f"feedforward loop gain K*h*s = {info['ff_loop_gain']:.3g} is beyond the "
            f"stability limit {info['ff_stability_limit']:g}: expect oscillation"
        )
        message = f"{message}; {note}" if message else note
    return RunResult(
        signals=signals,
        metrics=metrics,
        model=controller.ff.model if controller.ff else None,
        status=run.status,
        message=message,
        after_store=run.discard,
    )


def check(spec: Any, shown: str) -> list[str]:
    """What can be known about a tracking run before it runs; raises :class:`SpecError`
    for what must not run, returns warnings for what may.

    * The PI's closed loop (the loop its design uses: ``R G F exp(-s tau)``) must not have
      a negative margin unless ``controller.allow_unstable``; below 30 deg of phase margin
      a warning says it is poorly damped.
    * The reference must stay within the plant's stroke (the output range of its major
      loop over the current limits, 10 % either side) unless ``allow_beyond_stroke``.
    """
    warnings: list[str] = []
    if getattr(spec, "measurement", None) is not None:  # the log first: bad data, one line
        warnings += check_tracking_log(spec, shown)
    ctl = spec.controller
    if ctl.mode in ("feedback", "both"):
        kp, ki, info = design_gains(spec)
        if "pi_phase_margin_deg" in info:
            pm, gm = info["pi_phase_margin_deg"], info["pi_gain_margin_db"]
        else:
            _, pm, gm = margins(kp, ki, spec)
        problem = stability_problem(pm, gm)
        if problem is not None and not ctl.allow_unstable:
            raise SpecError(
                f"{problem} (kp = {kp:.4g} A/m, ki = {ki:.4g} A/(m s)); set "
                f"controller.allow_unstable: true to run it anyway",
                file=shown,
                key="controller.pi",
            )
        if problem is None and pm < WARN_PHASE_MARGIN_DEG:
            warnings.append(
                f"{shown}: controller.pi: phase margin {pm:.1f} deg is below "
                f"{WARN_PHASE_MARGIN_DEG:g} deg: the loop is poorly damped"
            )
    if not spec.allow_beyond_stroke:
        lo, hi = spec.plant.current_limits
        if spec.plant.hysteresis is not None:
            y_lo, y_hi = model_stroke(spec.plant.hysteresis, lo, hi, seed=spec.seed)
        else:  # the linear plant: G's static gain over the current range
            num, den = spec.plant.dynamics.num, spec.plant.dynamics.den
            dc = num[-1] / den[-1] if den[-1] else float("inf")
            y_lo, y_hi = sorted((dc * lo, dc * hi))
        margin = 0.1 * (y_hi - y_lo)
        r = generate(spec.reference, spec.sim.fs, spec.sim.n_samples, seed=spec.seed, stream=1)
        r_lo, r_hi = float(np.min(r)), float(np.max(r))
        if r_lo < y_lo - margin or r_hi > y_hi + margin:
            raise SpecError(
                f"the reference spans [{r_lo:.4g}, {r_hi:.4g}] m, beyond the "
                f"plant's stroke [{y_lo:.4g}, {y_hi:.4g}] m; set "
                f"allow_beyond_stroke: true to run it anyway",
                file=shown,
                key="reference",
            )
    return warnings
