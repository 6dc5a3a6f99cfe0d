"""Controllers: PI by Bode synthesis (thesis section 3.2, eq. 3.2-3.3) and its discrete step.

Design: for the open loop ``L(s) = R(s) G(s) F(s) exp(-s tau)`` with ``R(s) = kp + ki / s``,
eq. 3.2 asks for ``|L(j w_a)| = 1`` and ``pi + arg L(j w_a) = phi_m``. Both together say
``L(j w_a) = exp(j (phi_m - pi))``, so ``R(j w_a) = exp(j (phi_m - pi)) / P(j w_a)`` with
``P = G F exp(-s tau)``, and since ``R(j w) = kp - j ki / w``: ``kp = Re R(j w_a)``,
``ki = -w_a Im R(j w_a)``. The achieved crossover and margins are then *measured* from the
loop's frequency response on a dense grid, with the delay exact (``exp(-j w tau)``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from msmctl._numba import njit


class PIArgs(NamedTuple):
    """The PI's share of the loop kernels' arguments: its gains and its integrator."""

    kp: float
    ki: float
    #: ``[I]`` (A), the integrator, updated in place
    state: np.ndarray


@njit(inline="always")
def pi_core(kp, ki, Ts, u_lo, u_hi, integ, e, u_other):
    """:func:`pi_step` with the integrator in a register: returns ``(u_fb, next I)``.

    The one definition of the PI arithmetic; :func:`pi_step` (state in an array, for the
    hardware loop) and the closed-loop kernel both call it.
    """
    u_fb = kp * e + integ
    u_tot = u_other + u_fb
    if not ((u_tot > u_hi and e > 0.0) or (u_tot < u_lo and e < 0.0)):
        integ = integ + ki * Ts * e
    return u_fb, integ


@njit(inline="always")
def pi_step(kp, ki, Ts, u_lo, u_hi, state, e, u_other):
    """One sample of the discrete PI with anti-windup; returns the feedback current ``u_fb``.

    Discretisation: forward-Euler integrator, ``u_fb[k] = kp e[k] + I[k]`` and
    ``I[k+1] = I[k] + ki Ts e[k]``, with ``I = state[0]`` (A), updated in place.

    Anti-windup by conditional integration: the total current ``u_other + u_fb`` (feedforward
    plus feedback, before the limiter) is checked against ``[u_lo, u_hi]``; while it is
    beyond a limit and ``e`` would push it further (``e > 0`` above ``u_hi``, ``e < 0``
    below ``u_lo``; this assumes a positive plant gain, as current to displacement is) the
    integrator holds. ``u_fb`` itself is returned unlimited: the caller applies the
    limiter to the total. Infinite limits give a plain PI.
    """
    u_fb, integ = pi_core(kp, ki, Ts, u_lo, u_hi, state[0], e, u_other)
    state[0] = integ  # unconditional: a held integrator stores its own value
    return u_fb


@njit(inline="always")
def saturate(u, u_lo, u_hi):
    """Clip ``u`` to ``[u_lo, u_hi]`` (the current-control interface's limits)."""
    if u > u_hi:
        return u_hi
    if u < u_lo:
        return u_lo
    return u


class DiscretePI:
    """Parameters and state of :func:`pi_step` for a run at ``fs``.

    Parameters
    ----------
    kp, ki : float
        Gains (e.g. from :func:`design_pi`).
    fs : float
        Sampling rate in Hz.
    u_lo, u_hi : float
        Current limits in A (thesis: 0 and 5).
    """

    def __init__(self, kp: float, ki: float, fs: float, u_lo: float = 0.0, u_hi: float = 5.0):
        for name, v in (("kp", kp), ("ki", ki)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite gain >= 0, got {v!r}")
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"fs: expected a positive sampling rate in Hz, got {fs!r}")
        if not u_lo < u_hi:
            raise ValueError(f"u_lo, u_hi: expected u_lo < u_hi, got {u_lo!r}, {u_hi!r}")
        self.kp, self.ki, self.fs = float(kp), float(ki), float(fs)
        self.u_lo, self.u_hi = float(u_lo), float(u_hi)

    @property
    def Ts(self) -> float:
        """Sampling period in s."""
        return 1.0 / self.fs

    def new_state(self, integrator: float = 0.0) -> np.ndarray:
        """A fresh state array ``[I]`` (A), mutated in place by :func:`pi_step`."""
        return np.array([float(integrator)])


# --- inversion-free feedforward ---
