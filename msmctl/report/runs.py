"""Reading a directory of run files for the report."""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from msmctl.runner.execute import RunOutcome
from msmctl.runner.ksweep import K_KEY
from msmctl.store import deferred_sigint, model_class, read_run_header


class LazySignals(Mapping):
    """A run file's signals, ``name -> (array, units)``, each read from the file when first
    asked for: the report's tables and most of its text need the names and the stored
    metrics alone, and a figure reads only the signals it draws.

    Pickled (to a figure worker) without the arrays read so far; the worker reads its own.
    """

    def __init__(self, path: Path, units: dict[str, str]) -> None:
        self.path = Path(path)
        self.units = dict(units)
        self._data: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> tuple[np.ndarray, str]:
        if name not in self.units:
            raise KeyError(name)
        if name not in self._data:
            import h5py

            with deferred_sigint(), h5py.File(self.path, "r") as f:
                self._data[name] = f["signals"][name][()]
        return self._data[name], self.units[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.units)

    def __len__(self) -> int:
        return len(self.units)

    def __contains__(self, name: object) -> bool:
        return name in self.units

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "units": self.units}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["path"], state["units"])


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
    signals: Mapping[str, tuple[np.ndarray, str]]  #: read when first asked (LazySignals)
    model_class: str | None
    model_arrays: tuple[dict[str, np.ndarray], dict[str, Any]] | None
    backend: str = "sim"  #: where its numbers come from (sim | udp | recorded)


def collect_runs(root: str | os.PathLike) -> tuple[list[Run], list[str]]:
    """Read every run file under ``root`` (recursively): attributes, config, metrics and
    model; the signals' values are read when first asked for (:class:`LazySignals`).

    Returns
    -------
    runs : list of Run
        In path order.
    problems : list of str
        One message per unreadable or damaged file (naming it), and one if there is no
        run file at all.
    """
    import yaml

    root = Path(root)
    problems: list[str] = []
    if not root.is_dir():
        return [], [f"{root}: not a directory"]
    paths = sorted(
        p
        for p in root.rglob("*.h5")
        if not any(part.startswith(".") for part in p.relative_to(root).parts)
    )
    runs: list[Run] = []
    for path in paths:
        try:
            attrs, config_text, units, metrics, model = read_run_header(path)
            config = yaml.safe_load(config_text)
        except (ValueError, OSError, KeyError, yaml.YAMLError) as exc:
            problems.append(f"{path}: damaged or not a run file ({exc})")
            continue
        config = config if isinstance(config, dict) else {}
        try:
            params = json.loads(attrs.get("params", "{}"))
        except (TypeError, ValueError) as exc:
            problems.append(f"{path}: damaged or not a run file (params: {exc})")
            continue
        cls, arrays = (model[0], (model[1], model[2])) if model is not None else (None, None)
        runs.append(
            Run(
                path=path,
                name=str(attrs.get("name") or config.get("name", "")),
                kind=str(attrs.get("kind") or config.get("kind", "")),
                status=str(attrs.get("status")),
                params=params,
                metrics=metrics,
                config=config,
                signals=LazySignals(path, units),
                model_class=cls,
                model_arrays=arrays,
                backend=str(attrs.get("backend", "sim")),
            )
        )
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
    kind = {"sine": "Sinusoidal", "ramp": "Slope", "step": "Step", "multi_step": "Steps"}.get(
        str(ref.get("type")), str(ref.get("type"))
    )
    peak = _nominal_peak(ref)
    if peak is None and "r" in run.signals and run.signals["r"][0].size:
        peak = float(np.max(run.signals["r"][0]))
    if peak is None or not math.isfinite(peak):
        return str(ref.get("label") or kind)
    return f"{kind} {peak * 1e3:.3g} mm"


def _nominal_peak(ref: dict[str, Any]) -> float | None:
    """The peak a reference is written to reach (m): from its config, so a shortened run of
    the 50 s slope is still "Slope 0.2 mm"; None for a type without one."""
    try:
        kind = ref.get("type")
        if kind == "sine":
            return float(ref["offset"]) + abs(float(ref["amplitude"]))
        if kind == "ramp":
            return max(float(ref["start"]), float(ref["end"]))
        if kind == "step":
            return float(ref["level"])
    except (KeyError, TypeError, ValueError):
        return None
    return None


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: repr(node)}


#: config keys that never make two runs different experiments
_IGNORED_KEYS = ("description",)


def config_variants(runs: Sequence[Run]) -> dict[Path, str]:
    """Per run, the resolved-config keys (outside its grid params) that differ between the
    runs of its experiment, as ``key=value, ...`` ("" when its experiment has one config).

    Two runs of one experiment with the same text and the same grid values have the same
    resolved config, so a report row keyed by (experiment, variant, grid values) never
    merges two configs; a 10 s and a 50 s run of a spec differ by ``sim.duration=...``, a
    simulated and a hardware run of one config by ``backend=...``.
    """
    by_name: dict[str, list[Run]] = {}
    for r in runs:
        by_name.setdefault(r.name, []).append(r)
    out: dict[Path, str] = {}
    for group in by_name.values():
        flat = {r.path: {**_flatten(r.config), "backend": r.backend} for r in group}
        keys = sorted({k for f in flat.values() for k in f})
        differ = [
            k
            for k in keys
            if len({f.get(k) for f in flat.values()}) > 1 and not k.startswith(_IGNORED_KEYS)
        ]
        for r in group:
            mine = [k for k in differ if not any(k == p or k.startswith(p + ".") for p in r.params)]
            out[r.path] = ", ".join(f"{k}={_short(flat[r.path].get(k))}" for k in mine)
    return out


def _short(text: str | None) -> str:
    return "(unset)" if text is None else text.replace("'", "")[:40]


def mean_slope(r: Run) -> float | None:
    """Mean slope A (output units per A) of a run's stored model over 0..5 A (rising)."""
    if r.model_class is None or r.model_arrays is None:
        return None

    try:
        model = model_class(r.model_class).from_arrays(*r.model_arrays)
        y = model.apply(np.linspace(0.0, 5.0, 501))
    except (ValueError, TypeError, KeyError):
        return None
    slope = float(y[-1] - y[0]) / 5.0
    return slope if math.isfinite(slope) and slope > 0 else None


def _k_outcomes(runs: Sequence[Run]):

    out = []
    for r in runs:
        k = run_k(r)
        if k is None:
            continue
        params = {key: v for key, v in r.params.items() if not key.endswith("feedforward.K")}
        params[K_KEY] = k
        out.append(
            RunOutcome(
                file=str(r.path),
                status=r.status,
                params=params,
                metrics=r.metrics,
                config_hash="",
                label=r.path.stem,
            )
        )
    return out


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+=-]", "-", text)[:80]
