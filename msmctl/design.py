from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from msmctl.blocks.lti import _siso_coefficients
from msmctl.thesis import ACTUATOR_DELAY_S, PI_BANDWIDTH_RAD_S, PI_PHASE_MARGIN_DEG

if TYPE_CHECKING:
    import control


#: eq. 3.3 and its design point (section 3.2)
THESIS_BANDWIDTH_RAD_S = PI_BANDWIDTH_RAD_S


THESIS_PHASE_MARGIN_DEG = PI_PHASE_MARGIN_DEG


@dataclass(frozen=True)
class PIDesign:
    """A PI regulator ``R(s) = kp + ki / s`` and the margins its loop achieves.

    Attributes
    ----------
    kp : float
        Proportional gain (A/m).
    ki : float
        Integral gain (A/(m s)).
    crossover_rad_s : float
        Measured gain-crossover frequency of ``L = R G F exp(-s tau)``, rad/s.
    phase_margin_deg : float
        Measured phase margin at that crossover, degrees.
    gain_margin_db : float
        Measured gain margin at the first phase crossover (-180 deg), dB; ``inf`` if none.
    """

    kp: float
    ki: float
    crossover_rad_s: float
    phase_margin_deg: float
    gain_margin_db: float

    def tf(self) -> control.TransferFunction:
        """The regulator as a python-control transfer function ``(kp s + ki) / s``."""
        import control

        return control.tf([self.kp, self.ki], [1.0, 0.0])

    def as_dict(self) -> dict[str, float]:
        """The five figures as a plain dict (the ``design-pi --json`` document)."""
        return {
            "kp": self.kp,
            "ki": self.ki,
            "crossover_rad_s": self.crossover_rad_s,
            "phase_margin_deg": self.phase_margin_deg,
            "gain_margin_db": self.gain_margin_db,
        }


def _freqresp(tf, w: np.ndarray) -> np.ndarray:
    """Complex frequency response of a SISO continuous transfer function at ``w`` (rad/s)."""

    num, den = _siso_coefficients(tf)
    s = 1j * np.asarray(w, dtype=np.float64)
    return np.polyval(num, s) / np.polyval(den, s)


def _loop_without_pi(plant_tf, filter_tf, delay: float):
    """``w -> G(jw) F(jw) exp(-jw tau)``; the coefficients are extracted once, since the
    margin search evaluates the loop often."""
    coeffs = {}
    for name, tf in (("plant_tf", plant_tf), ("filter_tf", filter_tf)):
        if tf is not None:
            try:
                coeffs[name] = _siso_coefficients(tf)
            except (ValueError, TypeError, AttributeError):
                raise ValueError(
                    f"{name}: expected a continuous-time SISO transfer function "
                    "((num, den) or python-control)"
                ) from None
    g, f = coeffs["plant_tf"], coeffs.get("filter_tf")

    def loop(w):
        p = _freqresp(g, w) * np.exp(-1j * np.asarray(w) * delay)
        return p if f is None else p * _freqresp(f, w)

    return loop


def pi_margins(
    kp: float,
    ki: float,
    plant_tf,
    filter_tf,
    delay: float = ACTUATOR_DELAY_S,
    w_hint: float = THESIS_BANDWIDTH_RAD_S,
) -> tuple[float, float, float]:
    """Crossover (rad/s), phase margin (deg) and gain margin (dB) of ``L = R G F e^{-s tau}``
    for given PI gains ``R(s) = kp + ki/s`` (see :func:`loop_margins`)."""
    rest = _loop_without_pi(plant_tf, filter_tf, delay)
    return loop_margins(lambda w: (kp - 1j * ki / w) * rest(w), w_hint)


def stability_problem(phase_margin_deg: float, gain_margin_db: float) -> str | None:
    """Why a loop with these margins must not run (a negative margin), else
    None. Margins are those of :func:`loop_margins`."""
    if phase_margin_deg < 0 or gain_margin_db < 0:  # nan (no crossover found) passes
        return (
            f"the closed loop is unstable: phase margin {phase_margin_deg:.1f} deg, gain "
            f"margin {gain_margin_db:.1f} dB"
        )
    return None


#: below this phase margin a stable PI loop is poorly damped: msmctl warns
WARN_PHASE_MARGIN_DEG = 30.0


def design_pi(
    plant_tf: control.TransferFunction,
    filter_tf: control.TransferFunction | None,
    bandwidth: float = THESIS_BANDWIDTH_RAD_S,
    phase_margin_deg: float = THESIS_PHASE_MARGIN_DEG,
    delay: float = ACTUATOR_DELAY_S,
) -> PIDesign:
    """PI regulator by Bode synthesis (eq. 3.2), with measured crossover and margins.

    Parameters
    ----------
    plant_tf : control.TransferFunction
        Continuous SISO plant G(s) without its delay (e.g. :func:`msmctl.blocks.lti.actuator_tf`).
    filter_tf : control.TransferFunction or None
        Sensor filter F(s) in the feedback path; ``None`` for no filter.
    bandwidth : float
        Desired crossover ``w_a`` in rad/s (thesis: 31.4 rad/s, i.e. 5 Hz).
    phase_margin_deg : float
        Desired phase margin ``phi_m`` in degrees (thesis: 80).
    delay : float
        Plant input delay ``tau`` in s (thesis: 0.002).

    Returns
    -------
    PIDesign
        Gains and the crossover / margins measured on the delayed loop.

    Raises
    ------
    ValueError
        For non-positive or non-finite arguments, or when no PI with ``kp > 0``, ``ki >= 0``
        reaches the requested phase margin at ``w_a`` (a PI only adds 0 to -90 degrees);
        the message gives the reachable range.
    """
    for name, v in (("bandwidth", bandwidth), ("phase_margin_deg", phase_margin_deg)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: expected a positive number, got {v!r}")
    if not phase_margin_deg < 180:
        raise ValueError(f"phase_margin_deg: expected less than 180, got {phase_margin_deg!r}")
    if not (isinstance(delay, (int, float)) and math.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay: expected a time >= 0 s, got {delay!r}")

    loop_without_r = _loop_without_pi(plant_tf, filter_tf, delay)
    p = complex(loop_without_r(np.array([bandwidth]))[0])
    if not (np.isfinite(p) and abs(p) > 0):
        raise ValueError(f"bandwidth: the plant's response at {bandwidth:g} rad/s is 0 or infinite")
    r = np.exp(1j * math.radians(phase_margin_deg - 180.0)) / p
    kp, ki = r.real, -bandwidth * r.imag
    if kp <= 0 or ki < -1e-12 * abs(kp) * bandwidth:
        lag = math.degrees(np.angle(p))
        raise ValueError(
            f"bandwidth/phase_margin_deg: no PI reaches {phase_margin_deg:g} deg of phase "
            f"margin at {bandwidth:g} rad/s: the rest of the loop has {lag:.1f} deg of phase "
            f"there and a PI adds between -90 and 0 deg, so the phase margin can only be "
            f"between {max(180.0 + lag - 90.0, 0.0):.1f} and {180.0 + lag:.1f} deg"
        )
    ki = max(ki, 0.0)
    wc, pm, gm = loop_margins(lambda w: (kp - 1j * ki / w) * loop_without_r(w), bandwidth)
    return PIDesign(float(kp), float(ki), wc, pm, gm)


def loop_margins(loop, w_hint: float, decades: float = 4.0, points_per_decade: int = 2000):
    """Gain crossover, phase margin and gain margin of an open loop given as ``loop(w)``.

    The response is evaluated on a log grid ``w_hint * 10**[-decades, decades]``, crossings
    are bracketed on the grid and refined by Brent's method. The phase is unwrapped along
    the grid (dense enough for a 2 ms delay up to ``1e4 w_hint`` rad/s at the default
    density). Where there are several gain crossovers the one with the smallest phase
    margin is reported (as python-control does); the gain margin is the smallest over all
    phase crossovers (-180 deg + k 360 deg).

    Parameters
    ----------
    loop : callable
        ``loop(w) -> complex array``, the open-loop frequency response at ``w`` rad/s.
    w_hint : float
        A frequency near the crossover, rad/s; centres the grid.
    decades : float
        Half-width of the grid in decades.
    points_per_decade : int
        Grid density.

    Returns
    -------
    tuple of float
        ``(crossover_rad_s, phase_margin_deg, gain_margin_db)``; ``nan`` crossover and
        phase margin if ``|L|`` never crosses 1, ``inf`` gain margin if the phase never
        reaches -180 deg.
    """
    from scipy.optimize import brentq

    w = w_hint * np.logspace(-decades, decades, int(2 * decades * points_per_decade) + 1)
    lw = loop(w)
    mag = np.log(np.abs(lw))
    phase = np.unwrap(np.angle(lw))

    def phase_at(x: float) -> float:
        # continue the unwrapped branch of the nearest grid point
        i = min(np.searchsorted(w, x), w.size - 1)
        a = float(np.angle(loop(np.array([x]))[0]))
        return a + 2 * math.pi * round((phase[i] - a) / (2 * math.pi))

    crossings = []
    for i in np.flatnonzero(np.sign(mag[:-1]) != np.sign(mag[1:])):
        wc = brentq(
            lambda x: float(np.log(np.abs(loop(np.array([x]))[0]))),
            w[i],
            w[i + 1],
            xtol=1e-12 * w[i],
            rtol=1e-14,
        )
        crossings.append((math.degrees(math.pi + phase_at(wc)), wc))
    pm, wc = min(crossings) if crossings else (math.nan, math.nan)

    gm = math.inf
    shifted = (phase + math.pi) / (2 * math.pi)  # integer at phase crossovers
    k = np.floor(shifted)
    for i in np.flatnonzero(k[:-1] != k[1:]):
        target = max(k[i], k[i + 1]) * 2 * math.pi - math.pi
        wp = brentq(
            lambda x, t=target: phase_at(x) - t, w[i], w[i + 1], xtol=1e-12 * w[i], rtol=1e-14
        )
        gm = min(gm, -20.0 * math.log10(abs(complex(loop(np.array([wp]))[0]))))
    return float(wc), float(pm), float(gm)
