"""Simulated measurements of a hysteresis model, and the inputs that excite and validate it.

* :func:`measure` -- the true hysteresis output ``x = H(u)``, optionally through normalised
  G and its delay, plus sensor noise and the filter F: ``y = F(G_n(H(u)) + n)``;
* :func:`through_chain` and :func:`measured_validation` -- a model through the same chain
  without noise, and its comparison with a measurement;
* :func:`validation_input` -- the held-out input inside an excitation's range;
* :func:`fig4_2_inputs`, :func:`fig4_8_inputs` -- the excitations of the thesis's sections
  4.2 and 4.3, for tests and benchmarks that use them outside a spec.

The chain is built from the blocks of :mod:`msmctl.blocks.lti` and
:mod:`msmctl.blocks.sensor`, not from :class:`~msmctl.identification.LinearPath`, so the
identifiers' path is checked against an independent implementation.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl.blocks.lti import DiscreteLTI, actuator_coefficients, delay_samples
from msmctl.blocks.sensor import Sensor
from msmctl.signals import increasing_sine, random_sine, smoothed_random, time_vector, triangle
from msmctl.thesis import ACTUATOR_DELAY_S


def measure(
    true_model: Any,
    u: np.ndarray,
    fs: float,
    *,
    dynamics: bool = False,
    noise_std: float = 0.0,
    filter_hz: float | None = None,
    seed: int = 0,
    delay_s: float = ACTUATOR_DELAY_S,
    g_tf: Any = None,
    quantisation: float = 0.0,
) -> dict[str, np.ndarray]:
    """Simulate the open-loop measurement of a hysteresis model.

    Every block starts at rest under the first sample.

    Parameters
    ----------
    true_model : HysteresisModel
        The plant's hysteresis; reset, then driven by ``u``.
    u : array_like
        Current (A).
    fs : float
        Sampling rate (Hz).
    dynamics : bool
        Pass ``H(u)`` through the dynamics ``g_tf`` and its input delay ``delay_s`` (s).
    noise_std : float
        Standard deviation of the sensor noise (output units), drawn with ``seed``.
    filter_hz : float or None
        Cut-off of the sensor filter F (Hz); None: no filter.
    seed : int
        Seed of the noise.
    delay_s : float
        Input delay of the dynamics (s), a whole number of samples.
    g_tf : transfer function, optional
        The dynamics (default: the thesis's normalised G).
    quantisation : float
        The reading's step (output units, 0 = none).

    Returns
    -------
    dict
        ``x_h`` = H(u), ``x`` = actuator displacement, ``y_meas`` = noisy reading,
        ``y`` = filtered reading (all in the model's output units).
    """

    u = np.ascontiguousarray(u, dtype=np.float64)
    true_model.reset()
    xh = true_model.apply(u)
    x = xh
    if dynamics:
        g = DiscreteLTI(actuator_coefficients(normalised=True) if g_tf is None else g_tf, fs)
        d = delay_samples(delay_s, fs, key="dynamics.delay")
        xd = np.concatenate([np.full(d, xh[0]), xh[: xh.size - d]]) if d else xh
        x = g.simulate(xd, g.new_state(xh[0]))
    sens = Sensor(fs=fs, noise_std=noise_std, quantisation=quantisation, filter_hz=filter_hz)
    y_meas, y = sens.measure(x, seed=seed, state=sens.new_state(x[0]))
    return {"x_h": xh, "x": x, "y_meas": y_meas, "y": y}


def through_chain(model: Any, u: np.ndarray, fs: float, chain: dict[str, Any]) -> np.ndarray:
    """A model's output passed through the measurement chain without noise: what the
    measurement would read if the model were the plant (same blocks as :func:`measure`).

    Parameters
    ----------
    model : HysteresisModel
        Reset, then driven by ``u`` (A).
    u : array_like
        Current (A).
    fs : float
        Sampling rate (Hz).
    chain : dict
        :func:`measure`'s keywords ``dynamics``, ``filter_hz``, ``delay_s``, ``g_tf``.

    Returns
    -------
    numpy.ndarray
        The filtered reading (model units, m for a metre model).
    """
    return measure(model, u, fs, noise_std=0.0, **chain)["y"]


def measured_validation(
    model: Any, u: np.ndarray, y: np.ndarray, fs: float, chain: dict[str, Any], start: int = 0
) -> dict[str, float]:
    """Compare a model with a measurement: the model's output through the chain
    (:func:`through_chain`) against ``y``, from sample ``start`` on.

    The model is driven by the whole ``u`` (its memory sees the history before ``start``);
    only the samples from ``start`` on are compared (a held-out tail).

    Returns
    -------
    dict
        ``val_rmse`` (y's units), ``val_nrmse`` (RMSE / peak-to-peak of the measurement),
        ``val_max_abs``, ``val_p2p``, and ``y_path`` (the model through the chain, array).
    """
    y_path = through_chain(model, u, fs, chain)
    err = y_path[start:] - y[start:]
    rmse = float(np.sqrt(np.mean(err**2)))
    p2p = float(np.ptp(y[start:]))
    return {
        "val_rmse": rmse,
        "val_nrmse": rmse / p2p if p2p > 0 else float("nan"),
        "val_max_abs": float(np.max(np.abs(err))),
        "val_p2p": p2p,
        "y_path": y_path,
    }


def validation_input(
    u_exc: np.ndarray, fs: float, duration: float = 20.0, seed: int = 12345
) -> np.ndarray:
    """A held-out input inside the excitation's range: a random-amplitude sine around the
    range's middle, then smoothed random levels (minor loops at many places).

    Parameters
    ----------
    u_exc : array_like
        The excitation, whose ``[min, max]`` bounds the validation input.
    fs : float
        Sampling rate (Hz).
    duration : float
        Length (s), half of each part.
    seed : int
        Seed of the random parts (distinct from the excitation's).
    """

    lo, hi = float(np.min(u_exc)), float(np.max(u_exc))
    rng = np.random.default_rng(seed)
    n = int(round(duration * fs / 2))
    t = time_vector(fs, n)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    a = random_sine(t, 0.2 * half, half, 0.7, mid, rng)
    b = smoothed_random(t, lo, hi, 0.8, 1.5, fs, rng)
    # start from the low end so both models start from the same (negative) saturation
    return np.clip(np.concatenate([np.full(int(fs * 0.1), lo), a, b]), lo, hi)


def fig4_2_inputs(
    fs: float = 2000.0, duration: float = 30.0, seed: int = 0
) -> dict[str, np.ndarray]:
    """The three excitations of section 4.2 (1 Hz, 0..5 A).

    ``sine``: 2.5 - 2.5 cos(2 pi t), the whole range from the negative saturation;
    ``increasing``: amplitude growing from 0.25 to 2.5 A around 2.5 A;
    ``sine_then_random``: the sine, then ``duration`` s of random-amplitude sine with
    non-zero mean (amplitudes 0.2..2.4 A around 2.5 A).
    """

    n = int(round(duration * fs))
    t = time_vector(fs, n)
    sine = 2.5 - 2.5 * np.cos(2 * np.pi * t)
    inc = increasing_sine(t, 0.25, 2.5, 1.0, 2.5, phase=-np.pi / 2)
    rnd = random_sine(t, 0.2, 2.4, 1.0, 2.5, np.random.default_rng(seed))
    return {
        "sine": sine,
        "increasing": np.clip(inc, 0.0, 5.0),
        "sine_then_random": np.concatenate([sine, rnd]),
    }


def fig4_8_inputs(
    fs: float = 2000.0, seed: int = 0, rich_duration: float = 120.0
) -> dict[str, np.ndarray]:
    """Excitations of section 4.3: the thesis's 0.1 Hz 0..5 A triangle (two periods) and a
    richer one (random levels, smoothed: reversals all over the Preisach plane)."""

    t = time_vector(fs, int(round(20.0 * fs)))
    tri = triangle(t, 2.5, 0.1, 2.5, phase=-np.pi / 2)
    rng = np.random.default_rng(seed)
    tr = time_vector(fs, int(round(rich_duration * fs)))
    rich = np.concatenate([tri, smoothed_random(tr, 0.0, 5.0, 1.0, 1.0, fs, rng)])
    return {"triangle": tri, "rich": rich}
