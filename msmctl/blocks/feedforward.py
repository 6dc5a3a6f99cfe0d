"""Inversion-free hysteresis feedforward (thesis eq. 3.4, Fig. 3.9).

A high-gain integral loop around a model ``H_m`` of the hysteresis,

    u_ff = K * integral(r - H_m(u_ff)) dt,

settles where ``H_m(u_ff) = r``, so it inverts the model without ever forming the inverse.
In discrete time, with ``M`` sub-steps of ``h = Ts / M`` per sample::

    repeat M times:  z <- sat(z + K h (r_k - y*));  y* <- H_m(z)
    u_ff[k] = z

With ``M = 1`` the model steps once per sample, on the current sent out. With ``M > 1`` the
sub-steps run on a scratch copy of the model's state and only the final ``z`` is committed
(one step from ``u_ff[k-1]`` to ``u_ff[k]``): the plant sees only ``u_ff[k]``, so a model
that also stepped through the intermediate ``z`` would remember extrema the plant never
saw (a lasting offset after a step). Either way ``y*`` is the model's output for the
current actually applied. Linearised around a point where the model's slope is ``s`` (output units
per A), the error obeys ``e <- (1 - K h s) e``: the loop converges monotonically for
``K h s < 1``, oscillates but converges for ``1 < K h s < 2`` and is unstable beyond 2
(a limit cycle between the current limits, or between the levels of a staircase). The
thesis sweeps K up to 1e7 at 2 kHz, far beyond that limit on steep parts of the actuator's
hysteresis: its oscillations at high K are this instability. msmctl runs such a spec as
written (sub-steps default to 1, the thesis's behaviour) and flags it; more sub-steps
raise the limit M-fold.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.hysteresis._kernels import hyst_step
from msmctl.blocks.hysteresis.base import HysteresisModel
from msmctl.blocks.pi import saturate

#: K h s beyond which the discrete feedforward loop is unstable (see the module docstring)
STABILITY_LIMIT = 2.0


class FFArgs(NamedTuple):
    """The feedforward's share of the loop kernels' arguments (see :func:`ff_step`).

    ``kind``, ``pf``, ``pi`` are the model ``H_m`` flattened, ``sf``/``si`` its state and
    ``state`` the ``[z, y*]`` of :func:`ff_step`; the states are updated in place.
    """

    K: float
    h: float
    substeps: int
    kind: int
    pf: np.ndarray
    pi: np.ndarray
    sf: np.ndarray
    si: np.ndarray
    state: np.ndarray


@njit(inline="always")
def ff_step(K, h, substeps, u_lo, u_hi, kind, pf, pi, sf, si, ff_state, r):
    """One sample of the inversion-free feedforward; returns ``u_ff`` (A).

    Parameters
    ----------
    K : float
        Integral gain (A per output unit per s).
    h : float
        Sub-step ``Ts / substeps`` (s).
    substeps : int
        Integration sub-steps per sample (>= 1).
    u_lo, u_hi : float
        Current range (A); the integrator saturates there (no wind-up).
    kind, pf, pi, sf, si
        The feedforward model ``H_m`` flattened (see ``hysteresis/base.py``); its state
        ``sf``/``si`` is advanced in place, by one step to the returned current.
    ff_state : numpy.ndarray
        ``[z, y*]``: integrator (A) and the model's output at ``z``; mutated in place.
    r : float
        Reference sample (model output units, m for a displacement model).
    """
    z = ff_state[0]
    y = ff_state[1]
    if substeps == 1:  # the thesis's loop, written out so it stays bit-identical
        z = saturate(z + K * h * (r - y), u_lo, u_hi)
        y = hyst_step(kind, pf, pi, sf, si, z)
    else:
        # sub-steps on a scratch state; commit only the current the plant will receive
        tf = sf.copy()
        ti = si.copy()
        for _ in range(substeps):
            z = saturate(z + K * h * (r - y), u_lo, u_hi)
            y = hyst_step(kind, pf, pi, tf, ti, z)
        y = hyst_step(kind, pf, pi, sf, si, z)
    ff_state[0] = z
    ff_state[1] = y
    return z


class Feedforward:
    """Parameters and state of :func:`ff_step` around a hysteresis model.

    Parameters
    ----------
    model : HysteresisModel
        The feedforward's model of the hysteresis (a private copy of its state is used).
    K : float
        Integral gain (>= 0).
    fs : float
        Sampling rate, Hz.
    substeps : int
        Sub-steps per sample (>= 1); 1 is the thesis's behaviour.
    u_lo, u_hi : float
        Current range, A.
    """

    def __init__(
        self,
        model: HysteresisModel,
        K: float,
        fs: float,
        substeps: int = 1,
        u_lo: float = 0.0,
        u_hi: float = 5.0,
    ) -> None:
        if not (math.isfinite(K) and K >= 0):
            raise ValueError(f"K: expected a finite gain >= 0, got {K!r}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps: expected an integer >= 1, got {substeps!r}")
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"fs: expected a positive sampling rate in Hz, got {fs!r}")
        self.model, self.K, self.fs = model, float(K), float(fs)
        self.substeps, self.u_lo, self.u_hi = int(substeps), float(u_lo), float(u_hi)

    @property
    def h(self) -> float:
        """Integration sub-step, s."""
        return 1.0 / (self.fs * self.substeps)

    def new_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fresh ``(ff_state, model_state_f, model_state_i)``, with ``z = u_lo``."""
        sf, si = self.model.initial_state()
        pf, pi = self.model.kernel_params()
        y0 = hyst_step(self.model.kind, pf, pi, sf, si, self.u_lo)
        return np.array([self.u_lo, y0]), sf, si

    def max_slope(self) -> float:
        """Steepest slope of the model's major loop, output units per A (see :func:`max_slope`)."""
        return self.model.max_slope(self.u_lo, self.u_hi)

    def loop_gain(self) -> float:
        """``K h s_max``: the per-sub-step loop gain at the model's steepest slope."""
        return self.K * self.h * self.max_slope()

    def beyond_stability_limit(self) -> bool:
        """True when :meth:`loop_gain` exceeds :data:`STABILITY_LIMIT` (expect oscillation)."""
        return self.loop_gain() > STABILITY_LIMIT
