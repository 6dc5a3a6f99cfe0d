"""Many runs at once: a local process pool or a dask.distributed cluster, resume by config
hash, and the feedforward-gain sweep behind ``msmctl sweep-k``.

Execution model
---------------
The runs of a spec are cut into coarse *tasks* of several runs each (:func:`chunk_runs`) so
that short runs do not drown in scheduling overhead. Each task is executed by
:func:`msmctl.runner.execute.execute` inside a worker, which writes every run file itself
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
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from msmctl import store
from msmctl.runner.execute import (
    Execution,
    RunOutcome,
    cached_outcome,
    execute,
    run_file_path,
)
from msmctl.runner.worker import run_chunk
from msmctl.spec import RunConfig
from msmctl.store import OutputLock, prepare_output_dir, run_index

#: a task should hold at least this many samples of simulation (coarse tasks) ...
TASK_MIN_SAMPLES = 400_000
#: ... but there should be at least this many tasks per worker (load balance, progress)
TASKS_PER_WORKER = 3
#: the environment variable naming a Dask scheduler
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


# --------------------------------------------------------------------------- outcomes
@dataclass
class Sweep(Execution):
    """All runs of one sweep (:class:`RunOutcome` each), in the order of the input runs;
    exit codes as for ``msmctl run``."""

    @property
    def n_cached(self) -> int:
        """How many runs were taken from existing files."""
        return sum(r.cached for r in self.runs)


class SweepReporter(Protocol):
    """What :func:`run_sweep` tells its caller (the CLI draws a progress bar)."""

    def begin(self, total: int, cached: int, tasks: int, where: str) -> None: ...
    def finish(self, outcome: RunOutcome) -> None: ...
    def failure(self, outcome: RunOutcome) -> None: ...


# --------------------------------------------------------------------------- resume


# --------------------------------------------------------------------------- K values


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
    return [list(runs[i : i + size]) for i in range(0, len(runs), size)]


def _worker_init(parent: int) -> None:
    """Pool worker set-up: the parent handles Ctrl-C; SIGTERM stops the current run cleanly
    (execute records it as interrupted and the store removes its temporary file). When the
    parent dies (e.g. SIGKILL) a watchdog thread ends the worker within 0.1 s without
    writing anything more: a sweep's files are written only while its parent lives (a
    temporary cut short is removed by the next command)."""
    import signal
    import threading
    import time

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _stop(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)

    def _watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.05)
        os._exit(1)

    store.WRITE_ALLOWED = lambda: os.getppid() == parent

    threading.Thread(target=_watch, daemon=True, name="msmctl-parent-watchdog").start()


def run_task(
    chunk: list[RunConfig], out_dir: str, link=None, force: bool = False
) -> list[RunOutcome]:
    """Worker side of one task: run and store every run of ``chunk`` in order (on the
    hardware ``link`` when given; ``force``: even those already stored).

    Uses :func:`msmctl.runner.execute.execute`, so a run file from a sweep is the same file
    ``msmctl run`` writes.
    """
    # the parent sweep holds the directory's lock
    return execute("", out=Path(out_dir), runs=chunk, lock=False, link=link, force=force).runs


def scheduler_address(scheduler: str | None) -> str | None:
    """``scheduler`` or ``$DASK_SCHEDULER_ADDRESS`` (None: use the local pool).

    Raises
    ------
    ValueError
        For an address that is not ``tcp://host:port`` or similar, and for any address
        when Dask (the ``distributed`` package) cannot be imported.
    """
    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address is not None and not re.fullmatch(r"(tcp|tls|inproc|ucx|ws|wss)://\S+", address):
        raise ValueError(f"--scheduler {address!r}: expected an address like tcp://host:8786")
    if address is not None:
        _require_dask(from_env=not scheduler)
    return address


def _require_dask(from_env: bool) -> None:
    """Dask is an extra (``msmctl[dask]``): without it a scheduler address is bad input,
    said in one line before any run starts, not an ImportError halfway through."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        if from_env:
            raise ValueError(
                f"${SCHEDULER_ENV} is set, but a Dask scheduler needs Dask: "
                "pip install 'msmctl[dask]' (or unset it for the local "
                "pool)"
            ) from None
        raise ValueError("--scheduler needs Dask: pip install 'msmctl[dask]'") from None


def run_sweep(
    runs: Sequence[RunConfig],
    out_dir: str | os.PathLike,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    reporter: SweepReporter | None = None,
    use_cache: bool = True,
    link=None,
) -> Sweep:
    """Execute runs in parallel and store one run file each in ``out_dir``.

    Parameters
    ----------
    runs : sequence of RunConfig
        Prepared runs (:func:`msmctl.runner.execute.prepare` or :func:`plan_k_sweep`).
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
    link : msmctl.backends.udp.Link, optional
        Run on this hardware target instead of the simulation: one run at a time from this
        process (``workers`` above 1 and a scheduler are refused: the target drives one
        coil), the spec's ``hardware.settle_s`` at 0 A between runs, resume from runs stored
        from the hardware only.

    Returns
    -------
    Sweep
        Outcomes in input order; ``interrupted`` after Ctrl-C (runs not done are left out).
    """
    if workers is not None and int(workers) < 1:
        raise ValueError(f"--workers: expected at least 1, got {workers}")
    address = scheduler_address(scheduler)
    if link is not None:
        if address is not None:
            raise ValueError(
                "--scheduler: a hardware sweep runs from this host against its "
                "one target; leave out --scheduler (and $DASK_SCHEDULER_ADDRESS)"
            )
        if workers is not None and int(workers) > 1:
            raise ValueError(
                f"--workers {workers}: a hardware sweep runs one run at a time "
                "(the target drives one coil); use --workers 1 or leave it out"
            )
        workers = 1
    out = prepare_output_dir(Path(out_dir).resolve())
    with OutputLock(out, on_wait=getattr(reporter, "wait", None)):
        return _sweep_locked(runs, out, workers, address, reporter, use_cache, link)


def _sweep_locked(
    runs: Sequence[RunConfig],
    out: Path,
    workers: int | None,
    address: str | None,
    reporter: SweepReporter | None,
    use_cache: bool,
    link=None,
) -> Sweep:
    """:func:`run_sweep` once it holds the output directory's lock."""
    done: dict[int, RunOutcome] = {}
    todo: list[int] = []
    backend = "sim" if link is None else "udp"
    files = run_index(out) if use_cache else {}  # the directory scanned once
    for i, run in enumerate(runs):
        hit = cached_outcome(run, out, files, backend) if use_cache else None
        if hit is None:
            todo.append(i)
        else:
            done[i] = hit
    n_workers = int(workers or os.cpu_count() or 1)
    pending = [runs[i] for i in todo]
    index_of = {id(r): i for i, r in zip(todo, pending, strict=True)}
    if link is not None:  # one task: the settle time goes between every two runs
        chunks = [pending] if pending else []
    else:
        chunks = chunk_runs(pending, n_workers if address is None else max(1, n_workers))
    sweep = Sweep()
    if reporter is not None:
        where = (
            f"target {link.target}"
            if link is not None
            else f"dask {address}"
            if address
            else f"{n_workers} local workers"
        )
        reporter.begin(len(runs), len(done), len(chunks), where)
        for i in sorted(done):
            reporter.finish(done[i])

    def collect(chunk: list[RunConfig], result: list[RunOutcome] | BaseException) -> None:
        for j, run in enumerate(chunk):
            if isinstance(result, BaseException):
                outcome = RunOutcome(
                    file=str(run_file_path(run, out, backend)),
                    status="failed",
                    params=run.params,
                    metrics={},
                    config_hash=run.config_hash,
                    label=run.label,
                    message=f"task failed: {type(result).__name__}: {result}",
                )
            elif j < len(result):
                outcome = result[j]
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
                _run_inline(chunks, str(out), collect, link, not use_cache)
            elif address is None:
                _run_local(chunks, str(out), min(n_workers, len(chunks)), collect, not use_cache)
            else:
                _run_dask(chunks, str(out), address, collect, not use_cache)
        except KeyboardInterrupt:
            sweep.interrupted = True
    sweep.runs = [done[i] for i in sorted(done)]
    if any(r.status == "interrupted" for r in sweep.runs):
        sweep.interrupted = True
    return sweep


def _run_inline(chunks, out: str, collect, link=None, force: bool = False) -> None:
    """One worker: run the tasks in this process (no start-up cost; Ctrl-C is handled by
    :func:`msmctl.runner.execute.execute`, which stores the interrupted run)."""
    for chunk in chunks:
        try:
            result = run_task(chunk, out, link, force)
        except Exception as exc:  # noqa: BLE001 (recorded as the task's failure)
            collect(chunk, exc)
            continue
        collect(chunk, result)
        if any(r.status == "interrupted" for r in result):
            raise KeyboardInterrupt


def _run_local(chunks, out: str, workers: int, collect, force: bool = False) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    # one BLAS thread per worker, set before the worker imports numpy (spawned workers
    # read it from the environment): two workers with a BLAS pool each fight for 2 cores
    saved = {k: os.environ.get(k) for k in _BLAS_THREAD_VARS}
    os.environ.update(dict.fromkeys(_BLAS_THREAD_VARS, "1"))
    try:
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
        )
        _run_local_pool(pool, chunks, out, collect, force)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


#: thread-count variables of the BLAS and OpenMP runtimes numpy and scipy may use
_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run_local_pool(pool, chunks, out: str, collect, force: bool = False) -> None:
    from concurrent.futures import as_completed

    futures = {pool.submit(run_task, chunk, out, None, force): chunk for chunk in chunks}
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


def _run_dask(chunks, out: str, address: str, collect, force: bool = False) -> None:
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(
            f"--scheduler {address}: cannot connect to the Dask scheduler ({exc})"
        ) from None
    try:
        futures = client.map(
            run_chunk, chunks, [out] * len(chunks), [force] * len(chunks), pure=False
        )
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
