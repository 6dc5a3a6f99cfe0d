"""``msmctl report DIR``: tables and figures from every run file under DIR."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from msmctl.cli._common import fail


def report(
    directory: Annotated[
        Path, typer.Argument(help="Directory of run files (searched recursively).")
    ],
    format_: Annotated[
        str,
        typer.Option(
            "--format",
            help="Tables printed on stdout: md, csv or tex (tex also writes tables/*.tex).",
        ),
    ] = "md",
) -> None:
    """Write DIR/report.md, DIR/tables/*.csv and DIR/figures/*.png: the thesis's Tables
    5.1-5.4, a table per experiment, loops, time series, MSE vs K, densities and Bode
    plots."""
    import time

    from msmctl.report import format_tables, write_report

    start = time.perf_counter()

    def progress(text: str) -> None:  # stderr: stdout carries the tables
        typer.echo(f"msmctl report: {text} ({time.perf_counter() - start:.0f} s elapsed)", err=True)

    try:
        rep = write_report(directory, format_, progress=progress)
    except ValueError as exc:
        fail(str(exc))
    shown = [t for t in rep.tables if t.name.startswith("table5_")] or rep.tables
    if shown:
        typer.echo(format_tables(shown, format_))
    for problem in rep.problems:
        typer.echo(f"msmctl: report: {problem}", err=True)
    typer.echo(
        f"msmctl: report: {rep.n_runs} runs, {len(rep.table_files)} tables, "
        f"{len(rep.figures)} figures -> {rep.report}",
        err=True,
    )
