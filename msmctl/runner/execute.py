"""Executing a spec: :func:`prepare` (load, expand, validate, build every model once) and
:func:`execute` (run each grid point and store its file), the typed functions behind
``msmctl run``; a run already stored in the output directory (same config hash) is taken
from its file and marked ``cached``.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from msmctl.build import preflight
from msmctl.errors import EnvironmentProblem, SpecError
from msmctl.kinds import BACKENDS, CHECKS, EXPERIMENTS, HARDWARE_KINDS
from msmctl.safety import check_current_limits
from msmctl.spec import RunConfig, load_runs
from msmctl.store import (
    TIMING_ATTRS,
    OutputLock,
    RunResult,
    find_run,
    prepare_output_dir,
    read_run,
    run_index,
    write_run,
)

Progress = Callable[[int, int], None]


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
    #: taken from an existing file instead of being run
    cached: bool = False
    #: seconds the run took (:data:`msmctl.store.TIMING_ATTRS`: ``kernel_s``, ``load_s``,
    #: ``wall_s``), as its file stores them
    timing: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (non-finite metrics become strings)."""

        def clean(v: Any) -> Any:
            if isinstance(v, float) and not np.isfinite(v):
                return str(v)
            return v

        return {
            "file": self.file,
            "status": self.status,
            "params": self.params,
            "metrics": {k: clean(v) for k, v in self.metrics.items()},
            "config_hash": self.config_hash,
            "message": self.message,
            "cached": self.cached,
            "timing": {k: clean(v) for k, v in self.timing.items()},
        }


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


def prepare(
    spec_path: str | Path, sets: Iterable[str] = (), backend: str = "sim"
) -> list[RunConfig]:
    """Load, expand and validate a spec and build its models; raises :class:`SpecError`."""
    if backend not in BACKENDS:
        raise SpecError(f"unknown backend {backend!r}; expected one of {BACKENDS}", key="--backend")
    return check_runs(load_runs(spec_path, sets), str(spec_path), backend)


def check_runs(runs: list[RunConfig], shown: str, backend: str = "sim") -> list[RunConfig]:
    """The checks of :func:`prepare` beyond validation, for runs already loaded (e.g. from
    a spec given as a dict): backend, current limits, experiment kind, models.

    Parameters
    ----------
    runs : list of RunConfig
        Validated runs.
    shown : str
        How error messages name the spec.
    backend : str
        ``sim`` or a hardware backend.

    Returns
    -------
    list of RunConfig
        ``runs``, unchanged.

    Raises
    ------
    SpecError
        For the first run that cannot run.
    """
    warned: set[str] = set()
    for run in runs:
        started = time.perf_counter()
        if backend != "sim" and getattr(run.spec, "measurement", None) is not None:
            raise SpecError(
                "a recorded measurement is identified on the host; run it without --backend",
                file=shown,
                key="measurement",
            )
        if backend != "sim" and run.spec.kind not in HARDWARE_KINDS:
            raise SpecError(
                f"kind {run.spec.kind!r} runs on the simulation backend only "
                f"(hardware: {', '.join(HARDWARE_KINDS)})",
                file=shown,
                key="kind",
            )
        plant = getattr(run.spec, "plant", None)
        if plant is not None and hasattr(plant, "current_limits"):
            # safety: no spec may ask for more than the actuator's rated current
            check_current_limits(*plant.current_limits, file=shown, key="plant.current_limits")
        if run.spec.kind not in EXPERIMENTS:
            raise SpecError(
                f"no experiment function for kind {run.spec.kind!r}", file=shown, key="kind"
            )
        preflight(run, shown)
        _check_memory(run, shown)
        check = CHECKS.get(run.spec.kind)
        if check is not None:
            try:
                for note in check(run.spec, shown):
                    if note not in warned:
                        warned.add(note)
                        print(f"msmctl: warning: {note}", file=sys.stderr)
            except SpecError as exc:
                if run.params and exc.file:
                    raise SpecError(
                        f"{exc.message} (grid point {run.label})", file=exc.file, key=exc.key
                    ) from None
                raise
        run.check_s = time.perf_counter() - started
    return runs


#: bytes a run holds per sample at its peak (about a dozen float64 signals, twice over
#: while they are concatenated and written)
BYTES_PER_SAMPLE = 12 * 8 * 2


def _check_memory(run: RunConfig, shown: str) -> None:
    """Refuse a run that cannot fit in the machine's available memory, before it starts
    (instead of a MemoryError halfway through)."""
    n = int(getattr(getattr(run.spec, "sim", None), "n_samples", 0) or 0)
    need = n * BYTES_PER_SAMPLE
    ident = getattr(run.spec, "identifier", None)
    if ident is not None and ident.method == "nnls":  # the regressor matrix
        L = ident.mesh.n * (ident.mesh.n + 1) // 2 * (ident.refine or 1) ** 2
        segments = len(run.spec.excitation or [None])  # a recorded measurement: one
        need += (n * segments // (ident.step or 10)) * L * 8
    free = _available_memory()
    if free is not None and need > free:
        raise SpecError(
            f"the run needs about {need / 2**30:.3g} GiB of memory, the machine "
            f"has {free / 2**30:.3g} GiB available; expected a shorter "
            f"sim.duration or lower sim.fs",
            file=shown,
            key="sim",
        )


def _available_memory() -> int | None:
    """MemAvailable of /proc/meminfo in bytes (None where there is none)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def hardware_link(
    target: str | None,
    profile: str | None = None,
    start_timeout: float | None = None,
    key_file: str | os.PathLike | None = None,
):
    """The :class:`msmctl.backends.udp.Link` of the ``udp`` backend (defaults where
    None): ``profile`` is ``authenticated`` or ``dedicated-link``, ``start_timeout`` the
    seconds to wait for the target's WELCOME."""
    from msmctl.backends.protocol import PROFILES
    from msmctl.backends.udp import Link, parse_address

    if not target:
        raise SpecError("the udp backend needs --target HOST:PORT", key="--target")
    try:
        parse_address(target)
    except ValueError as exc:
        raise SpecError(str(exc).removeprefix("--target: "), key="--target") from None
    if profile is not None and profile not in PROFILES:
        raise SpecError(f"expected one of {sorted(PROFILES)}, got {profile!r}", key="--link")
    kw: dict[str, Any] = {}
    if profile:
        kw["profile"] = profile
    if start_timeout:
        kw["hello_timeout"] = float(start_timeout)
    link = Link(str(target), None if key_file is None else str(key_file), **kw)
    try:
        link.key()  # before any run: a missing or unsafe key is the user's to mend
    except ValueError as exc:
        raise SpecError(str(exc), key="--key-file") from None
    return link


def run_file_path(run: RunConfig, out_dir: Path, backend: str = "sim") -> Path:
    """``<out_dir>/<label>-<hash8>.h5``; a hardware run ``<label>-<backend>-<hash8>.h5``
    (the same config's hardware result beside its simulated one)."""
    tag = "" if backend == "sim" else f"-{backend}"
    return out_dir / f"{run.label}{tag}-{run.config_hash[:8]}.h5"


def execute(
    spec_path: str | Path,
    sets: Iterable[str] = (),
    out: str | Path | None = None,
    *,
    reporter: Reporter | None = None,
    runs: list[RunConfig] | None = None,
    backend: str = "sim",
    target: str | None = None,
    profile: str | None = None,
    start_timeout: float | None = None,
    key_file: str | os.PathLike | None = None,
    force: bool = False,
    lock: bool = True,
    on_wait=None,
    link=None,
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
    force : bool
        Recompute runs whose result is already stored (default: take them from the file).
    lock : bool
        Hold the output directory's lock (:class:`msmctl.store.OutputLock`) while running;
        sweep workers run under their parent's lock and pass False.
    on_wait : callable, optional
        Told (one message) when another process holds the lock and this one waits.
    backend, target, profile, start_timeout, key_file
        The hardware backend (``udp``) and its :class:`msmctl.backends.udp.Link`'s
        settings; or ``link`` itself. On hardware the runs go one after the other, the
        coil resting at 0 A for the spec's ``hardware.settle_s`` between two of them;
        resume takes only runs stored from the same backend.

    Returns
    -------
    Execution
        The outcomes; stops early (``interrupted``) on Ctrl-C, after saving the partial run
        (a run file being written when Ctrl-C comes is finished first).

    Raises
    ------
    SpecError
        For bad input, before any run starts or any file is written.
    EnvironmentProblem
        When the output directory cannot be written (checked before the first run) or a
        run file cannot be written (a full disk): the runs stored so far stay, no
        temporary is left behind.
    """
    if link is not None:
        backend = "udp"
    runs = prepare(spec_path, sets, backend) if runs is None else runs
    if backend != "sim" and link is None:
        link = hardware_link(target, profile, start_timeout, key_file)
    hw = {"link": link} if link is not None else {}
    dirs = [Path(out) if out is not None else Path("results") / r.spec.name for r in runs]
    result = Execution()
    with ExitStack() as stack:
        for directory in sorted(set(dirs)):
            prepare_output_dir(directory)
            if lock:
                stack.enter_context(OutputLock(directory, on_wait=on_wait))
        indexes = {d: run_index(d) for d in set(dirs)}  # each directory scanned once
        ran = False  # a run has driven the target in this call: settle before the next
        for index, (run, out_dir) in enumerate(zip(runs, dirs, strict=True)):
            settle = run.spec.hardware.settle_s if hw and ran else 0.0
            outcome = _execute_one(
                run,
                out_dir,
                index,
                len(runs),
                reporter,
                hw,
                force,
                indexes[out_dir],
                backend,
                settle,
            )
            ran = ran or not outcome.cached
            if not outcome.cached:  # a later grid point may be the same config
                indexes[out_dir].setdefault(run.config_hash[:8], []).append(Path(outcome.file))
            result.runs.append(outcome)
            if outcome.status == "interrupted" or outcome.message.endswith(INTERRUPTED_NOTE):
                result.interrupted = True
                break
    return result


#: the ``backend`` attribute of a run whose signals come from a recorded ``measurement``
RECORDED = "recorded"
#: appended to a run's message when Ctrl-C came while its file was being written (the
#: file was finished first)
INTERRUPTED_NOTE = "(Ctrl-C came while the file was written; the file is complete)"


def _execute_one(
    run: RunConfig,
    out_dir: Path,
    index: int,
    count: int,
    reporter: Reporter | None,
    hw: dict,
    force: bool,
    files: dict[str, list[Path]] | None = None,
    backend: str = "sim",
    settle_s: float = 0.0,
) -> RunOutcome:
    """Run one grid point (or take it from its stored file) and store it; on hardware,
    wait ``settle_s`` first (the target is idle: the coil at 0 A)."""
    started = time.perf_counter()
    spec = run.spec
    if backend == "sim" and getattr(spec, "measurement", None) is not None:
        # a run read from a log recorded elsewhere: its own source in the run file, the
        # report and resume
        backend = RECORDED
    path = run_file_path(run, out_dir, backend)
    if reporter is not None:
        reporter.start(index, count, run.label)
    hit = None if force else cached_outcome(run, out_dir, files, backend)  # resume
    if hit is not None:
        if reporter is not None:
            reporter.finish(hit)
        return hit
    store = dict(
        config_text=run.yaml_text,
        config_hash=run.config_hash,
        seed=spec.seed,
        schema_version=spec.schema_version,
        kind=spec.kind,
        name=spec.name,
        params=run.params,
        overrides=run.overrides,
        backend=backend,
    )
    phases: list[Path] = []  # the phases of this run stored on their own until it is
    if hw:  # a log the target kept from an earlier attempt of this run is stored first
        hw = {
            "link": dataclasses.replace(
                hw["link"],
                run_tag=int(run.config_hash[:14], 16),
                on_recovered=lambda r: _store_recovered(r, path, store),
                on_phase=lambda r, name: phases.append(
                    _store_recovered(r, path, store, phase=name, quiet=True)
                ),
            )
        }
    try:
        if settle_s > 0:
            time.sleep(settle_s)
        res = EXPERIMENTS[spec.kind](spec, progress=reporter.progress if reporter else None, **hw)
    except KeyboardInterrupt:
        res = RunResult(status="interrupted", message="interrupted before any sample ran")
    except (MemoryError, SpecError):
        raise
    except Exception as exc:  # a bug or an unforeseen input: record it, go on
        res = RunResult(status="failed", message=f"{type(exc).__name__}: {exc}")
    message = res.message
    try:
        write_run(path, res, **store, started=started, check_s=run.check_s)
        if res.after_store is not None:
            res.after_store()  # the target forgets the log only now that it is stored
        for kept in phases:  # the run file holds them now
            kept.unlink(missing_ok=True)
    except KeyboardInterrupt:  # delivered right after the write, which finished
        message = f"{message}; {INTERRUPTED_NOTE}" if message else INTERRUPTED_NOTE
    except OSError as exc:
        raise EnvironmentProblem(
            f"cannot write the run file {path} "
            f"({exc.strerror or exc}); the runs before it are "
            f"stored"
        ) from None
    timing = dict(res.timing)
    timing["wall_s"] = run.check_s + time.perf_counter() - started
    outcome = RunOutcome(
        file=str(path),
        status=res.status,
        params=run.params,
        metrics=dict(res.metrics),
        config_hash=run.config_hash,
        label=run.label,
        message=message,
        timing=timing,
    )
    if reporter is not None:
        reporter.finish(outcome)
    return outcome


def _store_recovered(
    res: RunResult, path: Path, store: dict, phase: str = "", quiet: bool = False
) -> Path:
    """Write a run the target kept from an earlier attempt (or one ``phase`` of this run)
    to ``recovered/`` beside ``path``, under the time it was stored (never over another
    file); returns its path."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    tag = f"-{phase}" if phase else ""
    dest = path.parent / "recovered" / f"{path.stem}{tag}-{stamp}.h5"
    try:
        dest.parent.mkdir(exist_ok=True)
        n = 1
        while dest.exists():
            n += 1
            dest = path.parent / "recovered" / f"{path.stem}{tag}-{stamp}-{n}.h5"
        write_run(dest, res, **store)
    except OSError as exc:
        raise EnvironmentProblem(
            f"cannot write the recovered run file {dest} "
            f"({exc.strerror or exc}); the target keeps its log"
        ) from None
    if not quiet:
        print(
            f"msmctl: stored the target's kept log of an earlier attempt ({res.message}) as {dest}",
            file=sys.stderr,
        )
    return dest


def cached_outcome(
    run: RunConfig,
    out_dir: str | os.PathLike,
    index: dict[str, list[Path]] | None = None,
    backend: str = "sim",
) -> RunOutcome | None:
    """The outcome of a run already stored in ``out_dir`` from ``backend`` (see
    :func:`msmctl.store.find_run`; ``index``: :func:`msmctl.store.run_index` of
    ``out_dir``, read once by the caller)."""
    path = find_run(run.config_hash, out_dir, index, backend)
    if path is None:
        return None
    try:
        rec = read_run(path, load_model=False)
    except ValueError:
        return None
    return RunOutcome(
        file=str(path),
        status=rec.status,
        params=run.params,
        metrics=dict(rec.metrics),
        config_hash=run.config_hash,
        label=run.label,
        message=str(rec.attrs.get("message", "")),
        cached=True,
        timing={k: float(rec.attrs[k]) for k in TIMING_ATTRS if k in rec.attrs},
    )
