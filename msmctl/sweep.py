"""Many runs at once: a local process pool or a dask.distributed cluster, resume by config
hash, and the feedforward-gain sweep behind ``msmctl sweep-k``.

Execution model
---------------
The runs of a spec are cut into coarse *tasks* of several runs each (:func:`chunk_runs`) so
that short runs do not drown in scheduling overhead. Each task is executed by
:func:`msmctl.experiments.execute` inside a worker, which writes every run file itself
through :func:`msmctl.store.write_run` (temporary hidden name, then an atomic rename), so
results land on disk as they finish and a killed sweep leaves only whole files. Workers are
``spawn``-ed processes (numba and ``fork`` do not mix) that live for the whole sweep, so each
compiles -- or loads from numba's cache -- the kernels once. On Dask the workers must see the
output directory at the same path (a shared or local file system).

numba cache: the directory :mod:`msmctl._numba` chooses (``NUMBA_CACHE_DIR``, per user and
per source version unless the user set it) is inherited by the spawned workers through the
environment; numba writes cache files to a temporary name and renames them into place, so
concurrent processes are safe. Dask workers import msmctl and choose the same way.

Resume
------
A run's identity is its config hash. Before anything starts, every run whose file -- any
``*-<hash8>.h5`` in the output directory whose ``config_hash`` attribute matches in full --
has status ``completed`` or ``diverged`` is taken from the file and marked ``cached``;
``failed`` and ``interrupted`` runs are run again.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from msmctl.config import RunConfig
from msmctl.errors import SpecError
from msmctl.experiments import Execution, RunOutcome, run_file_path

#: the grid key ``sweep-k`` adds
K_KEY = "controller.feedforward.K"
#: run statuses that are results and are never recomputed
CACHED_STATUSES = ("completed", "diverged")
#: a task should hold at least this many samples of simulation (coarse tasks) ...
TASK_MIN_SAMPLES = 400_000
#: ... but there should be at least this many tasks per worker (load balance, progress)
TASKS_PER_WORKER = 3
#: the environment variable naming a Dask scheduler
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
#: a temporary run file untouched this long (s) is left over from a killed process
STALE_TEMP_S = 60.0


# --------------------------------------------------------------------------- outcomes
@dataclass
class SweepOutcome(RunOutcome):
    """A :class:`~msmctl.experiments.RunOutcome` that may come from an existing file."""

    cached: bool = False

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict with a ``cached`` flag."""
        out = super().to_json()
        out["cached"] = self.cached
        return out

    @classmethod
    def of(cls, outcome: RunOutcome, cached: bool = False) -> SweepOutcome:
        """Wrap a plain outcome."""
        return cls(file=outcome.file, status=outcome.status, params=outcome.params,
                   metrics=outcome.metrics, config_hash=outcome.config_hash,
                   label=outcome.label, message=outcome.message, cached=cached)


@dataclass
class Sweep(Execution):
    """All runs of one sweep (:class:`SweepOutcome` each), in the order of the input runs;
    exit codes as for ``msmctl run``."""

    @property
    def n_cached(self) -> int:
        """How many runs were taken from existing files."""
        return sum(r.cached for r in self.runs)


class SweepReporter(Protocol):
    """What :func:`run_sweep` tells its caller (the CLI draws a progress bar)."""

    def begin(self, total: int, cached: int, tasks: int, where: str) -> None: ...
    def finish(self, outcome: SweepOutcome) -> None: ...
    def failure(self, outcome: SweepOutcome) -> None: ...


# --------------------------------------------------------------------------- resume
def find_cached(run: RunConfig, out_dir: str | os.PathLike) -> Path | None:
    """The run file in ``out_dir`` that already holds this run's result, if any.

    Any ``*-<hash8>.h5`` file (the label part may differ: the same config reached through
    another grid) whose ``config_hash`` attribute equals the run's in full and whose status
    is ``completed`` or ``diverged``. Unreadable files are ignored (they are re-run and
    replaced).
    """
    import h5py

    out_dir = Path(out_dir)
    digest = run.config_hash
    if not out_dir.is_dir():
        return None
    # hidden temporaries (".<name>.<pid>.tmp") never match this pattern
    for path in sorted(out_dir.glob(f"*-{digest[:8]}.h5")):
        if path.name.startswith("."):
            continue
        try:
            with h5py.File(path, "r") as f:
                attrs = f.attrs
                if (str(_plain(attrs.get("config_hash", ""))) == digest
                        and str(_plain(attrs.get("status", ""))) in CACHED_STATUSES
                        and "signals" in f):
                    return path
        except OSError:
            continue
    return None


def _plain(value: Any) -> Any:
    return value.decode("utf-8") if isinstance(value, bytes) else value


def cached_outcome(run: RunConfig, out_dir: str | os.PathLike) -> SweepOutcome | None:
    """The outcome of a run already stored in ``out_dir`` (see :func:`find_cached`)."""
    from msmctl.store import read_run

    path = find_cached(run, out_dir)
    if path is None:
        return None
    try:
        rec = read_run(path, load_model=False)
    except ValueError:
        return None
    return SweepOutcome(file=str(path), status=rec.status, params=run.params,
                        metrics=dict(rec.metrics), config_hash=run.config_hash,
                        label=run.label, message=str(rec.attrs.get("message", "")),
                        cached=True)


# --------------------------------------------------------------------------- K values
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def parse_k(text: str) -> list[float]:
    """Parse ``--k``: a comma-separated list (``1e5,1e6``) or ``START:STOP:COUNT``
    (``COUNT`` log-spaced values from START to STOP inclusive).

    Returns
    -------
    list of float
        Positive gains in A/(m s), in the given order.

    Raises
    ------
    ValueError
        Naming ``--k`` and what was expected.
    """
    import numpy as np

    text = str(text).strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3 or not all(re.fullmatch(_NUMBER, p.strip()) for p in parts[:2]) \
                or not parts[2].strip().isdigit():
            raise ValueError(f"--k {text!r}: expected START:STOP:COUNT, e.g. 1e2:1e7:11")
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
        if not (start > 0 and stop > 0 and math.isfinite(start) and math.isfinite(stop)):
            raise ValueError(f"--k {text!r}: expected positive START and STOP (log spacing)")
        if not 1 <= count <= 10_000:
            raise ValueError(f"--k {text!r}: expected a COUNT between 1 and 10000")
        if count == 1:
            return [start]
        values = np.logspace(math.log10(start), math.log10(stop), count)
        # exact end points, and round to 12 significant digits so 1e3 stays 1000.0
        values[0], values[-1] = start, stop
        return [float(f"{v:.12g}") for v in values]
    items = [p.strip() for p in text.split(",")]
    if not items or not all(re.fullmatch(_NUMBER, p) for p in items):
        raise ValueError(f"--k {text!r}: expected a comma-separated list of numbers "
                         f"(1e5,1e6,1e7) or START:STOP:COUNT (1e2:1e7:11)")
    values = [float(p) for p in items]
    if not all(v > 0 and math.isfinite(v) for v in values):
        raise ValueError(f"--k {text!r}: expected positive gains (A/(m s))")
    if len(set(values)) != len(values):
        raise ValueError(f"--k {text!r}: a gain is listed twice")
    return values


def plan_k_sweep(spec_path: str | os.PathLike, k_values: Sequence[float],
                 sets: Iterable[str] = ()) -> list[RunConfig]:
    """The runs of a spec's grid crossed with ``controller.feedforward.K`` in ``k_values``.

    The spec's own grid axes come first, K last; a K axis already in the spec's grid is
    replaced. Every run is validated and its models are built once (like ``msmctl run``).

    Raises
    ------
    SpecError
        If the spec's kind has no ``controller.feedforward.K``, or for any bad input.
    """
    from msmctl import config
    from msmctl.experiments import EXPERIMENTS, preflight

    path = Path(spec_path)
    shown = str(path)
    data = config._read_yaml(path, shown)
    if not isinstance(data, dict):
        raise SpecError("expected a mapping of keys at the top level", file=shown)
    data = config.compose(data, path.resolve().parent, shown)
    base = config.expand(data, shown, sets)  # validates the spec without the K axis
    ctrl = getattr(base[0].spec, "controller", None)
    if ctrl is None or not hasattr(getattr(ctrl, "feedforward", None), "K"):
        raise SpecError(f"kind {base[0].spec.kind!r} has no {K_KEY}; sweep-k needs a kind "
                        f"with a feedforward controller (e.g. tracking)", file=shown,
                        key="kind")
    grid = data.get("grid") or {}
    if not isinstance(grid, dict):
        raise SpecError("expected a mapping of dotted keys to lists of values", file=shown,
                        key="grid")
    grid = {k: v for k, v in grid.items() if k != K_KEY}
    grid[K_KEY] = [float(k) for k in k_values]
    runs = config.expand({**data, "grid": grid}, shown, sets)
    for run in runs:
        if run.spec.kind not in EXPERIMENTS:
            raise SpecError(f"no experiment function for kind {run.spec.kind!r}", file=shown,
                            key="kind")
        preflight(run, shown)
    return runs


# --------------------------------------------------------------------------- tasks
def _run_samples(run: RunConfig) -> int:
    sim = getattr(run.spec, "sim", None)
    return int(getattr(sim, "n_samples", 1) or 1)


def chunk_runs(runs: Sequence[RunConfig], workers: int) -> list[list[RunConfig]]:
    """Cut runs into coarse tasks of consecutive runs.

    A task holds at least :data:`TASK_MIN_SAMPLES` samples of simulation where runs are
    short, but there are at least :data:`TASKS_PER_WORKER` tasks per worker when there are
    enough runs, so the workers stay busy to the end and progress moves.
    """
    if not runs:
        return []
    workers = max(1, int(workers))
    mean = sum(_run_samples(r) for r in runs) / len(runs)
    by_size = max(1, math.ceil(TASK_MIN_SAMPLES / mean))
    by_balance = max(1, len(runs) // (TASKS_PER_WORKER * workers))
    size = min(by_size, by_balance)
    return [list(runs[i:i + size]) for i in range(0, len(runs), size)]


#: true while a pool worker executes a task (its parent-death watchdog waits for it)
_BUSY = False


def _worker_init(parent: int) -> None:
    """Pool worker set-up: the parent handles Ctrl-C; SIGTERM stops the current run cleanly
    (execute records it as interrupted and the store removes its temporary file); a
    watchdog thread does the same when the parent dies (e.g. SIGKILL), so no worker is left
    behind."""
    import signal
    import threading
    import time

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _stop(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)

    def _watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.25)
        if _BUSY:
            os.kill(os.getpid(), signal.SIGTERM)  # stop and store the run in progress
            for _ in range(300):  # at most 30 s
                if not _BUSY:
                    break
                time.sleep(0.1)
        os._exit(1)

    threading.Thread(target=_watch, daemon=True, name="msmctl-parent-watchdog").start()


def remove_stale_temporaries(out_dir: str | os.PathLike, age_s: float = STALE_TEMP_S
                             ) -> list[Path]:
    """Delete hidden temporary run files (``.<name>.h5.<pid>.tmp``) older than ``age_s``.

    :func:`msmctl.store.write_run` writes a file in one go and renames it, so a temporary
    untouched for a minute belongs to a killed process (SIGKILL, power loss).
    """
    import time

    now = time.time()
    removed = []
    for path in Path(out_dir).glob(".*.h5.*.tmp"):
        try:
            if now - path.stat().st_mtime > age_s:
                path.unlink()
                removed.append(path)
        except OSError:
            continue
    return removed


def run_task(chunk: list[RunConfig], out_dir: str) -> list[RunOutcome]:
    """Worker side of one task: run and store every run of ``chunk`` in order.

    Uses :func:`msmctl.experiments.execute`, so a run file from a sweep is the same file
    ``msmctl run`` writes.
    """
    global _BUSY
    from msmctl.experiments import execute

    _BUSY = True
    try:
        return execute("", out=Path(out_dir), runs=chunk).runs
    finally:
        _BUSY = False


def scheduler_address(scheduler: str | None) -> str | None:
    """``scheduler`` or ``$DASK_SCHEDULER_ADDRESS`` (None: use the local pool)."""
    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address is not None and not re.fullmatch(r"(tcp|tls|inproc|ucx|ws|wss)://\S+", address):
        raise ValueError(f"--scheduler {address!r}: expected an address like "
                         f"tcp://host:8786")
    return address


def run_sweep(runs: Sequence[RunConfig], out_dir: str | os.PathLike, *,
              workers: int | None = None, scheduler: str | None = None,
              reporter: SweepReporter | None = None, use_cache: bool = True) -> Sweep:
    """Execute runs in parallel and store one run file each in ``out_dir``.

    Parameters
    ----------
    runs : sequence of RunConfig
        Prepared runs (:func:`msmctl.experiments.prepare` or :func:`plan_k_sweep`).
    out_dir : path-like
        Output directory (created); on Dask it must be visible to every worker.
    workers : int, optional
        Local pool size (default ``os.cpu_count()``; 1 runs in this process, without a
        pool); ignored with a scheduler.
    scheduler : str, optional
        Dask scheduler address; default ``$DASK_SCHEDULER_ADDRESS``; neither: local pool.
    reporter : SweepReporter, optional
        Receives progress and, at once, each failed run.
    use_cache : bool
        Take completed or diverged runs from existing files (default) instead of re-running.

    Returns
    -------
    Sweep
        Outcomes in input order; ``interrupted`` after Ctrl-C (runs not done are left out).
    """
    if workers is not None and int(workers) < 1:
        raise ValueError(f"--workers: expected at least 1, got {workers}")
    address = scheduler_address(scheduler)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)
    done: dict[int, SweepOutcome] = {}
    todo: list[int] = []
    for i, run in enumerate(runs):
        hit = cached_outcome(run, out) if use_cache else None
        if hit is None:
            todo.append(i)
        else:
            done[i] = hit
    n_workers = int(workers or os.cpu_count() or 1)
    pending = [runs[i] for i in todo]
    index_of = {id(r): i for i, r in zip(todo, pending, strict=True)}
    chunks = chunk_runs(pending, n_workers if address is None else max(1, n_workers))
    sweep = Sweep()
    if reporter is not None:
        reporter.begin(len(runs), len(done), len(chunks),
                       f"dask {address}" if address else f"{n_workers} local workers")
        for i in sorted(done):
            reporter.finish(done[i])

    def collect(chunk: list[RunConfig], result: list[RunOutcome] | BaseException) -> None:
        for j, run in enumerate(chunk):
            if isinstance(result, BaseException):
                outcome = SweepOutcome(file=str(run_file_path(run, out)), status="failed",
                                       params=run.params, metrics={},
                                       config_hash=run.config_hash, label=run.label,
                                       message=f"task failed: {type(result).__name__}: "
                                               f"{result}")
            elif j < len(result):
                outcome = SweepOutcome.of(result[j])
            else:
                continue  # the task was interrupted before this run
            done[index_of[id(run)]] = outcome
            if reporter is not None:
                if outcome.status == "failed":
                    reporter.failure(outcome)
                reporter.finish(outcome)

    if chunks:
        try:
            if address is None and n_workers == 1:
                _run_inline(chunks, str(out), collect)
            elif address is None:
                _run_local(chunks, str(out), min(n_workers, len(chunks)), collect)
            else:
                _run_dask(chunks, str(out), address, collect)
        except KeyboardInterrupt:
            sweep.interrupted = True
    sweep.runs = [done[i] for i in sorted(done)]
    if any(r.status == "interrupted" for r in sweep.runs):
        sweep.interrupted = True
    return sweep


def _run_inline(chunks, out: str, collect) -> None:
    """One worker: run the tasks in this process (no start-up cost; Ctrl-C is handled by
    :func:`msmctl.experiments.execute`, which stores the interrupted run)."""
    for chunk in chunks:
        try:
            result = run_task(chunk, out)
        except Exception as exc:  # noqa: BLE001 (recorded as the task's failure)
            collect(chunk, exc)
            continue
        collect(chunk, result)
        if any(r.status == "interrupted" for r in result):
            raise KeyboardInterrupt


def _run_local(chunks, out: str, workers: int, collect) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                               initializer=_worker_init, initargs=(os.getpid(),))
    futures = {pool.submit(run_task, chunk, out): chunk for chunk in chunks}
    try:
        for fut in as_completed(futures):
            exc = fut.exception()
            collect(futures[fut], exc if exc is not None else fut.result())
    except KeyboardInterrupt:
        for fut in futures:
            fut.cancel()
        # stop the runs in progress: SIGTERM -> KeyboardInterrupt in the worker, which
        # records the run as interrupted; the store never leaves a half-written file
        for proc in list(getattr(pool, "_processes", {}).values()):
            if proc.is_alive():
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        for fut, chunk in futures.items():
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                collect(chunk, fut.result())
        raise
    pool.shutdown(wait=True)


def _run_dask(chunks, out: str, address: str, collect) -> None:
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"--scheduler {address}: cannot connect to the Dask scheduler "
                         f"({exc})") from None
    try:
        futures = client.map(run_task, chunks, [out] * len(chunks), pure=False)
        chunk_of = {fut.key: chunk for fut, chunk in zip(futures, chunks, strict=True)}
        try:
            for fut in as_completed(futures):
                if fut.status == "finished":
                    collect(chunk_of[fut.key], fut.result())
                else:
                    collect(chunk_of[fut.key], fut.exception())
        except KeyboardInterrupt:
            client.cancel(futures)  # runs already on a worker finish and store their file
            raise
    finally:
        client.close()


# --------------------------------------------------------------------------- best K
def best_k(outcomes: Iterable[RunOutcome], metric: str = "mse_m2") -> list[dict[str, Any]]:
    """The K with the lowest ``metric`` for every combination of the other grid params.

    Runs without a finite ``metric`` (failed, diverged) are left out of the choice.

    Returns
    -------
    list of dict
        One per group: ``{"group": {param: value}, "K": best K (A/(m s)), metric: value,
        "n_runs": runs in the group, "file": the best run's file}``, in first-seen order.
    """
    groups: dict[str, dict[str, Any]] = {}
    for r in outcomes:
        if K_KEY not in r.params:
            continue
        value = r.metrics.get(metric)
        group = {k: v for k, v in r.params.items() if k != K_KEY}
        key = repr(sorted((k, repr(v)) for k, v in group.items()))
        entry = groups.setdefault(key, {"group": group, "K": None, metric: None,
                                        "n_runs": 0, "file": None})
        entry["n_runs"] += 1
        if isinstance(value, int | float) and math.isfinite(value) and \
                (entry[metric] is None or value < entry[metric]):
            entry.update({"K": float(r.params[K_KEY]), metric: float(value), "file": r.file})
    return list(groups.values())


def _group_text(group: dict[str, Any]) -> str:
    from msmctl.config import _label_value

    return ", ".join(f"{k}={_label_value(v)}" for k, v in group.items()) or "all runs"


def write_best_k(best: list[dict[str, Any]], out_dir: str | os.PathLike,
                 metric: str = "mse_m2") -> tuple[Path, Path]:
    """Write ``best_k.json`` and ``best_k.csv`` (units in the headers) into ``out_dir``."""
    import csv
    import json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jpath, cpath = out / "best_k.json", out / "best_k.csv"
    doc = {"metric": metric, "units": {"K": "A/(m s)", metric: "m^2"}, "best": best}
    _atomic_text(jpath, json.dumps(doc, indent=2, default=str) + "\n")
    keys = sorted({k for b in best for k in b["group"]})
    rows = [[*keys, "K [A/(m s)]", f"{metric} [m^2]", "runs", "file"]]
    for b in best:
        rows.append([*(b["group"].get(k, "") for k in keys), b["K"], b[metric], b["n_runs"],
                     b["file"]])
    tmp = cpath.with_name(f".{cpath.name}.{os.getpid()}.tmp")
    with tmp.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    os.replace(tmp, cpath)
    return jpath, cpath


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def plot_mse_vs_k(outcomes: Iterable[RunOutcome], path: str | os.PathLike,
                  metric: str = "mse_m2", title: str = "") -> Path | None:
    """Plot ``metric`` (m^2) against K, log axes, one line per group of other params.

    Returns None (and writes nothing) when no run has a finite ``metric``.
    """
    series: dict[str, list[tuple[float, float]]] = {}
    for r in outcomes:
        value = r.metrics.get(metric)
        if K_KEY not in r.params or not isinstance(value, int | float) or \
                not math.isfinite(value) or value <= 0:
            continue
        group = {k: v for k, v in r.params.items() if k != K_KEY}
        series.setdefault(_group_text(group), []).append((float(r.params[K_KEY]),
                                                          float(value)))
    if not series:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, points in series.items():
        points.sort()
        ax.loglog([p[0] for p in points], [p[1] for p in points], "o-", label=label)
    ax.set_xlabel("feedforward integral gain K [A/(m s)]")
    ax.set_ylabel("mean square error [m$^2$]")
    ax.set_title(title or "MSE against the feedforward gain K")
    ax.grid(True, which="both", alpha=0.3)
    if len(series) > 1 or next(iter(series)) != "all runs":
        ax.legend(fontsize="small")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path
