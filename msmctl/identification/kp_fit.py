"""Offline fit of a Krasnosel'skii-Pokrovskii model, optionally through the known path."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from msmctl.blocks.hysteresis import KP
from msmctl.identification.base import OfflineFit
from msmctl.identification.path import LinearPath, filter_signal
from msmctl.identification.relays import _check_uy, _whole


class KPFit(OfflineFit):
    """Krasnosel'skii-Pokrovskii operator fit by :func:`scipy.optimize.least_squares`.

    Fits the thresholds, weights, ramp widths and offset of a
    :class:`msmctl.blocks.hysteresis.KP` model (its ``to_vector``/``from_vector``) to a record,
    optionally through the known linear path (model output filtered like the data).

    Parameters
    ----------
    start : KP, optional
        Starting model; default ``KP.actuator_staircase()``.
    path : LinearPath, optional
        Known linear path between hysteresis and measurement.
    step : int
        Residual on every ``step``-th sample.
    skip : int
        Samples dropped at the start.
    max_nfev : int
        Evaluation budget of the optimiser.

    Attributes
    ----------
    model_ : KP
        The fitted model.
    residual_rms_ : float
        RMS residual on the kept samples (units of ``y``); ``cost_`` is the same.
    nfev_ : int
        Evaluations the optimiser made.
    samples_ : (numpy.ndarray, numpy.ndarray)
        The record fitted (:meth:`partial_fit` adds to it).
    """

    def __init__(
        self,
        start=None,
        path: LinearPath | None = None,
        step: int = 10,
        skip: int = 0,
        max_nfev: int = 200,
    ) -> None:
        if path is not None and not isinstance(path, LinearPath):
            raise ValueError("path: expected a msmctl.identification.LinearPath or None")
        _whole("step", step, 1)
        self.start = start
        self.path = path
        self.step = int(step)
        self.skip = int(skip)
        self.max_nfev = int(max_nfev)

    def _model(self, vec):
        # the optimiser's vector is KP.to_vector() followed by the offset
        return self.start_.from_vector(vec[:-1], offset=float(vec[-1]))

    def _simulate(self, vec, u):
        m = self._model(vec)
        m.reset()
        out = m.apply(u)
        if self.path is not None:
            out = filter_signal(self.path, out, out[0])
        return out

    def fit(self, u, y, progress: Callable[[int, int], None] | None = None) -> KPFit:
        """Fit on a record (``u`` in A, ``y`` measured); ``progress(done, total)``, if
        given, hears of the one stage (1, 1)."""
        from scipy.optimize import least_squares

        u, y = _check_uy(u, y)
        self.samples_ = (u, y)
        self.start_ = KP.actuator_staircase() if self.start is None else self.start
        v0 = np.concatenate([self.start_.to_vector(), [self.start_.offset]])
        sl = slice(self.skip, None, self.step)
        scale = float(np.ptp(y)) or 1.0

        def resid(v):
            try:
                return (self._simulate(v, u)[sl] - y[sl]) / scale
            except ValueError:  # a step left the valid region (beta + width > alpha)
                return np.full(y[sl].shape[0], 10.0)

        x_scale = np.where(np.abs(v0) > 0, np.abs(v0), scale)
        res = least_squares(resid, v0, x_scale=x_scale, max_nfev=self.max_nfev, diff_step=1e-3)
        self.model_ = self._model(res.x)
        self.cost_ = float(np.sqrt(np.mean(res.fun**2)) * scale)
        self.residual_rms_ = self.cost_
        self.nfev_ = int(res.nfev)
        if progress is not None:
            progress(1, 1)
        return self

    def to_model(self) -> KP:
        """The fitted KP model."""
        return self.model_

    def predict(self, u) -> np.ndarray:
        """Output of the fitted KP model on ``u`` from its initial state (no path)."""
        self.model_.reset()
        return self.model_.apply(u)
