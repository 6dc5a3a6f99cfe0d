"""The thesis beside msmctl's numbers: Tables 5.1-5.4 with thesis value, msmctl value in the
same unit and their ratio, and each conclusion of the thesis marked reproduced or not from
the numbers (:data:`VALUES_FILE` holds every thesis number and unit reading).

A conclusion is a small check (``argmin``, ``best_technique``, ``compare``, ...) evaluated
on a series of values: once on the thesis's own numbers (it must hold there, or the check
misreads the thesis) and once per group of msmctl runs (one experiment, one resolved config)
and source. The source is a run file's ``backend`` attribute (:data:`SOURCES`): msmctl's
simulation, a rig msmctl drives, or a log recorded elsewhere. Runs whose configs differ only
in their source (and a hardware spec's ``*_hw`` name) are one group; where a table has runs
of several sources it shows a value, ratio and run file column per source beside the
thesis's, and a recorded run's cell names its log and the log's sha256.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from msmctl.report.runs import (
    Run,
    _flatten,
    _get,
    _short,
    reference_text,
    run_k,
    run_mode,
)
from msmctl.report.tables import TECHNIQUES, Table
from msmctl.spec import grid_label

#: the data file: the thesis's Tables 5.1-5.4 as printed, with their unit readings
VALUES_FILE = Path(__file__).with_name("thesis_values.yaml")

REPRODUCED, NOT_REPRODUCED, NOT_MEASURED = "reproduced", "NOT reproduced", "not measured"

#: where a run's numbers come from (its file's ``backend`` attribute), in column order:
#: msmctl's simulation, a rig msmctl drives (msmtarget over UDP), a log recorded elsewhere
SOURCES = ("sim", "udp", "recorded")

#: config keys that say where a run's numbers come from, or what it is called, not what
#: ran: runs differing only in these are the same experiment from different sources
SOURCE_KEYS = ("backend", "measurement", "name", "description")

#: a hardware spec's experiment name is its simulated twin's plus this suffix
#: (``experiments/thesis/hardware/table5_4_energy.yaml``: ``table5_4_energy_hw``)
HARDWARE_SUFFIX = "_hw"

#: series key: (technique, reference text) or (technique, K as the thesis writes it)
Key = tuple[str, Any]


def load_values(path: Path = VALUES_FILE) -> dict[str, Any]:
    """The thesis values data file, parsed (see its header comment for the readings)."""
    from msmctl.spec.yaml import load_yaml

    data = load_yaml(path.read_text(encoding="utf-8"))
    if not isinstance(data, dict) or data.get("schema") != 1:
        raise ValueError(f"{path}: not a thesis values file (schema 1)")
    return data


@dataclass
class Verdict:
    """One conclusion checked on the thesis's numbers and on one group of msmctl runs."""

    table: str
    id: str
    text: str
    group: str
    mark: str
    thesis_holds: bool | None
    detail: str
    source: str = ""  #: the runs' source (:data:`SOURCES`); "" when the runs have one
    paths: tuple[Path, ...] = ()  #: the run files the mark was computed from


@dataclass
class Comparison:
    """A thesis table beside msmctl's runs: the table and the marked conclusions."""

    table: Table
    verdicts: list[Verdict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  #: e.g. each recorded run's log in full


def thesis_key(entry: dict[str, Any]) -> Key:
    """A thesis row's key: ``(technique, reference)`` or ``(technique, K)``."""
    if "K" in entry:
        return (str(entry.get("technique", "")), float(entry["K"]))
    return (str(entry["technique"]), str(entry["reference"]))


def _same_k(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-3)


def evaluate(check: dict[str, Any], values: dict[Key, float]) -> tuple[bool | None, str]:
    """Evaluate one conclusion's check on ``values`` (key -> value in the SI unit).

    Returns
    -------
    holds : bool or None
        None when a value the check needs is missing (not measured).
    detail : str
        The numbers the verdict rests on.
    """
    kind = check["type"]
    ok = {k: v for k, v in values.items() if isinstance(v, float) and math.isfinite(v)}
    if kind in ("argmin", "argmax", "within_factor_of_best"):
        tech = check.get("mode")
        pts = {k[1]: v for k, v in ok.items() if tech is None or k[0] == tech}
        if len(pts) < 2:
            return None, "fewer than two gains measured"
        best = min(pts, key=pts.get)
        if kind == "argmin":
            return _same_k(best, check["expect"]), f"lowest at K = {best:.0e}"
        if kind == "argmax":
            worst = max(pts, key=pts.get)
            return _same_k(worst, check["expect"]), f"highest at K = {worst:.0e}"
        found = [k for k in pts if any(_same_k(k, w) for w in check["keys"])]
        if len(found) < len(check["keys"]):
            return None, "a gain is not measured"
        ratios = {k: pts[k] / pts[best] for k in found}
        text = ", ".join(f"K = {k:.0e}: {r:.3g} x best" for k, r in sorted(ratios.items()))
        return all(r <= check["factor"] for r in ratios.values()), text
    if kind == "all_above":  # every run of the group (key: its grid label) above threshold
        if not ok:
            return None, "no run measured"
        text = ", ".join(f"{k[1]}: {v:g}" for k, v in sorted(ok.items(), key=str))
        return all(v > check["threshold"] for v in ok.values()), text
    refs = check.get("reference", check.get("references"))
    refs = [refs] if isinstance(refs, str) else list(refs)
    if kind == "best_technique":
        parts, holds = [], True
        for ref in refs:
            pts = {k[0]: v for k, v in ok.items() if k[1] == ref}
            if len(pts) < 3:
                return None, f"{ref}: fewer than three techniques measured"
            best = min(pts, key=pts.get)
            holds = holds and best == check["expect"]
            parts.append(f"{ref}: best {TECHNIQUES.get(best, best)}")
            if "max_rmse_m" in check:
                rmse = math.sqrt(pts[check["expect"]])
                holds = holds and rmse < check["max_rmse_m"]
                parts[-1] += f", its RMS error {rmse * 1e6:.3g} um"
        return holds, "; ".join(parts)
    if kind == "compare":
        (ref,) = refs
        lo, hi = ok.get((check["lower"], ref)), ok.get((check["higher"], ref))
        if lo is None or hi is None:
            return None, f"{ref}: a technique is not measured"
        margin = float(check.get("margin", 1.0))
        return hi > margin * lo, (
            f"{ref}: {TECHNIQUES[check['higher']]} / {TECHNIQUES[check['lower']]} = {hi / lo:.3g}"
        )
    if kind in ("ratio_above", "ratio_below", "ratio_within"):
        parts, holds = [], True
        for ref in refs:
            num, den = ok.get((check["num"], ref)), ok.get((check["den"], ref))
            if num is None or den is None:
                return None, f"{ref}: a technique is not measured"
            q = num / den
            if kind == "ratio_above":
                holds = holds and q > check["threshold"]
            elif kind == "ratio_below":
                holds = holds and q < check["threshold"]
            else:
                holds = holds and abs(q - 1.0) <= check["tolerance"]
            parts.append(f"{ref}: {q - 1.0:+.1%}")
        return holds, f"{TECHNIQUES[check['num']]} vs {TECHNIQUES[check['den']]}: " + ", ".join(
            parts
        )
    raise ValueError(f"thesis values: unknown check type {kind!r}")


def _mark(holds: bool | None) -> str:
    return NOT_MEASURED if holds is None else (REPRODUCED if holds else NOT_REPRODUCED)


def _series_key(run: Run, spec: dict[str, Any]) -> Key | None:
    """The thesis-table key a run stands for (None: not one of the table's rows)."""
    mode = run_mode(run) or ""
    if spec.get("key") == "K":
        k = run_k(run)
        return None if k is None else (mode, k / float(spec.get("k_factor", 1.0)))
    return (mode, reference_text(run))


def experiment_name(name: str) -> str:
    """The experiment a run name belongs to: a hardware spec's name without
    :data:`HARDWARE_SUFFIX`, so its runs sit beside the simulated ones."""
    return name[: -len(HARDWARE_SUFFIX)] if name.endswith(HARDWARE_SUFFIX) else name


def _under(key: str, prefixes) -> bool:
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def experiment_labels(runs: Sequence[Run]) -> dict[Path, str]:
    """Per run, its group's label: the experiment names in the group, and the resolved
    config keys (outside the grid and :data:`SOURCE_KEYS`) that differ between the groups
    of its experiment, e.g. ``table5_3_tracking [sim.duration=1.0]``.

    Runs whose configs differ only in their source (a simulated run, the log of the same
    set recorded on a rig, the hardware spec's run) share a label, so a thesis table sets
    them side by side; two resolved configs never share one.
    """
    by_exp: dict[str, list[Run]] = {}
    for r in runs:
        by_exp.setdefault(experiment_name(r.name), []).append(r)
    out: dict[Path, str] = {}
    for group in by_exp.values():
        # a key that is a grid axis of any run keys the table's rows, whichever file
        # gives it as a plain value (a recorded spec is one set of a grid, written out)
        grid = {k for r in group for k in r.params}
        flat = {
            r.path: {
                k: v
                for k, v in _flatten(r.config).items()
                if not _under(k, SOURCE_KEYS) and not _under(k, grid)
            }
            for r in group
        }
        keys = sorted({k for f in flat.values() for k in f})
        differ = [k for k in keys if len({f.get(k) for f in flat.values()}) > 1]
        text = {
            r.path: ", ".join(f"{k}={_short(flat[r.path].get(k))}" for k in differ) for r in group
        }
        names: dict[str, set[str]] = {}
        for r in group:
            names.setdefault(text[r.path], set()).add(r.name)
        for r in group:
            label = " + ".join(sorted(names[text[r.path]]))
            out[r.path] = f"{label} [{text[r.path]}]" if text[r.path] else label
    return out


def _groups(runs: Sequence[Run], table: str) -> dict[str, list[Run]]:
    """msmctl's runs for one table, grouped by resolved config (never two configs in a
    group, :func:`experiment_labels`): a group may hold runs of several sources."""
    labels = experiment_labels(runs)
    out: dict[str, list[Run]] = {}
    for r in runs:
        if not r.name.startswith(table) and r.name != table:
            continue
        label = labels[r.path]
        if table == "table5_1":  # the identifier's two settings are two series
            adaptive = bool(_get(r.config, "identifier.adaptive"))
            label += (
                ", identifier adaptive during control" if adaptive else ", identified then fixed"
            )
        out.setdefault(label, []).append(r)
    return out


def run_sources(runs: Sequence[Run]) -> list[str]:
    """The runs' sources (``backend`` attributes) in :data:`SOURCES` order, others after."""
    found = {r.backend for r in runs}
    return [s for s in SOURCES if s in found] + sorted(found - set(SOURCES))


def _fmt(v: Any) -> Any:
    return v if v is not None else "-"


def _file_cell(r: Run) -> str:
    """The run file's name; a recorded run's also names its log and the log's sha256 (12
    hex digits here, the whole in the table's notes)."""
    log = r.metrics.get("measurement_file")
    if r.backend != "recorded" or not log:
        return r.path.name
    sha = str(r.metrics.get("measurement_sha256") or "")
    return f"{r.path.name} (log {Path(str(log)).name}, sha256 {sha[:12] or '?'})"


def _recorded_notes(runs: Sequence[Run]) -> list[str]:
    """One line per recorded run: its run file, its log's path and the log's full sha256."""
    return [
        f"recorded run `{r.path.name}`: log `{r.metrics.get('measurement_file')}`, "
        f"sha256 `{r.metrics.get('measurement_sha256') or '?'}`"
        for r in sorted(runs, key=lambda r: r.path.name)
        if r.backend == "recorded" and r.metrics.get("measurement_file")
    ]


def _thesis_verdicts(
    name: str,
    spec: dict[str, Any],
    label: str,
    source: str,
    group: Sequence[Run],
    values: dict[Key, float],
    thesis_si: dict[Key, float],
) -> list[Verdict]:
    out = []
    for c in spec.get("conclusions", []):
        holds, detail = evaluate(c["check"], values)
        t_holds, _ = evaluate(c["check"], thesis_si)
        shown = f"{label} ({source} runs)" if source else label
        out.append(
            Verdict(
                name,
                c["id"],
                c["text"],
                shown,
                _mark(holds),
                t_holds,
                detail,
                source,
                tuple(r.path for r in group),
            )
        )
    return out


def compare_table(name: str, spec: dict[str, Any], runs: Sequence[Run]) -> Comparison:
    """One thesis table beside msmctl's runs (see the module docstring).

    Runs of one source: a row per run, its value beside the thesis's. Runs of several
    sources (:data:`SOURCES`: simulated, hardware, recorded): a row per thesis row and
    group, with a value, ratio and run file column per source, and each conclusion
    marked once per source.
    """
    factor = float(spec["si_factor"])
    thesis_rows = {
        thesis_key({"technique": spec.get("mode", "feedforward"), **e}): float(e["value"])
        for e in spec["rows"]
    }
    thesis_si = {k: v * factor for k, v in thesis_rows.items()}
    groups = _groups(runs, name)
    sources = run_sources([r for g in groups.values() for r in g])
    multi = len(sources) > 1
    rows: list[list[Any]] = []
    verdicts: list[Verdict] = []
    order: list[tuple[str, tuple[int, Any, int]]] = []
    seen: set[Key] = set()
    for label, group in groups.items():
        values, cells = _group_cells(group, spec, thesis_rows, sources)
        for key, by_src in cells:
            seen.add(key)
            order.append((label, _order(key, thesis_rows)))
            rows.append(_row(key, by_src, label, sources, spec, thesis_rows, thesis_si))
        for src in sources:
            mine = [r for r in group if r.backend == src]
            if mine:
                verdicts += _thesis_verdicts(
                    name, spec, label, src if multi else "", mine, values[src], thesis_si
                )
    # thesis rows no run stands for: shown, so the thesis column is whole
    for key, value in thesis_rows.items():
        if key not in seen:
            row = [TECHNIQUES.get(key[0], key[0])]
            row += [_k_text(key[1]), None] if spec.get("key") == "K" else [key[1]]
            order.append(("~", _order(key, thesis_rows)))
            rows.append(
                row
                + ["(no run)", None, None, value, thesis_si[key]]
                + ["-", "-", ""] * (len(sources) if multi else 1)
            )
    rows = [row for _, row in sorted(zip(order, rows, strict=True), key=lambda p: p[0])]
    if not groups:
        verdicts = _unmeasured_verdicts(name, spec, thesis_si)
    notes = _recorded_notes([r for g in groups.values() for r in g])
    stated, si = spec["stated_units"], spec["si_units"]
    title = spec["title"] + f" (thesis {stated} read as {si}: {spec['reading']})"
    return Comparison(Table(name, title, _header(spec, sources), rows), verdicts, notes)


def _header(spec: dict[str, Any], sources: Sequence[str]) -> list[str]:
    """A thesis table's columns: the row's key and run, the thesis value as printed and
    read in SI, then a value, ratio and run file column (per source, for several)."""
    si, stated = spec["si_units"], spec["stated_units"]
    header = (
        ["Technique", "K (thesis) [as printed]", "K (msmctl) [A/(m s)]"]
        if spec.get("key") == "K"
        else ["Technique", "Reference signal"]
    )
    header += [
        "msmctl runs (experiment [config that differs])",
        "duration [s]",
        "window [s]",
        f"thesis [{stated}, as printed]",
        f"thesis read as [{si}]",
    ]
    if len(sources) <= 1:
        return header + [f"msmctl [{si}]", "msmctl / thesis [1]", "run file"]
    for src in sources:
        header += [f"msmctl {src} [{si}]", f"msmctl {src} / thesis [1]", f"{src} run file"]
    return header


def _run_key(r: Run, spec: dict[str, Any], thesis_rows: dict[Key, float]) -> Key | None:
    """The table row a run stands for: the thesis row of its key (K compared as
    :func:`_same_k` does), else its own key; None if it stands for none."""
    key = _series_key(r, spec)
    if key is None:
        return None
    by_k = spec.get("key") == "K"
    match = (
        k
        for k in thesis_rows
        if k[0] == key[0] and (_same_k(k[1], key[1]) if by_k else k[1] == key[1])
    )
    return next(match, None) or key


def _group_cells(
    group: Sequence[Run],
    spec: dict[str, Any],
    thesis_rows: dict[Key, float],
    sources: Sequence[str],
) -> tuple[dict[str, dict[Key, float]], list[tuple[Key, dict[str, Run]]]]:
    """A group's metric values per source and key, and its rows as (key, run per
    source): one per run for runs of one source, one per key (its first run of each
    source) for several."""
    values: dict[str, dict[Key, float]] = {src: {} for src in sources}
    single: list[tuple[Key, dict[str, Run]]] = []
    merged: dict[Key, dict[str, Run]] = {}
    for r in group:
        key = _run_key(r, spec, thesis_rows)
        if key is None:
            continue
        v = r.metrics.get(spec["metric"])
        if isinstance(v, int | float):
            values[r.backend][key] = float(v)
        single.append((key, {r.backend: r}))
        merged.setdefault(key, {}).setdefault(r.backend, r)
    return values, single if len(sources) <= 1 else list(merged.items())


def _row(
    key: Key,
    by_src: dict[str, Run],
    label: str,
    sources: Sequence[str],
    spec: dict[str, Any],
    thesis_rows: dict[Key, float],
    thesis_si: dict[Key, float],
) -> list[Any]:
    """One table row: the key, the group and its first run's settings, the thesis value,
    then each source's value, ratio to the thesis and run file."""
    first = next(by_src[s] for s in sources if s in by_src)
    t_si = thesis_si.get(key)
    row = [TECHNIQUES.get(key[0], key[0])]
    row += [_k_text(key[1]), run_k(first)] if spec.get("key") == "K" else [key[1]]
    row += [
        label,
        _get(first.config, "sim.duration"),
        _window(first),
        _fmt(thesis_rows.get(key)),
        _fmt(t_si),
    ]
    for src in sources:
        r = by_src.get(src)
        v = r.metrics.get(spec["metric"]) if r is not None else None
        ratio = float(v) / t_si if isinstance(v, int | float) and t_si else None
        row += [_fmt(v), _fmt(ratio), _file_cell(r) if r is not None else ""]
    return row


def _unmeasured_verdicts(
    name: str, spec: dict[str, Any], thesis_si: dict[Key, float]
) -> list[Verdict]:
    """Each conclusion of a table no run stands for: not measured, and whether it holds
    on the thesis's own numbers."""
    return [
        Verdict(
            name,
            c["id"],
            c["text"],
            "(no runs)",
            NOT_MEASURED,
            evaluate(c["check"], thesis_si)[0],
            f"no runs named {name}*",
        )
        for c in spec.get("conclusions", [])
    ]


def _k_text(k: Any) -> Any:
    return f"{k:.0e}" if isinstance(k, float) else k


def _order(key: Key, thesis_rows: dict[Key, float]) -> tuple[int, Any, int]:
    """Thesis rows in the thesis's order, then the rest by key; techniques in their order."""
    keys = list(thesis_rows)
    tech = list(TECHNIQUES).index(key[0]) if key[0] in TECHNIQUES else 9
    if key in thesis_rows:
        return (keys.index(key), "", tech)
    second = [k[1] for k in keys]
    pos = second.index(key[1]) if key[1] in second else len(keys)
    return (pos, str(key[1]), tech)


def _window(r: Run) -> str:
    w = _get(r.config, "window", "control.window")
    return f"{w[0]:g}-{w[1]:g}" if isinstance(w, list | tuple) and len(w) == 2 else "-"


def transfer_periods(run: Run) -> float | None:
    """How many whole input periods a periodic run's output takes before it repeats: the
    "transfer" response of thesis Fig. 3.2 before the "accommodated" one.

    Parameters
    ----------
    run : Run
        A hysteresis run whose input is periodic (``input.period``, or ``input.frequency``)
        with signals ``y`` and the stored ``sim.fs``.

    Returns
    -------
    float or None
        The number k of leading periods such that every later period equals the one after
        it (to 1e-9 of the output's range): 0 when the response is periodic from the start;
        None without a periodic input or fewer than three whole periods.
    """
    import numpy as np

    period = _get(run.config, "input.period")
    freq = _get(run.config, "input.frequency")
    fs = _get(run.config, "sim.fs")
    if not isinstance(period, int | float):
        period = 1.0 / freq if isinstance(freq, int | float) and freq > 0 else None
    y = run.signals.get("y", (None,))[0]
    if period is None or not isinstance(fs, int | float) or y is None:
        return None
    per = int(round(period * fs))
    delay = int(round(float(_get(run.config, "input.delay") or 0.0) * fs))
    count = (y.size - delay) // per if per > 0 else 0
    if count < 3 or abs(per - period * fs) > 1e-6:
        return None
    p = np.asarray(y[delay : delay + count * per], dtype=float).reshape(count, per)
    tol = 1e-9 * max(float(np.ptp(y)), 1e-300)
    same = np.all(np.abs(np.diff(p, axis=0)) <= tol, axis=1)  # period k == period k + 1
    k = count - 1
    while k > 0 and same[k - 1]:
        k -= 1
    return float(k)


#: figure metrics the report computes from a run's signals (not stored by the run)
SIGNAL_METRICS = {"transfer_periods": transfer_periods}


def run_metric(run: Run, name: str) -> Any:
    """A run's stored metric ``name``, or the one :data:`SIGNAL_METRICS` computes."""
    value = run.metrics.get(name)
    if value is None and name in SIGNAL_METRICS:
        value = SIGNAL_METRICS[name](run)
    return value


def figure_verdicts(name: str, spec: dict[str, Any], runs: Sequence[Run]) -> list[Verdict]:
    """The conclusions the thesis draws from a figure, marked on that experiment's runs
    (once per group and, where its runs come from several sources, per source)."""
    out = []
    labels = experiment_labels(runs)
    mine = [r for r in runs if experiment_name(r.name) == spec["experiment"]]
    multi = len(run_sources(mine)) > 1
    groups: dict[tuple[str, str], dict[Key, float]] = {}
    paths: dict[tuple[str, str], list[Path]] = {}
    for r in mine:
        label = (labels[r.path], r.backend if multi else "")
        v = run_metric(r, spec["metric"])
        key = (
            ("run", grid_label(r.params))
            if spec.get("key") == "run"
            else (run_mode(r) or "", reference_text(r))
        )
        paths.setdefault(label, []).append(r.path)
        if isinstance(v, int | float):
            groups.setdefault(label, {})[key] = float(v)
    for c in spec.get("conclusions", []):
        if not groups:
            out.append(
                Verdict(
                    name,
                    c["id"],
                    c["text"],
                    "(no runs)",
                    NOT_MEASURED,
                    None,
                    f"no runs named {spec['experiment']}",
                )
            )
        for (label, source), values in groups.items():
            holds, detail = evaluate(c["check"], values)
            shown = f"{label} ({source} runs)" if source else label
            out.append(
                Verdict(
                    name,
                    c["id"],
                    c["text"],
                    shown,
                    _mark(holds),
                    None,
                    detail,
                    source,
                    tuple(paths[(label, source)]),
                )
            )
    return out


def thesis_comparisons(
    runs: Sequence[Run], values: dict[str, Any] | None = None
) -> tuple[list[Comparison], list[Verdict]]:
    """Every thesis table beside the runs, and the figure conclusions.

    Parameters
    ----------
    runs : sequence of Run
        The report's runs (any experiments; each table picks its own by name).
    values : dict, optional
        The parsed data file (default :func:`load_values`).

    Returns
    -------
    comparisons : list of Comparison
        Tables 5.1-5.4 in order, each with its verdicts.
    figure_marks : list of Verdict
        The conclusions drawn from the thesis's figures (the data file's ``figures``: Figs.
        3.2, 5.4, 5.8 and 5.9).
    """
    values = load_values() if values is None else values
    comps = [compare_table(name, spec, runs) for name, spec in values["tables"].items()]
    figs = [
        v
        for name, spec in values.get("figures", {}).items()
        for v in figure_verdicts(name, spec, runs)
    ]
    return comps, figs


def verdict_lines(verdicts: Sequence[Verdict]) -> list[str]:
    """Markdown bullet lines, one per verdict."""
    lines = []
    for v in verdicts:
        thesis = (
            ""
            if v.thesis_holds is None
            else (
                " (holds on the thesis's numbers)"
                if v.thesis_holds
                else " (does NOT hold on the thesis's own numbers as read)"
            )
        )
        lines.append(f"- **{v.mark}** -- thesis: {v.text}{thesis}; msmctl, {v.group}: {v.detail}")
    return lines


# --------------------------------------------------------------------------- measured reasons
def _sig(r: Run, *names: str):
    for n in names:
        if n in r.signals:
            return r.signals[n][0]
    return None


def _window_mask(r: Run, t):
    import numpy as np

    w = _get(r.config, "window", "control.window")
    if isinstance(w, list | tuple) and len(w) == 2:
        return (t >= w[0] - 1e-12) & (t <= w[1] + 1e-12)
    return np.ones(t.size, dtype=bool)


def _run_facts(r: Run) -> str:
    """What a run did, measured from its signals: RMS error in the window, the share of
    the window at a current limit, and the PI's and feedforward's mean and spread."""
    import numpy as np

    if r.kind == "hysteresis":  # open loop: the output's levels and when it repeats
        y = _sig(r, "y")
        if y is None or not y.size:
            return "no output"
        k, unit = (1e6, "um") if r.signals["y"][1] == "m" else (1.0, r.signals["y"][1])
        lo, hi = (round(float(v) * k, 6) + 0.0 for v in (np.min(y), np.max(y)))
        facts = [f"output {lo:.4g} to {hi:.4g} {unit}"]
        periods = transfer_periods(r)
        if periods is not None:
            facts.append(f"periodic after {periods:g} input periods (0: from the start)")
        return "; ".join(facts)
    t, u = _sig(r, "t", "ctrl_t"), _sig(r, "u", "ctrl_u")
    if "ctrl_t" in r.signals:
        t, u = _sig(r, "ctrl_t"), _sig(r, "ctrl_u")
    facts = []
    rmse = r.metrics.get("rmse_m")
    if isinstance(rmse, int | float):
        facts.append(f"RMS error {rmse * 1e6:.3g} um")
    if t is not None and u is not None and t.size == u.size and t.size:
        m = _window_mask(r, t)
        lo, hi = (_get(r.config, "plant.current_limits") or [0.0, 5.0])[:2]
        sat = float(np.mean((u[m] <= lo + 1e-9) | (u[m] >= hi - 1e-9)))
        facts.append(f"current at a limit {sat:.0%} of the window")
    half = slice((u.size // 2) if u is not None else 0, None)
    ufb, uff = _sig(r, "u_fb"), _sig(r, "u_ff", "ctrl_u_ff")
    if ufb is not None and run_mode(r) != "feedforward":
        facts.append(
            f"PI current mean {np.mean(ufb[half]):.3g} A, std {np.std(ufb[half]):.3g} A"
            " (second half)"
        )
    if uff is not None and run_mode(r) != "feedback":
        facts.append(
            f"feedforward current mean {np.mean(uff[half]):.3g} A, std {np.std(uff[half]):.3g} A"
        )
    gain = r.metrics.get("ff_loop_gain")
    if isinstance(gain, int | float) and run_mode(r) != "feedback":
        facts.append(f"feedforward loop gain K h s = {gain:.3g}")
    return "; ".join(facts)


def measured_reasons(verdict: Verdict, runs: Sequence[Run], values: dict[str, Any]) -> list[str]:
    """The measurements behind a not-reproduced verdict: the facts of each run the
    conclusion's check reads (same experiment group), plus the data file's context note."""
    spec = values["tables"].get(verdict.table) or values.get("figures", {}).get(verdict.table)
    conclusion = next(c for c in spec["conclusions"] if c["id"] == verdict.id)
    check = conclusion["check"]
    refs = check.get("reference", check.get("references"))
    refs = [refs] if isinstance(refs, str) else (list(refs) if refs else None)
    exp = spec.get("experiment", verdict.table)
    labels = experiment_labels(runs)
    lines = []
    for r in runs:
        if not r.name.startswith(exp):
            continue
        if verdict.paths:  # the runs the mark was computed from (of its source)
            if r.path not in verdict.paths:
                continue
        elif not verdict.group.startswith(labels[r.path]):
            continue
        if verdict.table == "table5_1" and (
            ("adaptive during" in verdict.group) != bool(_get(r.config, "identifier.adaptive"))
        ):
            continue
        if refs and reference_text(r) not in refs:
            continue
        if check.get("mode") and run_mode(r) != check["mode"]:
            continue
        k = run_k(r)
        if spec.get("key") == "run":
            lines.append(f"  - {grid_label(r.params)}: {_run_facts(r)}")
            continue
        what = TECHNIQUES.get(run_mode(r) or "", "")
        what += (
            f", K = {k / float(spec.get('k_factor', 1.0)):.0e}"
            if k and spec.get("key") == "K"
            else ""
        )
        what += f", {reference_text(r)}" if spec.get("key") != "K" else ""
        lines.append(f"  - {what}: {_run_facts(r)}")
    if conclusion.get("context"):
        lines.append(f"  - context: {conclusion['context']}")
    return lines


def differences_section(
    comparisons: Sequence[Comparison],
    figure_marks: Sequence[Verdict],
    runs: Sequence[Run],
    values: dict[str, Any] | None = None,
) -> list[str]:
    """Markdown lines: every not-reproduced conclusion, with its measured reasons."""
    values = load_values() if values is None else values
    lines = [
        "## Differences from the thesis",
        "",
        "Every thesis conclusion the runs do not reproduce, with what the runs measured "
        "(window = the run's MSE window; second half = the run's last half).",
        "",
    ]
    missing = [v for c in comparisons for v in c.verdicts] + list(figure_marks)
    bad = [v for v in missing if v.mark == NOT_REPRODUCED]
    shown: set[tuple[str, ...]] = set()
    for v in bad:
        lines.append(f"- {v.table}: thesis: {v.text}. msmctl ({v.group}): {v.detail}.")
        reasons = measured_reasons(v, runs, values)
        # the same runs behind several conclusions: their facts once
        key = (v.table, v.group, *reasons)
        lines += reasons if key not in shown else ["  - (the runs measured as above)"]
        shown.add(key)
    if not bad:
        lines.append("- none among the conclusions measured")
    unmeasured = [v for v in missing if v.mark == NOT_MEASURED]
    if unmeasured:
        lines += [
            "",
            "Not measured (no runs for them in this directory): "
            + "; ".join(f"{v.table} {v.id}" for v in unmeasured),
        ]
    return lines + [""]
