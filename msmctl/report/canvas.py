"""Drawing primitives the report's figure modules share: a figure outside pyplot, an
atomic PNG write that can carry the figure's inputs' hash, long signals thinned for
drawing, the tracking curves of a run and the time ranges a figure picks from them. Kept
apart so that :mod:`msmctl.report.figures` and :mod:`msmctl.report.figures_thesis` both
import it and not each other."""

from __future__ import annotations

import contextvars
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from msmctl.report.runs import Run, _get
from msmctl.store import atomic_path
from msmctl.thesis import RATED_CURRENT_A

#: PNG text key of the hash of a figure's inputs (:mod:`msmctl.report.render`)
INPUTS_KEY = "msmctl-inputs"

#: text chunks the next :func:`_save` of this context writes into its PNG
_PNG_TEXT: contextvars.ContextVar[dict[str, str] | None] = contextvars.ContextVar(
    "msmctl_png_text", default=None
)

#: buckets per pixel column of the figure's full width that :func:`thin` keeps the
#: first, last, minimum and maximum sample of (more than one per column: the axes are
#: narrower than the figure, and anti-aliasing blends neighbouring columns)
BUCKETS_PER_COLUMN = 2
#: the highest dpi a report figure is saved at
DRAW_DPI = 110
#: reference periods a zoomed panel shows: the run's last ones (:func:`zoom_window`)
ZOOM_PERIODS = 2
#: share of the MSE window with the coil current at one of its limits above which a curve
#: is rail to rail (:func:`rail_share`): its trace, the displacement's full range at the
#: oscillation's rate, would cover the curves that track
RAIL_SHARE = 0.5


def _figure(figsize: tuple[float, float]):
    """A new figure that pyplot does not know of (no backend switch, no global state)."""
    from matplotlib.figure import Figure  # lazy: importing msmctl.report stays light

    return Figure(figsize=figsize, layout="constrained")


def _save(fig, path: str | os.PathLike, dpi: int = 100) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically; returns ``path`` as a Path. The text
    chunks set for this context (:data:`_PNG_TEXT`, the inputs' hash) go into the PNG."""
    path = Path(path)
    text = _PNG_TEXT.get()
    # the temporary is named *.tmp: the format must be given, not inferred from the name
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata=dict(text) if text else None)
    return path


def png_text(path: str | os.PathLike, key: str) -> str | None:
    """The value of a PNG's ``tEXt`` chunk ``key`` (those before the image data), or None
    (no such chunk, or not a PNG)."""
    try:
        with open(path, "rb") as fh:
            if fh.read(8) != b"\x89PNG\r\n\x1a\n":
                return None
            while True:
                head = fh.read(8)
                if len(head) < 8:
                    return None
                size, kind = struct.unpack(">I4s", head)
                if kind in (b"IDAT", b"IEND"):
                    return None
                data = fh.read(size)
                fh.seek(4, os.SEEK_CUR)  # the CRC
                if kind == b"tEXt":
                    name, _, value = data.partition(b"\0")
                    if name.decode("latin-1") == key:
                        return value.decode("latin-1")
    except OSError:
        return None


def thin(fig, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x, y`` reduced for drawing a line on ``fig``: of each of a few buckets per pixel
    column, its first, lowest, highest and last sample, in order, so the line covers the
    same pixels as the full one. The run file keeps the full signal.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure the line is drawn on (its width sets the buckets).
    x, y : numpy.ndarray
        The line; ``x`` increasing (a time axis). Anything else is returned as it is.

    Returns
    -------
    x, y : numpy.ndarray
        The samples kept (all of them when there are few).
    """
    x, y = np.asarray(x), np.asarray(y)
    n = min(x.size, y.size)
    buckets = int(fig.get_figwidth() * DRAW_DPI * BUCKETS_PER_COLUMN)
    if n <= 4 * buckets or x.ndim != 1 or y.ndim != 1:
        return x[:n], y[:n]
    x, y = x[:n], y[:n]
    if not np.all(np.diff(x) > 0):  # not a time axis: thinning by index would change it
        return x, y
    size = -(-n // buckets)
    m = -(-n // size)
    padded = np.empty(m * size, dtype=y.dtype)
    padded[:n] = y
    padded[n:] = y[-1]  # the last bucket's own last value: its extremes stay as they are
    blocks = padded.reshape(m, size)
    start = np.arange(m) * size
    idx = np.stack(
        [
            start,
            start + np.argmin(blocks, axis=1),
            start + np.argmax(blocks, axis=1),
            np.minimum(start + size - 1, n - 1),
        ],
        axis=1,
    )
    idx = np.minimum(np.sort(idx, axis=1).ravel(), n - 1)
    keep = np.concatenate([[True], idx[1:] != idx[:-1]])
    idx = idx[keep]
    return x[idx], y[idx]


def _curves(r: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """``t, r, x, u`` of a tracking run or of an identification run's control phase."""
    p = "ctrl_" if "ctrl_t" in r.signals else ""
    names = [f"{p}t", f"{p}r", f"{p}x", f"{p}u"]
    if not all(n in r.signals for n in names):
        return None
    t, ref, x, u = (r.signals[n][0] for n in names)
    n = min(a.size for a in (t, ref, x, u))
    return t[:n], ref[:n], x[:n], u[:n]


def zoom_window(r: Run, t: np.ndarray) -> tuple[float, float]:
    """The time range of the last :data:`ZOOM_PERIODS` periods of a run's reference.

    Parameters
    ----------
    r : Run
        A tracking run, or an identification run with a control phase; its stored config
        gives the reference's ``frequency`` (``reference`` or ``control.reference``).
    t : numpy.ndarray
        The curve's time axis (s), increasing.

    Returns
    -------
    (float, float)
        ``(t_end - ZOOM_PERIODS / frequency, t_end)``, clipped to the curve's start; for a
        reference without a frequency, the MSE window, or else the last tenth of ``t``.
    """
    t0, t1 = float(t[0]), float(t[-1])
    f = _get(r.config, "reference.frequency", "control.reference.frequency")
    if isinstance(f, int | float) and f > 0:
        return max(t0, t1 - ZOOM_PERIODS / float(f)), t1
    w = _get(r.config, "window", "control.window")
    if isinstance(w, list | tuple) and len(w) == 2:
        return float(w[0]), float(w[1])
    return t1 - 0.1 * (t1 - t0), t1


def rail_share(r: Run, t: np.ndarray, u: np.ndarray) -> float:
    """The share of a run's MSE window (its whole curve without one) in which the coil
    current sits at one of its limits (``plant.current_limits``, else the rated range).

    Parameters
    ----------
    r : Run
        The run (its config gives the window and the limits).
    t, u : numpy.ndarray
        Time (s) and coil current (A) of its curve.

    Returns
    -------
    float
        In [0, 1]; 0 for an empty window.
    """
    lo, hi = (float(v) for v in (_get(r.config, "plant.current_limits") or RATED_CURRENT_A)[:2])
    tol = 1e-6 * (hi - lo)
    w = _get(r.config, "window", "control.window")
    inside = (
        (t >= w[0]) & (t <= w[1])
        if isinstance(w, list | tuple) and len(w) == 2
        else np.ones(t.size, dtype=bool)
    )
    uw = u[inside]
    if not uw.size:
        return 0.0
    return float(np.mean((uw <= lo + tol) | (uw >= hi - tol)))


def one_per_label(curves: list[tuple[str, Run, Any]]) -> list[tuple[str, Run, Any]]:
    """The first curve of each label (each K, say): further runs of one label, other seeds,
    would be lines of one colour that a legend cannot tell apart.

    Parameters
    ----------
    curves : list of (str, Run, Any)
        Label, run and the curve's data, in drawing order.

    Returns
    -------
    list of (str, Run, Any)
        The curves whose label has not come before, in the same order.
    """
    seen: set[str] = set()
    return [c for c in curves if not (c[0] in seen or seen.add(c[0]))]
