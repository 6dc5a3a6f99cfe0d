"""Displacement sensor: additive Gaussian noise, optional quantisation, then the filter F.

The measurement chain of section 3.1: the laser reads the true displacement ``x`` plus
noise, the reading may be quantised (ADC), and the controller low-pass filters it with
F(s) of eq. 3.1, discretised like every other linear block by :class:`DiscreteLTI`.

Noise is drawn in Python (:meth:`Sensor.noise`, seeded ``numpy.random.default_rng``) and
handed to the kernel one sample at a time, so kernels stay deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.lti import DiscreteLTI, lti_step, sensor_filter_coefficients
from msmctl.thesis import LASER_NOISE_STD_M

#: laser repeatability, m (table 3.2: 8 um at 2 kHz). msmctl treats it as the standard
#: deviation (1 sigma) of white Gaussian noise on each sample; the datasheet does not say
#: which statistic it quotes, and the same per-sample sigma is used at any ``fs``.
LASER_REPEATABILITY_M = LASER_NOISE_STD_M


class Sensor:
    """Parameters and state of the measurement chain for :func:`sensor_step`.

    Parameters
    ----------
    fs : float
        Sampling rate in Hz.
    noise_std : float
        Standard deviation of the additive white Gaussian noise, m (0 = noiseless).
        :meth:`laser` presets :data:`LASER_REPEATABILITY_M`.
    quantisation : float
        Quantisation step of the reading, m (0 = none). Rounds to the nearest step,
        halves rounding up.
    filter_hz : float or None
        Cut-off of the low-pass filter F (eq. 3.1), Hz; ``None`` = no filter (the filtered
        output equals the reading).
    filter_method : {"zoh", "tustin"}
        Discretisation of F.

    Attributes
    ----------
    filter : DiscreteLTI
        The discretised filter (a unit gain of order 0 when ``filter_hz`` is None).
    """

    def __init__(
        self,
        fs: float = 2000.0,
        noise_std: float = 0.0,
        quantisation: float = 0.0,
        filter_hz: float | None = 10.0,
        filter_method: str = "zoh",
    ) -> None:
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"fs: expected a positive sampling rate in Hz, got {fs!r}")
        for name, v in (("noise_std", noise_std), ("quantisation", quantisation)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite value >= 0 m, got {v!r}")
        if filter_hz is not None:
            if not (math.isfinite(filter_hz) and filter_hz > 0):
                raise ValueError(
                    f"filter_hz: expected a positive frequency or None, got {filter_hz!r}"
                )
            if filter_hz >= fs / 2:
                raise ValueError(
                    f"filter_hz: {filter_hz:g} Hz is not below the Nyquist frequency {fs / 2:g} Hz"
                )
        self.fs = float(fs)
        self.noise_std = float(noise_std)
        self.quantisation = float(quantisation)
        self.filter_hz = None if filter_hz is None else float(filter_hz)
        tf = ([1.0], [1.0]) if filter_hz is None else sensor_filter_coefficients(filter_hz)
        self.filter = DiscreteLTI(tf, self.fs, method=filter_method)

    @classmethod
    def laser(cls, fs: float = 2000.0, filter_hz: float | None = 10.0, **kwargs) -> Sensor:
        """The thesis's laser sensor: 8 um (1 sigma) noise and the 10 Hz filter."""
        return cls(fs=fs, noise_std=LASER_REPEATABILITY_M, filter_hz=filter_hz, **kwargs)

    def noise(self, n: int, seed: int) -> np.ndarray:
        """``n`` noise samples (m) from ``numpy.random.default_rng(seed)``.

        Parameters
        ----------
        n : int
            Number of samples.
        seed : int
            Seed; the same seed gives the same bits.

        Returns
        -------
        numpy.ndarray
            float64 samples, all zero if ``noise_std == 0``.
        """
        if not (isinstance(n, (int, np.integer)) and n >= 0):
            raise ValueError(f"n: expected a sample count >= 0, got {n!r}")
        if seed is None or isinstance(seed, bool):
            # runs must be reproducible: no entropy-seeded generators
            raise ValueError("seed: expected an explicit integer seed, got None")
        rng = np.random.default_rng(seed)
        if self.noise_std == 0.0:
            return np.zeros(n)
        return rng.normal(0.0, self.noise_std, n)

    def new_state(self, x0: float = 0.0) -> np.ndarray:
        """The filter state, at rest at reading ``x0`` (m)."""
        return self.filter.new_state(x0)

    def measure(self, x_true: np.ndarray, seed: int, state: np.ndarray | None = None):
        """Run the chain over an array of true displacements (a Python convenience).

        Parameters
        ----------
        x_true : array_like
            True displacement samples, m.
        seed : int
            Noise seed.
        state : numpy.ndarray, optional
            Filter state to start from and update; fresh zeros by default.

        Returns
        -------
        tuple of numpy.ndarray
            ``(y_meas, y)``: noisy (quantised) readings and filtered readings, m.
        """
        x = np.ascontiguousarray(x_true, dtype=np.float64)
        if x.ndim != 1:
            raise ValueError(f"x_true: expected a 1-D array, got shape {x.shape}")
        f = self.filter
        if state is None:
            state = self.new_state()
        y_meas, y = np.empty_like(x), np.empty_like(x)
        _sensor_run(
            self.noise(x.size, seed), self.quantisation, f.A, f.B, f.C, f.D, state, x, y_meas, y
        )
        return y_meas, y


@njit(inline="always")
def measure(x_true, noise_k, q):
    """The laser reading ``Q(x_true + noise_k)``, ``Q(v) = q floor(v / q + 1/2)`` (``q = 0``: none).

    The target emulator (plant side of the wire) calls this alone; the host filters.
    """
    v = x_true + noise_k
    if q > 0.0:
        v = q * np.floor(v / q + 0.5)
    return v


@njit
def sensor_step(noise_k, q, fA, fB, fC, fD, fx, x_true):
    """One sample of the sensor; returns ``(y_meas, y_filtered)``.

    ``y_meas = Q(x_true + noise_k)`` with ``Q(v) = q floor(v / q + 1/2)`` (``q = 0``: no
    quantisation), then ``y_filtered`` is the filter's :func:`lti_step` on ``y_meas``
    (filter state ``fx`` updated in place). With a strictly proper ZOH filter the filtered
    output lags the reading by one sample, as a sampled implementation does.
    """
    v = measure(x_true, noise_k, q)
    return v, lti_step(fA, fB, fC, fD, fx, v)


@njit
def _sensor_run(noise, q, fA, fB, fC, fD, fx, x_true, y_meas, y):
    for k in range(x_true.shape[0]):
        y_meas[k], y[k] = sensor_step(noise[k], q, fA, fB, fC, fD, fx, x_true[k])
