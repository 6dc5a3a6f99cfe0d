"""Tables and figures from a directory of run files (``msmctl report DIR``).

Every ``*.h5`` run file under DIR (recursively; hidden temporaries are skipped) is read with
:func:`msmctl.store.read_run`. The report is ``DIR/report.md``, ``DIR/tables/*.csv`` and
``DIR/figures/*.png``:

* the thesis's Tables 5.1-5.4 in their layouts, from the runs whose experiment ``name``
  starts with ``table5_1`` ... ``table5_4``; K, mode and reference are read from each run's
  stored config (5.1: MSE per K; 5.2: MSE per K, mode both; 5.3: MSE per technique and
  reference; 5.4: control energy per technique and reference);
* one generic table per experiment name (every run, its params and metrics);
* figures: hysteresis loops (u against y), tracking time series (reference, displacement,
  error), MSE against K, Preisach density maps, and Bode plots of G, F, L = RGF, the closed
  loop Z = RG/(1 + L) and the feedforward sensitivity B(jw) = jw/(jw + K A) (eq. 3.8).

Tables are computed from the run files' stored metrics; a signal is read only where a
figure draws it or a not-reproduced conclusion's reasons measure it. Figures are drawn in
worker processes, one task per figure, and only where the PNG is missing or its inputs'
hash (the runs it reads, the figure code's version) changed (:mod:`msmctl.report.render`);
long signals are thinned for drawing (:func:`msmctl.report.canvas.thin`). Where a thesis
table's runs come from several sources (``sim``, ``udp``, ``recorded``) it has a column
per source and its conclusions are marked per source (:mod:`msmctl.report.thesis`).

MSE is stored and tabulated in m^2, energy in A^2 s; figures show mm or um where that reads
better and say so on the axis. A damaged file, or a directory without run files, is named
in the report's "Problems" section (and returned); the rest of the report is still written.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from msmctl.report.figures import _figures
from msmctl.report.runs import Run, collect_runs
from msmctl.report.tables import FORMATS, Table, adaptive_tables, experiment_tables
from msmctl.report.thesis import (
    Comparison,
    Verdict,
    differences_section,
    load_values,
    thesis_comparisons,
    verdict_lines,
)
from msmctl.store import remove_stale_temporaries, write_text_atomic


@dataclass
class Report:
    """What :func:`write_report` wrote and what it could not read."""

    report: Path
    tables: list[Table]
    table_files: list[Path]
    figures: list[Path]
    problems: list[str]
    n_runs: int


def write_report(
    root: str | os.PathLike,
    fmt: str = "md",
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
) -> Report:
    """Write ``report.md``, ``tables/*.csv`` (and ``*.tex`` with ``fmt="tex"``) and
    ``figures/*.png`` for the run files under ``root``.

    Parameters
    ----------
    root : path-like
        Directory searched recursively for run files.
    fmt : {"md", "csv", "tex"}
        The table format :func:`format_tables` gives back; ``tex`` also writes
        ``tables/*.tex``.
    progress : callable, optional
        Called with a short text at each stage (runs read, tables, figures).
    workers : int, optional
        Processes the figures are drawn in (default: one per core; 1: in this one). A
        figure whose PNG holds its inputs' hash is not drawn again
        (:mod:`msmctl.report.render`).

    Returns
    -------
    Report
        Files written, the tables, and the problems (damaged files, no runs).

    Raises
    ------
    ValueError
        For an unknown ``fmt`` or a ``root`` that is not a directory.
    """
    if fmt not in FORMATS:
        raise ValueError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory")
    say = progress or (lambda _text: None)
    runs, problems = collect_runs(root)
    say(f"{len(runs)} run files read; tables")
    try:
        values = load_values()
        comparisons, figure_marks = thesis_comparisons(runs, values)
    except (OSError, ValueError) as exc:  # the data file missing (a wheel without it)
        problems.append(f"thesis values: {exc}")
        values, comparisons, figure_marks = None, [], []
    thesis = [c.table for c in comparisons]
    adaptive = adaptive_tables(runs)
    tables = thesis + adaptive + experiment_tables(runs)
    tdir, fdir = root / "tables", root / "figures"
    tdir.mkdir(exist_ok=True)
    fdir.mkdir(exist_ok=True)
    for d in (root, tdir, fdir, fdir / "runs"):  # what a killed report left behind
        remove_stale_temporaries(d)
    table_files = _write_tables(tables, tdir, fmt)
    say(f"{len(tables)} tables written; figures")
    rendered = _figures(runs, fdir, problems, workers)
    figures = rendered.figures
    say(f"{len(figures)} figures written ({rendered.drawn} drawn, {rendered.kept} unchanged)")
    lines = [
        f"# msmctl report: {root}",
        "",
        f"{len(runs)} run files read.",
        "",
        "MSE in m^2 and energy in A^2 s (SI, as stored); figures show mm or um where marked.",
        "",
    ]
    if problems:
        lines += ["## Problems", "", *(f"- {p}" for p in problems), ""]
    lines += _thesis_lines(comparisons, figure_marks, runs, values)
    lines += _adaptive_lines(adaptive)
    lines += ["## Experiments", ""] + [t.to_md() for t in tables[len(thesis) + len(adaptive) :]]
    lines += ["## Figures", ""] + [
        f"![{p.stem}]({p.relative_to(root).as_posix()})" for p in figures
    ]
    report = write_text_atomic(root / "report.md", "\n".join(lines) + "\n")
    return Report(report, tables, table_files, figures, problems, len(runs))


def _write_tables(tables: list[Table], tdir: Path, fmt: str) -> list[Path]:
    """Each table as ``tdir/<name>.csv``, and ``tdir/<name>.tex`` with ``fmt="tex"``."""
    table_files = []
    for t in tables:
        table_files.append(write_text_atomic(tdir / f"{t.name}.csv", t.to_csv()))
        if fmt == "tex":
            table_files.append(write_text_atomic(tdir / f"{t.name}.tex", t.to_tex()))
    return table_files


def _thesis_lines(
    comparisons: list[Comparison],
    figure_marks: list[Verdict],
    runs: list[Run],
    values: dict[str, Any] | None,
) -> list[str]:
    """The report's "Thesis tables" section: each table beside the runs, its conclusions
    marked, those drawn from figures, and (with the thesis values) the differences."""
    lines = [
        "## Thesis tables",
        "",
        "Each thesis table beside msmctl's runs: the thesis's value as printed, read in "
        "msmctl's SI unit (the reading is in the title and argued in "
        "`msmctl/report/thesis_values.yaml`), msmctl's value and their ratio; below "
        "it, each conclusion the thesis draws, marked from the numbers. Runs of one "
        "experiment whose resolved configs differ (a 10 s and a 50 s run) are separate "
        "groups, named by the keys that differ. Where a table's runs come from "
        "several sources (sim: msmctl's simulation; udp: a rig msmctl drives; "
        "recorded: a log read from a file, named with its sha256), it has a value, "
        "ratio and run file column per source, and each conclusion is marked per "
        "source.",
        "",
    ]
    for c in comparisons:
        lines += [
            c.table.to_md(),
            *(f"- note: {n}" for n in c.notes),
            *verdict_lines(c.verdicts),
            "",
        ]
    if figure_marks:
        names = ", ".join(sorted({f"Fig. {v.table[3:].replace('_', '.')}" for v in figure_marks}))
        lines += [
            f"**Conclusions the thesis draws from its figures ({names})**",
            "",
            *verdict_lines(figure_marks),
            "",
        ]
    if values is not None:
        lines += differences_section(comparisons, figure_marks, runs, values)
    return lines


def _adaptive_lines(adaptive: list[Table]) -> list[str]:
    """The report's "Adaptive compensation" section; empty without adaptive runs."""
    if not adaptive:
        return []
    return [
        "## Adaptive compensation of the actuator",
        "",
        "Tracking RMSE with the fixed offline model, the fixed online model and the "
        "online model adapting during control (experiments/thesis/"
        "adaptive_actuator.yaml); adaptive - online says by how much adapting "
        "changed it. Hand-overs taken counts the new weights the feedforward "
        "took of those offered; on a held reference (a step after its edge) "
        "nothing is offered, by design, so there adaptive is online.",
        "",
        *(t.to_md() for t in adaptive),
    ]
