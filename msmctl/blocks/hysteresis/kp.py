"""Krasnosel'skii-Pokrovskii model: a weighted sum of KP operators (thesis section 4.3)."""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl.blocks.hysteresis import _kernels as K
from msmctl.blocks.hysteresis.base import HysteresisModel
from msmctl.blocks.hysteresis.piecewise import (
    FALL_LEVELS,
    FALL_THRESHOLDS,
    RISE_LEVELS,
    RISE_THRESHOLDS,
)


def _vector(name: str, value: Any, size: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=np.float64, copy=True).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    if size is not None and arr.size != size:
        raise ValueError(f"{name}: expected {size} values (len(alpha)), got {arr.size}")
    return arr


class KP(HysteresisModel):
    """Weighted sum of Krasnosel'skii-Pokrovskii operators.

    Operator ``i`` has a rising ramp from -1 at ``alpha_i - w_i`` to +1 at ``alpha_i`` and
    a falling ramp from +1 at ``beta_i + w_i`` down to -1 at ``beta_i``; its output is
    ``g_k = min(Rdown(u_k), max(Rup(u_k), g_{k-1}))`` in [-1, 1], initially -1. With
    ``w_i = 0`` it is exactly the relay of eq. 2.7 (``u <= beta`` wins at equality). The
    model output is ``offset + sum_i weights_i * g_i`` (m): a step of height ``h`` needs a
    weight ``h / 2``.

    Parameters
    ----------
    alpha, beta : array_like
        Upper ends of the rising ramps and lower ends of the falling ramps (A).
    weights : array_like
        Operator weights (m).
    widths : array_like
        Ramp widths (A), ``>= 0`` with ``beta + width <= alpha`` (the falling ramp lies
        left of the rising one, so the loop does not collapse).
    offset : float
        Output offset (m).
    """

    kind = K.KIND_KP
    output_units = "m"

    def __init__(
        self, alpha: Any, beta: Any, weights: Any, widths: Any, offset: float = 0.0
    ) -> None:
        a = _vector("alpha", alpha)
        if a.size < 1:
            raise ValueError("alpha: need at least one operator")
        b = _vector("beta", beta, a.size)
        w = _vector("weights", weights, a.size)
        wd = _vector("widths", widths, a.size)
        if np.any(wd < 0):
            raise ValueError(f"widths: must be >= 0, got {wd.tolist()}")
        bad = np.flatnonzero(b + wd > a)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"beta: need beta + width <= alpha, operator {i} has "
                f"beta={b[i]!r}, width={wd[i]!r}, alpha={a[i]!r}"
            )
        offset = float(offset)
        if not np.isfinite(offset):
            raise ValueError(f"offset: must be finite, got {offset!r}")
        self.alpha, self.beta, self.weights, self.widths, self.offset = a, b, w, wd, offset
        for arr in (a, b, w, wd):
            arr.flags.writeable = False
        m = a.size
        self._params = (
            np.concatenate([[offset], a, b, w, wd]),
            np.array([m], dtype=np.int64),
        )
        super().__init__()

    @property
    def size(self) -> int:
        """Number of operators."""
        return int(self.alpha.size)

    @classmethod
    def actuator_staircase(cls) -> KP:
        """Three KP operators (12 parameters) approximating :class:`PiecewiseActuator`.

        Each operator takes one step of the staircase: its width is the mean of the rising
        and falling ramp widths, its ramps are centred on the midpoints of the actuator's
        ramps, and its weight is half the mean of the rising and falling step heights; the
        offset puts the negative saturated output at 0.
        """
        rt = np.asarray(RISE_THRESHOLDS).reshape(-1, 2)
        ft = np.asarray(FALL_THRESHOLDS).reshape(-1, 2)
        rise_h = np.diff(np.concatenate([[0.0], RISE_LEVELS]))
        fall_h = np.diff(np.concatenate([[0.0], FALL_LEVELS]))
        widths = 0.5 * ((rt[:, 1] - rt[:, 0]) + (ft[:, 1] - ft[:, 0]))
        alpha = rt.mean(axis=1) + widths / 2
        beta = ft.mean(axis=1) - widths / 2
        weights = 0.25 * (rise_h + fall_h)
        return cls(alpha, beta, weights, widths, offset=float(weights.sum()))

    # -- flat parameter vector for least squares ----------------------------------------
    def to_vector(self) -> np.ndarray:
        """Parameters as one vector ``[alpha(m), beta(m), weights(m), widths(m)]``."""
        return np.concatenate([self.alpha, self.beta, self.weights, self.widths])

    @classmethod
    def from_vector(cls, v: Any, offset: float = 0.0) -> KP:
        """Inverse of :meth:`to_vector` (the offset is passed separately)."""
        vec = np.asarray(v, dtype=np.float64).reshape(-1)
        if vec.size == 0 or vec.size % 4:
            raise ValueError(f"v: expected 4 values per operator, got {vec.size}")
        a, b, w, wd = vec.reshape(4, -1)
        return cls(a, b, w, wd, offset=offset)

    # -- HysteresisModel ----------------------------------------------------------------
    def kernel_params(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(params_f, params_i)``."""
        return self._params

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh state: every operator at -1."""
        return -np.ones(self.size), np.zeros(0, dtype=np.int64)

    @property
    def state(self) -> np.ndarray:
        """Current operator outputs ``g_i`` (copy)."""
        return self.state_f.copy()

    def slope_window(self) -> float:
        """The narrowest operator ramp (A)."""
        w = np.asarray(self.widths)
        w = w[w > 0]
        return float(w.min()) if w.size else 1e-3

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Datasets ``alpha, beta, weights, widths``; attrs ``model, offset``."""
        ds = {
            "alpha": self.alpha.copy(),
            "beta": self.beta.copy(),
            "weights": self.weights.copy(),
            "widths": self.widths.copy(),
        }
        return ds, {"model": "kp", "offset": self.offset}

    @classmethod
    def from_arrays(cls, datasets: dict[str, np.ndarray], attrs: dict[str, Any]) -> KP:
        """Rebuild from :meth:`to_arrays` output."""
        if attrs.get("model", "kp") != "kp":
            raise ValueError(f"model: expected 'kp', got {attrs.get('model')!r}")
        return cls(
            datasets["alpha"], datasets["beta"], datasets["weights"], datasets["widths"],
            offset=float(attrs.get("offset", 0.0)),
        )  # fmt: skip

    def __repr__(self) -> str:
        return f"KP(operators={self.size}, offset={self.offset!r})"
