"""Adaptive compensation with the online recursive NNLS identifier (``identifier.method:
rls`` with ``identifier.adaptive: true``): Table 5.1's procedure on a plant seen through
its dynamics G, the 2 ms delay and the laser sensor (noise, the 10 Hz filter F).

The identifier goes on learning from the control run's own data while the feedforward
compensates with the weights it *hands over*; what it learns reaches the feedforward only at
hand-over points, every ``every`` samples, and (with the gate) only when the learning
weights predicted the last rows better than the weights in use
(:meth:`~msmctl.identification.RecursiveNNLSIdentifier.offer`).

Both backends run the same arithmetic:

* simulation (:func:`run_adaptive_rls`): the closed-loop kernel runs ``every`` samples
  at a time with the weights in use, the identifier takes those samples, then the
  hand-over;
* hardware (:class:`TargetHandOvers`): the loop runs on msmtarget; the identifier takes
  the same samples on the host from the target's telemetry, and each hand-over reaches the
  target as a SWAP in effect at the same sample as in simulation.

Pairing: sample ``k`` of the loop reads ``y_k``, which the plant formed from the currents
up to ``k - 1`` (through the delay and G) -- the timing of :func:`~msmctl.kinds.
identification.measure` -- so the identifier takes ``(u_k, y_k)``, ``u_k`` the current
applied after reading ``y_k`` and ``y_k`` the controller's filtered reading (the
identifier's path ends with the same F).
"""

from __future__ import annotations

import copy
import time

import numpy as np

from msmctl.blocks.hysteresis.preisach import RelayParams
from msmctl.blocks.loop import run_closed_loop


def ff_weights(controller) -> np.ndarray:
    """The feedforward's relay weights inside the controller's kernel parameters (a view)."""
    return RelayParams(controller.mpf, controller.mpi).weights


def hand_over(controller, estimator) -> None:
    """Put the estimator's weights in use (and their offset) into the feedforward."""
    w, c = estimator.published()
    mp = RelayParams(controller.mpf, controller.mpi)
    mp.weights[:] = w
    mp.offset = c


def _check(controller, estimator, every: int) -> None:
    if int(every) != every or every < 1:
        raise ValueError(f"every: expected a whole number of samples >= 1, got {every!r}")
    L = int(controller.mpi[0]) if controller.mpi.size else -1
    if (
        controller.ff is None
        or L != estimator.n_relays
        or not np.array_equal(RelayParams(controller.mpf, controller.mpi).alpha, estimator.alpha)
    ):
        raise ValueError(
            "controller.ff.model: expected a relay-evaluated Preisach model "
            "on the identifier's relays, scale 1"
        )


class HandOvers:
    """What happens at each hand-over point, the same on both backends.

    Where the reference did not move over the window since the last point (a held
    reference: a step after its edge), nothing is handed over: the PI's integral action
    removes the feedforward model's steady-state error there, so a new model can only
    disturb the loop (on the Fig. 5.9 steps, one hand-over flips the PI's limit cycle on
    the staircase into a larger one, for good). Elsewhere the learning weights
    are offered (:meth:`~msmctl.identification.RecursiveNNLSIdentifier.offer`: the gate).

    With ``verify`` (a margin, e.g. 0), a hand-over is checked by what it did: when the
    tracking error's sum of squares (``r - y``, the filtered reading, over the samples
    since the last point) is more than ``1 + verify`` times that of the window before it
    -- run with the weights it replaced -- those weights come back
    (:meth:`~msmctl.identification.RecursiveNNLSIdentifier.revert`) instead of an offer.
    The check assumes windows comparable with each other: the reference repeats over one
    (e.g. one period of a sine).

    Parameters
    ----------
    estimator : RecursiveNNLSIdentifier
    margin : float
        The gate's margin (see ``offer``).
    verify : float or None
        The check's margin; None: no check.
    """

    def __init__(self, estimator, margin: float = 0.0, verify: float | None = None) -> None:
        self.estimator, self.margin, self.verify = estimator, float(margin), verify
        self._changed, self._prev = False, 0.0

    def point(self, sq_error: float, r_moved: bool = True) -> int:
        """The decision at a point, given the window's squared tracking error and whether
        the reference moved in it: 1 new weights taken, -1 the weights before the last
        hand-over back, 0 nothing changed (always, where the reference was held)."""
        est = self.estimator
        if not r_moved:
            # a held reference: the PI's integral removes the model's steady-state error,
            # a new feedforward model could only disturb the loop (on the Fig. 5.9 steps,
            # one hand-over flips the PI's limit cycle into a larger one)
            self._changed, self._prev = False, sq_error
            return 0
        if (
            self.verify is not None
            and self._changed
            and sq_error > (1.0 + self.verify) * self._prev
        ):
            est.revert()
            self._changed, out = False, -1
        else:
            self._changed = est.offer(self.margin)
            out = 1 if self._changed else 0
        self._prev = sq_error
        return out


def run_adaptive_rls(
    plant,
    controller,
    r: np.ndarray,
    noise: np.ndarray,
    quantisation: float,
    estimator,
    every: int,
    gate: bool = True,
    margin: float = 0.0,
    verify: float | None = None,
    delay: int = 0,
) -> tuple[dict[str, np.ndarray], int]:
    """The closed loop with the feedforward's model adapting (simulation backend).

    Parameters
    ----------
    plant, controller : msmctl.blocks.loop.Plant, Controller
        Fresh (reset); the controller's feedforward model is a relay-evaluated Preisach on
        the estimator's relays with scale 1 (its weights are overwritten in place).
    r, noise : numpy.ndarray
        Reference (m) and sensor noise (m), one per sample.
    quantisation : float
        Reading step (m).
    estimator : RecursiveNNLSIdentifier
        Fitted on the identification phase (refined, if it refines); it goes on learning.
    every : int
        Samples between hand-over points.
    gate, margin
        See :meth:`~msmctl.identification.RecursiveNNLSIdentifier.offer`.
    verify : float or None
        See :class:`HandOvers`.
    delay : int
        Samples from a point's decision (taken on the samples before the point) to the
        sample from which its weights are in use, ``0 <= delay < every``: on hardware the
        SWAP must reach the target within it (:class:`TargetHandOvers`).

    Returns
    -------
    signals : dict
        As :func:`~msmctl.blocks.loop.run_closed_loop`'s, plus ``diff_error`` (the
        identifier's level error per sample, 0 after the last hand-over point) and
        ``handed_over`` (1 at the samples from which new weights were in use, -1 where
        the weights before came back).
    done : int
        Samples completed (``< len(r)``: diverged there).
    """
    _check(controller, estimator, every)
    every, delay = int(every), _check_delay(delay, every)
    estimator.start_adapting(gate)
    hand_over(controller, estimator)
    points = HandOvers(estimator, margin, verify)
    n = r.size
    parts: list[dict[str, np.ndarray]] = []
    e = np.zeros(n)
    taken = np.zeros(n)
    done = 0
    window: list[dict[str, np.ndarray]] = []  # the segments since the last point
    decision = 0  # the last point's, to be applied at its point + delay
    # segment ends: the points (multiples of every) and, delay later, their applications
    ends = sorted({*range(every, n, every), *range(every + delay, n, every), n})
    a = 0
    for b in ends:
        if b == a:
            continue
        sig, d = run_closed_loop(plant, controller, r[a:b], noise[a:b], quantisation)
        parts.append(sig)
        done = a + d
        if d < b - a or b == n:
            break
        window.append(sig)
        if b % every == 0:  # a point: learn from the window, decide
            u_w, y_w, r_w = (np.concatenate([s[k] for s in window]) for k in ("u", "y", "r"))
            window = []
            n0 = estimator.diff_error_.size
            estimator.partial_fit(u_w, y_w)
            e[b - every : b] = estimator.diff_error_[n0:]
            decision = points.point(float(np.sum((r_w - y_w) ** 2)), bool(r_w.max() > r_w.min()))
        if (b - delay) % every == 0 and decision:  # a point's application
            hand_over(controller, estimator)
            taken[b] = decision
            decision = 0
        a = b
    signals = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "t"}
    signals["t"] = np.arange(done, dtype=np.float64) / controller.fs
    signals["diff_error"] = e[:done]
    signals["handed_over"] = taken[:done]
    return signals, done


def _check_delay(delay: int, every: int) -> int:
    if int(delay) != delay or not 0 <= delay < every:
        raise ValueError(
            f"delay: expected a whole number of samples in [0, every = {every}), got {delay!r}"
        )
    return int(delay)


class TargetHandOvers:
    """The host's side of :func:`run_adaptive_rls` on msmtarget: the loop runs on the
    target with the weights in use; the identifier learns here from the telemetry, and a
    hand-over reaches the target as a SWAP in effect ``delay`` samples after its point.

    At point ``b`` (a multiple of ``every``) the identifier takes the window's pairs
    ``(u_k, y_k)`` -- the current the target applied and its filtered reading, from the
    log's telemetry -- and decides (:class:`HandOvers`); new weights go to the target
    staged for sample ``b + delay``, which applies them at that sample boundary: the
    simulation's arithmetic sample for sample, provided the decision arrives in time. A
    decision that arrives later is applied by the target at its next tick (the run's
    ``adapt_late_points``; it is then no longer the simulation's bit for bit). The
    identifier takes the samples as they arrive, so at a point only the last milliseconds
    of its window remain; telemetry the wire lost is fetched from the target's log.

    Parameters
    ----------
    controller : msmctl.blocks.loop.Controller
        The run's controller (its parameter set is built after this object: the first
        hand-over is already in its feedforward); kept in step with every SWAP, so its
        feedforward holds the final weights at the end.
    estimator : RecursiveNNLSIdentifier
        Fitted on the identification phase; it goes on learning.
    n : int
        Samples of the run.
    every, gate, margin, verify, delay
        As :func:`run_adaptive_rls`.
    """

    #: a gap in the telemetry older than this (s) is fetched from the log
    GAP_S = 0.003

    def __init__(
        self,
        controller,
        estimator,
        n: int,
        every: int,
        gate: bool = True,
        margin: float = 0.0,
        verify: float | None = None,
        delay: int = 0,
    ) -> None:
        _check(controller, estimator, every)
        self.every, self.delay = int(every), _check_delay(delay, every)
        self.controller, self.estimator, self.n = controller, estimator, int(n)
        estimator.start_adapting(gate)
        hand_over(controller, estimator)
        self._points = HandOvers(estimator, margin, verify)
        self._u, self._y, self._r = np.zeros(n), np.zeros(n), np.zeros(n)
        self._have = np.zeros(n, dtype=bool)
        self._prefix = 0  # samples 0 .. prefix-1 are all in
        self._fed = 0  # samples 0 .. fed-1 are in the identifier
        self._stalled_at: float | None = None
        self._next_point = self.every
        self.diff_error = np.zeros(n)
        self.decided = np.zeros(n)  # the decision of each application sample
        self.swaps_ = 0
        self._swap_id = 0
        self._L = int(controller.mpi[0])
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load) the identifier's kernels on a copy, so the first point does
        not spend the delay compiling."""
        twin = copy.deepcopy(self.estimator)
        z = np.zeros(min(self.every, 64))
        twin.partial_fit(z, z)
        HandOvers(twin).point(0.0, True)

    def records(self, recs: np.ndarray) -> None:
        """Take a telemetry batch (the target's log records)."""
        k = recs["k"].astype(np.int64)
        ok = k < self.n
        k = k[ok]
        self._u[k], self._y[k], self._r[k] = recs["u"][ok], recs["y"][ok], recs["r"][ok]
        self._have[k] = True

    def work(self, sess) -> None:
        """Learn from what came in; at each point decide, and SWAP what was decided."""
        from msmctl.backends.udp import send_swap

        while self._prefix < self.n and self._have[self._prefix]:
            self._prefix += 1
        if self._prefix < self.n and self._prefix < self._next_point:
            later = np.flatnonzero(self._have[self._prefix :])
            if later.size:  # a hole: samples after it arrived, it did not
                now = time.monotonic()
                if self._stalled_at is None:
                    self._stalled_at = now
                if now - self._stalled_at < self.GAP_S:
                    return
                self.records(sess.fetch(int(later[0]), first=self._prefix, timeout=2.0))
                while self._prefix < self.n and self._have[self._prefix]:
                    self._prefix += 1
        self._stalled_at = None
        est = self.estimator
        # learn as the samples come, so that at a point only its last moments remain
        # (the identifier takes a window in pieces with the same bits as in one call)
        if self._next_point >= self.n:
            return  # after the last point nothing is learnt (as in simulation)
        upto = min(self._prefix, self._next_point)
        if upto > self._fed:
            n0 = est.diff_error_.size
            est.partial_fit(self._u[self._fed : upto], self._y[self._fed : upto])
            self.diff_error[self._fed : upto] = est.diff_error_[n0:]
            self._fed = upto
        if self._fed == self._next_point:
            b = self._next_point
            r_w, y_w = self._r[b - self.every : b], self._y[b - self.every : b]
            decision = self._points.point(
                float(np.sum((r_w - y_w) ** 2)), bool(r_w.max() > r_w.min())
            )
            at = b + self.delay
            if decision and at < self.n:
                hand_over(self.controller, est)
                mp = RelayParams(self.controller.mpf, self.controller.mpi)
                o = mp.offset_index
                self._swap_id += 1
                send_swap(
                    sess,
                    self._swap_id,
                    at,
                    [(o, mp.params_f[o : o + 1]), (mp.weights_index, mp.weights)],
                )
                self.swaps_ += 1
                self.decided[at] = decision
            self._next_point += self.every
