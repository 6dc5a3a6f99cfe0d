"""Report tables: the thesis's Tables 5.1-5.4 in their layouts and one table per
experiment, with units in every header."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from msmctl.report.runs import Run, _get, _safe, config_variants
from msmctl.spec import grid_label

FORMATS = ("md", "csv", "tex")


TECHNIQUES = {
    "feedback": "Feedback",
    "feedforward": "Feedforward",
    "both": "Feedback + Feedforward",
}


#: metric-name suffix -> units shown in table headers
_SUFFIX_UNITS = (
    ("_A2s", "A^2 s"),
    ("_m2", "m^2"),
    ("_rad_s", "rad/s"),
    ("_deg", "deg"),
    ("_db", "dB"),
    ("_Hz", "Hz"),
    ("_m", "m"),
    ("_s", "s"),
    ("_A", "A"),
)


#: units of metrics whose name carries none (or whose suffix means something else, as in
#: ``diff_error_rms_first_s``: over the first second); "model units" is the run's
#: ``output_units`` (m, or 1 for a unit-scale model)
_METRIC_UNITS = {
    "ff_K": "A/(m s)",
    "pi_kp": "A/m",
    "pi_ki": "A/(m s)",
    "ff_max_slope": "m/A",
    "u_min": "A",
    "u_max": "A",
    **dict.fromkeys(
        (
            "ff_loop_gain",
            "ff_stability_limit",
            "ff_beyond_stability_limit",
            "ff_substeps",
            "realtime_factor",
            "n_samples",
            "window_samples",
            "n_relays",
            "n_relays_coarse",
            "n_unswitched",
            "val_nrmse",
            "final_val_nrmse",
            "mesh_n",
            "kp_nfev",
        ),
        "1",
    ),
    **dict.fromkeys(
        (
            "diff_error_rms_first_s",
            "diff_error_rms_last_s",
            "val_rmse",
            "val_max_abs",
            "val_p2p",
            "final_val_rmse",
            "final_val_max_abs",
            "final_val_p2p",
            "fit_residual_rms",
            "model_rmse_on_excitation",
            "weight_error_final",
            "y_final",
            "y_max",
            "y_min",
            "y_pp",
        ),
        "model units",
    ),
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
        lines = [
            f"**{self.title}**",
            "",
            "| " + " | ".join(self.header) + " |",
            "|" + "|".join("---" for _ in self.header) + "|",
        ]
        lines += [
            "| " + " | ".join(_cell(v).replace("|", "\\|") for v in row) + " |" for row in self.rows
        ]
        return "\n".join(lines) + "\n"

    def to_tex(self) -> str:
        """LaTeX ``table`` with a ``tabular`` and a caption."""

        def esc(text: str) -> str:
            return re.sub(r"([_&%#$])", r"\\\1", text).replace("^2", "$^2$")

        cols = "l" * len(self.header)
        body = [" & ".join(esc(_cell(v)) for v in row) + r" \\" for row in self.rows]
        return "\n".join(
            [
                r"\begin{table}[h]",
                r"\centering",
                rf"\begin{{tabular}}{{{cols}}}",
                r"\hline",
                " & ".join(esc(h) for h in self.header) + r" \\",
                r"\hline",
                *body,
                r"\hline",
                r"\end{tabular}",
                rf"\caption{{{esc(self.title)}}}",
                r"\end{table}",
                "",
            ]
        )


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


def experiment_tables(runs: Sequence[Run]) -> list[Table]:
    """One table per experiment name: every run with its params and metrics."""
    by_name: dict[str, list[Run]] = {}
    for r in runs:
        by_name.setdefault(r.name or "unnamed", []).append(r)
    tables = []
    variants = config_variants(runs)
    for name, group in by_name.items():
        params = sorted({k for r in group for k in r.params})
        metrics = sorted({k for r in group for k in r.metrics})
        # runs of one experiment with different resolved configs: a column says how
        differ = any(variants.get(r.path) for r in group)
        group = sorted(group, key=lambda r: (variants.get(r.path, ""), r.path.name))
        rows = [
            [
                r.path.name,
                r.status,
                *([variants.get(r.path) or "-"] if differ else []),
                *(r.params.get(k, "") for k in params),
                *(r.metrics.get(k, "") for k in metrics),
            ]
            for r in group
        ]
        tables.append(
            Table(
                f"runs_{_safe(name)}",
                f"Experiment {name}: every run",
                [
                    "run file",
                    "status",
                    *(["config that differs"] if differ else []),
                    *params,
                    *map(metric_header, metrics),
                ],
                rows,
            )
        )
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


#: the models of the adaptive actuator spec (experiments/thesis/adaptive_actuator.yaml),
#: in column order
ADAPTIVE_MODELS = ("offline", "online", "adaptive")


def _adaptive_model(r: Run) -> str:
    """Which of :data:`ADAPTIVE_MODELS` a run of the adaptive actuator spec tracked with."""
    if _get(r.config, "identifier.adaptive"):
        return "adaptive"
    return "online" if _get(r.config, "identifier.method") in ("rls", "recursive") else "offline"


def adaptive_tables(runs: Sequence[Run]) -> list[Table]:
    """Adaptive compensation of the actuator: tracking RMSE per reference and per model
    (fixed offline fit, fixed online identification, the online identification adapting
    during control), and adaptive - online in m and in %.

    From the runs whose experiment ``name`` starts with ``adaptive_actuator``; one table
    per backend and set of other settings (the runs' identical keys aside from the
    identifier and the reference). The RMSE is ``rmse_m`` over ``control.window``: against
    the true displacement in simulation, the laser reading on hardware.
    """
    groups: dict[tuple[str, str], dict[str, dict[str, Run]]] = {}
    for r in runs:
        if not r.name.startswith("adaptive_actuator") or "rmse_m" not in r.metrics:
            continue
        ref = _get(r.config, "control.reference.label") or "reference"
        key = (r.backend, r.name)
        groups.setdefault(key, {}).setdefault(str(ref), {})[_adaptive_model(r)] = r
    tables = []
    for (backend, name), by_ref in sorted(groups.items()):
        rows = []
        for ref, models in by_ref.items():
            rmse = {
                m: float(models[m].metrics["rmse_m"]) if m in models else None
                for m in ADAPTIVE_MODELS
            }
            diff = pct = verdict = None
            if rmse["adaptive"] is not None and rmse["online"] is not None:
                diff = rmse["adaptive"] - rmse["online"]
                pct = 100.0 * diff / rmse["online"] if rmse["online"] > 0 else None
                verdict = "no worse" if diff <= 0 else "worse"
            ad = models.get("adaptive")
            taken = (
                None
                if ad is None or "adapt_offers" not in ad.metrics
                else f"{int(ad.metrics['adapt_accepted'])}/{int(ad.metrics['adapt_offers'])}"
            )
            rows.append([ref, *(rmse[m] for m in ADAPTIVE_MODELS), diff, pct, verdict, taken])
        what = "true displacement" if backend == "sim" else "laser reading"
        tables.append(
            Table(
                f"adaptive_{_safe(name)}_{backend}",
                f"Adaptive compensation of the actuator ({name}, {backend}): tracking RMSE "
                f"against the {what}, per reference and model; adaptive - online < 0 means "
                f"adapting helped",
                [
                    "reference",
                    "offline rmse [m]",
                    "online rmse [m]",
                    "adaptive rmse [m]",
                    "adaptive - online [m]",
                    "adaptive - online [%]",
                    "adaptive vs online",
                    "hand-overs taken",
                ],
                rows,
            )
        )
    return tables
