"""The ``tracking`` experiment kind: position control of the actuator (thesis ch. 3 and 5).

Config -> blocks (:class:`msmctl.blocks.loop.Plant`, :class:`~msmctl.blocks.loop.Controller`)
-> one run
of the closed-loop kernel on the simulation backend (or of the paced UDP loop on hardware)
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

from msmctl.backends.udp import Link, LoopController
from msmctl.blocks.loop import SIGNAL_UNITS, run_closed_loop
from msmctl.build import build_blocks, build_model, design_gains, plant_tf_for_design
from msmctl.design import WARN_PHASE_MARGIN_DEG, pi_margins, stability_problem
from msmctl.errors import SpecError
from msmctl.kinds.metrics import tracking_metrics
from msmctl.signals import generate
from msmctl.store import RunResult

#: chunk of samples between progress reports and Ctrl-C checks
CHUNK = 20_000


def run_tracking(spec: Any, *, progress=None, link: Link | None = None,
                 shown: str | None = None) -> RunResult:
    """Run a tracking spec on the simulation backend, or on hardware through ``link``."""

    fs = spec.sim.fs
    n = spec.sim.n_samples
    r = generate(spec.reference, fs, n, seed=spec.seed, stream=1)
    plant, controller, info = build_blocks(spec, shown=shown)
    if link is not None:
        return _run_on_target(spec, r, controller, info, link)

    noise = controller.sensor.noise(n, seed=spec.seed + 7919) \
        if controller.sensor.noise_std > 0 else np.zeros(n)
    q = float(spec.sensor.quantisation)
    # compile (or load from cache) first, so wall time is simulation only; reset after
    run_closed_loop(plant, controller, r[:2], noise[:2], q)
    plant.reset()
    controller.reset()
    parts: list[dict[str, np.ndarray]] = []
    status, message = "completed", ""
    start = time.perf_counter()
    done = 0
    try:
        while done < n:
            stop = min(done + CHUNK, n)
            sig, k = run_closed_loop(plant, controller, r[done:stop], noise[done:stop], q)
            parts.append(sig)
            if k < stop - done:
                at = done + k
                status, message = "diverged", f"non-finite or runaway state at t = {at / fs:.6g} s"
                done = at
                break
            done = stop
            if progress is not None:
                progress(done, n)
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted at t = {done / fs:.6g} s"
    wall = time.perf_counter() - start
    signals = {k: np.concatenate([p[k] for p in parts]) if parts else np.zeros(0)
               for k in SIGNAL_UNITS}
    signals["t"] = np.arange(signals["r"].size) / fs
    metrics: dict[str, Any] = dict(info)
    metrics.update(tracking_metrics(signals["t"], signals["r"], signals["x"], signals["u"], fs,
                                    tuple(spec.window) if spec.window else None))
    metrics.update(error_signal="x", n_samples=int(signals["t"].size), wall_time_s=wall,
                   realtime_factor=(signals["t"].size / fs) / wall if wall > 0 else float("nan"))
    if info.get("ff_beyond_stability_limit"):
        note = (f"feedforward loop gain K*h*s = {info['ff_loop_gain']:.3g} is beyond the "
                f"stability limit {info['ff_stability_limit']:g}: expect oscillation")
        message = f"{message}; {note}" if message else note
    model = controller.ff.model if controller.ff is not None else None
    return RunResult(signals={k: (v, SIGNAL_UNITS[k]) for k, v in signals.items()},
                     metrics=metrics, model=model, status=status, message=message)


def _run_on_target(spec, r, controller, info, link: Link) -> RunResult:
    """The same controller, paced by a real-time target over UDP.

    On hardware the true displacement is unknown: the metrics use the laser reading
    ``y_meas`` (``error_signal``), and samples lost on the wire are left out of them.
    """

    fs = spec.sim.fs
    res = link.run(r, fs, LoopController(controller), (controller.u_lo, controller.u_hi))
    sig = {k: np.asarray(v) for k, v in res.signals.items()}
    n = sig["t"].size if "t" in sig else 0
    metrics: dict[str, Any] = dict(info)
    metrics.update({f"udp_{k}" if not k.startswith("udp_") else k: v
                    for k, v in res.metrics.items()})
    ok = np.isfinite(sig["y_meas"]) if n else np.zeros(0, dtype=bool)
    metrics.update(tracking_metrics(sig["t"][ok], sig["r"][ok], sig["y_meas"][ok],
                                    sig["u"], fs, tuple(spec.window) if spec.window else None))
    metrics.update(error_signal="y_meas", n_samples=int(n))
    status = {"ok": "completed"}.get(res.status, res.status)
    units = {**res.units}
    signals = {k: (v.astype(np.float64), units.get(k, "1")) for k, v in sig.items()}
    return RunResult(signals=signals, metrics=metrics,
                     model=controller.ff.model if controller.ff else None,
                     status=status, message=res.reason or "")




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
    ctl = spec.controller
    if ctl.mode in ("feedback", "both"):
        kp, ki, info = design_gains(spec)
        if "pi_phase_margin_deg" in info:
            pm, gm = info["pi_phase_margin_deg"], info["pi_gain_margin_db"]
        else:
            G, F, delay = plant_tf_for_design(spec)
            _, pm, gm = pi_margins(kp, ki, G, F, delay)
        problem = stability_problem(pm, gm)
        if problem is not None and not ctl.allow_unstable:
            raise SpecError(f"{problem} (kp = {kp:.4g} A/m, ki = {ki:.4g} A/(m s)); set "
                            f"controller.allow_unstable: true to run it anyway", file=shown,
                            key="controller.pi")
        if problem is None and pm < WARN_PHASE_MARGIN_DEG:
            warnings.append(f"{shown}: controller.pi: phase margin {pm:.1f} deg is below "
                            f"{WARN_PHASE_MARGIN_DEG:g} deg: the loop is poorly damped")
    if not spec.allow_beyond_stroke:
        lo, hi = spec.plant.current_limits
        if spec.plant.hysteresis is not None:
            model = build_model(spec.plant.hysteresis, seed=spec.seed)
            up = np.linspace(lo, hi, 2001)
            y = model.apply(np.concatenate([up, up[::-1]]))
            y_lo, y_hi = float(y.min()), float(y.max())
        else:  # the linear plant: G's static gain over the current range
            num, den = spec.plant.dynamics.num, spec.plant.dynamics.den
            dc = num[-1] / den[-1] if den[-1] else float("inf")
            y_lo, y_hi = sorted((dc * lo, dc * hi))
        margin = 0.1 * (y_hi - y_lo)
        r = generate(spec.reference, spec.sim.fs, spec.sim.n_samples, seed=spec.seed,
                     stream=1)
        r_lo, r_hi = float(np.min(r)), float(np.max(r))
        if r_lo < y_lo - margin or r_hi > y_hi + margin:
            raise SpecError(f"the reference spans [{r_lo:.4g}, {r_hi:.4g}] m, beyond the "
                            f"plant's stroke [{y_lo:.4g}, {y_hi:.4g}] m; set "
                            f"allow_beyond_stroke: true to run it anyway", file=shown,
                            key="reference")
    return warnings
