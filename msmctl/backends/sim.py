"""The simulation backend.

For the open-loop ``hysteresis`` kind the model's own numba ``apply`` is the whole
simulation; it runs in chunks so that progress can be reported, Ctrl-C leaves the samples
done so far, and non-finite output stops the run (status ``diverged``) at a known time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: samples per chunk: small enough for a responsive Ctrl-C and progress bar, large enough
#: that the per-call overhead is negligible
CHUNK = 65536


@dataclass
class SimOutcome:
    """Output samples ``y[:n_done]`` and how the simulation ended."""

    y: np.ndarray
    n_done: int
    status: str = "completed"
    message: str = ""


def run_open_loop(
    model,
    u: np.ndarray,
    fs: float,
    *,
    chunk: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimOutcome:
    """Apply a hysteresis model to ``u`` chunk by chunk (state carries over).

    Parameters
    ----------
    model : HysteresisModel
        The model; its state is advanced.
    u : numpy.ndarray
        Input samples.
    fs : float
        Sampling frequency (Hz), to report times.
    chunk : int, optional
        Samples per call of ``model.apply`` (default :data:`CHUNK`).
    progress : callable, optional
        ``progress(done, total)`` after every chunk.

    Returns
    -------
    SimOutcome
        ``status`` is ``completed``, ``diverged`` (output non-finite: ``y`` holds the samples
        before the first bad one, ``message`` says when) or ``interrupted`` (Ctrl-C: ``y``
        holds the samples of the chunks that finished).
    """
    step = int(chunk or CHUNK)
    total = u.size
    y = np.empty(total, dtype=np.float64)
    done = 0
    try:
        while done < total:
            stop = min(done + step, total)
            part = model.apply(u[done:stop])
            bad = np.flatnonzero(~np.isfinite(part))
            if bad.size:
                first = done + int(bad[0])
                y[done:first] = part[: bad[0]]
                return SimOutcome(
                    y[:first],
                    first,
                    "diverged",
                    f"non-finite output at t = {first / fs:.6g} s (sample {first})",
                )
            y[done:stop] = part
            done = stop
            if progress is not None:
                progress(done, total)
    except KeyboardInterrupt:
        return SimOutcome(
            y[:done],
            done,
            "interrupted",
            f"interrupted at t = {done / fs:.6g} s ({done} of {total} samples)",
        )
    return SimOutcome(y, done)
