"""The base of the Preisach estimators, and input checks shared by every identifier."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from msmctl.blocks.hysteresis import Preisach
from msmctl.identification.relays import RelayIndex, _as_1d, _check_uy, relay_states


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
        self.true_weights = (
            None if true_weights is None else _as_1d("true_weights", true_weights, self.index_.n)
        )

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

        return Preisach(
            self.alpha.copy(),
            self.beta.copy(),
            self.weights_.copy(),
            scale=1.0,
            offset=float(self.offset_),
        )


class OnlineIdentifier(_PreisachEstimatorBase):
    """Base of the online (recursive) identifiers: ``fit`` is :meth:`_start` plus one
    :meth:`partial_fit`; ``partial_fit`` continues where the last call stopped.

    Subclasses implement :meth:`_start` (allocate the estimator's state, calling
    :meth:`_start_relays` for the shared part) and :meth:`_run` (one pass of the kernel
    over new samples), and say where their offset lives (:meth:`offset_`).
    """

    def _start_relays(self) -> None:
        """State every online identifier has: weights, relay states, switch buffers and the
        histories ``diff_error_`` / ``weight_error_``."""
        L = self.n_relays
        self.weights_ = np.full(L, self.initial_weight)
        self.state_ = -np.ones(L)
        self._idx = np.zeros(L, dtype=np.int64)
        self._sgn = np.zeros(L)
        self._ever = np.zeros(L, dtype=np.int8)
        self.diff_error_ = np.zeros(0)
        self.weight_error_ = None if self.true_weights is None else np.zeros(0)

    def _start(self) -> None:  # pragma: no cover (abstract)
        raise NotImplementedError

    def _run(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run the kernel over ``(u, y)``; returns e(k) and the weight-error samples."""
        raise NotImplementedError  # pragma: no cover (abstract)

    def fit(self, u, y, progress: Callable[[int, int], None] | None = None) -> OnlineIdentifier:
        """Identify from scratch on a record (``u`` in A, ``y`` in output units);
        ``progress(done, total)``, if given, hears of the one pass (1, 1)."""
        self._start()
        self.partial_fit(u, y)
        if progress is not None:
            progress(1, 1)
        return self

    def partial_fit(self, u, y) -> OnlineIdentifier:
        """Continue the online identification with more samples (state carries over)."""
        u, y = _check_uy(u, y)
        if not hasattr(self, "weights_"):
            self._start()
        e, werr = self._run(u, y)
        self.diff_error_ = np.concatenate([self.diff_error_, e])
        if self.true_weights is not None:
            self.weight_error_ = np.concatenate([self.weight_error_, werr])
        return self

    @property
    def switched_(self) -> np.ndarray:
        """Boolean per relay: switched at least once after the first sample."""
        return self._ever.astype(bool)

    @property
    def n_unswitched_(self) -> int:
        """Relays the data never switched (their weights stay at ``initial_weight``)."""
        return int(np.count_nonzero(~self.switched_))


class OfflineFit:
    """``partial_fit`` of the offline estimators: the fit again on every sample seen.

    An offline fit has no state to carry over but its data: ``fit(u, y)`` keeps the
    record in ``samples_``, and ``partial_fit(u, y)`` refits on ``samples_`` followed by
    ``(u, y)``, so ``fit(u1, y1).partial_fit(u2, y2)`` is ``fit`` on the joined record.
    """

    samples_: tuple[np.ndarray, np.ndarray]

    def fit(
        self, u, y, progress: Callable[[int, int], None] | None = None
    ) -> OfflineFit:  # pragma: no cover (abstract)
        raise NotImplementedError

    def partial_fit(self, u, y) -> OfflineFit:
        """Fit again on the samples seen so far and ``(u, y)`` (the first call: ``fit``)."""
        u, y = _check_uy(u, y)
        seen = getattr(self, "samples_", None)
        if seen is not None:
            u, y = np.concatenate([seen[0], u]), np.concatenate([seen[1], y])
        return self.fit(u, y)


def summary(est: Any) -> dict[str, float]:
    """A few scalar facts about a fitted Preisach estimator (for run metrics)."""
    out = {
        "n_relays": float(est.n_relays),
        "n_unswitched": float(est.n_unswitched_),
        "offset": float(est.offset_),
    }
    if getattr(est, "weight_error_", None) is not None and est.weight_error_.size:
        out["weight_error_final"] = float(est.weight_error_[-1])
    return out
