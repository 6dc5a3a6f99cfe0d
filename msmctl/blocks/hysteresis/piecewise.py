"""The actuator's measured three-step hysteresis (thesis Appendix B.2), as one clean rule."""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl.blocks.hysteresis import _kernels as K
from msmctl.blocks.hysteresis.base import HysteresisModel, smallest_gap

RISE_THRESHOLDS = (2.1, 2.16, 3.45, 3.5, 4.68, 4.77)
RISE_LEVELS = (68e-6, 142e-6, 220e-6)
FALL_THRESHOLDS = (0.5, 0.55, 1.74, 1.8, 3.13, 3.18)
FALL_LEVELS = (70e-6, 144e-6, 220e-6)


def staircase_knots(thresholds: Any, levels: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Knots ``(u, y)`` of a staircase: 0, then a linear ramp to ``levels[k]`` between
    ``thresholds[2k]`` and ``thresholds[2k+1]``, flat in between and above.

    Raises ``ValueError`` (naming ``name``) unless thresholds are finite and strictly
    increasing, ``2 * len(levels)`` of them, and levels positive and strictly increasing.
    """
    t = np.asarray(thresholds, dtype=np.float64).ravel()
    lv = np.asarray(levels, dtype=np.float64).ravel()
    if lv.size < 1 or t.size != 2 * lv.size:
        raise ValueError(
            f"{name}_thresholds: expected 2 thresholds per level ({2 * lv.size}), got {t.size}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError(
            f"{name}_thresholds: must be finite and strictly increasing, got {t.tolist()}"
        )
    if not (np.all(np.isfinite(lv)) and lv[0] > 0 and np.all(np.diff(lv) > 0)):
        raise ValueError(
            f"{name}_levels: must be positive and strictly increasing, got {lv.tolist()}"
        )
    y = np.repeat(np.concatenate([[0.0], lv[:-1]]), 2)
    y[1::2] = lv
    return t.copy(), y


class PiecewiseActuator(HysteresisModel):
    """The actuator's staircase hysteresis of Appendix B.2 (output in metres).

    With the rising envelope ``R(u)`` (0 below 2.1 A, ramps to 68 um at 2.16 A, flat to
    3.45 A, ramp to 142 um at 3.5 A, flat to 4.68 A, ramp to 220 um at 4.77 A, flat above)
    and the falling envelope ``D(u)`` (0 below 0.5 A, ramp to 70 um at 0.55 A, flat to
    1.74 A, ramp to 144 um at 1.8 A, flat to 3.13 A, ramp to 220 um at 3.18 A, flat above)
    the output is ``y_k = min(D(u_k), max(R(u_k), y_{k-1}))``, ``y_0 = 0`` before the first
    sample. Because ``D >= R`` everywhere (checked), the output follows ``R`` when the input
    rises past its running maximum, ``D`` when it falls past its running minimum, and is
    held otherwise: inner loops are flat and a reversal holds the output.

    Differences from the thesis's MATLAB script (not a port of it): the script holds the
    output for one extra sample after every rise-to-fall reversal (and treats a repeated
    sample as falling), which makes it depend on the sampling rate; this model is rate
    independent. The script also drops the output to 0 for falling inputs above 5 A; here
    the envelopes are flat outside their thresholds.

    Parameters
    ----------
    rise_thresholds, fall_thresholds : sequence of float
        Ramp start / end currents (A), strictly increasing, two per level.
    rise_levels, fall_levels : sequence of float
        Output at the end of each ramp (m), strictly increasing.
    """

    kind = K.KIND_PIECEWISE
    output_units = "m"

    def __init__(
        self,
        rise_thresholds: Any = RISE_THRESHOLDS,
        rise_levels: Any = RISE_LEVELS,
        fall_thresholds: Any = FALL_THRESHOLDS,
        fall_levels: Any = FALL_LEVELS,
    ) -> None:
        self.rise_u, self.rise_y = staircase_knots(rise_thresholds, rise_levels, "rise")
        self.fall_u, self.fall_y = staircase_knots(fall_thresholds, fall_levels, "fall")
        # both curves are piecewise linear, so D >= R at every knot means D >= R everywhere
        knots = np.union1d(self.rise_u, self.fall_u)
        gap = np.interp(knots, self.fall_u, self.fall_y) - np.interp(
            knots, self.rise_u, self.rise_y
        )
        if np.any(gap < 0):
            u_bad = float(knots[np.argmin(gap)])
            raise ValueError(
                f"fall_thresholds: the falling curve lies below the rising curve at {u_bad} A"
            )
        self._params = (
            np.concatenate([self.rise_u, self.rise_y, self.fall_u, self.fall_y]),
            np.array([self.rise_u.size, self.fall_u.size], dtype=np.int64),
        )
        super().__init__()

    def rising(self, u: Any) -> np.ndarray:
        """The rising envelope ``R(u)`` (m)."""
        return np.interp(np.asarray(u, dtype=np.float64), self.rise_u, self.rise_y)

    def falling(self, u: Any) -> np.ndarray:
        """The falling envelope ``D(u)`` (m)."""
        return np.interp(np.asarray(u, dtype=np.float64), self.fall_u, self.fall_y)

    def kernel_params(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(params_f, params_i)``: the knots of both envelopes."""
        return self._params

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh state: the previous output, 0."""
        return np.zeros(1), np.zeros(0, dtype=np.int64)

    @property
    def output(self) -> float:
        """The current (last) output (m)."""
        return float(self.state_f[0])

    def slope_window(self) -> float:
        """The narrowest gap between the envelopes' knots (A): the steepest ramp."""
        return smallest_gap(np.concatenate([self.rise_u, self.fall_u]))

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Datasets ``rise_thresholds, rise_levels, fall_thresholds, fall_levels``."""
        ds = {
            "rise_thresholds": self.rise_u.copy(),
            "rise_levels": self.rise_y[1::2].copy(),
            "fall_thresholds": self.fall_u.copy(),
            "fall_levels": self.fall_y[1::2].copy(),
        }
        return ds, {"model": "piecewise"}

    @classmethod
    def from_arrays(
        cls, datasets: dict[str, np.ndarray], attrs: dict[str, Any]
    ) -> PiecewiseActuator:
        """Rebuild from :meth:`to_arrays` output."""
        if attrs.get("model", "piecewise") != "piecewise":
            raise ValueError(f"model: expected 'piecewise', got {attrs.get('model')!r}")
        return cls(
            datasets["rise_thresholds"], datasets["rise_levels"],
            datasets["fall_thresholds"], datasets["fall_levels"],
        )  # fmt: skip

    def __repr__(self) -> str:
        return f"PiecewiseActuator(steps={self.rise_y.size // 2})"
