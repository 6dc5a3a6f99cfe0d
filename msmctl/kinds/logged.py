"""Tracking runs recorded elsewhere (``measurement: {from: FILE, ...}`` in a tracking spec).

A lab whose rig runs its own target (a Simulink Real-Time or dSPACE model fed by
``msmctl export``) brings the run's log back; msmctl does not simulate the run, it reads
the log (:func:`msmctl.kinds.recorded.read_log`: CSV, HDF5, MAT-files, the same checks as
identification's recorded data) and computes the metrics with
:func:`msmctl.kinds.metrics.tracking_metrics`, the one function the simulated and the
hardware runs use: the error ``r - y`` of the log's reference and position over the spec's
``window`` (in the log's own time), the energy over the whole log (at most ``sim.duration``).

The spec's plant, controller and reference still describe what the rig ran (the design
figures, e.g. the PI gains, go into the metrics as in simulation); the reference the log
holds is the one the metrics use, and ``reference_max_abs_diff_m`` says how far it is
from the spec's.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from msmctl.build import build_blocks
from msmctl.errors import SpecError
from msmctl.kinds.metrics import tracking_metrics
from msmctl.kinds.recorded import Log, read_log
from msmctl.signals import generate
from msmctl.store import RunResult

#: msmctl run files a recorded tracking run may come from
TRACKING_RUN_KINDS = ("tracking",)
#: the stored name and unit of each column of a recorded tracking run (the position is
#: stored as ``y_meas``, the measured position, as on the hardware backend)
STORED = {
    "t": ("t", "s"),
    "r": ("r", "m"),
    "u": ("u", "A"),
    "y": ("y_meas", "m"),
    "u_ff": ("u_ff", "A"),
    "u_fb": ("u_fb", "A"),
}


def log_columns(spec: Any) -> dict[str, str]:
    """Column -> the file's name for it, of a tracking spec's ``measurement``."""
    m = spec.measurement
    cols = {"t": m.t, "r": m.r, "u": m.u, "y": m.y}
    cols.update({k: getattr(m, k) for k in ("u_ff", "u_fb") if getattr(m, k) is not None})
    return cols


def load_tracking_log(spec: Any, shown: str | None = None) -> Log:
    """Read and check the log of a recorded tracking spec.

    Besides :func:`~msmctl.kinds.recorded.read_log`'s checks, the spec's ``window`` must
    lie within the log's time span.

    Raises
    ------
    SpecError
        One line naming the data file, the column (``measurement.<column>``) or the
        ``window``, and what is wrong.
    """
    m = spec.measurement
    log = read_log(
        m.from_,
        log_columns(spec),
        spec.sim.fs,
        key="measurement",
        shown=shown,
        max_samples=spec.sim.n_samples,
        run_kinds=TRACKING_RUN_KINDS,
    )
    t = log.signals["t"]
    if spec.window is not None:
        t0, t1 = spec.window
        # as in simulation, a run of duration T has its last sample at T - 1/fs, and a
        # window may end at T
        if t0 < t[0] - 1e-12 or t1 > t[-1] + 1.0 / spec.sim.fs + 1e-12:
            raise SpecError(
                f"{Path(m.from_).name}: the window [{t0:g}, {t1:g}] s is not "
                f"within the log's time [{t[0]:.6g}, {t[-1]:.6g}] s",
                key="window",
                file=shown or m.from_,
            )
    return log


def check_tracking_log(spec: Any, shown: str) -> list[str]:
    """The recorded log read and checked before anything runs; a warning where it is
    shorter than ``sim.duration``."""
    log = load_tracking_log(spec, shown)
    n, want = log.signals["t"].size, spec.sim.n_samples
    if n < want:
        return [
            f"{shown}: measurement: the log has {n} samples, sim.duration asks for "
            f"{want}: the energy is over the {n} the log has"
        ]
    return []


def run_tracking_log(spec: Any, *, progress=None) -> RunResult:
    """A recorded tracking run: the log's signals and their metrics (module docstring).

    Signals: ``t`` (s), ``r``, ``y_meas`` (m), ``u`` (A) and, where the spec names them,
    ``u_ff``, ``u_fb`` (A). Metrics: :func:`tracking_metrics`, the design figures of the
    spec's controller, ``error_signal`` (``y_meas``), ``measurement_source``,
    ``measurement_file``, ``measurement_sha256``, ``measurement_samples``,
    ``measurement_rate_hz``, ``lost_samples`` and ``reference_max_abs_diff_m``.
    """
    start = time.perf_counter()
    log = load_tracking_log(spec)
    s = log.signals
    fs = spec.sim.fs
    _, _, info = build_blocks(spec)
    metrics: dict[str, Any] = dict(info)
    metrics.update(
        tracking_metrics(
            s["t"], s["r"], s["y"], s["u"], fs, tuple(spec.window) if spec.window else None
        )
    )
    r_spec = generate(spec.reference, fs, spec.sim.n_samples, seed=spec.seed, stream=1)
    k = min(r_spec.size, s["r"].size)
    m = spec.measurement
    metrics.update(
        error_signal="y_meas",
        n_samples=int(s["t"].size),
        measurement_source=log.source,
        measurement_file=str(m.from_),
        measurement_sha256=m.sha256 or "",
        measurement_samples=int(s["t"].size),
        measurement_rate_hz=log.rate_hz,
        lost_samples=log.lost,
        reference_max_abs_diff_m=float(np.max(np.abs(r_spec[:k] - s["r"][:k]))),
    )
    metrics["wall_time_s"] = time.perf_counter() - start
    message = ""
    if s["t"].size < spec.sim.n_samples:
        message = f"the log has {s['t'].size} samples, sim.duration asks for {spec.sim.n_samples}"
    if progress is not None:
        progress(1, 1)
    signals = {STORED[c][0]: (v, STORED[c][1]) for c, v in s.items()}
    return RunResult(signals=signals, metrics=metrics, status="completed", message=message)
