"""Excitation and reference signals (thesis sections 2.3, 3.1 and 4.2).

Each generator maps a time vector ``t`` (s) to samples; the values are unit-agnostic (amperes
for an excitation, metres for a tracking reference: the spec's ``units`` says which).
Randomised generators take a ``numpy.random.Generator`` so the same seed gives the same bits.
:func:`generate` builds a signal from its spec (``msmctl.spec.SignalSpec``), applying the
optional ``clip``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

TWO_PI = 2.0 * np.pi


def time_vector(fs: float, n: int) -> np.ndarray:
    """``t_k = k / fs`` for k = 0 .. n-1 (division, not accumulation, so no drift)."""
    return np.arange(n, dtype=np.float64) / fs


def sine(
    t: np.ndarray, amplitude: float, frequency: float, offset: float = 0.0, phase: float = 0.0
) -> np.ndarray:
    """``offset + amplitude * sin(2 pi f t + phase)``."""
    return offset + amplitude * np.sin(TWO_PI * frequency * t + phase)


def increasing_sine(
    t: np.ndarray,
    amplitude_start: float,
    amplitude_end: float,
    frequency: float,
    offset: float = 0.0,
    phase: float = 0.0,
    duration: float | None = None,
) -> np.ndarray:
    """A sine whose amplitude grows linearly from ``amplitude_start`` at t = 0 to
    ``amplitude_end`` at ``duration`` (default: the last sample)."""
    span = duration if duration is not None else (t[-1] if t.size and t[-1] > 0 else 1.0)
    amp = amplitude_start + (amplitude_end - amplitude_start) * np.clip(t / span, 0.0, 1.0)
    return offset + amp * np.sin(TWO_PI * frequency * t + phase)


def random_sine(
    t: np.ndarray,
    amplitude_min: float,
    amplitude_max: float,
    frequency: float,
    offset: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """A sine around ``offset`` whose amplitude is redrawn, uniform in [min, max], at the
    start of every period (where the sine crosses its mean, so the signal is continuous)."""
    period_index = np.floor(t * frequency).astype(np.int64)
    n_periods = int(period_index[-1]) + 1 if t.size else 0
    amps = rng.uniform(amplitude_min, amplitude_max, size=max(n_periods, 1))
    return offset + amps[period_index] * np.sin(TWO_PI * frequency * t)


def product_sine(
    t: np.ndarray,
    amplitude: float,
    frequencies: Sequence[float],
    offset: float = 0.0,
    phases: Sequence[float] | None = None,
) -> np.ndarray:
    """``offset + amplitude * prod_k sin(2 pi f_k t + phase_k)``."""
    phases = phases if phases is not None else [0.0] * len(frequencies)
    prod = np.ones_like(t)
    for f, ph in zip(frequencies, phases, strict=True):
        prod *= np.sin(TWO_PI * f * t + ph)
    return offset + amplitude * prod


def triangle(
    t: np.ndarray, amplitude: float, frequency: float, offset: float = 0.0, phase: float = 0.0
) -> np.ndarray:
    """A triangle wave in phase with ``sine``: through ``offset`` rising at phase 0, peak
    ``offset + amplitude`` at phase pi/2."""
    x = np.mod(frequency * t + phase / TWO_PI + 0.25, 1.0)
    return offset + amplitude * (1.0 - 4.0 * np.abs(x - 0.5))


def ramp(t: np.ndarray, start: float, end: float, t0: float, t1: float) -> np.ndarray:
    """``start`` until ``t0``, linear to ``end`` at ``t1``, then held."""
    return np.interp(t, [t0, t1], [start, end])


def multi_step(
    t: np.ndarray, times: Sequence[float], levels: Sequence[float], initial: float = 0.0
) -> np.ndarray:
    """``initial``, then ``levels[k]`` from ``times[k]`` on (times increasing)."""
    values = np.concatenate([[initial], np.asarray(levels, dtype=np.float64)])
    return values[np.searchsorted(np.asarray(times, dtype=np.float64), t, side="right")]


def step(t: np.ndarray, level: float, time: float = 0.0, initial: float = 0.0) -> np.ndarray:
    """``initial`` before ``time``, ``level`` from then on."""
    return multi_step(t, [time], [level], initial)


def pulse_train(
    t: np.ndarray,
    high: float,
    period: float,
    low: float = 0.0,
    duty: float = 0.5,
    delay: float = 0.0,
    count: int | None = None,
) -> np.ndarray:
    """``high`` for ``duty * period`` at the start of every period from ``delay`` on (for
    ``count`` pulses, default all), ``low`` otherwise."""
    tt = t - delay
    k = np.floor(tt / period)
    on = (tt >= 0) & (tt - k * period < duty * period)
    if count is not None:
        on &= k < count
    return np.where(on, high, low)


def smoothed_random(
    t: np.ndarray,
    low: float,
    high: float,
    hold: float,
    cutoff_hz: float,
    fs: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Random levels uniform in [low, high], each held for ``hold`` s, through two
    first-order low-pass stages at ``cutoff_hz`` (a critically damped second-order filter).

    The filter's impulse response is non-negative with unit sum, and it starts at rest on
    the first level, so the output never leaves [low, high].
    """
    from scipy.signal import lfilter

    index = np.floor(t / hold).astype(np.int64)
    levels = rng.uniform(low, high, size=int(index[-1]) + 1 if t.size else 1)
    x = levels[index]
    a = 1.0 - np.exp(-TWO_PI * cutoff_hz / fs)
    b, den = [a], [1.0, a - 1.0]
    y = x
    for _ in range(2):
        y, _zf = lfilter(b, den, y, zi=np.array([(1.0 - a) * levels[0]]))
    return np.clip(y, low, high)  # rounding only: the exact output is within range


def _gen_sine(s: Any, t, fs, duration, rng):
    return sine(t, s.amplitude, s.frequency, s.offset, s.phase)


def _gen_increasing(s: Any, t, fs, duration, rng):
    return increasing_sine(
        t, s.amplitude_start, s.amplitude_end, s.frequency, s.offset, s.phase, duration
    )


def _gen_random_sine(s: Any, t, fs, duration, rng):
    return random_sine(t, s.amplitude_min, s.amplitude_max, s.frequency, s.offset, rng)


def _gen_product(s: Any, t, fs, duration, rng):
    return product_sine(t, s.amplitude, s.frequencies, s.offset, s.phases)


def _gen_triangle(s: Any, t, fs, duration, rng):
    return triangle(t, s.amplitude, s.frequency, s.offset, s.phase)


def _gen_ramp(s: Any, t, fs, duration, rng):
    return ramp(t, s.start, s.end, s.t0, s.t1 if s.t1 is not None else max(duration, s.t0 + 1))


def _gen_step(s: Any, t, fs, duration, rng):
    return step(t, s.level, s.time, s.initial)


def _gen_multi_step(s: Any, t, fs, duration, rng):
    return multi_step(t, s.times, s.levels, s.initial)


def _gen_pulse(s: Any, t, fs, duration, rng):
    return pulse_train(t, s.high, s.period, s.low, s.duty, s.delay, s.count)


def _gen_smoothed(s: Any, t, fs, duration, rng):
    return smoothed_random(t, s.low, s.high, s.hold, s.cutoff_hz, fs, rng)


#: signal spec ``type`` -> generator(spec, t, fs, duration, rng); add new signals here
GENERATORS: dict[str, Callable[..., np.ndarray]] = {
    "sine": _gen_sine,
    "increasing_sine": _gen_increasing,
    "random_sine": _gen_random_sine,
    "product_sine": _gen_product,
    "triangle": _gen_triangle,
    "ramp": _gen_ramp,
    "step": _gen_step,
    "multi_step": _gen_multi_step,
    "pulse_train": _gen_pulse,
    "smoothed_random": _gen_smoothed,
}


def generate(spec: Any, fs: float, n: int, *, seed: int = 0, stream: int = 1) -> np.ndarray:
    """Samples of the signal described by ``spec`` at ``t = k / fs``, k < n.

    Parameters
    ----------
    spec : msmctl.spec.SignalSpec
        The signal's spec (its ``type`` selects the generator).
    fs : float
        Sampling frequency (Hz).
    n : int
        Number of samples.
    seed : int
        The run's seed; a signal without its own ``seed`` draws from
        ``default_rng([seed, stream])``, so two signals of one run are independent.
    stream : int
        Which of the run's random streams this signal uses.

    Returns
    -------
    numpy.ndarray
        float64 samples, clipped to ``spec.clip`` if given.
    """
    own = getattr(spec, "seed", None)
    rng = np.random.default_rng(own if own is not None else [seed, stream])
    t = time_vector(fs, n)
    u = np.asarray(GENERATORS[spec.type](spec, t, fs, n / fs, rng), dtype=np.float64)
    if spec.clip is not None:
        u = np.clip(u, spec.clip[0], spec.clip[1])
    if not np.all(np.isfinite(u)):
        raise ValueError(f"input: the {spec.type} signal overflows to non-finite values")
    return u


def inner_reversals(u: np.ndarray, margin: float = 0.05, dead_band: float = 0.02) -> int:
    """How many times ``u`` turns back inside its range: the reversals that identify a
    Preisach model beyond its major loop.

    A turning point counts once the signal has moved back from it by ``dead_band`` of its
    span (so noise and quantisation steps do not), and only where it lies more than
    ``margin`` of the span inside both ends of the range. A triangle or sine between two
    limits has none: it traces only the major loop.

    Parameters
    ----------
    u : array_like
        The input (NaN samples are skipped).
    margin, dead_band : float
        Fractions of the span ``max(u) - min(u)``.

    Returns
    -------
    int
    """
    x = np.asarray(u, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size < 3:
        return 0
    lo, hi = float(x.min()), float(x.max())
    span = hi - lo
    if not span > 0:
        return 0
    # candidates: where the direction of travel changes (flat stretches dropped); the dead
    # band then runs over these few points only, not over every sample
    x = x[np.concatenate(([True], np.diff(x) != 0))]
    s = np.sign(np.diff(x))
    turn = np.flatnonzero(s[1:] != s[:-1]) + 1
    pts = np.concatenate(([x[0]], x[turn], [x[-1]]))
    band, inner_lo, inner_hi = dead_band * span, lo + margin * span, hi - margin * span
    count, ext, rising = 0, pts[0], None
    for v in pts[1:]:
        if rising is None:  # the first move larger than the band sets the direction
            if abs(v - ext) >= band:
                rising, ext = v > ext, v
        elif (v > ext) == rising:
            ext = v  # further the same way: the extreme moves on
        elif abs(v - ext) >= band:  # back by the band: ext was a reversal
            count += inner_lo < ext < inner_hi
            rising, ext = not rising, v
    return int(count)
