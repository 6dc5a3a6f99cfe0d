"""The base of the Preisach estimators, and input checks shared by every identifier."""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl.blocks.hysteresis import Preisach
from msmctl.identification.relays import RelayIndex, _as_1d, relay_states


class _PreisachEstimatorBase:
    """Shared grid handling, model export and storage of the Preisach identifiers."""

    def _init_grid(self, alpha, beta, initial_weight, offset, true_weights):
        self.index_ = RelayIndex(alpha, beta)
        self.alpha = self.index_.alpha
        self.beta = self.index_.beta
        if not np.isfinite(initial_weight):
            raise ValueError(f"initial_weight: expected a finite number, got {initial_weight!r}")
        self.initial_weight = float(initial_weight)
        if offset is not None and not np.isfinite(offset):
            raise ValueError(f"offset: expected a finite number or None, got {offset!r}")
        self.offset = offset
        self.true_weights = (None if true_weights is None
                             else _as_1d("true_weights", true_weights, self.index_.n))

    @property
    def n_relays(self) -> int:
        """Number of relays ``L``."""
        return self.index_.n

    def predict(self, u) -> np.ndarray:
        """Output of the identified hysteresis model on ``u`` from the initial relay states
        (offset + sum w_i gamma_i, in the measurement's units; no linear path)."""
        g = relay_states(self.alpha, self.beta, u)
        return self.offset_ + g @ self.weights_

    def to_model(self):
        """The identified model as a :class:`~msmctl.blocks.hysteresis.Preisach` (scale 1,
        offset)."""

        return Preisach(self.alpha.copy(), self.beta.copy(), self.weights_.copy(),
                        scale=1.0, offset=float(self.offset_))


def summary(est: Any) -> dict[str, float]:
    """A few scalar facts about a fitted Preisach estimator (for run metrics)."""
    out = {"n_relays": float(est.n_relays), "n_unswitched": float(est.n_unswitched_),
           "offset": float(est.offset_)}
    if getattr(est, "weight_error_", None) is not None and est.weight_error_.size:
        out["weight_error_final"] = float(est.weight_error_[-1])
    return out
