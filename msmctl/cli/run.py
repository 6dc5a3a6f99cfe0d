"""``msmctl run SPEC``: validate, expand the grid, run every point, store its run file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from msmctl.cli._common import fail

if TYPE_CHECKING:  # the annotation only: the spec code is imported when a command runs
    from msmctl.spec import RunConfig


class _RichReporter:
    """One progress bar for the whole run on stderr: runs done of total, the current run,
    its own progress and the elapsed time (one bar, not one per run: redrawing a bar per
    run made a 1,600-point grid quadratic)."""

    def __init__(self, console) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=False,
        )
        self.task = None
        self.label = ""

    def start(self, index: int, count: int, label: str) -> None:
        if self.task is None:
            self.task = self.bar.add_task("", total=count)
        self.label = label
        self.bar.update(self.task, description=label)

    def progress(self, done: int, total: int) -> None:
        pct = 100.0 * done / total if total else 100.0
        self.bar.update(self.task, description=f"{self.label} {pct:3.0f}%")

    def finish(self, outcome) -> None:
        self.bar.update(self.task, advance=1, description=f"{self.label} {outcome.status}")


#: metrics the summary table shows when any run has them: (key, column header)
HEADLINE_METRICS = (
    ("rmse_m", "RMSE [m]"),
    ("energy_A2s", "energy [A^2 s]"),
    ("val_nrmse", "val NRMSE [1]"),
    ("val_rmse_m", "val RMSE [m]"),
    ("y_pp", "y p-p"),
    ("realtime_factor", "x real time"),
)


#: run times the summary table shows when any run has them: (key, column header)
TIMING_COLUMNS = (("kernel_s", "kernel [s]"), ("wall_s", "wall [s]"))


def _table(execution, console) -> None:
    from rich.table import Table

    def value(r, key):
        return r.timing.get(key) if key in dict(TIMING_COLUMNS) else r.metrics.get(key)

    columns = (*HEADLINE_METRICS, *TIMING_COLUMNS)
    shown = [
        (k, h)
        for k, h in columns
        if any(isinstance(value(r, k), float | int) for r in execution.runs)
    ]
    table = Table(title="msmctl run")
    for col in ("run", "status", *(h for _, h in shown), "file"):
        table.add_column(col, overflow="fold")
    for r in execution.runs:
        cells = []
        for key, _ in shown:
            v = value(r, key)
            cells.append(f"{v:.4g}" if isinstance(v, float | int) else "-")
        table.add_row(r.label, r.status + (f" ({r.message})" if r.message else ""), *cells, r.file)
    console.print(table)


_Spec = Annotated[Path, typer.Argument(help="Experiment spec (YAML).")]
_Set = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override: key.path=value (value parsed as YAML)."),
]
_Out = Annotated[
    Path | None, typer.Option("--out", help="Output directory (default results/<name>).")
]
_Json = Annotated[bool, typer.Option("--json", help="Print one JSON document on stdout.")]
_Backend = Annotated[
    str,
    typer.Option("--backend", help="sim (numba simulation) or udp (a real-time target over UDP)."),
]
_Target = Annotated[
    str | None, typer.Option("--target", help="HOST:PORT of the target (udp backend).")
]
_Link = Annotated[
    str,
    typer.Option(
        "--link",
        help="udp: authenticated (every datagram carries a MAC) or dedicated-link "
        "(telemetry without MAC, for an isolated link; the control plane stays "
        "authenticated).",
    ),
]
_StartTimeout = Annotated[
    float,
    typer.Option(
        "--start-timeout",
        min=0.1,
        max=600,
        help="udp: seconds to wait for the target's WELCOME (a target still serving a host "
        "that died answers BUSY until its heartbeat timeout).",
    ),
]
_KeyFile = Annotated[
    Path | None,
    typer.Option(
        "--key-file",
        help="udp: the key shared with the target (default: "
        "$MSMCTL_KEY_FILE or ~/.config/msmctl/target.key).",
    ),
]
_Force = Annotated[
    bool,
    typer.Option(
        "--force", help="Recompute runs whose result is already stored in the output directory."
    ),
]


def _prepare(
    spec: Path,
    sets: list[str],
    backend: str,
    target: str | None,
    link: str,
    start_timeout: float,
    key_file: Path | None,
    json_: bool,
) -> list[RunConfig]:
    """The spec's runs, checked before any starts (and, for ``udp``, the link's settings);
    a bad spec or setting, or Ctrl-C, ends the command here with nothing run."""
    from msmctl.errors import SpecError
    from msmctl.runner.execute import prepare

    try:
        runs = prepare(spec, sets, backend)
        if backend == "udp":
            from msmctl.runner.execute import hardware_link

            hardware_link(target, link, start_timeout, key_file)
    except SpecError as exc:
        fail(exc.one_line())
    except ValueError as exc:
        fail(str(exc))
    except KeyboardInterrupt:  # nothing has run yet: nothing to save
        if json_:
            typer.echo(json.dumps({"runs": []}))
        typer.echo("msmctl: interrupted before any run started", err=True)
        raise typer.Exit(130) from None
    return runs


def _finish(execution, json_: bool, err) -> None:
    """The summary table (on stderr beside ``--json``'s document on stdout), a line per
    run that did not complete, and the execution's exit code."""
    from rich.console import Console

    if json_:
        typer.echo(json.dumps({"runs": [r.to_json() for r in execution.runs]}))
        _table(execution, err)
    else:
        _table(execution, Console())
    for r in execution.runs:
        if r.status != "completed":
            typer.echo(f"msmctl: {r.status}: {r.file}: {r.message}", err=True)
    if execution.exit_code:
        raise typer.Exit(execution.exit_code)


def run(
    spec: _Spec,
    set_: _Set = None,
    out: _Out = None,
    json_: _Json = False,
    backend: _Backend = "sim",
    target: _Target = None,
    link: _Link = "authenticated",
    start_timeout: _StartTimeout = 10.0,
    key_file: _KeyFile = None,
    force: _Force = False,
) -> None:
    """Run an experiment spec and write one HDF5 run file per grid point."""
    from rich.console import Console

    from msmctl.resources import resolve_spec_path
    from msmctl.runner.execute import execute

    spec = resolve_spec_path(spec)  # a shipped spec from any working directory
    runs = _prepare(spec, set_ or [], backend, target, link, start_timeout, key_file, json_)
    err = Console(stderr=True)
    reporter = _RichReporter(err)
    with reporter.bar:
        execution = execute(
            spec,
            set_ or [],
            out,
            reporter=reporter,
            runs=runs,
            backend=backend,
            target=target,
            profile=link,
            start_timeout=start_timeout,
            key_file=key_file,
            force=force,
            on_wait=lambda m: err.print(f"msmctl: {m}", markup=False),
        )
    _finish(execution, json_, err)
