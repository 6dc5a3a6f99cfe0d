"""The ``tracking`` experiment kind: position control of the actuator (thesis ch. 3 and 5).

Config -> blocks (:class:`msmctl.loop.Plant`, :class:`msmctl.loop.Controller`) -> one run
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
from functools import lru_cache
from typing import Any

import numpy as np

from msmctl.store import RunResult

#: chunk of samples between progress reports and Ctrl-C checks
CHUNK = 20_000


def design_gains(spec: Any) -> tuple[float, float, dict[str, float]]:
    """PI gains of a spec: given directly, or by Bode synthesis (eq. 3.2) on its plant.

    The synthesis uses the plant's *linear* dynamics G (not normalised) and the sensor
    filter F, as the thesis did (eq. 3.3).
    """
    from msmctl.config import PIGains

    pi = spec.controller.pi
    if isinstance(pi, PIGains):
        return float(pi.kp), float(pi.ki), {}
    dyn = spec.plant.dynamics
    d = _design((tuple(dyn.num), tuple(dyn.den)), spec.sensor.filter_hz, pi.bandwidth,
                pi.phase_margin_deg, dyn.delay)
    info = {"pi_crossover_rad_s": d.crossover_rad_s, "pi_phase_margin_deg": d.phase_margin_deg,
            "pi_gain_margin_db": d.gain_margin_db}
    return d.kp, d.ki, info


@lru_cache(maxsize=64)
def _design(G: tuple, filter_hz: float | None, bandwidth: float, phase_margin_deg: float,
            delay: float):
    """:func:`msmctl.control.design_pi`, once per design in a process: a sweep's runs share
    it, and its margin search takes 0.15 s."""
    from msmctl.control import design_pi
    from msmctl.dynamics import sensor_filter_coefficients

    F = sensor_filter_coefficients(filter_hz) if filter_hz else None
    return design_pi(G, F, bandwidth=bandwidth, phase_margin_deg=phase_margin_deg,
                     delay=delay)


def build_blocks(spec: Any, *, shown: str | None = None):
    """Plant, controller and feedforward of a tracking spec.

    Returns
    -------
    plant : msmctl.loop.Plant
    controller : msmctl.loop.Controller
    info : dict
        Design figures (PI margins, feedforward loop gain) for the run's metrics.
    """
    from msmctl.control import DiscretePI
    from msmctl.dynamics import normalised
    from msmctl.errors import SpecError
    from msmctl.experiments import build_model
    from msmctl.feedforward import STABILITY_LIMIT, Feedforward
    from msmctl.loop import Controller, Plant
    from msmctl.safety import check_current_limits
    from msmctl.sensor import Sensor

    fs = spec.sim.fs
    u_lo, u_hi = check_current_limits(*spec.plant.current_limits, file=shown,
                                      key="plant.current_limits")
    dyn = spec.plant.dynamics
    hyst = build_model(spec.plant.hysteresis, seed=spec.seed) if spec.plant.hysteresis else None
    G = (list(dyn.num), list(dyn.den))
    if dyn.normalise:
        G = normalised(G)
    plant = Plant(hyst, G, dyn.delay, fs)

    sensor = Sensor(fs=fs, noise_std=float(spec.sensor.noise_std),
                    quantisation=spec.sensor.quantisation, filter_hz=spec.sensor.filter_hz)
    mode = spec.controller.mode
    info: dict[str, float] = {}
    pi = None
    if mode in ("feedback", "both"):
        kp, ki, info = design_gains(spec)
        pi = DiscretePI(kp, ki, fs, u_lo, u_hi)
        info.update(pi_kp=kp, pi_ki=ki)
    ff = None
    if mode in ("feedforward", "both"):
        ffs = spec.controller.feedforward
        if ffs.model is not None:
            model = build_model(ffs.model, seed=spec.seed)
        elif hyst is not None:
            # the thesis (sections 5.2-5.3) feeds forward with the plant's own model
            model = build_model(spec.plant.hysteresis, seed=spec.seed)
        else:
            raise SpecError("a feedforward on a linear plant needs a model",
                            file=shown, key="controller.feedforward.model")
        ff = Feedforward(model, ffs.K, fs, ffs.substeps, u_lo, u_hi)
        gain = ff.loop_gain()
        info.update(ff_K=ffs.K, ff_substeps=ffs.substeps, ff_max_slope=ff.max_slope(),
                    ff_loop_gain=gain, ff_stability_limit=STABILITY_LIMIT,
                    ff_beyond_stability_limit=int(gain > STABILITY_LIMIT))
    controller = Controller(mode, sensor, pi, ff, fs, u_lo, u_hi)
    return plant, controller, info


def tracking_metrics(t: np.ndarray, r: np.ndarray, x: np.ndarray, u: np.ndarray, fs: float,
                     window: tuple[float, float] | None) -> dict[str, float]:
    """MSE (m^2), RMSE (m), max |error| (m) of ``r - x`` over ``window``; energy (A^2 s).

    The window is closed, ``t0 <= t <= t1`` (the thesis's [46, 48] s); ``None`` means the
    whole run. Energy is eq. 5.1, ``sum u^2 / fs`` over every sample.
    """
    t0, t1 = (float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0) \
        if window is None else window
    sel = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    out = {"window_t0_s": float(t0), "window_t1_s": float(t1),
           "window_samples": int(sel.sum()), "energy_A2s": float(np.sum(u * u) / fs)}
    if sel.any():
        e = r[sel] - x[sel]
        mse = float(np.mean(e * e))
        out.update(mse_m2=mse, rmse_m=float(np.sqrt(mse)),
                   max_abs_error_m=float(np.max(np.abs(e))))
    else:
        out.update(mse_m2=float("nan"), rmse_m=float("nan"), max_abs_error_m=float("nan"))
    return out


def run_tracking(spec: Any, *, progress=None, backend: str = "sim", target: str | None = None,
                 timeout_periods: float | None = None, start_timeout: float | None = None,
                 shown: str | None = None) -> RunResult:
    """Run a tracking spec on the simulation (``sim``) or hardware (``udp``) backend."""
    from msmctl.loop import SIGNAL_UNITS, run_closed_loop
    from msmctl.signals import generate

    fs = spec.sim.fs
    n = spec.sim.n_samples
    r = generate(spec.reference, fs, n, seed=spec.seed, stream=1)
    plant, controller, info = build_blocks(spec, shown=shown)
    if backend == "udp":
        return _run_on_target(spec, r, controller, info, target, timeout_periods,
                              start_timeout)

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


def _run_on_target(spec, r, controller, info, target, timeout_periods=None,
                   start_timeout=None) -> RunResult:
    """The same controller, paced by a real-time target over UDP.

    On hardware the true displacement is unknown: the metrics use the laser reading
    ``y_meas`` (``error_signal``), and samples lost on the wire are left out of them.
    """
    from msmctl.backends.udp import LoopController, run_udp
    from msmctl.errors import SpecError

    if not target:
        raise SpecError("the udp backend needs --target HOST:PORT", key="--target")
    fs = spec.sim.fs
    from msmctl.safety import HOST_TIMEOUT_PERIODS

    res = run_udp(target, r, fs, LoopController(controller),
                  limits=(controller.u_lo, controller.u_hi),
                  timeout_periods=timeout_periods or HOST_TIMEOUT_PERIODS,
                  **({"start_timeout": start_timeout} if start_timeout else {}))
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


def target_plant(spec: Any):
    """The plant side of a tracking spec for the UDP target emulator: actuator + laser.

    Returns a :class:`msmctl.backends.target.LoopPlant` over :class:`msmctl.loop.Plant`, with
    the spec's sensor noise (same seed as the simulation) and quantisation.
    """
    from msmctl.backends.target import LoopPlant

    plant, controller, _ = build_blocks(spec)
    return LoopPlant(plant, noise=float(controller.sensor.noise_std),
                     quantisation=float(spec.sensor.quantisation), seed=spec.seed + 7919)
