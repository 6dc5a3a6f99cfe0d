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
* hardware (:class:`RLSAdaptiveHost`): the identifier takes one sample per period on the
  host (the pair completed by the target's report of the current it applied), the
  hand-over at the same samples.

Pairing: sample ``k`` of the loop reads ``y_k``, which the plant formed from the currents
up to ``k - 1`` (through the delay and G) -- the timing of :func:`~msmctl.kinds.
identification.measure` -- so the identifier takes ``(u_k, y_k)``, ``u_k`` the current
applied after reading ``y_k`` and ``y_k`` the controller's filtered reading (the
identifier's path ends with the same F).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from msmctl.blocks.loop import run_closed_loop
from msmctl.kinds.adaptive_process import WAIT_S, IdentifierProcess, feed_ring


def ff_weights(controller) -> np.ndarray:
    """The feedforward's relay weights inside the controller's kernel parameters (a view)."""
    L = int(controller.mpi[0])
    return controller.mpf[2 + 2 * L : 2 + 3 * L]


def hand_over(controller, estimator) -> None:
    """Put the estimator's weights in use (and their offset) into the feedforward."""
    w, c = estimator.published()
    ff_weights(controller)[:] = w
    controller.mpf[1] = c


def _check(controller, estimator, every: int) -> None:
    if int(every) != every or every < 1:
        raise ValueError(f"every: expected a whole number of samples >= 1, got {every!r}")
    L = int(controller.mpi[0]) if controller.mpi.size else -1
    if (
        controller.ff is None
        or L != estimator.n_relays
        or not np.array_equal(controller.mpf[2 : 2 + L], estimator.alpha)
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
    disturb the loop (measured on the Fig. 5.9 steps: one hand-over flips the PI's limit
    cycle on the staircase into a larger one, for good). Elsewhere the learning weights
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
            # a new feedforward model could only disturb the loop (measured on the Fig.
            # 5.9 steps: one hand-over flips the PI's limit cycle into a larger one)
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
        identifier then decides while the loop runs on (:class:`RLSAdaptiveHost`).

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
            decision = points.point(float(np.sum((r_w - y_w) ** 2)),
                                    bool(r_w.max() > r_w.min()))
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
        raise ValueError(f"delay: expected a whole number of samples in [0, every = "
                         f"{every}), got {delay!r}")
    return int(delay)


class RLSAdaptiveHost:
    """The host's side of :func:`run_adaptive_rls` on hardware: the identifier takes every
    sample, the hand-overs come at the same samples as in simulation.

    At sample ``k`` the pair of sample ``k - 1`` is complete: the current the target reports
    it applied then (without a report, the current this host sent) and the filtered reading
    of ``k - 1``. The period's own work is to store it; a worker thread feeds the stored
    pairs to the identifier (its kernel runs without the GIL, on the other core), so the
    identifier's bursts -- a row after a sweep through many relays costs up to a
    millisecond -- stay off the period's deadline. At a hand-over point (``k`` a multiple
    of ``every``) the host waits until the worker has taken every pair up to ``k - 1``
    (normally long done: the identifier runs at hundreds of times real time), then decides
    (:class:`HandOvers`), and the decision goes in use at sample ``k + delay``, so the
    arithmetic is the simulation's, sample for sample. With ``process`` the host does not
    wait at the point: it waits, if at all, at ``k + delay``.

    With a delay, the work that needs no reading is done after each command is out
    (:meth:`prepare`, which :func:`~msmctl.backends.udp.run_udp` calls): the pair, the
    point, a decision due at the next sample and that sample's feedforward share. Between
    a reading and its command only the filter, the PI and the limiter run (measured at 2
    kHz pacing on 1,431 relays: the controller's share 6.7 µs median against 12.7 µs for
    the whole step). Without a delay, a point's decision needs the pair that comes with
    the point's own sample, so it is made before that sample's command, as it was.

    Parameters
    ----------
    controller : msmctl.blocks.loop.Controller
        With a relay-evaluated Preisach feedforward on the identifier's relays, scale 1.
    estimator : RecursiveNNLSIdentifier
        Fitted on the identification phase; it goes on learning here.
    every : int
        Samples between hand-over points.
    gate, margin
        See :meth:`~msmctl.identification.RecursiveNNLSIdentifier.offer`.
    verify : float or None
        See :class:`HandOvers`.
    threaded : bool
        Identify in the worker thread (False: inside the period, before the controller).
    process : bool
        Identify in a child process instead of a thread
        (:class:`~msmctl.kinds.adaptive_process.IdentifierProcess`): the same arithmetic,
        without sharing the host's GIL.
    delay : int
        Samples from a point to the sample its decision goes in use (as in
        :func:`run_adaptive_rls`). With the process, the host does not wait at the point:
        the child decides while the loop runs on, and the host takes the decision
        ``delay`` samples later (at once, normally).
    wait : bool
        With the process: wait at ``k + delay`` for a decision not there yet, as the
        simulation's arithmetic needs (True), or go on with the weights in use and take
        the decision at the first sample it is there (False: hardware, where a helper
        that lost its CPU for a moment must not stop the loop; :attr:`late_` counts those
        points, and only a run with none is the simulation's sample for sample). A
        decision still missing at the next point is waited for either way.
    """

    #: the worker's pause when it has caught up (s)
    POLL_S = 0.0005

    def __init__(
        self,
        controller,
        estimator,
        every: int,
        gate: bool = True,
        margin: float = 0.0,
        verify: float | None = None,
        threaded: bool = True,
        process: bool = False,
        delay: int = 0,
        wait: bool = True,
    ) -> None:
        _check(controller, estimator, every)
        self.delay = _check_delay(delay, every)
        self.wait = bool(wait)
        self.controller, self.estimator = controller, estimator
        self.every, self.gate, self.threaded = int(every), bool(gate), bool(threaded)
        self.process = bool(process)
        self._ip = None  # the identifier process (process=True)
        self._points = HandOvers(estimator, margin, verify)
        self._e2 = np.zeros(self.every)  # the window's squared tracking errors
        self._r0: float | None = None  # the window's first reference
        self._r_moved = False  # and whether one since differed from it
        cap = 2 * self.every  # pairs stored, at most a window ahead of the worker
        self._pu, self._py, self._pe = np.zeros(cap), np.zeros(cap), np.zeros(cap)
        self._written = self._taken = 0  # pairs stored / fed to the identifier
        self._started = False
        self._worker: threading.Thread | None = None
        self._stop = threading.Event()
        self.waits_ = 0  # hand-over points at which the worker was not done yet
        self.late_ = 0  # points whose decision went in use after point + delay (wait=False)
        self._error: BaseException | None = None
        self._last: tuple[int, float, float, float] | None = None  # the sample to settle
        if self.delay == 0:
            # no work ahead: the point's decision goes in use at the point's own sample
            self.prepare = None  # type: ignore[assignment]

    def reset(self) -> None:
        """Fresh controller state (compiled first), the weights in use in its feedforward,
        the worker started."""
        c = self.controller
        c.warm_up()
        self._last = None
        if not self._started:  # a second reset (a retried START) keeps the identifier
            self.estimator.start_adapting(self.gate)
            self._started = True
        hand_over(c, self.estimator)
        self._u_prev = self._y_prev = 0.0
        self._applied: float | None = None
        self._next_point = self.every  # the first hand-over point (sample index)
        self._r0, self._r_moved = None, False
        self._apply_at: int | None = None  # the sample the pending decision goes in use
        self._pending = 0  # that decision (thread and inline modes)
        self._late = False  # that decision is past its sample (process, wait=False)
        if self.process:
            if self._ip is None:
                self._ip = IdentifierProcess(self._points, 2 * self.every, self.every,
                                             self.delay)
            return
        if self.threaded and self._worker is None:
            self._worker = threading.Thread(target=self._work, name="rls-identifier", daemon=True)
            self._worker.start()

    def close(self) -> None:
        """Settle the last sample (no :meth:`prepare` follows it), feed the pairs still
        stored, then end the worker (or the process: its estimator's state comes back into
        :attr:`estimator`). After a failure (the worker's error, the child killed) only
        the ending."""
        if self._error is None and (self._ip is None or self._ip.running):
            self._settle_last()
        if self._ip is not None:
            ip, self._ip = self._ip, None
            ip.close()
            return
        if self._worker is not None:
            self._catch_up()
            self._stop.set()
            self._worker.join()
            self._worker = None

    def _feed(self, upto: int) -> None:
        # the stored pairs [taken, upto) to the identifier
        self._taken = feed_ring(self.estimator, self._pu, self._py, self._pe, self._taken,
                                upto)

    def _work(self) -> None:
        try:
            while not self._stop.is_set():
                upto = self._written
                if upto > self._taken:
                    self._feed(upto)
                else:
                    time.sleep(self.POLL_S)
        except BaseException as exc:  # handed to the host at the next point
            self._error = exc

    def _catch_up(self) -> None:
        # every stored pair fed (by the worker, or here without one)
        if self._worker is None:
            self._feed(self._written)
            return
        if self._taken < self._written:
            self.waits_ += 1
            while self._taken < self._written and self._error is None:
                # a real sleep: under the host loop's SCHED_FIFO a yield (sleep(0)) keeps
                # the CPU from the worker thread, an ordinary thread
                time.sleep(WAIT_S)
        if self._error is not None:
            raise RuntimeError("the identifier's worker thread failed") from self._error

    def _apply_if_due(self, k: int, force: bool = False) -> None:
        # a point's decision into use at its point + delay (the simulation's sample)
        if self._apply_at is None or not (force or k >= self._apply_at):
            return
        if self._ip is not None and not force and not self.wait and not self._ip.decided():
            # the child is late (its CPU taken): the loop goes on with the weights in use
            # and takes the decision at the first sample it is there
            if not self._late:
                self._late = True
                self.late_ += 1
            return
        self._apply_at, self._late = None, False
        if self._ip is not None:  # the child's decision, and its weights if any
            decided = self._ip.finish_point()
            self.waits_ += self._ip.waited
            if decided:
                hand_over(self.controller, self._ip)
        elif self._pending:
            hand_over(self.controller, self.estimator)

    def applied(self, u: float) -> None:
        """The current the target applied at this sample (A): the previous sample's."""
        self._applied = u

    def step(self, k: int, r: float, y_meas: float) -> tuple[float, float]:
        """One controller sample: ``(u, y)``. With a delay, on the share :meth:`prepare`
        computed (prepared here if the caller did not); without one, the pair of sample
        ``k - 1`` is stored and a point's decision is made before the controller."""
        c = self.controller
        if self.prepare is None:
            self._apply_if_due(k)
            self._settle(k)
            u = c.step(r, y_meas)
            y = c.out[0]
            self._after(k, r, u, y)
            return u, y
        if not c.prepared:
            self.prepare(k, r)
        u = c.finish(r, y_meas)
        y = c.out[0]
        self._last = (k, r, u, y)
        return u, y

    def prepare(self, k: int, r: float) -> None:
        """After the last sample's command is out (with a delay only; None without one):
        that sample's bookkeeping (its pair, a hand-over point), a decision due at ``k``
        into use, and sample ``k``'s feedforward share. A point's decision needs the pair
        that arrives with the point's own sample, so without a delay it cannot be made
        ahead of that sample's command."""
        self._settle_last()
        self._apply_if_due(k)
        self.controller.prepare(r)

    def _settle_last(self) -> None:
        # the bookkeeping of the last sample stepped, once
        if self._last is not None:
            k, r, u, y = self._last
            self._last = None
            self._settle(k)
            self._after(k, r, u, y)

    def _settle(self, k: int) -> None:
        # the pair of sample k - 1 stored, and the hand-over point at k if it is one
        if k == 0:
            return
        u = self._u_prev
        if self._applied is not None and math.isfinite(self._applied):
            u = self._applied
        if self._ip is not None:
            self._ip.put(u, self._y_prev)
        else:
            j = self._written % self._pu.size
            self._pu[j], self._py[j] = u, self._y_prev
            self._written += 1
            if not self.threaded:
                self._feed(self._written)
        if k >= self._next_point:  # not k % every == 0: a lost datagram must not skip one
            point = self._next_point
            self._next_point = (k // self.every + 1) * self.every
            self._apply_if_due(k, force=True)  # a lost datagram skipped its sample
            # no numpy reduction in the period unless the check needs it: a cold
            # np.sum over the window took ~0.1 ms here, measured, at every point
            sq_error = float(np.sum(self._e2)) if self._points.verify is not None else 0.0
            r_moved, self._r0, self._r_moved = self._r_moved, None, False
            if self._ip is not None:  # the child decides while the loop runs on
                self._ip.start_point(sq_error, r_moved)
                self._pending = 0
            else:
                self._catch_up()
                self._pending = self._points.point(sq_error, r_moved)
            self._apply_at = point + self.delay
            self._apply_if_due(k)

    def _after(self, k: int, r: float, u: float, y: float) -> None:
        # sample k's tracking error and reference for the next point; its pair's halves
        e = r - y
        self._e2[k % self.every] = e * e
        if self._r0 is None:
            self._r0 = r
        elif r != self._r0:
            self._r_moved = True
        self._u_prev, self._y_prev, self._applied = u, y, None
