"""Experiment kinds and the runner that executes a spec file.

An experiment kind is a function ``(spec, *, progress) -> RunResult`` registered in
:data:`EXPERIMENTS` under its spec's ``kind``; :func:`execute` is the typed function behind
``msmctl run`` (and ``make run``): load and validate every grid point, build every model once
to catch bad parameters before anything runs, then run each point and store its file.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel

from msmctl.config import (
    KPSpec,
    PiecewiseSpec,
    PreisachSpec,
    RunConfig,
    StoredModelSpec,
    load_runs,
)
from msmctl.errors import SpecError
from msmctl.store import RunResult

Progress = Callable[[int, int], None]


# --------------------------------------------------------------------------- config -> objects
def build_model(spec: Any, *, seed: int = 0):
    """Build the hysteresis model a model spec describes.

    Parameters
    ----------
    spec : PreisachSpec | PiecewiseSpec | KPSpec | StoredModelSpec
        The validated model spec.
    seed : int
        The run's seed, used by a random Preisach density without its own ``seed``.

    Returns
    -------
    msmctl.hysteresis.base.HysteresisModel
    """
    import msmctl.hysteresis as hyst

    if isinstance(spec, PreisachSpec):
        if spec.alpha is not None:
            return hyst.Preisach(np.asarray(spec.alpha), np.asarray(spec.beta),
                                 np.asarray(spec.weights), scale=spec.scale, offset=spec.offset)
        density = np.asarray(spec.density) if isinstance(spec.density, list) else spec.density
        extra = {k: getattr(spec, k) for k in ("centre", "width") if getattr(spec, k) is not None}
        return hyst.Preisach.grid(n=spec.n, lo=spec.lo, hi=spec.hi, density=density,
                                  seed=spec.seed if spec.seed is not None else seed,
                                  scale=spec.scale, offset=spec.offset, **extra)
    if isinstance(spec, PiecewiseSpec):
        kwargs = {k: getattr(spec, k) for k in ("rise_thresholds", "rise_levels",
                                                 "fall_thresholds", "fall_levels")
                  if getattr(spec, k) is not None}
        return hyst.PiecewiseActuator(**kwargs)
    if isinstance(spec, KPSpec):
        return hyst.KP(np.asarray(spec.alpha), np.asarray(spec.beta), np.asarray(spec.weights),
                       np.asarray(spec.widths), offset=spec.offset)
    if isinstance(spec, StoredModelSpec):
        from msmctl.store import read_model

        return read_model(spec.from_)
    raise TypeError(f"not a model spec: {type(spec).__name__}")


_MODEL_SPECS = (PreisachSpec, PiecewiseSpec, KPSpec, StoredModelSpec)


def _model_specs(node: Any, path: str = "") -> Iterable[tuple[str, Any]]:
    """Every model spec inside a validated spec, with its dotted key path."""
    if isinstance(node, _MODEL_SPECS):
        yield path, node
    elif isinstance(node, BaseModel):
        for name in type(node).model_fields:
            yield from _model_specs(getattr(node, name), f"{path}.{name}" if path else name)
    elif isinstance(node, list | tuple):
        for i, item in enumerate(node):
            yield from _model_specs(item, f"{path}.{i}")


def preflight(run: RunConfig, shown: str) -> None:
    """Build every model of a run once, so bad parameters are reported before any run."""
    for path, spec in _model_specs(run.spec):
        try:
            build_model(spec, seed=run.spec.seed)
        except (ValueError, TypeError) as exc:
            note = f" (grid point {run.label})" if run.params else ""
            raise SpecError(f"{exc}{note}", file=shown, key=path) from None


# --------------------------------------------------------------------------- experiment kinds
def run_hysteresis(spec: Any, *, progress: Progress | None = None, backend: str = "sim",
                   target: str | None = None, timeout_periods: float | None = None,
                   start_timeout: float | None = None) -> RunResult:
    """Open-loop response of a hysteresis model to an input signal (thesis section 2.3).

    Signals: ``t`` (s), ``u`` (the input's units), ``y`` (the model's output units).
    Metrics: sample count, input and output ranges, final output, relay count (Preisach),
    wall time and real-time factor of the model evaluation. On the ``udp`` backend the
    input current drives the real actuator and ``y`` is the laser reading (m): the
    measured hysteresis loop.
    """
    from msmctl.backends.sim import run_open_loop
    from msmctl.signals import generate, time_vector

    model = build_model(spec.model, seed=spec.seed)
    n = spec.sim.n_samples
    fs = spec.sim.fs
    u = generate(spec.input, fs, n, seed=spec.seed, stream=1)
    if backend == "udp":
        return _open_loop_on_target(u, fs, target, timeout_periods, start_timeout)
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


def _open_loop_on_target(u: np.ndarray, fs: float, target: str | None,
                         timeout_periods: float | None, start_timeout: float | None
                         ) -> RunResult:
    """Drive a real-time target with the current ``u`` (A), clamped to the rated range, and
    record its readings."""
    from msmctl.backends.udp import OpenLoop, run_udp
    from msmctl.safety import HOST_TIMEOUT_PERIODS, RATED_CURRENT

    if not target:
        raise SpecError("the udp backend needs --target HOST:PORT", key="--target")
    res = run_udp(target, u, fs, OpenLoop(), limits=RATED_CURRENT,
                  timeout_periods=timeout_periods or HOST_TIMEOUT_PERIODS,
                  **({"start_timeout": start_timeout} if start_timeout else {}))
    sig = {k: np.asarray(v, dtype=np.float64) for k, v in res.signals.items()}
    metrics: dict[str, Any] = {f"udp_{k}": v for k, v in res.metrics.items()}
    y = sig.get("y_meas", np.zeros(0))
    ok = np.isfinite(y)
    metrics["n_samples"] = int(y.size)
    if ok.any():
        metrics.update(y_min=float(y[ok].min()), y_max=float(y[ok].max()),
                       y_pp=float(np.ptp(y[ok])))
    signals = {"t": (sig.get("t", np.zeros(0)), "s"), "u": (sig.get("u", np.zeros(0)), "A"),
               "y": (y, "m")}
    status = {"ok": "completed"}.get(res.status, res.status)
    return RunResult(signals=signals, metrics=metrics, status=status, message=res.reason or "")


def run_tracking(spec: Any, *, progress: Progress | None = None, backend: str = "sim",
                 target: str | None = None, timeout_periods: float | None = None,
                 start_timeout: float | None = None) -> RunResult:
    """Closed-loop tracking (thesis ch. 3 and 5); see :mod:`msmctl.tracking`."""
    from msmctl.tracking import run_tracking as run

    return run(spec, progress=progress, backend=backend, target=target,
               timeout_periods=timeout_periods, start_timeout=start_timeout)


def run_identification(spec: Any, *, progress: Progress | None = None) -> RunResult:
    """Hysteresis identification (thesis ch. 4, Table 5.1); see :mod:`msmctl.ident_experiments`."""
    from msmctl.ident_experiments import run_identification_spec

    return run_identification_spec(spec, progress=progress)


#: experiment ``kind`` -> function(spec, *, progress) -> RunResult; add new kinds here
EXPERIMENTS: dict[str, Callable[..., RunResult]] = {
    "hysteresis": run_hysteresis,
    "tracking": run_tracking,
    "identification": run_identification,
}
#: kinds that can run on the hardware (udp) backend
HARDWARE_KINDS = ("hysteresis", "tracking")
BACKENDS = ("sim", "udp")


# --------------------------------------------------------------------------- the runner
class Reporter(Protocol):
    """What :func:`execute` tells its caller while it runs (the CLI draws progress bars)."""

    def start(self, index: int, count: int, label: str) -> None: ...
    def progress(self, done: int, total: int) -> None: ...
    def finish(self, outcome: RunOutcome) -> None: ...


@dataclass
class RunOutcome:
    """One executed run, as the summary table and ``--json`` show it."""

    file: str
    status: str
    params: dict[str, Any]
    metrics: dict[str, Any]
    config_hash: str
    label: str
    message: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (non-finite metrics become strings)."""
        def clean(v: Any) -> Any:
            if isinstance(v, float) and not np.isfinite(v):
                return str(v)
            return v

        return {"file": self.file, "status": self.status, "params": self.params,
                "metrics": {k: clean(v) for k, v in self.metrics.items()},
                "config_hash": self.config_hash, "message": self.message}


@dataclass
class Execution:
    """All runs of one ``msmctl run``; ``interrupted`` if Ctrl-C stopped it."""

    runs: list[RunOutcome] = field(default_factory=list)
    interrupted: bool = False

    @property
    def exit_code(self) -> int:
        """130 if interrupted, 1 if a run failed, else 0 (diverged runs are results)."""
        if self.interrupted:
            return 130
        return 1 if any(r.status == "failed" for r in self.runs) else 0


def prepare(spec_path: str | Path, sets: Iterable[str] = (), backend: str = "sim"
            ) -> list[RunConfig]:
    """Load, expand and validate a spec and build its models; raises :class:`SpecError`."""
    from msmctl.safety import check_current_limits

    if backend not in BACKENDS:
        raise SpecError(f"unknown backend {backend!r}; expected one of {BACKENDS}",
                        key="--backend")
    runs = load_runs(spec_path, sets)
    for run in runs:
        if backend != "sim" and run.spec.kind not in HARDWARE_KINDS:
            raise SpecError(f"kind {run.spec.kind!r} runs on the simulation backend only "
                            f"(hardware: {', '.join(HARDWARE_KINDS)})", file=str(spec_path),
                            key="kind")
        plant = getattr(run.spec, "plant", None)
        if plant is not None and hasattr(plant, "current_limits"):
            # safety: no spec may ask for more than the actuator's rated current
            check_current_limits(*plant.current_limits, file=str(spec_path),
                                 key="plant.current_limits")
        if run.spec.kind not in EXPERIMENTS:
            raise SpecError(f"no experiment function for kind {run.spec.kind!r}",
                            file=str(spec_path), key="kind")
        preflight(run, str(spec_path))
    return runs


def run_file_path(run: RunConfig, out_dir: Path) -> Path:
    """``<out_dir>/<label>-<hash8>.h5``."""
    return out_dir / f"{run.label}-{run.config_hash[:8]}.h5"


def execute(spec_path: str | Path, sets: Iterable[str] = (), out: str | Path | None = None,
            *, reporter: Reporter | None = None, runs: list[RunConfig] | None = None,
            backend: str = "sim", target: str | None = None,
            timeout_periods: float | None = None, start_timeout: float | None = None
            ) -> Execution:
    """Run every grid point of a spec and write one run file each.

    Parameters
    ----------
    spec_path : path-like
        The YAML spec.
    sets : iterable of str
        ``key.path=value`` overrides.
    out : path-like, optional
        Output directory (default ``results/<name>``).
    reporter : Reporter, optional
        Receives progress.
    runs : list of RunConfig, optional
        Already prepared runs (skips :func:`prepare`).

    Returns
    -------
    Execution
        The outcomes; stops early (``interrupted``) on Ctrl-C, after saving the partial run.

    Raises
    ------
    SpecError
        For bad input, before any run starts or any file is written.
    """
    from msmctl.store import write_run
    from msmctl.sweep import cached_outcome

    runs = prepare(spec_path, sets, backend) if runs is None else runs
    hw = {"backend": backend, "target": target, "timeout_periods": timeout_periods,
          "start_timeout": start_timeout} if backend != "sim" else {}
    result = Execution()
    for index, run in enumerate(runs):
        spec = run.spec
        out_dir = Path(out) if out is not None else Path("results") / spec.name
        path = run_file_path(run, out_dir)
        if reporter is not None:
            reporter.start(index, len(runs), run.label)
        hit = cached_outcome(run, out_dir) if not hw else None  # resume by config hash
        if hit is not None:
            result.runs.append(hit)
            if reporter is not None:
                reporter.finish(hit)
            continue
        interrupted = False
        try:
            res = EXPERIMENTS[spec.kind](spec, progress=reporter.progress if reporter else None,
                                         **hw)
        except KeyboardInterrupt:
            res = RunResult(status="interrupted", message="interrupted before any sample ran")
            interrupted = True
        except Exception as exc:  # a bug or an unforeseen input: record it, go on
            res = RunResult(status="failed", message=f"{type(exc).__name__}: {exc}")
        interrupted = interrupted or res.status == "interrupted"
        try:
            write_run(path, res, config_text=run.yaml_text, config_hash=run.config_hash,
                      seed=spec.seed, schema_version=spec.schema_version, kind=spec.kind,
                      name=spec.name, params=run.params)
        except KeyboardInterrupt:
            interrupted = True
        outcome = RunOutcome(file=str(path), status=res.status, params=run.params,
                             metrics=dict(res.metrics), config_hash=run.config_hash,
                             label=run.label, message=res.message)
        result.runs.append(outcome)
        if reporter is not None:
            reporter.finish(outcome)
        if interrupted:
            result.interrupted = True
            break
    return result
