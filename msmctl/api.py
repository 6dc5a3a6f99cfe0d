"""The Python API: what ``msmctl run`` does, for notebooks and scripts.

Reach it as ``msmctl.run_spec``, ``msmctl.load_spec`` and ``msmctl.read_run``: the
package's ``__getattr__`` switches numba's disk cache on (:func:`msmctl._numba.enable_cache`)
before this module, and with it the kernel modules, is imported. Importing
:mod:`msmctl.api` directly skips that step: kernels then compile in memory.

>>> import msmctl
>>> (rec,) = msmctl.run_spec("experiments/thesis/fig2_9_hysteresis.yaml",
...                          sets=["sim.duration=1"])                       # doctest: +SKIP
>>> rec.signals["y"], rec.units["y"], rec.metrics, rec.model                # doctest: +SKIP
>>> ds = rec.to_xarray()                                                    # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from msmctl import resources
from msmctl.errors import SpecError
from msmctl.runner.execute import check_runs, execute
from msmctl.spec.compose import RunConfig, compose, expand, load_runs
from msmctl.store import RunRecord, read_run

__all__ = ["load_spec", "read_run", "run_spec"]

#: how error messages name a spec given as a dict
DICT_SHOWN = "<spec dict>"

SpecSource = str | os.PathLike | Mapping[str, Any]


def _sets(sets: Iterable[str]) -> tuple[str, ...]:
    # a lone "key=value" string would otherwise be read as one override per character
    return (sets,) if isinstance(sets, str) else tuple(sets)


def _shown(spec: SpecSource) -> str:
    return DICT_SHOWN if isinstance(spec, Mapping) else str(spec)


def load_spec(spec: SpecSource, sets: Iterable[str] = ()) -> list[RunConfig]:
    """Load, compose, override, expand and check a spec, as ``msmctl validate`` does.

    Parameters
    ----------
    spec : str, os.PathLike or Mapping
        A YAML spec file (a relative path that does not exist, e.g.
        ``experiments/thesis/x.yaml``, names the shipped spec), or a spec as plain data
        (what the YAML file would hold); the ``include:``s of a mapping are looked up
        relative to the current directory, then in the shared ``configs/`` blocks.
    sets : iterable of str
        ``key.path=value`` overrides (values parsed as YAML), like ``--set``.

    Returns
    -------
    list of RunConfig
        One per grid point, in grid order, validated and with every model built once.

    Raises
    ------
    SpecError
        For any bad input (a ``ValueError``), naming the file (or ``<spec dict>``) and the
        key path.
    """
    sets = _sets(sets)
    shown = _shown(spec)
    if isinstance(spec, Mapping):
        data = compose(dict(spec), Path.cwd(), shown)
        runs = expand(data, shown, sets)
    elif isinstance(spec, str | os.PathLike):
        # as on the command line: "experiments/thesis/x.yaml" works from any directory
        runs = load_runs(resources.resolve_spec_path(spec), sets)
    else:
        raise SpecError(f"expected a spec file path or a mapping, got {type(spec).__name__}")
    return check_runs(runs, shown)


def run_spec(
    spec: SpecSource, sets: Iterable[str] = (), out: str | os.PathLike | None = None
) -> list[RunRecord]:
    """Run every grid point of a spec on the simulation backend and read the results back.

    A grid point already stored in ``out`` (same config hash, completed or diverged) is
    read from its file instead of being run again, as with ``msmctl run``.

    Parameters
    ----------
    spec : str, os.PathLike or Mapping
        A YAML spec file or a spec as plain data (see :func:`load_spec`).
    sets : iterable of str
        ``key.path=value`` overrides; recorded in each file's ``overrides`` attribute.
    out : str or os.PathLike, optional
        Output directory; default ``results/<name>`` (relative to the current directory).

    Returns
    -------
    list of RunRecord
        One per grid point, in grid order (``path`` absolute): signals (SI units,
        ``units``), metrics, the resolved config, the model and the provenance
        attributes. A run that failed is returned too, with ``status == "failed"`` and the
        reason in ``attrs["message"]``.

    Raises
    ------
    SpecError
        For bad input, before any run starts or any file is written.
    KeyboardInterrupt
        If interrupted; the interrupted run's partial file is kept.
    """
    runs = load_spec(spec, sets)
    outcome = execute(_shown(spec), out=out, runs=runs)
    # absolute paths: a notebook's working directory may change before they are used
    records = [read_run(Path(r.file).resolve()) for r in outcome.runs]
    if outcome.interrupted:
        raise KeyboardInterrupt(f"interrupted after {len(records)} of {len(runs)} runs")
    return records
