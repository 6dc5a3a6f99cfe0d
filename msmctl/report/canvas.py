"""Drawing primitives the report's figure modules share: a figure outside pyplot, an
atomic PNG write, and the tracking curves of a run. Kept apart so that
:mod:`msmctl.report.figures` and :mod:`msmctl.report.figures_thesis` both import it and
not each other."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from msmctl.report.runs import Run
from msmctl.store import atomic_path


def _figure(figsize: tuple[float, float]):
    """A new figure that pyplot does not know of (no backend switch, no global state)."""
    from matplotlib.figure import Figure  # lazy: importing msmctl.report stays light

    return Figure(figsize=figsize, layout="constrained")


def _save(fig, path: str | os.PathLike, dpi: int = 100) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically; returns ``path`` as a Path."""
    path = Path(path)
    # the temporary is named *.tmp: the format must be given, not inferred from the name
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path


def _curves(r: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """``t, r, x, u`` of a tracking run or of an identification run's control phase."""
    p = "ctrl_" if "ctrl_t" in r.signals else ""
    names = [f"{p}t", f"{p}r", f"{p}x", f"{p}u"]
    if not all(n in r.signals for n in names):
        return None
    t, ref, x, u = (r.signals[n][0] for n in names)
    n = min(a.size for a in (t, ref, x, u))
    return t[:n], ref[:n], x[:n], u[:n]
