"""The small base class every hysteresis model shares.

A model is a Python object that owns parameters and validates input, over pure numba
kernels. For the closed loop (one numba kernel for the whole run, and the hardware loop
that calls the same step functions) every model flattens itself into

* ``kind``: an integer dispatch code (``msmctl.blocks.hysteresis._kernels.KIND_*``),
* ``params_f`` / ``params_i``: read-only float64 / int64 parameter arrays,
* ``state_f`` / ``state_i``: float64 / int64 state arrays, mutated in place,

and ``_kernels.hyst_step(kind, params_f, params_i, state_f, state_i, u)`` advances the
model by one input sample and returns its output. ``apply`` is the vectorised Python
entry point over the same kernel; state carries over between calls.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from msmctl.blocks.hysteresis._kernels import hyst_apply


class HysteresisModel(ABC):
    """Base class: a rate-independent hysteresis operator from coil current (A) to output.

    Subclasses set ``kind`` and implement the flattening methods; ``apply`` and
    ``reset`` are shared.
    """

    kind: int
    #: units of the output (``"m"`` for displacement, ``"1"`` for a unit-scale model)
    output_units: str = "m"

    def __init__(self) -> None:
        self.reset()

    # -- flattening for numba kernels -------------------------------------------------
    @abstractmethod
    def kernel_params(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(params_f, params_i)``: float64 and int64 parameter arrays."""

    @abstractmethod
    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return fresh ``(state_f, state_i)`` arrays for the model's initial state."""

    # -- storage ----------------------------------------------------------------------
    @abstractmethod
    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Return ``(datasets, attrs)`` that fully describe the model for a run file."""

    @classmethod
    @abstractmethod
    def from_arrays(cls, datasets: dict[str, np.ndarray], attrs: dict[str, Any]):
        """Rebuild a model from what :meth:`to_arrays` returned (bit-identical outputs)."""

    # -- slope (the feedforward's loop gain, section 3.3) ---------------------------
    def slope_window(self) -> float:
        """The input width (A) over which the model's slope is meaningful (default 1 mA;
        models with thresholds or ramps say better)."""
        return 1e-3

    def max_slope(self, u_lo: float = 0.0, u_hi: float = 5.0) -> float:
        """Steepest average slope of the major loop over one :meth:`slope_window`.

        A fresh copy of the model's state is driven from ``u_lo`` up to ``u_hi`` and back,
        in steps of a hundredth of the window; the slope is the largest output change over
        any input interval of one window, divided by the window.

        Returns
        -------
        float
            Output units (m for displacement models) per A.
        """
        win = self.slope_window()
        du = win / 100.0
        n = int(math.ceil((u_hi - u_lo) / du)) + 1
        up = np.linspace(u_lo, u_hi, n)
        u = np.concatenate([up, up[::-1]])
        sf, si = self.initial_state()
        pf, pi = self.kernel_params()
        y = np.empty_like(u)
        hyst_apply(self.kind, pf, pi, sf, si, u, y)
        step = max(1, int(round(win / (up[1] - up[0]))))
        best = 0.0
        for branch in (y[:n], y[n:]):
            if branch.size > step:
                best = max(best, float(np.max(np.abs(branch[step:] - branch[:-step]))))
        return best / (step * (up[1] - up[0]))

    # -- shared behaviour -------------------------------------------------------------
    def reset(self) -> None:
        """Return the model to its initial state."""
        self.state_f, self.state_i = self.initial_state()

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Run the model over the input samples ``u`` (A); the state carries over.

        Parameters
        ----------
        u : array_like
            1-D input samples in amperes. NaN or infinite values raise ``ValueError``.

        Returns
        -------
        numpy.ndarray
            Output samples, same length as ``u``.
        """

        x = np.asarray(u, dtype=np.float64)
        if x.ndim != 1:
            raise ValueError(f"u: expected a 1-D array, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("u: input contains NaN or infinite values")
        pf, pi = self.kernel_params()
        out = np.empty_like(x)
        hyst_apply(self.kind, pf, pi, self.state_f, self.state_i, np.ascontiguousarray(x), out)
        return out


def smallest_gap(values: np.ndarray, default: float = 1e-3) -> float:
    """The smallest distance (> 1 nA) between distinct values, or ``default``."""
    gaps = np.diff(np.unique(values))
    gaps = gaps[gaps > 1e-9]
    return float(gaps.min()) if gaps.size else default
