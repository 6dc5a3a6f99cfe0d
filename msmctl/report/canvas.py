"""Drawing primitives the report's figure modules share: a figure outside pyplot, an
atomic PNG write that can carry the figure's inputs' hash, long signals thinned for
drawing, and the tracking curves of a run. Kept apart so that
:mod:`msmctl.report.figures` and :mod:`msmctl.report.figures_thesis` both import it and
not each other."""

from __future__ import annotations

import contextvars
import os
import struct
from pathlib import Path

import numpy as np

from msmctl.report.runs import Run
from msmctl.store import atomic_path

#: PNG text key of the hash of a figure's inputs (:mod:`msmctl.report.render`)
INPUTS_KEY = "msmctl-inputs"

#: text chunks the next :func:`_save` of this context writes into its PNG
_PNG_TEXT: contextvars.ContextVar[dict[str, str] | None] = contextvars.ContextVar(
    "msmctl_png_text", default=None)

#: buckets per pixel column of the figure's full width that :func:`thin` keeps the
#: first, last, minimum and maximum sample of (more than one per column: the axes are
#: narrower than the figure, and anti-aliasing blends neighbouring columns)
BUCKETS_PER_COLUMN = 2
#: the highest dpi a report figure is saved at
DRAW_DPI = 110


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
    idx = np.stack([start, start + np.argmin(blocks, axis=1),
                    start + np.argmax(blocks, axis=1),
                    np.minimum(start + size - 1, n - 1)], axis=1)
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
