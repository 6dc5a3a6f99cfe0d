"""``msmctl sweep SPEC`` and ``msmctl sweep-k SPEC --k ...``: a spec's grid (crossed with
feedforward gains for ``sweep-k``) in parallel on a local pool or a Dask cluster, resuming
from the run files already in the output directory."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from msmctl.cli._common import fail

_Set = Annotated[
    list[str] | None, typer.Option("--set", help="Override: key.path=value (value parsed as YAML).")
]
_Workers = Annotated[
    int | None,
    typer.Option("--workers", min=1, help="Local worker processes (default: the number of cores)."),
]
_Scheduler = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        help="Dask scheduler address, e.g. tcp://host:8786 (default "
        "$DASK_SCHEDULER_ADDRESS; neither: local pool).",
    ),
]
_Out = Annotated[
    Path | None, typer.Option("--out", help="Output directory (default results/<name>).")
]
_Json = Annotated[bool, typer.Option("--json", help="Print one JSON document on stdout.")]
_Force = Annotated[
    bool,
    typer.Option(
        "--force", help="Recompute runs whose result is already stored in the output directory."
    ),
]
_Backend = Annotated[
    str,
    typer.Option(
        "--backend",
        help="sim (numba simulation, in parallel) or udp (one target, one run at a time).",
    ),
]
_Target = Annotated[
    str | None, typer.Option("--target", help="HOST:PORT of the target (udp backend).")
]
_KeyFile = Annotated[
    Path | None,
    typer.Option(
        "--key-file",
        help="udp: the key shared with the target (default: $MSMCTL_KEY_FILE or "
        "~/.config/msmctl/target.key).",
    ),
]
_Profile = Annotated[
    str | None,
    typer.Option(
        "--link", help="udp: authenticated (default) or dedicated-link (telemetry without MAC)."
    ),
]
_StartTimeout = Annotated[
    float | None,
    typer.Option(
        "--start-timeout",
        min=0.1,
        max=600,
        help="udp: seconds to wait for the target's WELCOME (default 10).",
    ),
]


def _link(backend: str, target, key_file, profile, start_timeout):
    """The hardware link of ``--backend udp`` (None for sim); SpecError for bad input."""
    from msmctl.errors import SpecError
    from msmctl.kinds import BACKENDS
    from msmctl.runner.execute import hardware_link

    if backend not in BACKENDS:
        raise SpecError(f"unknown backend {backend!r}; expected one of {BACKENDS}", key="--backend")
    if backend == "sim":
        return None
    return hardware_link(target, profile, start_timeout, key_file)


class _RichSweepReporter:
    """One progress bar over all runs on stderr; failures printed at once."""

    def __init__(self, console) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self.console = console
        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
        )
        self.task = None
        self.failed = 0

    def begin(self, total: int, cached: int, tasks: int, where: str) -> None:
        self.task = self.bar.add_task(
            f"sweep ({cached} cached, {tasks} tasks on {where})", total=total
        )

    def finish(self, outcome) -> None:
        self.bar.advance(self.task)

    def wait(self, message: str) -> None:
        self.console.print(f"msmctl: {message}", markup=False, highlight=False)

    def failure(self, outcome) -> None:
        self.failed += 1
        if self.failed == 1:
            params = ", ".join(f"{k}={v}" for k, v in outcome.params.items()) or "no params"
            self.console.print(
                f"msmctl: first failure: run {outcome.label} ({params}): {outcome.message}",
                markup=False,
                highlight=False,
            )


def _table(sweep, console, k_sweep: bool) -> None:
    from rich.table import Table

    table = Table(title="msmctl sweep")
    cols = (
        ["run", "status", "cached"] + (["K [A/(m s)]", "MSE [m^2]"] if k_sweep else []) + ["file"]
    )
    for col in cols:
        table.add_column(col, overflow="fold")
    from msmctl.runner.ksweep import K_KEY

    for r in sweep.runs:
        row = [
            r.label,
            r.status + (f" ({r.message})" if r.message else ""),
            "yes" if r.cached else "no",
        ]
        if k_sweep:
            mse = r.metrics.get("mse_m2")
            row += [
                f"{r.params.get(K_KEY, float('nan')):.3g}",
                f"{mse:.4g}" if isinstance(mse, float) else "-",
            ]
        table.add_row(*row, r.file)
    console.print(table)


def _out_dir(runs, out: Path | None) -> Path:
    return out if out is not None else Path("results") / runs[0].spec.name


def _execute(
    runs,
    out_dir: Path,
    workers,
    scheduler,
    json_: bool,
    k_sweep: bool,
    force: bool = False,
    link=None,
):
    from rich.console import Console

    from msmctl.runner.pool import run_sweep

    err = Console(stderr=True)
    reporter = _RichSweepReporter(err)
    try:
        with reporter.bar:
            sweep = run_sweep(
                runs,
                out_dir,
                workers=workers,
                scheduler=scheduler,
                reporter=reporter,
                use_cache=not force,
                link=link,
            )
    except ValueError as exc:
        fail(str(exc))
    _table(sweep, err if json_ else Console(), k_sweep)
    return sweep, err


def _finish(sweep, doc: dict, json_: bool) -> None:
    if json_:
        typer.echo(json.dumps(doc, default=str))
    failed = [r for r in sweep.runs if r.status == "failed"]
    if failed:
        typer.echo(f"msmctl: {len(failed)} of {len(sweep.runs)} runs failed", err=True)
    if sweep.interrupted:
        typer.echo(
            f"msmctl: interrupted: {len(sweep.runs)} runs done; run the same command "
            "again to compute only the missing ones",
            err=True,
        )
    if sweep.exit_code:
        raise typer.Exit(sweep.exit_code)


def sweep(
    spec: Annotated[Path, typer.Argument(help="Experiment spec (YAML).")],
    workers: _Workers = None,
    scheduler: _Scheduler = None,
    out: _Out = None,
    set_: _Set = None,
    json_: _Json = False,
    force: _Force = False,
    backend: _Backend = "sim",
    target: _Target = None,
    key_file: _KeyFile = None,
    link: _Profile = None,
    start_timeout: _StartTimeout = None,
) -> None:
    """Run a spec's grid in parallel (local pool or Dask), or one run after the other on a
    hardware target (--backend udp); completed runs are reused."""
    from msmctl.errors import SpecError
    from msmctl.resources import resolve_spec_path
    from msmctl.runner.execute import prepare
    from msmctl.runner.pool import scheduler_address

    spec = resolve_spec_path(spec)  # a shipped spec from any working directory
    try:
        scheduler_address(scheduler)  # a bad address or no Dask: say so before any work
        hw = _link(backend, target, key_file, link, start_timeout)
        runs = prepare(spec, set_ or [], backend)
    except ValueError as exc:  # SpecError included
        fail(exc.one_line() if isinstance(exc, SpecError) else str(exc))
    out_dir = _out_dir(runs, out)
    result, _ = _execute(
        runs, out_dir, workers, scheduler, json_, k_sweep=False, force=force, link=hw
    )
    _finish(result, {"out": str(out_dir), "runs": [r.to_json() for r in result.runs]}, json_)


def sweep_k(
    spec: Annotated[
        Path, typer.Argument(help="Experiment spec (YAML) of a kind with a feedforward controller.")
    ],
    k: Annotated[
        str,
        typer.Option(
            "--k",
            help="Feedforward gains K (A/(m s)): a list "
            "1e5,1e6,1e7 or log-spaced START:STOP:COUNT.",
        ),
    ],
    workers: _Workers = None,
    scheduler: _Scheduler = None,
    out: _Out = None,
    set_: _Set = None,
    json_: _Json = False,
    force: _Force = False,
    backend: _Backend = "sim",
    target: _Target = None,
    key_file: _KeyFile = None,
    link: _Profile = None,
    start_timeout: _StartTimeout = None,
) -> None:
    """Sweep the feedforward gain K across the spec's grid (in simulation, or on a hardware
    target with --backend udp); store and print the best K (lowest MSE) per group of the
    other grid params, and plot MSE against K."""
    from msmctl.errors import SpecError
    from msmctl.report.figures import plot_mse_vs_k
    from msmctl.resources import resolve_spec_path
    from msmctl.runner.ksweep import best_k, parse_k, plan_k_sweep, write_best_k
    from msmctl.runner.pool import scheduler_address

    spec = resolve_spec_path(spec)  # a shipped spec from any working directory
    try:
        scheduler_address(scheduler)  # a bad address or no Dask: say so before any work
        hw = _link(backend, target, key_file, link, start_timeout)
        runs = plan_k_sweep(spec, parse_k(k), set_ or [], backend)
    except ValueError as exc:  # SpecError included
        fail(exc.one_line() if isinstance(exc, SpecError) else str(exc))
    out_dir = _out_dir(runs, out)
    result, err = _execute(
        runs, out_dir, workers, scheduler, json_, k_sweep=True, force=force, link=hw
    )
    best = best_k(result.runs)
    files = {}
    if result.runs:
        jpath, cpath = write_best_k(best, out_dir)
        files = {"best_k_json": str(jpath), "best_k_csv": str(cpath)}
        plot = plot_mse_vs_k(result.runs, out_dir / "mse_vs_k.png", title=runs[0].spec.name)
        if plot is not None:
            files["plot"] = str(plot)
    from msmctl.runner.ksweep import _group_text

    console = err if json_ else None
    for b in best:
        line = f"best K for {_group_text(b['group'])}: " + (
            f"{b['K']:.4g} A/(m s), MSE {b['mse_m2']:.4g} m^2"
            if b["K"] is not None
            else "none (no run has a finite MSE)"
        )
        if console is not None:
            console.print(line, markup=False, highlight=False)
        else:
            typer.echo(line)
    _finish(
        result,
        {
            "out": str(out_dir),
            "runs": [r.to_json() for r in result.runs],
            "best_k": best,
            "files": files,
        },
        json_,
    )
