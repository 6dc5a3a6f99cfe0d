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

MSE is stored and tabulated in m^2, energy in A^2 s; figures show mm or um where that reads
better and say so on the axis. A damaged file, or a directory without run files, is named
in the report's "Problems" section (and returned); the rest of the report is still written.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMATS = ("md", "csv", "tex")
#: figures per experiment at most (a large sweep would otherwise write hundreds)
MAX_FIGURES_PER_EXPERIMENT = 12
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


# --------------------------------------------------------------------------- tables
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
        from msmctl.config import grid_label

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


# --------------------------------------------------------------------------- reading
@dataclass
class Run:
    """One run file read back, with its parsed config."""

    path: Path
    name: str
    kind: str
    status: str
    params: dict[str, Any]
    metrics: dict[str, Any]
    config: dict[str, Any]
    signals: dict[str, tuple[np.ndarray, str]]
    model_class: str | None
    model_arrays: tuple[dict[str, np.ndarray], dict[str, Any]] | None


def collect_runs(root: str | os.PathLike) -> tuple[list[Run], list[str]]:
    """Read every run file under ``root`` (recursively).

    Returns
    -------
    runs : list of Run
        In path order.
    problems : list of str
        One message per unreadable or damaged file (naming it), and one if there is no
        run file at all.
    """
    import h5py
    import yaml

    from msmctl.store import read_run

    root = Path(root)
    problems: list[str] = []
    if not root.is_dir():
        return [], [f"{root}: not a directory"]
    paths = sorted(p for p in root.rglob("*.h5")
                   if not any(part.startswith(".") for part in p.relative_to(root).parts))
    runs: list[Run] = []
    for path in paths:
        try:
            rec = read_run(path, load_model=False)
            config = yaml.safe_load(rec.config) or {}
            with h5py.File(path, "r") as f:
                cls = str(f["model"].attrs.get("class", "")) if "model" in f else None
        except (ValueError, OSError, KeyError, yaml.YAMLError) as exc:
            problems.append(f"{path}: damaged or not a run file ({exc})")
            continue
        if isinstance(cls, bytes):
            cls = cls.decode()
        runs.append(Run(path=path, name=str(rec.attrs.get("name") or config.get("name", "")),
                        kind=str(rec.attrs.get("kind") or config.get("kind", "")),
                        status=rec.status, params=rec.params, metrics=rec.metrics,
                        config=config if isinstance(config, dict) else {},
                        signals=rec.signals, model_class=cls, model_arrays=rec.model_arrays))
    if not paths:
        problems.append(f"{root}: no run files (*.h5) found")
    elif not runs:
        problems.append(f"{root}: no readable run files")
    return runs, problems


def _get(config: dict, *paths: str) -> Any:
    for path in paths:
        node: Any = config
        for part in path.split("."):
            if not isinstance(node, dict) or part not in node:
                node = None
                break
            node = node[part]
        if node is not None:
            return node
    return None


def run_k(run: Run) -> float | None:
    """The run's feedforward gain K (A/(m s)) from its stored config."""
    k = _get(run.config, "controller.feedforward.K", "control.controller.feedforward.K")
    return float(k) if isinstance(k, int | float) else None


def run_mode(run: Run) -> str | None:
    """The run's controller mode (feedback | feedforward | both) from its stored config."""
    mode = _get(run.config, "controller.mode", "control.controller.mode")
    return str(mode) if mode is not None else None


def reference_text(run: Run) -> str:
    """A short description of the run's reference, e.g. ``sine 0.22 mm`` (peak value)."""
    ref = _get(run.config, "reference", "control.reference")
    if not isinstance(ref, dict):
        return "-"
    kind = {"sine": "Sinusoidal", "ramp": "Slope", "step": "Step",
            "multi_step": "Steps"}.get(str(ref.get("type")), str(ref.get("type")))
    peak = None
    if "r" in run.signals and run.signals["r"][0].size:
        peak = float(np.max(run.signals["r"][0]))
    if peak is None or not math.isfinite(peak):
        return str(ref.get("label") or kind)
    return f"{kind} {peak * 1e3:.3g} mm"


# --------------------------------------------------------------------------- the thesis tables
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


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+=-]", "-", text)[:80]


# --------------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    plt = _plt()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.tight_layout()
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _scaled(values: np.ndarray, units: str) -> tuple[np.ndarray, str]:
    """Displacements in mm or um for figures (SI stays in the files)."""
    if units != "m" or not values.size:
        return values, units
    peak = float(np.nanmax(np.abs(values))) if np.isfinite(values).any() else 0.0
    return (values * 1e6, "um") if peak < 1e-4 else (values * 1e3, "mm")


def hysteresis_figure(name: str, runs: Sequence[Run], path: Path) -> Path | None:
    """u against y for the runs of one experiment (overlaid)."""
    usable = [r for r in runs if "u" in r.signals and "y" in r.signals][:8]
    if not usable:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    for r in usable:
        u, (y, yu) = r.signals["u"][0], r.signals["y"]
        ys, yunits = _scaled(y, yu)
        ax.plot(u[: ys.size], ys, lw=0.8, label=_label(r))
    ax.set_xlabel(f"input u [{usable[0].signals['u'][1]}]")
    ax.set_ylabel(f"output y [{yunits or '1'}]")
    ax.set_title(f"{name}: hysteresis loops")
    ax.grid(True, alpha=0.3)
    if len(usable) > 1:
        ax.legend(fontsize="x-small")
    return _save(fig, path)


def _label(r: Run) -> str:
    from msmctl.config import grid_label

    return grid_label(r.params) if r.params else r.path.stem


def tracking_figure(r: Run, path: Path) -> Path | None:
    """Reference, displacement and error against time for one tracking run."""
    if "t" not in r.signals or "r" not in r.signals:
        return None
    out = "x" if "x" in r.signals else ("y_meas" if "y_meas" in r.signals else None)
    if out is None:
        return None
    t = r.signals["t"][0]
    ref, y = r.signals["r"][0], r.signals[out][0]
    n = min(t.size, ref.size, y.size)
    scale, units = (1e3, "mm")
    err = (ref[:n] - y[:n])
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 5.0), sharex=True)
    a1.plot(t[:n], ref[:n] * scale, label="reference r", lw=0.9)
    a1.plot(t[:n], y[:n] * scale, label=f"displacement {out}", lw=0.9)
    a1.set_ylabel(f"position [{units}]")
    a1.legend(fontsize="small")
    a1.grid(True, alpha=0.3)
    a1.set_title(f"{r.name}: {_label(r)} ({TECHNIQUES.get(run_mode(r) or '', '')})")
    a2.plot(t[:n], err * 1e6, lw=0.8, color="C3")
    a2.set_ylabel("error r - x [um]")
    a2.set_xlabel("time [s]")
    a2.grid(True, alpha=0.3)
    return _save(fig, path)


def density_figure(r: Run, path: Path) -> Path | None:
    """The Preisach plane: each relay at (beta, alpha) coloured by its weight."""
    if r.model_class != "Preisach" or r.model_arrays is None:
        return None
    data, attrs = r.model_arrays
    if not all(k in data for k in ("alpha", "beta")):
        return None
    w = next((data[k] for k in ("weights", "mu", "w") if k in data), None)
    if w is None:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 4.5))
    sc = ax.scatter(data["beta"], data["alpha"], c=w, s=max(4, 4000 // max(w.size, 1)),
                    marker="s", cmap="viridis")
    fig.colorbar(sc, ax=ax, label="relay weight [output units]")
    ax.set_xlabel("switch-off threshold beta [A]")
    ax.set_ylabel("switch-on threshold alpha [A]")
    ax.set_title(f"{r.name}: Preisach density ({w.size} relays)")
    return _save(fig, path)


def mean_slope(r: Run) -> float | None:
    """Mean slope A (output units per A) of a run's stored model over 0..5 A (rising)."""
    if r.model_class is None or r.model_arrays is None:
        return None
    from msmctl.store import model_class

    try:
        model = model_class(r.model_class).from_arrays(*r.model_arrays)
        y = model.apply(np.linspace(0.0, 5.0, 501))
    except (ValueError, TypeError, KeyError):
        return None
    slope = float(y[-1] - y[0]) / 5.0
    return slope if math.isfinite(slope) and slope > 0 else None


def bode_figures(runs: Sequence[Run], fig_dir: Path) -> list[Path]:
    """Bode plots of G, F, L = RGF and Z = RG/(1+L), and of B(jw) = jw/(jw + K A) (eq. 3.8).

    The loop is taken from the tracking runs' stored configs (first run of each distinct
    plant, filter and PI); without tracking runs, the thesis's loop (Table 3.x values).
    """
    from msmctl.dynamics import ACTUATOR_DEN, ACTUATOR_NUM

    loops: dict[str, dict[str, Any]] = {}
    slopes: list[float] = []
    ks: set[float] = set()
    for r in runs:
        if r.kind != "tracking":
            continue
        dyn = _get(r.config, "plant.dynamics") or {}
        fhz = _get(r.config, "sensor.filter_hz")
        kp, ki = r.metrics.get("pi_kp"), r.metrics.get("pi_ki")
        if isinstance(kp, int | float) and isinstance(ki, int | float):
            key = repr((dyn.get("num"), dyn.get("den"), dyn.get("delay"), fhz, kp, ki))
            loops.setdefault(key, {"num": dyn.get("num", ACTUATOR_NUM),
                                   "den": dyn.get("den", ACTUATOR_DEN),
                                   "delay": dyn.get("delay", 0.002), "filter_hz": fhz,
                                   "kp": kp, "ki": ki, "name": r.name})
        a = mean_slope(r)
        if a is not None:
            slopes.append(a)
        k = run_k(r)
        if k is not None:
            ks.add(k)
    if not loops:
        loops["thesis"] = {"num": ACTUATOR_NUM, "den": ACTUATOR_DEN, "delay": 0.002,
                           "filter_hz": 10.0, "kp": 11279.0, "ki": 306138.0,
                           "name": "thesis loop (eq. 3.3)"}
    plt = _plt()
    w = np.logspace(-1, 4, 2000)
    s = 1j * w
    paths = []
    for i, loop in enumerate(list(loops.values())[:4]):
        G = np.polyval(loop["num"], s) / np.polyval(loop["den"], s) * np.exp(-s * loop["delay"])
        wg = 2 * np.pi * loop["filter_hz"] if loop["filter_hz"] else None
        F = 1 / (1 + s / wg) ** 2 if wg else np.ones_like(s)
        R = loop["kp"] + loop["ki"] / s
        L = R * G * F
        Z = R * G / (1 + L)
        fig, (am, ap) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
        for resp, label in ((G, "G [m/A]"), (F, "F [1]"), (L, "L = RGF [1]"),
                            (Z, "Z = RG/(1+L) [1]")):
            am.semilogx(w, 20 * np.log10(np.abs(resp)), label=label)
            ap.semilogx(w, np.degrees(np.unwrap(np.angle(resp))), label=label)
        am.set_ylabel("magnitude [dB]")
        ap.set_ylabel("phase [deg]")
        ap.set_xlabel("angular frequency w [rad/s]")
        am.set_title(f"Bode: {loop['name']} (R = {loop['kp']:.5g} + {loop['ki']:.5g}/s)")
        am.legend(fontsize="small")
        for a in (am, ap):
            a.grid(True, which="both", alpha=0.3)
        paths.append(_save(fig, fig_dir / f"bode_loop_{i + 1}.png"))
    # eq. 3.8: B(jw) = jw / (jw + K A), a high-pass with its corner at K A rad/s
    k_list = sorted(ks)[:4] or [1e5, 1e6, 1e7]
    a_model = float(np.median(slopes)) if slopes else None
    wb = np.logspace(-2, 8, 600)
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for k in k_list:
        for a, style, text in ((1.0, "-", "A = 1"), (a_model, "--", None)):
            if a is None:
                continue
            label = f"K = {k:.0e}, " + (text or f"A = {a:.3g} (model mean slope)")
            b = 1j * wb / (1j * wb + k * a)
            ax.loglog(wb, np.abs(b), style, label=label)
    ax.set_xlabel("angular frequency w [rad/s]")
    ax.set_ylabel("|B(jw)| [1]")
    ax.set_title("Feedforward sensitivity B(jw) = jw/(jw + K A), eq. 3.8 (K in A/(m s), "
                 "A in m/A)", fontsize="small")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="x-small")
    paths.append(_save(fig, fig_dir / "bode_feedforward_sensitivity.png"))
    return paths


def _k_outcomes(runs: Sequence[Run]):
    from msmctl.sweep import K_KEY, SweepOutcome

    out = []
    for r in runs:
        k = run_k(r)
        if k is None:
            continue
        params = {key: v for key, v in r.params.items() if not key.endswith("feedforward.K")}
        params[K_KEY] = k
        out.append(SweepOutcome(file=str(r.path), status=r.status, params=params,
                                metrics=r.metrics, config_hash="", label=r.path.stem))
    return out


# --------------------------------------------------------------------------- the report
@dataclass
class Report:
    """What :func:`write_report` wrote and what it could not read."""

    report: Path
    tables: list[Table]
    table_files: list[Path]
    figures: list[Path]
    problems: list[str]
    n_runs: int


def write_report(root: str | os.PathLike, fmt: str = "md") -> Report:
    """Write ``report.md``, ``tables/*.csv`` (and ``*.tex`` with ``fmt="tex"``) and
    ``figures/*.png`` for the run files under ``root``.

    Parameters
    ----------
    root : path-like
        Directory searched recursively for run files.
    fmt : {"md", "csv", "tex"}
        The table format :func:`format_tables` gives back; ``tex`` also writes
        ``tables/*.tex``.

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
    runs, problems = collect_runs(root)
    thesis, notes = thesis_tables(runs)
    tables = thesis + experiment_tables(runs)
    tdir, fdir = root / "tables", root / "figures"
    tdir.mkdir(exist_ok=True)
    fdir.mkdir(exist_ok=True)
    table_files = []
    for t in tables:
        table_files.append(_write_text(tdir / f"{t.name}.csv", t.to_csv()))
        if fmt == "tex":
            table_files.append(_write_text(tdir / f"{t.name}.tex", t.to_tex()))
    figures = _figures(runs, fdir, problems)
    lines = [f"# msmctl report: {root}", "", f"{len(runs)} run files read.", "",
             "MSE in m^2 and energy in A^2 s (SI, as stored); figures show mm or um where "
             "marked.", ""]
    if problems:
        lines += ["## Problems", "", *(f"- {p}" for p in problems), ""]
    lines += ["## Thesis tables", ""]
    lines += [t.to_md() for t in thesis] + [f"- {n}" for n in notes] + [""]
    lines += ["## Experiments", ""] + [t.to_md() for t in tables[len(thesis):]]
    lines += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figures]
    report = _write_text(root / "report.md", "\n".join(lines) + "\n")
    return Report(report, tables, table_files, figures, problems, len(runs))


def identification_figures(r: Run, fdir: Path, stem: str) -> list[Path]:
    """For an identification run: model vs data loops, the differential error over time
    (log scale) and, where the true model is a Preisach model (rebuilt from the stored
    config, seed included), true against identified density on the Preisach plane."""
    from msmctl.ident_experiments import plot_density, plot_diff_error, plot_loops

    out: list[Path] = []
    sig = {k: v[0] for k, v in r.signals.items()}
    units = r.signals.get("x_h", (None, "m"))[1]
    if {"u", "x_h", "y_model"} <= sig.keys():
        path = fdir / f"ident_loops_{stem}.png"
        plot_loops(sig["u"], sig["x_h"], sig["y_model"], str(path), units=units,
                   data_label="true H(u)")
        out.append(path)
    if "diff_error" in sig and "t" in sig and sig["t"].size > 1:
        path = fdir / f"ident_diff_error_{stem}.png"
        plot_diff_error(sig["diff_error"], 1.0 / (sig["t"][1] - sig["t"][0]), str(path))
        out.append(path)
    if r.model_class == "Preisach" and (r.config.get("model") or {}).get("type") == "preisach":
        from msmctl.config import validate_spec
        from msmctl.experiments import build_model
        from msmctl.store import model_class

        spec = validate_spec(r.config, str(r.path))
        true = build_model(spec.model, seed=spec.seed)
        identified = model_class("Preisach").from_arrays(*r.model_arrays)
        path = fdir / f"ident_density_{stem}.png"
        plot_density(true, identified, str(path))
        out.append(path)
    return out


def _figures(runs: Sequence[Run], fdir: Path, problems: list[str]) -> list[Path]:
    from msmctl.sweep import plot_mse_vs_k

    by_name: dict[str, list[Run]] = {}
    for r in runs:
        by_name.setdefault(r.name or "unnamed", []).append(r)
    figures: list[Path] = []

    def add(path: Path | None) -> None:
        if path is not None:
            figures.append(path)

    try:
        for name, group in by_name.items():
            safe = _safe(name)
            if any(r.kind == "hysteresis" for r in group):
                add(hysteresis_figure(name, [r for r in group if r.kind == "hysteresis"],
                                      fdir / f"loops_{safe}.png"))
            tracking = [r for r in group if "r" in r.signals]
            for r in tracking[:MAX_FIGURES_PER_EXPERIMENT]:
                add(tracking_figure(r, fdir / f"tracking_{safe}_{_safe(r.path.stem)}.png"))
            ident = [r for r in group if r.kind == "identification"]
            for r in ident[:MAX_FIGURES_PER_EXPERIMENT]:
                for path in identification_figures(r, fdir, f"{safe}_{_safe(r.path.stem)}"):
                    add(path)
            outcomes = _k_outcomes(group)
            if len({o.params.get("controller.feedforward.K") for o in outcomes}) > 1:
                add(plot_mse_vs_k(outcomes, fdir / f"mse_vs_k_{safe}.png", title=name))
            seen: set[bytes] = set()
            for r in group:
                if r.model_class == "Preisach" and r.model_arrays is not None and \
                        len(seen) < 4:
                    key = b"".join(np.asarray(v).tobytes() for v in r.model_arrays[0].values())
                    if key not in seen:
                        seen.add(key)
                        add(density_figure(r, fdir / f"density_{safe}_{len(seen)}.png"))
        figures += bode_figures(runs, fdir)
    except Exception as exc:  # a figure must not cost the tables
        problems.append(f"figures: {type(exc).__name__}: {exc}")
    return figures


def _write_text(path: Path, text: str) -> Path:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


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
