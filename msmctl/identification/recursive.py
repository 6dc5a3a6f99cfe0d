"""Identification of hysteresis models: online recursive Preisach, offline NNLS and KP fits.

Three estimators, all with the estimator habit (settings in ``__init__``, ``fit(u, y)``
returns ``self``, fitted attributes end in ``_``):

* :class:`RecursivePreisachIdentifier` -- the direct recursive algorithm of thesis
  section 4.1 (eqs. 4.1-4.6) on the hysteresis output itself; per-sample cost proportional
  to the number of relays that switch.
* :class:`FilteredPreisachIdentifier` -- the same idea when the measurement is seen through
  a known linear path ``h = F * G_n * delay`` (section 4.3): the relay regressors are
  filtered through ``h`` exactly like the data, so filter lag cannot desynchronise model
  and measurement (the cause of the thesis's failure, Fig. 4.9).
* :class:`PreisachNNLS` and :class:`KPFit` -- offline least squares on a recorded
  excitation, optionally through the same linear path (a Hammerstein structure).

Relay rule (identical to :func:`msmctl.blocks.hysteresis._kernels.relay_step`): ``x <= beta``
gives -1, else ``x >= alpha`` gives +1, else the state is kept.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.identifier import (
    M_FIXOFF,
    M_GAIN,
    M_NSW,
    M_OFFGAIN,
    M_OFFSET,
    MEM_SIZE,
    ident_step,
    switch_relays,
)
from msmctl.blocks.lti import lti_step_rows
from msmctl.identification.base import OnlineIdentifier
from msmctl.identification.path import LinearPath
from msmctl.identification.relays import _whole

# ---------------------------------------------------------------------------------------
# online recursive identification (thesis section 4.1)
# ---------------------------------------------------------------------------------------


@njit
def _ident_run(
    alpha,
    beta,
    order_a,
    a_sorted,
    order_b,
    b_sorted,
    state,
    w,
    mem,
    idx,
    sgn,
    wold,
    u,
    y,
    w_true,
    werr_sq,
    e_out,
    werr_out,
    ever,
):
    track = w_true.shape[0] > 0
    for k in range(u.shape[0]):
        e = ident_step(
            alpha,
            beta,
            order_a,
            a_sorted,
            order_b,
            b_sorted,
            state,
            w,
            mem,
            idx,
            sgn,
            wold,
            u[k],
            y[k],
        )
        e_out[k] = e
        for j in range(int(mem[M_NSW])):
            ever[idx[j]] = 1
        if track:
            for j in range(int(mem[M_NSW])):
                i = idx[j]
                d_old = wold[j] - w_true[i]
                d_new = w[i] - w_true[i]
                werr_sq[0] += d_new * d_new - d_old * d_old
            werr_out[k] = np.sqrt(max(werr_sq[0], 0.0))


class RecursivePreisachIdentifier(OnlineIdentifier):
    r"""Direct recursive Preisach identification (thesis eqs. 4.1-4.6).

    The identified model is :math:`\hat y(k) = c + \sum_i \hat\mu_i \gamma_i(k)` with
    relays :math:`\gamma_i \in \{-1, +1\}`, in the units of the measurement ``y`` (metres
    for the actuator).

    **Derivation of the correction.** From eq. 4.1, :math:`y = \sum_{P^+}\mu_i -
    \sum_{P^-}\mu_j`; a relay that switches from -1 to +1 (set :math:`S^+(k)`) moves the
    output by :math:`+2\mu_i`, one that switches off (:math:`S^-(k)`) by :math:`-2\mu_i`.
    Hence the differential output error

    .. math:: e(k) = y(k)-y(k-1) - (\hat y(k)-\hat y(k-1))
              = 2\sum_{S^+}(\mu_i-\hat\mu_i) - 2\sum_{S^-}(\mu_i-\hat\mu_i)

    (eq. 4.2 with the factor 2 the eq. 4.1 convention implies; the offset cancels). We
    correct only the :math:`A(k) = |S^+(k) \cup S^-(k)|` switched relays, each by the same
    amount :math:`r` with the sign of its switch, :math:`\hat\mu_i \leftarrow \hat\mu_i +
    \sigma_i r` (:math:`\sigma_i = \pm 1`), and ask that the corrected model reproduces
    the observed increment: the predicted increment grows by
    :math:`\sum 2\sigma_i\cdot\sigma_i r = 2 A r`, so :math:`2 A r = e` gives

    .. math:: r(k) = \frac{e(k)}{2 A(k)}.

    This is the minimum-norm (Kaczmarz / NLMS with unit step) correction for the regressor
    :math:`2\sigma_i` on the switched relays; ``gain`` < 1 damps it for noisy data.
    Eq. 4.4-4.6 of the thesis write :math:`e/A` and a factor
    :math:`s(k) = 0.5|\cdot|`; the 1/2 above is the same scale.

    Switched relays are found from the input's move by range scans over sorted thresholds
    (:func:`switch_relays`), so each sample costs O(log L + A(k)), not O(L).

    Parameters
    ----------
    alpha, beta : array_like
        Relay thresholds (A), e.g. ``Preisach.grid(35, ...)`` (630 relays).
    initial_weight : float
        Initial weight of every relay (thesis: 1e-9).
    offset : float or None
        Known output offset ``c``; None estimates it online by exponential averaging of
        ``y - sum w_i gamma_i`` with ``offset_gain``.
    gain : float
        Step size in (0, 1]; 1 is the thesis's algorithm.
    offset_gain : float
        Per-sample gain of the offset estimate.
    true_weights : array_like, optional
        Known weights (simulation); enables the ``weight_error_`` history.

    Attributes
    ----------
    weights_ : numpy.ndarray
        Identified weights (units of ``y``).
    offset_ : float
        Identified offset.
    diff_error_ : numpy.ndarray
        e(k) of every sample seen (concatenated over ``partial_fit`` calls).
    weight_error_ : numpy.ndarray or None
        ``||w_hat(k) - w||_2`` per sample, if ``true_weights`` was given.
    switched_ : numpy.ndarray
        Boolean per relay: switched at least once (only those are identified).
    n_unswitched_ : int
    """

    def __init__(
        self,
        alpha,
        beta,
        initial_weight: float = 1e-9,
        offset: float | None = None,
        gain: float = 1.0,
        offset_gain: float = 1e-3,
        true_weights=None,
    ) -> None:
        self._init_grid(alpha, beta, initial_weight, offset, true_weights)
        if not (0.0 < gain <= 2.0):
            raise ValueError(f"gain: expected 0 < gain <= 2, got {gain!r}")
        if not (0.0 <= offset_gain <= 1.0):
            raise ValueError(f"offset_gain: expected 0 <= offset_gain <= 1, got {offset_gain!r}")
        self.gain = float(gain)
        self.offset_gain = float(offset_gain)

    @classmethod
    def from_model(cls, model, **kwargs) -> RecursivePreisachIdentifier:
        """Identifier over the grid of a Preisach model (its thresholds, not its weights)."""
        return cls(model.alpha, model.beta, **kwargs)

    def _start(self) -> None:
        self._start_relays()
        L = self.n_relays
        self.mem_ = np.zeros(MEM_SIZE)
        self.mem_[M_GAIN] = self.gain
        self.mem_[M_OFFGAIN] = self.offset_gain
        if self.offset is not None:
            self.mem_[M_FIXOFF] = 1.0
            self.mem_[M_OFFSET] = float(self.offset)
        self._wold = np.zeros(L)
        self._werr_sq = np.zeros(1)
        if self.true_weights is not None:
            d = self.weights_ - self.true_weights
            self._werr_sq[0] = float(d @ d)

    def _run(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = np.empty(u.shape[0])
        werr = np.empty(u.shape[0] if self.true_weights is not None else 0)
        wt = self.true_weights if self.true_weights is not None else np.zeros(0)
        _ident_run(
            *self.index_.arrays(),
            self.state_,
            self.weights_,
            self.mem_,
            self._idx,
            self._sgn,
            self._wold,
            u,
            y,
            wt,
            self._werr_sq,
            e,
            werr,
            self._ever,
        )
        return e, werr

    @property
    def offset_(self) -> float:
        """Identified offset ``c`` (output units)."""
        return float(self.mem_[M_OFFSET])

    def kernel_arrays(self) -> dict[str, np.ndarray]:
        """The arrays :func:`ident_step` takes, for a closed-loop kernel (shared, mutable)."""
        if not hasattr(self, "weights_"):
            self._start()
        a = self.index_
        return {
            "alpha": a.alpha,
            "beta": a.beta,
            "order_a": a.order_a,
            "a_sorted": a.a_sorted,
            "order_b": a.order_b,
            "b_sorted": a.b_sorted,
            "state": self.state_,
            "w": self.weights_,
            "mem": self.mem_,
            "idx": self._idx,
            "sgn": self._sgn,
            "wold": self._wold,
        }


# ---------------------------------------------------------------------------------------
# online identification through a known linear path (section 4.3, done right)
# ---------------------------------------------------------------------------------------

#: scalar memory layout of the filtered identifier
(
    F_UPREV,
    F_YPREV,
    F_STARTED,
    F_K,
    F_HEAD,
    F_COUNT,
    F_GAIN,
    F_EPS,
    F_OFFSET,
    F_OFFGAIN,
    F_FIXOFF,
    F_SHAT,
    F_NTOUCH,
    F_DPOS,
    F_NSW,
    F_DC,
    F_SH0,
) = range(17)
FMEM_SIZE = 17


class FilteredRelays(NamedTuple):
    """The mesh of :func:`ident_step_filtered`: thresholds and their sorted copies
    (:meth:`~msmctl.identification.relays.RelayIndex.arrays`), the relay states, the
    weights and the switch scan's outputs ``idx``/``sgn``."""

    alpha: np.ndarray
    beta: np.ndarray
    order_a: np.ndarray
    a_sorted: np.ndarray
    order_b: np.ndarray
    b_sorted: np.ndarray
    state: np.ndarray
    w: np.ndarray
    idx: np.ndarray
    sgn: np.ndarray


class FilteredEvents(NamedTuple):
    """The path's impulse response ``g`` and the ring of switch events (relay, sample,
    sign) within its length, with the per-sample regressor increments ``dphi`` of the
    relays in ``tlist`` (``touched`` marks them)."""

    g: np.ndarray
    ev_rel: np.ndarray
    ev_t: np.ndarray
    ev_s: np.ndarray
    dphi: np.ndarray
    touched: np.ndarray
    tlist: np.ndarray


class FilteredPath(NamedTuple):
    """The path's state space ``A, B, C, D`` with its state rows ``px``/``pxn``, the
    one-sample input and output ``pv``/``py`` of :func:`~msmctl.blocks.lti.lti_step_rows`
    and the delay line ``dbuf``, for the offset's filtered model level."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    px: np.ndarray
    pxn: np.ndarray
    pv: np.ndarray
    py: np.ndarray
    dbuf: np.ndarray


@njit(inline="always")
def _filtered_start(rel, path, mem, u, y):
    # the first sample: every relay's state from scratch, the path at rest under the model
    switch_relays(
        rel.alpha,
        rel.beta,
        rel.order_a,
        rel.a_sorted,
        rel.order_b,
        rel.b_sorted,
        rel.state,
        u,
        u,
        True,
        rel.idx,
        rel.sgn,
    )
    w, state, px, dbuf = rel.w, rel.state, path.px, path.dbuf
    sh = 0.0
    for i in range(w.shape[0]):
        sh += w[i] * state[i]
    mem[F_SHAT] = sh
    # the path rests under the first model output: filter sh - sh0, add dc * sh0
    mem[F_SH0] = sh
    for i in range(px.shape[1]):
        px[0, i] = 0.0
    for i in range(dbuf.shape[0]):
        dbuf[i] = 0.0
    if mem[F_FIXOFF] == 0.0:
        mem[F_OFFSET] = y - mem[F_DC] * sh
    mem[F_UPREV] = u
    mem[F_YPREV] = y
    mem[F_STARTED] = 1.0
    mem[F_K] = 1.0
    mem[F_NSW] = 0.0


@njit(inline="always")
def _filtered_events(rel, ev, n, k, head, count, sh):
    # record the n switches of this sample in the event ring and expire the events older
    # than the impulse response; returns (head, count, model level)
    idx, sgn, w = rel.idx, rel.sgn, rel.w
    ev_rel, ev_t, ev_s = ev.ev_rel, ev.ev_t, ev.ev_s
    M = ev.g.shape[0]
    cap = ev_rel.shape[0]
    for j in range(n):
        i = idx[j]
        sh += 2.0 * sgn[j] * w[i]
        if count == cap:  # full: drop the oldest (only when cap < L * M)
            head += 1
            if head == cap:
                head = 0
            count -= 1
        pos = head + count
        if pos >= cap:
            pos -= cap
        ev_rel[pos] = i
        ev_t[pos] = k
        ev_s[pos] = sgn[j]
        count += 1
    while count > 0 and k - ev_t[head] >= M:
        head += 1
        if head == cap:
            head = 0
        count -= 1
    return head, count, sh


@njit(inline="always")
def _filtered_correct(rel, ev, mem, k, head, count, sh, y):
    # accumulate the regressor increments of the relays with events in the window and
    # take the NLMS step; returns (e_f, number of relays touched, model level)
    w, state = rel.w, rel.state
    g, ev_rel, ev_t, ev_s = ev.g, ev.ev_rel, ev.ev_t, ev.ev_s
    dphi, touched, tlist = ev.dphi, ev.touched, ev.tlist
    cap = ev_rel.shape[0]
    nt = 0
    pos = head
    for _ in range(count):
        c = 2.0 * ev_s[pos] * g[k - ev_t[pos]]
        r = ev_rel[pos]
        if touched[r] == 0:
            touched[r] = 1
            tlist[nt] = r
            nt += 1
            dphi[r] = 0.0
        dphi[r] += c
        pos += 1
        if pos == cap:
            pos = 0
    dyhat = 0.0
    nrm = 0.0
    for j in range(nt):
        r = tlist[j]
        dyhat += w[r] * dphi[r]
        nrm += dphi[r] * dphi[r]
    e = (y - mem[F_YPREV]) - dyhat
    if nrm > 0.0:
        step = mem[F_GAIN] * e / (mem[F_EPS] + nrm)
        for j in range(nt):
            r = tlist[j]
            dw = step * dphi[r]
            w[r] += dw
            sh += dw * state[r]
    for j in range(nt):
        touched[tlist[j]] = 0
    return e, nt, sh


@njit(inline="always")
def _filtered_level(path, mem, sh):
    # the model level filtered through the path (its state space and delay): what the
    # offset estimate compares the measurement with
    vin = sh - mem[F_SH0]
    dbuf = path.dbuf
    nd = dbuf.shape[0]
    if nd > 0:
        p = int(mem[F_DPOS])
        tmp = dbuf[p]
        dbuf[p] = vin
        p += 1
        if p == nd:
            p = 0
        mem[F_DPOS] = p
        vin = tmp
    path.pv[0] = vin
    path.py[0] = mem[F_DC] * mem[F_SH0]
    lti_step_rows(path.A, path.B, path.C, path.D, path.px, path.pxn, path.pv, path.py)
    return path.py[0]


@njit
def ident_step_filtered(rel, ev, path, mem, u, y):
    """One sample of the recursive identifier through a known linear path; returns e_f(k).

    The measurement is ``y = h * (c + sum w_i gamma_i) + noise`` with ``h`` the path (impulse
    response ``ev.g``, length M). Each relay's filtered regressor ``phi_i = h * gamma_i``
    has increments ``dphi_i(k) = sum_s 2 sigma_s g(k - t_s)`` over its switches ``(t_s,
    sigma_s)`` within the last M samples, so only relays switched within the window have a
    non-zero regressor increment. Events ``(relay, time, sign)`` live in a chronological
    ring buffer (``ev.ev_*``); per sample the cost is the number of events in the window.

    Update (NLMS on the differential error with filtered regressors):
    ``e_f = y(k) - y(k-1) - sum_i w_i dphi_i(k)``, ``w_i += gain e_f dphi_i / (eps +
    ||dphi||^2)``. The offset is tracked on the level, with the model output filtered
    through the path's state space (``path``).

    Parameters
    ----------
    rel, ev, path : FilteredRelays, FilteredEvents, FilteredPath
        The identifier's arrays, updated in place.
    mem : numpy.ndarray
        Its scalar memory (``F_*``).
    u, y : float
        The sample's input and measurement.
    """
    if mem[F_STARTED] == 0.0:
        _filtered_start(rel, path, mem, u, y)
        return 0.0
    k = int(mem[F_K])
    n = switch_relays(
        rel.alpha,
        rel.beta,
        rel.order_a,
        rel.a_sorted,
        rel.order_b,
        rel.b_sorted,
        rel.state,
        mem[F_UPREV],
        u,
        False,
        rel.idx,
        rel.sgn,
    )
    head, count, sh = _filtered_events(
        rel, ev, n, k, int(mem[F_HEAD]), int(mem[F_COUNT]), mem[F_SHAT]
    )
    e, nt, sh = _filtered_correct(rel, ev, mem, k, head, count, sh, y)
    mem[F_SHAT] = sh
    yf = _filtered_level(path, mem, sh)
    if mem[F_FIXOFF] == 0.0 and k > ev.g.shape[0]:
        mem[F_OFFSET] += mem[F_OFFGAIN] * (y - yf - mem[F_OFFSET])
    mem[F_HEAD] = head
    mem[F_COUNT] = count
    mem[F_NTOUCH] = nt
    mem[F_NSW] = n
    mem[F_UPREV] = u
    mem[F_YPREV] = y
    mem[F_K] = k + 1
    return e


@njit
def _ident_run_filtered(rel, ev, path, mem, u, y, w_true, e_out, werr_out, werr_every, ever):
    track = w_true.shape[0] > 0
    w, idx = rel.w, rel.idx
    for k in range(u.shape[0]):
        e_out[k] = ident_step_filtered(rel, ev, path, mem, u[k], y[k])
        for j in range(int(mem[F_NSW])):
            ever[idx[j]] = 1
        if track:
            if k % werr_every == 0:
                s = 0.0
                for i in range(w.shape[0]):
                    d = w[i] - w_true[i]
                    s += d * d
                werr_out[k // werr_every] = np.sqrt(s)


class FilteredPreisachIdentifier(OnlineIdentifier):
    r"""Online Preisach identification when ``y`` is measured through a known linear path.

    The model is :math:`\hat y_f = h * (c + \sum_i \mu_i\gamma_i) = c\,h(1) + \sum_i \mu_i
    \phi_i` with :math:`\phi_i = h * \gamma_i`: linear in :math:`\mu`, with the relay states
    filtered through the *same* path (normalised G, delay, sensor filter F) as the data.
    The thesis (section 4.3, Fig. 4.9) compared filtered data with an unfiltered model, so
    the switching instants of model and data did not line up and only the loop's shape,
    not its amplitude, was learnt. Here the NLMS step

    .. math:: \mu_i \leftarrow \mu_i + g\,\frac{e_f(k)\,\Delta\phi_i(k)}
              {\varepsilon + \|\Delta\phi(k)\|^2},\quad
              e_f(k) = \Delta y(k) - \sum_i \mu_i \Delta\phi_i(k)

    uses the filtered regressor increments, non-zero only for relays that switched within
    the impulse response's length M (see :func:`ident_step_filtered`).

    Parameters
    ----------
    alpha, beta : array_like
        Relay thresholds (A).
    path : LinearPath
        Linear path from hysteresis output to measurement (unit DC gain expected).
    initial_weight, offset, true_weights
        As in :class:`RecursivePreisachIdentifier`.
    gain : float
        NLMS step in (0, 2).
    eps : float
        Regularisation of the normalisation, relative to ``(2 max|g|)^2``.
    offset_gain : float
        Per-sample gain of the offset estimate.
    tol : float
        Truncation of the impulse response (relative tail).
    werr_every : int
        Record the weight error every this many samples (it costs O(L)).
    """

    def __init__(
        self,
        alpha,
        beta,
        path: LinearPath,
        initial_weight: float = 1e-9,
        offset: float | None = None,
        gain: float = 0.5,
        eps: float = 1e-3,
        offset_gain: float = 1e-3,
        tol: float = 1e-7,
        true_weights=None,
        werr_every: int = 20,
    ) -> None:
        self._init_grid(alpha, beta, initial_weight, offset, true_weights)
        if not isinstance(path, LinearPath):
            raise ValueError("path: expected a msmctl.identification.LinearPath")
        if not (0.0 < gain < 2.0):
            raise ValueError(f"gain: expected 0 < gain < 2, got {gain!r}")
        if not (eps >= 0.0):
            raise ValueError(f"eps: expected eps >= 0, got {eps!r}")
        _whole("werr_every", werr_every, 1)
        self.path = path
        self.gain = float(gain)
        self.eps = float(eps)
        self.offset_gain = float(offset_gain)
        self.tol = float(tol)
        self.werr_every = int(werr_every)

    def _start(self) -> None:
        self._start_relays()
        L = self.n_relays
        self.g_ = self.path.impulse_response(self.tol)
        M = self.g_.shape[0]
        self.mem_ = np.zeros(FMEM_SIZE)
        self.mem_[F_GAIN] = self.gain
        self.mem_[F_EPS] = self.eps * (2.0 * float(np.max(np.abs(self.g_)))) ** 2
        self.mem_[F_OFFGAIN] = self.offset_gain
        if self.offset is not None:
            self.mem_[F_FIXOFF] = 1.0
            self.mem_[F_OFFSET] = float(self.offset)
        cap = L * M
        self._ev = (np.zeros(cap, dtype=np.int64), np.zeros(cap, dtype=np.int64), np.zeros(cap))
        self._dphi = np.zeros(L)
        self._touched = np.zeros(L, dtype=np.int8)
        self._tlist = np.zeros(L, dtype=np.int64)
        n = self.path.order
        self._px = np.zeros((1, n))  # one state row (lti_step_row)
        self._pxn = np.zeros(n)
        self._pv, self._py = np.zeros(1), np.zeros(1)  # lti_step_rows' input and output
        self._dbuf = np.zeros(self.path.delay)
        self.mem_[F_DC] = self.path.dc_gain()

    def _run(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = np.empty(u.shape[0])
        wt = self.true_weights if self.true_weights is not None else np.zeros(0)
        nrec = (u.shape[0] + self.werr_every - 1) // self.werr_every if wt.size else 0
        werr = np.empty(nrec)
        p = self.path
        rel = FilteredRelays(
            *self.index_.arrays(), self.state_, self.weights_, self._idx, self._sgn
        )
        ev = FilteredEvents(self.g_, *self._ev, self._dphi, self._touched, self._tlist)
        path = FilteredPath(p.A, p.B, p.C, p.D, self._px, self._pxn, self._pv, self._py, self._dbuf)
        _ident_run_filtered(
            rel, ev, path, self.mem_, u, y, wt, e, werr, self.werr_every, self._ever
        )
        return e, werr

    @property
    def offset_(self) -> float:
        """Model offset ``c`` before the path (the level offset divided by the DC gain)."""
        return float(self.mem_[F_OFFSET]) / float(self.mem_[F_DC])
