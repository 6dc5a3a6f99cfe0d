"""The feedforward-gain sweep behind ``msmctl sweep-k``: K values, the plan, the best K."""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from msmctl.errors import SpecError
from msmctl.runner.execute import RunOutcome, check_runs
from msmctl.spec import RunConfig, expand, read_yaml
from msmctl.spec.compose import _label_value, compose
from msmctl.store import atomic_path, write_text_atomic

#: the grid key ``sweep-k`` adds
K_KEY = "controller.feedforward.K"


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def parse_k(text: str) -> list[float]:
    """Parse ``--k``: a comma-separated list (``1e5,1e6``) or ``START:STOP:COUNT``
    (``COUNT`` log-spaced values from START to STOP inclusive).

    Returns
    -------
    list of float
        Positive gains in A/(m s), in the given order.

    Raises
    ------
    ValueError
        Naming ``--k`` and what was expected.
    """
    import numpy as np

    text = str(text).strip()
    if ":" in text:
        parts = text.split(":")
        if (
            len(parts) != 3
            or not all(re.fullmatch(_NUMBER, p.strip()) for p in parts[:2])
            or not parts[2].strip().isdigit()
        ):
            raise ValueError(f"--k {text!r}: expected START:STOP:COUNT, e.g. 1e2:1e7:11")
        start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
        if not (start > 0 and stop > 0 and math.isfinite(start) and math.isfinite(stop)):
            raise ValueError(f"--k {text!r}: expected positive START and STOP (log spacing)")
        if not 1 <= count <= 10_000:
            raise ValueError(f"--k {text!r}: expected a COUNT between 1 and 10000")
        if count == 1:
            return [start]
        values = np.logspace(math.log10(start), math.log10(stop), count)
        # exact end points, and round to 12 significant digits so 1e3 stays 1000.0
        values[0], values[-1] = start, stop
        return [float(f"{v:.12g}") for v in values]
    items = [p.strip() for p in text.split(",")]
    if not items or not all(re.fullmatch(_NUMBER, p) for p in items):
        raise ValueError(
            f"--k {text!r}: expected a comma-separated list of numbers "
            f"(1e5,1e6,1e7) or START:STOP:COUNT (1e2:1e7:11)"
        )
    values = [float(p) for p in items]
    if not all(v > 0 and math.isfinite(v) for v in values):
        raise ValueError(f"--k {text!r}: expected positive gains (A/(m s))")
    if len(set(values)) != len(values):
        raise ValueError(f"--k {text!r}: a gain is listed twice")
    return values


def plan_k_sweep(
    spec_path: str | os.PathLike,
    k_values: Sequence[float],
    sets: Iterable[str] = (),
    backend: str = "sim",
) -> list[RunConfig]:
    """The runs of a spec's grid crossed with ``controller.feedforward.K`` in ``k_values``.

    The spec's own grid axes come first, K last; a K axis already in the spec's grid is
    replaced. Every run is validated and checked for ``backend`` exactly as ``msmctl run``
    checks it (:func:`msmctl.runner.execute.check_runs`), its models built once.

    Raises
    ------
    SpecError
        If the spec's kind has no ``controller.feedforward.K``, or for any bad input.
    """

    path = Path(spec_path)
    shown = str(path)
    data = read_yaml(path, shown)
    if not isinstance(data, dict):
        raise SpecError("expected a mapping of keys at the top level", file=shown)
    data = compose(data, path.resolve().parent, shown)
    base = expand(data, shown, sets)  # validates the spec without the K axis
    ctrl = getattr(base[0].spec, "controller", None)
    if ctrl is None or not hasattr(getattr(ctrl, "feedforward", None), "K"):
        raise SpecError(
            f"kind {base[0].spec.kind!r} has no {K_KEY}; sweep-k needs a kind "
            f"with a feedforward controller (e.g. tracking)",
            file=shown,
            key="kind",
        )
    grid = data.get("grid") or {}
    if not isinstance(grid, dict):
        raise SpecError(
            "expected a mapping of dotted keys to lists of values", file=shown, key="grid"
        )
    grid = {k: v for k, v in grid.items() if k != K_KEY}
    grid[K_KEY] = [float(k) for k in k_values]
    runs = expand({**data, "grid": grid}, shown, sets)
    # every check `msmctl run` makes (limits, PI margins, stroke, memory), on this backend
    return check_runs(runs, shown, backend)


def best_k(outcomes: Iterable[RunOutcome], metric: str = "mse_m2") -> list[dict[str, Any]]:
    """The K with the lowest ``metric`` for every combination of the other grid params.

    Runs without a finite ``metric`` (failed, diverged) are left out of the choice.

    Returns
    -------
    list of dict
        One per group: ``{"group": {param: value}, "K": best K (A/(m s)), metric: value,
        "n_runs": runs in the group, "file": the best run's file}``, in first-seen order.
    """
    groups: dict[str, dict[str, Any]] = {}
    for r in outcomes:
        if K_KEY not in r.params:
            continue
        value = r.metrics.get(metric)
        group = {k: v for k, v in r.params.items() if k != K_KEY}
        key = repr(sorted((k, repr(v)) for k, v in group.items()))
        entry = groups.setdefault(
            key, {"group": group, "K": None, metric: None, "n_runs": 0, "file": None}
        )
        entry["n_runs"] += 1
        if (
            isinstance(value, int | float)
            and math.isfinite(value)
            and (entry[metric] is None or value < entry[metric])
        ):
            entry.update({"K": float(r.params[K_KEY]), metric: float(value), "file": r.file})
    return list(groups.values())


def _group_text(group: dict[str, Any]) -> str:

    return ", ".join(f"{k}={_label_value(v)}" for k, v in group.items()) or "all runs"


def write_best_k(
    best: list[dict[str, Any]], out_dir: str | os.PathLike, metric: str = "mse_m2"
) -> tuple[Path, Path]:
    """Write ``best_k.json`` and ``best_k.csv`` (units in the headers) into ``out_dir``."""
    import csv
    import json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jpath, cpath = out / "best_k.json", out / "best_k.csv"
    doc = {"metric": metric, "units": {"K": "A/(m s)", metric: "m^2"}, "best": best}
    write_text_atomic(jpath, json.dumps(doc, indent=2, default=str) + "\n")
    keys = sorted({k for b in best for k in b["group"]})
    rows = [[*keys, "K [A/(m s)]", f"{metric} [m^2]", "runs", "file"]]
    for b in best:
        rows.append(
            [*(b["group"].get(k, "") for k in keys), b["K"], b[metric], b["n_runs"], b["file"]]
        )
    with atomic_path(cpath) as tmp, tmp.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return jpath, cpath
