"""Report tables: the thesis's Tables 5.1-5.4 in their layouts and one table per
experiment, with units in every header."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from msmctl.report.runs import Run, _get, _safe, reference_text, run_k, run_mode
from msmctl.spec import grid_label

FORMATS = ("md", "csv", "tex")


TECHNIQUES = {"feedback": "Feedback", "feedforward": "Feedforward",
              "both": "Feedback + Feedforward"}


#: metric-name suffix -> units shown in table headers
_SUFFIX_UNITS = (("_A2s", "A^2 s"), ("_m2", "m^2"), ("_rad_s", "rad/s"), ("_deg", "deg"),
                 ("_db", "dB"), ("_Hz", "Hz"), ("_m", "m"), ("_s", "s"), ("_A", "A"))


#: units of metrics whose name carries none (or whose suffix means something else, as in
#: ``diff_error_rms_first_s``: over the first second); "model units" is the run's
#: ``output_units`` (m, or 1 for a unit-scale model)
_METRIC_UNITS = {
    "ff_K": "A/(m s)", "pi_kp": "A/m", "pi_ki": "A/(m s)", "ff_max_slope": "m/A",
    "u_min": "A", "u_max": "A",
    **dict.fromkeys(("ff_loop_gain", "ff_stability_limit", "ff_beyond_stability_limit",
                     "ff_substeps", "realtime_factor", "n_samples", "window_samples",
                     "n_relays", "n_relays_coarse", "n_unswitched", "val_nrmse",
                     "final_val_nrmse", "mesh_n", "kp_nfev"), "1"),
    **dict.fromkeys(("diff_error_rms_first_s", "diff_error_rms_last_s", "val_rmse",
                     "val_max_abs", "val_p2p", "final_val_rmse", "final_val_max_abs",
                     "final_val_p2p", "fit_residual_rms", "model_rmse_on_excitation",
                     "weight_error_final", "y_final", "y_max", "y_min", "y_pp"),
                    "model units"),
}


@dataclass
class Table:
    """A titled table: header cells (with units) and rows."""

    name: str
    title: str
    header: list[str]
    rows: list[list[Any]] = field(default_factory=list)

    def to_csv(self) -> str:
        """CSV text with the header row."""
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.header)
        writer.writerows([[_cell(v, csv_=True) for v in row] for row in self.rows])
        return buf.getvalue()

    def to_md(self) -> str:
        """Markdown table with its title."""
        lines = [f"**{self.title}**", "", "| " + " | ".join(self.header) + " |",
                 "|" + "|".join("---" for _ in self.header) + "|"]
        lines += ["| " + " | ".join(_cell(v).replace("|", "\\|") for v in row) + " |"
                  for row in self.rows]
        return "\n".join(lines) + "\n"

    def to_tex(self) -> str:
        """LaTeX ``table`` with a ``tabular`` and a caption."""
        def esc(text: str) -> str:
            return re.sub(r"([_&%#$])", r"\\\1", text).replace("^2", "$^2$")

        cols = "l" * len(self.header)
        body = [" & ".join(esc(_cell(v)) for v in row) + r" \\" for row in self.rows]
        return "\n".join([r"\begin{table}[h]", r"\centering", rf"\begin{{tabular}}{{{cols}}}",
                          r"\hline", " & ".join(esc(h) for h in self.header) + r" \\",
                          r"\hline", *body, r"\hline", r"\end{tabular}",
                          rf"\caption{{{esc(self.title)}}}", r"\end{table}", ""])


def _cell(value: Any, csv_: bool = False) -> str:
    if isinstance(value, float):
        return repr(value) if csv_ else f"{value:.4g}"
    if value is None:
        return ""
    if isinstance(value, dict | list) and not csv_:
        # a whole block as a grid value (a reference, an excitation): its label, as in the
        # run file names; the CSV keeps the full block

        return grid_label({"": value}).lstrip("=")
    return str(value)


def metric_header(name: str) -> str:
    """A metric's column header with its units, e.g. ``mse_m2 [m^2]``."""
    if name in _METRIC_UNITS:
        return f"{name} [{_METRIC_UNITS[name]}]"
    for suffix, units in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return f"{name} [{units}]"
    return name


def _k_rows(runs: Sequence[Run], metric: str = "mse_m2") -> list[list[Any]]:
    rows = [(run_k(r), r.metrics.get(metric), r.path.name) for r in runs if run_k(r) is not None]
    return [[f"K = {k:.3g}", v if v is not None else "-", name] for k, v, name in sorted(
        rows, key=lambda row: row[0])]


def _technique_rows(runs: Sequence[Run], metric: str) -> list[list[Any]]:
    order = list(TECHNIQUES)
    rows = []
    for r in runs:
        mode = run_mode(r)
        rows.append((reference_text(r), order.index(mode) if mode in order else 9,
                     TECHNIQUES.get(mode or "", mode or "-"), r.metrics.get(metric),
                     r.path.name))
    rows.sort(key=lambda row: (row[0], row[1]))
    return [[tech, ref, v if v is not None else "-", name] for ref, _, tech, v, name in rows]


def thesis_tables(runs: Sequence[Run]) -> tuple[list[Table], list[str]]:
    """Tables 5.1-5.4 from the runs named ``table5_1*`` ... ``table5_4*``.

    Returns the tables found and, for each missing one, a note naming the expected runs.
    """
    def named(prefix: str) -> list[Run]:
        return [r for r in runs if r.name.startswith(prefix)]

    tables, notes = [], []
    t51 = named("table5_1")
    if t51:
        rows = []
        for adaptive in (False, True):
            part = [r for r in t51 if bool(_get(r.config, "identifier.adaptive")) == adaptive]
            label = "adaptive" if adaptive else "identified, then fixed"
            rows += [[k, label, v, name] for k, v, name in _k_rows(part)]
        tables.append(Table("table5_1", "Table 5.1: Adaptive control. Mean Square Error of the "
                            "adaptive simulation comparing the different gain K",
                            ["Feedforward integral gain [A/(m s)]", "Identifier during control",
                             "Mean Square Error [m^2]", "run file"], rows))
    t52 = [r for r in named("table5_2") if run_mode(r) == "both"]
    if t52:
        tables.append(Table("table5_2", "Table 5.2: Tuning. Mean Square Error of the "
                            "simulation with both feedback and feedforward in the window",
                            ["Feedforward integral gain [A/(m s)]", "Mean Square Error [m^2]",
                             "run file"], _k_rows(t52)))
    t53 = named("table5_3")
    if t53:
        tables.append(Table("table5_3", "Table 5.3: Control system simulation. Mean Square "
                            "Error per technique and reference in the window",
                            ["Control system technique", "Reference signal (peak)",
                             "Mean Square Error [m^2]", "run file"],
                            _technique_rows(t53, "mse_m2")))
    t54 = named("table5_4")
    if t54:
        tables.append(Table("table5_4", "Table 5.4: Control system. Index of the energy "
                            "consumption E = sum i^2 dt over the entire run",
                            ["Control system technique", "Reference signal (peak)",
                             "Control cost [A^2 s]", "run file"],
                            _technique_rows(t54, "energy_A2s")))
    for i, prefix in enumerate(("table5_1", "table5_2", "table5_3", "table5_4"), start=1):
        if not any(t.name == prefix for t in tables):
            notes.append(f"Table 5.{i}: no runs named {prefix}*"
                         + (" with controller.mode both" if i == 2 and named(prefix) else ""))
    return tables, notes


def experiment_tables(runs: Sequence[Run]) -> list[Table]:
    """One table per experiment name: every run with its params and metrics."""
    by_name: dict[str, list[Run]] = {}
    for r in runs:
        by_name.setdefault(r.name or "unnamed", []).append(r)
    tables = []
    for name, group in by_name.items():
        params = sorted({k for r in group for k in r.params})
        metrics = sorted({k for r in group for k in r.metrics})
        rows = [[r.path.name, r.status, *(r.params.get(k, "") for k in params),
                 *(r.metrics.get(k, "") for k in metrics)] for r in group]
        tables.append(Table(f"runs_{_safe(name)}", f"Experiment {name}: every run",
                            ["run file", "status", *params, *map(metric_header, metrics)],
                            rows))
    return tables


def format_tables(tables: Iterable[Table], fmt: str) -> str:
    """All tables as one text in ``fmt`` (md | csv | tex)."""
    parts = []
    for t in tables:
        if fmt == "csv":
            parts.append(f"# {t.title}\n{t.to_csv()}")
        elif fmt == "tex":
            parts.append(t.to_tex())
        else:
            parts.append(t.to_md())
    return "\n".join(parts)
