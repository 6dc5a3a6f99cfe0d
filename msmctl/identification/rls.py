"""Online Preisach identification through a known linear path by recursive (information
form) non-negative least squares on the *level* of the measurement, with optional online
refinement of the mesh around the relays that carry the weight.

Why a new identifier: :class:`~msmctl.identification.FilteredPreisachIdentifier` corrects
the weights from the measurement's *increments*. Behind the 10 Hz sensor filter an
increment is tiny next to the noise, and only the few samples right after a switch carry
any information, so it stalls far above the noise floor on the actuator (the
fig4_8_actuator report table shows it). Least squares on the level uses every sample of a
held level too, like the offline NNLS does -- but online.
"""

from __future__ import annotations

import numpy as np

from msmctl.blocks.hysteresis.preisach import grid_thresholds
from msmctl.identification.base import OnlineIdentifier
from msmctl.identification.nnls import refine_relays
from msmctl.identification.path import LinearPath
from msmctl.identification.relays import RelayIndex, _as_1d, _whole
from msmctl.identification.rls_kernels import (
    L_EVCNT,
    L_ON,
    L_ONPOS,
    L_SPOS,
    L_SUP,
    R_CD,
    R_CDS,
    R_COUNT,
    R_DC,
    R_ECAND2,
    R_EPUB2,
    R_HEAD,
    R_K,
    R_N,
    R_NCD,
    R_NCDS,
    R_NGATE,
    R_NON,
    R_NOPEN,
    R_NSUP,
    R_RIDGE,
    R_SKIP,
    R_SPUB,
    R_STEP,
    R_STHETA,
    R_YCUM,
    RMEM_SIZE,
    RLSEquations,
    RLSPath,
    RLSRelays,
    RLSScratch,
    _rls_run,
    rls_step,
)


class RecursiveNNLSIdentifier(OnlineIdentifier):
    r"""Online Preisach identification through a known path by recursive non-negative
    least squares on the measurement's level (``identifier.method: rls``).

    **Model.** :math:`y = h * (c + \sum_i w_i\gamma_i) + v` with the known path ``h``
    (normalised G, delay, sensor filter F), relays :math:`\gamma_i = \pm 1` and noise
    :math:`v`. With on-states :math:`s_i = (\gamma_i + 1)/2` this is linear in
    :math:`\theta_i = 2 w_i \ge 0` and a free offset :math:`c' = c - \sum w_i`:

    .. math:: a(q)\,y(k) = d\,c' + \sum_i \theta_i\,\phi_i(k) + a(q)\,v(k),\qquad
              \phi_i = (a\,h) * s_i,

    where :math:`a(q)` is an optional FIR pre-filter (``prefilter``, e.g. F's denominator,
    which whitens the sensor-filtered noise and shortens the path's memory) and
    :math:`d` the DC gain of :math:`a h`. Because :math:`\phi_i = d\,s_i - \delta_i` with
    :math:`\delta_i` non-zero only for the M samples after a switch of relay i, the rows
    are cheap to form from switch events (as in :func:`ident_step_filtered`).

    **Estimator.** Every ``step``-th sample adds its row to the normal equations
    :math:`R\theta = b` (no forgetting: the run's least-squares fit, like the offline
    :class:`~msmctl.identification.PreisachNNLS`, but causal); each sample then takes
    ``cd_steps`` cyclic projected coordinate-descent (Gauss-Seidel) steps on
    :math:`\tfrac12\theta^T R\theta - b^T\theta + \tfrac\rho2\|\theta\|^2`, with
    :math:`\theta_i \ge 0`. The dense part of :math:`R` (products of on-states) is
    accumulated lazily pair by pair when a relay switches, and a transient's products with
    the on-states once it is over (:func:`rls_step`), so the cost per sample is bounded
    (O(L) per switch, O(weighted relays) per coordinate step) and does not grow with the
    run; ``support_steps`` adds steps over the weighted relays only.

    **Refinement** (``refine``): a uniform mesh cannot place thresholds within the
    actuator's 0.05-0.09 A ramps. With ``refine = m`` every relay of the m-times finer
    uniform mesh is *tracked* (states only, cheap) from the start; after ``refine_after``
    samples the relays that hold more than ``refine_fraction`` of the weight are refined
    (:func:`~msmctl.identification.refine_relays`), the normal equations restart on the new
    relay set (the coarse weights are kept as its starting point) and the first M samples
    after the switch-over are not used as rows (the new relays' earlier transients were
    not recorded).

    **Assumptions.** The path is known, linear, time invariant, at rest under the first
    sample, and its impulse response decays (truncated at ``tol``); the noise has zero
    mean; the plant is a Preisach operator with non-negative weights on (or near) the mesh
    and does not change during the run (no forgetting). Relays the data never switched
    are constant columns, confounded with the offset: they keep their starting weight
    (``initial_weight``) and are counted in ``n_unswitched_``. The ridge ``ridge``
    (in rows) pulls weights the data hardly sees towards zero; it fades as rows accumulate.

    **Adapting** (:meth:`start_adapting`, :meth:`offer`, :meth:`published`; used by
    :mod:`msmctl.kinds.adaptive`): the identifier goes on learning while its model
    compensates the plant, and the weights in use change only at hand-over points. Beyond
    the above it assumes that the plant restarted at rest just before (no rows for the path's
    memory), that the closed loop's currents are not correlated with the noise of the rows
    they explain (the rows' noise is what the feedback reacts to only after the delay, so
    the whitening ``prefilter="sensor"`` keeps each row's noise out of its regressors), and
    that a better one-step-ahead prediction of the measurement's level over the last
    rows means a better model where the loop operates (the gate).

    Parameters
    ----------
    alpha, beta : array_like
        Relay thresholds (A); a uniform mesh (``Preisach.grid``) when ``refine`` is used.
    path : LinearPath
        Known linear path from the hysteresis output to the measurement.
    initial_weight : float
        Starting weight of every relay.
    offset : float or None
        Not supported other than None (the offset is estimated with the weights).
    step : int
        Every ``step``-th sample is a row of the normal equations.
    cd_steps : int
        Coordinate-descent steps per sample (each O(L)).
    ridge : float
        Ridge weight, in rows.
    prefilter : array_like or "sensor", optional
        FIR coefficients ``a_0, a_1, ...`` applied to the measurement and the regressors
        (default: none). ``"sensor"``: the path's ``noise_whitener`` (F's denominator,
        which makes the sensor noise in each row white) times a sum over the ``step``
        samples of a row (every sample's noise is in exactly one row); the path's memory
        shrinks from F's ~0.27 s to G's ~40 ms, and with it the rows' transients.
    tol : float
        Truncation of the (pre-filtered) path's impulse response (relative tail).
    refine : int or None
        Subdivisions of the online refinement (None: none).
    refine_after : int
        Samples before the refinement.
    refine_fraction : float
        Relays with more than this fraction of the total weight are refined.
    event_capacity : int
        Size of the switch-event ring (the oldest event is dropped when full).
    solve_every : int
        Every this many samples, a few exact (Lawson-Hanson) solves of the normal
        equations on the weighted relays (0: never; its cost is not bounded per sample).
    support_steps : int
        Coordinate steps per sample over the weighted relays only (and the offset), after
        the ``cd_steps`` cyclic ones over every relay.
    true_weights : array_like, optional
        Known weights on the initial mesh (``weight_error_`` once per ``partial_fit``).

    Attributes
    ----------
    weights_, offset_ : as for the other online identifiers (on :attr:`alpha`, :attr:`beta`,
        the refined relay set after the refinement)
    diff_error_ : numpy.ndarray
        The pre-filtered level's prediction error of the last row, per sample.
    refined_ : bool
        Whether the refinement has happened.
    n_rows_ : int
        Rows in the current normal equations.
    """

    def __init__(
        self,
        alpha,
        beta,
        path: LinearPath,
        initial_weight: float = 0.0,
        offset: float | None = None,
        step: int = 10,
        cd_steps: int = 2,
        ridge: float = 1.0,
        prefilter=None,
        tol: float = 1e-6,
        refine: int | None = None,
        refine_after: int = 60_000,
        refine_fraction: float = 0.01,
        event_capacity: int = 1 << 20,
        solve_every: int = 0,
        support_steps: int = 0,
        true_weights=None,
    ) -> None:
        self._init_grid(alpha, beta, initial_weight, offset, true_weights)
        self._coarse = (self.alpha.copy(), self.beta.copy())
        if offset is not None:
            raise ValueError("offset: RecursiveNNLSIdentifier estimates the offset; expected None")
        if not isinstance(path, LinearPath):
            raise ValueError("path: expected a msmctl.identification.LinearPath")
        _whole("step", step, 1)
        _whole("cd_steps", cd_steps, 0)
        _whole("refine_after", refine_after, 1)
        _whole("event_capacity", event_capacity, 1)
        if refine is not None:
            _whole("refine", refine, 1)
        if not (np.isfinite(ridge) and ridge >= 0):
            raise ValueError(f"ridge: expected a finite number >= 0, got {ridge!r}")
        if not 0 <= refine_fraction < 1:
            raise ValueError(
                f"refine_fraction: expected 0 <= fraction < 1, got {refine_fraction!r}"
            )
        if not (0 < tol < 1):
            raise ValueError(f"tol: expected 0 < tol < 1, got {tol!r}")
        self.path = path
        self.step = int(step)
        self.cd_steps = int(cd_steps)
        self.ridge = float(ridge)
        if isinstance(prefilter, str):
            if prefilter != "sensor":
                raise ValueError(
                    f"prefilter: expected 'sensor', FIR coefficients or None, got {prefilter!r}"
                )
            # whiten the sensor noise (F's denominator), then sum each row's step samples
            prefilter = np.convolve(path.noise_whitener, np.ones(self.step))
        self.prefilter = np.ones(1) if prefilter is None else _as_1d("prefilter", prefilter).copy()
        self.tol = float(tol)
        self.refine = None if refine is None else int(refine)
        self.refine_after = int(refine_after)
        self.refine_fraction = float(refine_fraction)
        self.event_capacity = int(event_capacity)
        _whole("solve_every", solve_every, 0)
        self.solve_every = int(solve_every)
        _whole("support_steps", support_steps, 0)
        self.support_steps = int(support_steps)

    # ------------------------------------------------------------------ set-up
    def _effective_response(self) -> np.ndarray:
        g = self.path.impulse_response(1e-12)
        gw = np.convolve(self.prefilter, g)
        tail = np.cumsum(np.abs(gw[::-1]))[::-1]
        keep = np.nonzero(tail > self.tol * tail[0])[0]
        m = int(keep[-1]) + 1 if keep.size else 1
        return np.ascontiguousarray(np.cumsum(gw[:m]))

    def _start(self) -> None:
        self.alpha, self.beta = self._coarse  # a new fit starts on the given mesh
        self.index_ = RelayIndex(self.alpha, self.beta)
        self._start_relays()
        if self.refine is None:
            self._tracked = self.index_
            slots = np.arange(self.index_.n, dtype=np.int64)
        else:
            thr = np.unique(np.round(np.concatenate([self.alpha, self.beta]), 9))
            lo, hi, n = float(thr[0]), float(thr[-1]), thr.size
            if n < 2 or not np.allclose(np.diff(thr), (hi - lo) / (n - 1), rtol=1e-6, atol=1e-12):
                raise ValueError("refine: expected a uniform mesh (Preisach.grid)")
            nf = (n - 1) * self.refine + 1
            self._tracked = RelayIndex(*grid_thresholds(nf, lo, hi))
            self._fine = (lo, (hi - lo) / (nf - 1), nf)
            slots = self._fine_index(self.alpha, self.beta)
            if np.any(slots < 0):  # pragma: no cover (the coarse mesh is on the fine one)
                raise ValueError("refine: the mesh is not a uniform grid")
        self.C_ = self._effective_response()
        self.refined_ = False
        Lt = self._tracked.n
        self._state_t = -np.ones(Lt)
        self._idx_t = np.zeros(Lt, dtype=np.int64)
        self._sgn_t = np.zeros(Lt)
        self.mem_ = np.zeros(RMEM_SIZE)
        self.mem_[R_DC] = float(self.C_[-1])
        self.mem_[R_RIDGE] = self.ridge * float(self.C_[-1]) ** 2
        self.mem_[R_STEP] = self.step
        self.mem_[R_NCD] = self.cd_steps
        self.mem_[R_NCDS] = self.support_steps
        self._ybuf = np.zeros(self.prefilter.size)
        self._set_active(slots, np.full(slots.size, 2.0 * self.initial_weight), 0.0)

    def _fine_index(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        # index of each (alpha, beta) in the tracked fine mesh, -1 if it is not on it
        lo, hf, nf = self._fine
        if not hasattr(self, "_table"):
            ft = self._tracked
            ia = np.rint((ft.alpha - lo) / hf).astype(np.int64)
            ib = np.rint((ft.beta - lo) / hf).astype(np.int64)
            self._table = np.full((nf, nf), -1, dtype=np.int64)
            self._table[ia, ib] = np.arange(ft.n)
        ia = np.rint((a - lo) / hf).astype(np.int64)
        ib = np.rint((b - lo) / hf).astype(np.int64)
        ok = (
            (ia >= 0)
            & (ia < nf)
            & (ib >= 0)
            & (ib < nf)
            & (np.abs(lo + ia * hf - a) < 0.25 * hf)
            & (np.abs(lo + ib * hf - b) < 0.25 * hf)
        )
        out = np.full(a.shape[0], -1, dtype=np.int64)
        out[ok] = self._table[ia[ok], ib[ok]]
        return out

    def _set_active(self, slots: np.ndarray, theta0: np.ndarray, offset0: float) -> None:
        """(Re)start the normal equations on the tracked relays ``slots``."""
        La = slots.size
        Lt = self._tracked.n
        self._slots = slots
        self._slot_of = np.full(Lt, -1, dtype=np.int64)
        self._slot_of[slots] = np.arange(La)
        self._s = np.where(self._state_t[slots] > 0, 1.0, 0.0)
        self._tau = np.zeros(La, dtype=np.int64)
        self._ysnap = np.zeros(La)
        self._oncnt = np.zeros(La)
        self._ever_a = np.zeros(La, dtype=np.int8)
        self._R = np.zeros((La + 1, La + 1))
        self._v = np.zeros(La)
        self._b = np.zeros(La + 1)
        self._theta = np.concatenate([theta0, [offset0]])
        self._prior = np.zeros(La)
        cap = int(min(self.event_capacity, La * self.C_.size))
        self._ev = (np.zeros(cap, dtype=np.int64), np.zeros(cap, dtype=np.int64), np.zeros(cap))
        self._delta = np.zeros(La)
        self._touched = np.zeros(La, dtype=np.int8)
        self._tlist = np.zeros(La, dtype=np.int64)
        self._theta_pub = np.zeros(0)  # the adaptation gate is off
        self._lists = np.full((7, La), -1, dtype=np.int64)
        self._lists[L_EVCNT] = 0
        self._E = np.zeros(La)
        m = self.mem_
        m[R_NOPEN] = 0.0
        m[R_N] = m[R_YCUM] = m[R_HEAD] = m[R_COUNT] = m[R_CD] = m[R_CDS] = 0.0
        self._rebuild_support()
        m[R_STHETA] = float(self._s @ theta0)
        self.alpha = self._tracked.alpha[slots].copy()
        self.beta = self._tracked.beta[slots].copy()
        self._publish()

    def _rebuild_support(self) -> None:
        # the lists of weighted relays (the coordinate steps' products run over them) and
        # of on-relays (the rows' and switches' products run over them)
        for row, pos, slot, members in (
            (L_SUP, L_SPOS, R_NSUP, self._theta[:-1] > 0.0),
            (L_ON, L_ONPOS, R_NON, self._s == 1.0),
        ):
            idx = np.flatnonzero(members)
            self._lists[row, :] = -1
            self._lists[pos, :] = -1
            self._lists[row, : idx.size] = idx
            self._lists[pos, idx] = np.arange(idx.size)
            self.mem_[slot] = idx.size

    def _refine_now(self) -> None:
        theta = self._theta[:-1]
        coarse_a, coarse_b = self.alpha, self.beta
        lo, hf, nf = self._fine
        a, b = refine_relays(
            coarse_a, coarse_b, 0.5 * theta, hf * self.refine, self.refine, self.refine_fraction
        )
        fi = self._fine_index(a, b)
        fi = np.unique(fi[fi >= 0])
        old = dict(zip(self._slots.tolist(), theta.tolist(), strict=True))
        theta0 = np.array([old.get(int(i), 0.0) for i in fi])
        self._set_active(fi, theta0, float(self._theta[-1]))
        self.mem_[R_SKIP] = self.mem_[R_K] + self.C_.size
        self.refined_ = True

    # ------------------------------------------------------------------ adapting
    def start_adapting(self, gate: bool = True, skip: int | None = None) -> None:
        """Go on identifying while the model compensates a plant (adaptive control).

        The plant has restarted since the last sample (a fresh control run), so the
        path's transients before now are not the model's: the next ``skip`` samples (default
        the path's memory M) add no rows. The weights in use become :meth:`published`.
        With ``gate`` each row is also predicted by the weights in use, so that
        :meth:`offer` can hand over new weights only where they predict better.

        Parameters
        ----------
        gate : bool
            Compare the adapting weights with the weights in use before handing them over.
        skip : int, optional
            Samples without rows (default: the path's memory).
        """
        if self.refine is not None and not self.refined_:
            raise ValueError(
                "start_adapting: the online refinement has not happened yet "
                "(refine_after beyond the identification phase)"
            )
        m = self.mem_
        m[R_SKIP] = m[R_K] + (self.C_.size if skip is None else int(skip))
        self._pub = self._theta.copy()
        self._theta_pub = self._pub if gate else np.zeros(0)
        m[R_SPUB] = float(self._s @ self._pub[:-1])
        m[R_EPUB2] = m[R_ECAND2] = m[R_NGATE] = 0.0
        self.offers_ = self.accepted_ = self.reverted_ = 0
        self._pub_before: np.ndarray | None = None

    def offer(self, margin: float = 0.0) -> bool:
        """A hand-over point: make the adapting weights the ones in use if they predicted
        the rows since the last offer better (their one-step-ahead level error, summed in
        squares, below ``1 - margin`` times that of the weights in use); without the gate
        always. Returns whether they were taken (:meth:`published` says what is in use)."""
        m = self.mem_
        self.offers_ += 1
        gated = self._theta_pub.shape[0] > 0
        if gated and not (m[R_NGATE] > 0 and m[R_ECAND2] < (1.0 - margin) * m[R_EPUB2]):
            m[R_EPUB2] = m[R_ECAND2] = m[R_NGATE] = 0.0
            return False
        self._pub_before = self._pub.copy()
        self._pub[:] = self._theta
        m[R_SPUB] = float(self._s @ self._pub[:-1])
        m[R_EPUB2] = m[R_ECAND2] = m[R_NGATE] = 0.0
        self.accepted_ += 1
        return True

    def revert(self) -> None:
        """Put the weights in use before the last hand-over back in use (the learning goes
        on; see :meth:`published`)."""
        if self._pub_before is None:
            return
        self._pub[:] = self._pub_before
        self._pub_before = None
        m = self.mem_
        m[R_SPUB] = float(self._s @ self._pub[:-1])
        m[R_EPUB2] = m[R_ECAND2] = m[R_NGATE] = 0.0
        self.reverted_ += 1

    def published(self) -> tuple[np.ndarray, float]:
        """The weights in use and their offset ``c`` (after :meth:`start_adapting`)."""
        w = 0.5 * self._pub[:-1]
        return w, float(self._pub[-1] + w.sum())

    def update(self, u: float, y: float) -> float:
        """One sample, as ``partial_fit`` on one sample (the same arithmetic) without its
        bookkeeping: ``weights_`` and ``diff_error_`` are not updated (see
        :meth:`published`). Returns the last row's level error."""
        if (self.refine is not None and not self.refined_) or self.solve_every:
            e, _ = self._run(np.array([float(u)]), np.array([float(y)]))
            return float(e[0])
        return rls_step(*self._kernel_arrays(), float(u), float(y))

    def update_many(self, u: np.ndarray, y: np.ndarray, e: np.ndarray) -> None:
        """:meth:`update` for each sample of ``u``, ``y`` (float64, contiguous), the level
        errors into ``e``: one kernel call (which runs without the GIL), so a thread can
        identify beside a real-time loop."""
        if (self.refine is not None and not self.refined_) or self.solve_every:
            e[:] = self._run(u, y)[0]
            return
        self._kernel_chunk(u, y, e)

    # ------------------------------------------------------------------ running
    def _kernel(self, u: np.ndarray, y: np.ndarray, e: np.ndarray) -> None:
        # the per-sample kernel in chunks that end where a support solve is due
        k = 0
        while k < u.shape[0]:
            if self.solve_every:
                k_abs = int(self.mem_[R_K])
                n = min(u.shape[0] - k, self.solve_every - k_abs % self.solve_every)
            else:
                n = u.shape[0] - k
            self._kernel_chunk(u[k : k + n], y[k : k + n], e[k : k + n])
            k += n
            if self.solve_every and int(self.mem_[R_K]) % self.solve_every == 0:
                self._support_solve()

    def _kernel_chunk(self, u: np.ndarray, y: np.ndarray, e: np.ndarray) -> None:
        _rls_run(*self._kernel_arrays(), u, y, e)

    def _kernel_arrays(self) -> tuple[RLSRelays, RLSEquations, RLSPath, RLSScratch, np.ndarray]:
        # the arrays of rls_step, grouped as it takes them (shared, mutable)
        return (
            RLSRelays(
                *self._tracked.arrays(), self._state_t, self._idx_t, self._sgn_t, self._slot_of
            ),
            RLSEquations(
                self._s,
                self._tau,
                self._ysnap,
                self._oncnt,
                self._ever_a,
                self._R,
                self._v,
                self._b,
                self._theta,
                self._prior,
            ),
            RLSPath(*self._ev, self.C_, self.prefilter, self._ybuf),
            RLSScratch(
                self._delta, self._touched, self._tlist, self._lists, self._E, self._theta_pub
            ),
            self.mem_,
        )

    def _run(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = np.empty(u.shape[0])
        k0 = int(self.mem_[R_K])
        cut = 0
        if self.refine is not None and not self.refined_:
            cut = min(max(self.refine_after - k0, 0), u.shape[0])
            self._kernel(u[:cut], y[:cut], e[:cut])
            if k0 + cut >= self.refine_after:
                self._refine_now()
        self._kernel(u[cut:], y[cut:], e[cut:])
        self._publish()
        werr = np.zeros(0)
        if self.true_weights is not None:
            tw = self.true_weights
            if tw.size == self.weights_.size:
                werr = np.array([float(np.linalg.norm(self.weights_ - tw))])
            else:
                werr = np.array([np.nan])
        return e, werr

    def _publish(self) -> None:
        # the estimator's public view: weights on the active relays, offset c
        if self.index_.n != self.alpha.size or not np.array_equal(self.index_.alpha, self.alpha):
            self.index_ = RelayIndex(self.alpha, self.beta)
        w = 0.5 * self._theta[:-1]
        self.weights_ = w
        self._offset = float(self._theta[-1] + w.sum())
        self._ever = self._ever_a
        self.state_ = np.where(self._s > 0, 1.0, -1.0)

    @property
    def offset_(self) -> float:
        """Model offset ``c`` (units of ``y``)."""
        return self._offset

    @property
    def n_rows_(self) -> int:
        """Rows in the current normal equations."""
        return int(self.mem_[R_N])

    def normal_equations(self, cols=None) -> tuple[np.ndarray, np.ndarray]:
        """The current normal equations ``(R, b)`` of ``theta`` (the active relays' doubled
        weights, then the offset ``c'``), with the lazily held products brought up to date;
        restricted to the indices ``cols`` of ``theta`` (default: all)."""
        m = self.mem_
        N = int(m[R_N])
        dc = float(m[R_DC])
        La = self._s.size
        cols = np.arange(La + 1) if cols is None else np.asarray(cols, dtype=np.int64)
        rel = cols[cols < La]
        R = self._R[np.ix_(cols, cols)].copy()
        nq = rel.size
        R[:nq, :nq] += R[:nq, :nq].T.copy()  # R_true = Q + Q^T
        s, tau = self._s[rel], self._tau[rel]
        on = s == 1.0
        t0 = np.maximum(tau[:, None], tau[None, :])
        nr = rel.size
        R[:nr, :nr] += dc * dc * np.where(on[:, None] & on[None, :], N - t0, 0.0)
        E = self._E[rel]  # the open transients' held products with the on-states
        R[:nr, :nr] -= dc * (E[:, None] * s[None, :] + s[:, None] * E[None, :])
        b = self._b[cols].copy()
        b[:nr] += dc * s * (m[R_YCUM] - self._ysnap[rel])
        if nr < cols.size:  # the offset is last
            R[nr, :nr] = self._R[La, rel] + dc * dc * (self._oncnt[rel] + s * (N - tau))
            R[:nr, nr] = R[nr, :nr]
            R[nr, nr] = dc * dc * N
            b[nr] = dc * m[R_YCUM]
        return R, b

    def _support_solve(self, iterations: int = 3) -> None:
        """Lawson-Hanson steps on the weighted relays: solve the normal equations on the
        support exactly (a few hundred columns), keeping every weight >= 0."""
        if self.mem_[R_N] < 2:
            return
        La = self._s.size
        th = self._theta
        ridge = float(self.mem_[R_RIDGE])
        for _ in range(iterations):
            sup = np.concatenate([np.flatnonzero(th[:La] > 0.0), [La]])
            R, b = self.normal_equations(sup)
            R[np.arange(sup.size - 1), np.arange(sup.size - 1)] += ridge
            try:
                x = np.linalg.solve(R, b)
            except np.linalg.LinAlgError:
                return
            cur = th[sup]
            neg = np.flatnonzero(x[:-1] < 0.0)
            if neg.size == 0:
                th[sup] = x
                break
            # step towards x until the first weight reaches 0, drop it, repeat
            d = cur[neg] - x[neg]
            frac = float(np.min(np.where(d > 0, cur[neg] / np.where(d > 0, d, 1.0), 1.0)))
            new = cur + frac * (x - cur)
            new[:-1] = np.maximum(new[:-1], 0.0)
            new[neg[np.argmin(np.where(d > 0, cur[neg] / np.where(d > 0, d, 1.0), 1.0))]] = 0.0
            th[sup] = new
        self.mem_[R_STHETA] = float(self._s @ th[:La])
        self._v[:] = self._R[:La, :La].T @ th[:La]
        self._rebuild_support()
