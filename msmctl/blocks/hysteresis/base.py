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
