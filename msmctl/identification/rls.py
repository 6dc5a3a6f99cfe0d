"""Online Preisach identification through a known linear path by recursive (information
form) non-negative least squares on the *level* of the measurement, with optional online
refinement of the mesh around the relays that carry the weight.

Why a new identifier: :class:`~msmctl.identification.FilteredPreisachIdentifier` corrects
the weights from the measurement's *increments*. Behind the 10 Hz sensor filter an
increment is tiny next to the noise, and only the few samples right after a switch carry
any information, so it stalls at ~23 um on the actuator (fig4_8). Least squares on the
level uses every sample of a held level too, like the offline NNLS does -- but online.
"""

from __future__ import annotations

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.hysteresis.preisach import grid_thresholds
from msmctl.identification.base import OnlineIdentifier
from msmctl.identification.nnls import refine_relays
from msmctl.identification.path import LinearPath
from msmctl.identification.relays import RelayIndex, _as_1d, _whole, switch_relays

#: layout of the scalar memory ``mem`` of :func:`rls_step`
(R_K, R_N, R_YCUM, R_HEAD, R_COUNT, R_STARTED, R_UPREV, R_CD, R_DC, R_RIDGE, R_STEP,
 R_SKIP, R_NCD, R_YPOS, R_STHETA, R_ELAST, R_SPUB, R_EPUB2, R_ECAND2, R_NGATE, R_NSUP,
 R_CDS, R_NCDS, R_NON, R_NOPEN) = range(25)
RMEM_SIZE = 25
#: rows of the integer lists of :func:`rls_step`: the weighted relays and their places,
#: the on-relays and their places, the relays with switch events within the path's memory
#: ("open") and their places (-1: not in the list), and each relay's number of such events
L_SUP, L_SPOS, L_ON, L_ONPOS, L_OPEN, L_OPENPOS, L_EVCNT = range(7)


@njit(inline="always")
def _flush(sl, s, tau, ysnap, oncnt, R, v, theta, b, N, ycum, dc, lists, mem):
    # relay ``sl`` is about to change state: bring its lazily accumulated products with
    # every other on-relay (the list lists[L_ON]) up to row N (the rows since the later of
    # the two last changes). R[:L, :L] holds Q with R_true = Q + Q^T, written by rows only
    # (contiguous), and v = Q^T theta is kept up to date alongside
    if s[sl] == 1.0:
        dc2 = dc * dc
        ts = tau[sl]
        th = theta[sl]
        for q in range(int(mem[R_NON])):
            i = lists[L_ON, q]
            t0 = ts if ts > tau[i] else tau[i]
            cnt = N - t0
            if cnt > 0:
                c = dc2 * cnt
                if i == sl:
                    c *= 0.5
                R[sl, i] += c
                if th != 0.0:  # (v moves only with a weighted relay's row)
                    v[i] += th * c
        oncnt[sl] += N - ts
        b[sl] += dc * (ycum - ysnap[sl])


@njit(inline="always")
def _list_set(lists, row, posrow, mem, slot, j, member):
    # add relay j to (member) or remove it from the list lists[row] (count mem[slot]),
    # lists[posrow] holding each relay's place (-1: not in it)
    n = int(mem[slot])
    if member:
        if lists[posrow, j] < 0:
            lists[posrow, j] = n
            lists[row, n] = j
            mem[slot] = n + 1
    elif lists[posrow, j] >= 0:
        p = lists[posrow, j]
        last = lists[row, n - 1]
        lists[row, p] = last
        lists[posrow, last] = p
        lists[posrow, j] = -1
        mem[slot] = n - 1


@njit(inline="always")
def _drop_event(j, dc, R, v, theta, E, lists, mem):
    # an event of relay j left the path's memory; with its last one its transient is over,
    # and the products of its transient with the on-states, held in E[j] meanwhile, are
    # written (see rls_step)
    lists[L_EVCNT, j] -= 1
    if lists[L_EVCNT, j] > 0:
        return
    e = E[j]
    if e != 0.0:
        c = dc * e
        thj = theta[j]
        non = int(mem[R_NON])
        if thj != 0.0:
            for q in range(non):
                i = lists[L_ON, q]
                R[j, i] -= c
                v[i] -= thj * c
        else:
            for q in range(non):
                R[j, lists[L_ON, q]] -= c
    E[j] = 0.0
    _list_set(lists, L_OPEN, L_OPENPOS, mem, R_NOPEN, j, False)


@njit(inline="always")
def _coordinate(j, off, s, tau, ysnap, oncnt, ever, R, v, b, theta, prior, lists, E, mem,
                N, ycum, dc, ridge):
    # one projected coordinate step on theta_j (the offset when j == off); lists[L_SUP]
    # holds the relays with theta > 0, so the products with theta run over them only
    dc2 = dc * dc
    ns = int(mem[R_NSUP])
    if j == off:
        acc = dc2 * N * theta[off]
        for q in range(ns):
            i = lists[L_SUP, q]
            acc += (dc2 * (oncnt[i] + s[i] * (N - tau[i])) + R[off, i]) * theta[i]
        theta[off] -= (acc - dc * ycum) / (dc2 * N)
        return
    if ever[j] == 0:
        return  # a constant column: confounded with the offset
    sj = s[j]
    tj = tau[j]
    ej = dc * E[j]
    acc = v[j]
    # the held products: dense dc^2 s_j s_i over the rows since both last changed, and
    # -dc (E_j s_i + E_i s_j) of the open transients
    if sj == 1.0:
        for q in range(ns):
            i = lists[L_SUP, q]
            r = R[j, i] - ej * s[i] - dc * E[i]
            if s[i] == 1.0:
                t0 = tj if tj > tau[i] else tau[i]
                r += dc2 * (N - t0)
            acc += r * theta[i]
    else:
        for q in range(ns):
            i = lists[L_SUP, q]
            acc += (R[j, i] - ej * s[i]) * theta[i]
    acc += (dc2 * (oncnt[j] + sj * (N - tj)) + R[off, j]) * theta[off]
    beff = b[j] + dc * sj * (ycum - ysnap[j])
    h = 2.0 * R[j, j] + sj * (dc2 * (N - tj) - 2.0 * ej)
    if h <= 0.0:
        return
    old = theta[j]
    grad = acc - beff + ridge * (old - prior[j])
    new = old - grad / (h + ridge)
    if new < 0.0:
        new = 0.0
    dth = new - old
    if dth != 0.0:
        mem[R_STHETA] += sj * dth
        theta[j] = new
        if old == 0.0 or new == 0.0:  # joins or leaves the weighted relays
            _list_set(lists, L_SUP, L_SPOS, mem, R_NSUP, j, new > 0.0)
        La = v.shape[0]
        for i in range(La):
            v[i] += dth * R[j, i]


@njit
def rls_step(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, idx, sgn, slot_of,
             s, tau, ysnap, oncnt, ever, R, v, b, theta, prior, ev_slot, ev_t, ev_d, C,
             apre, ybuf, delta, touched, tlist, lists, E, theta_pub, mem, u, y):
    """One sample of the recursive NNLS identifier; returns the last row's level error.

    Model (see :class:`RecursiveNNLSIdentifier`): ``a(q) y(k) = dc c' + sum_j theta_j
    phi_j(k) + noise`` with ``phi_j = (a h) * s_j``, ``s_j = (gamma_j + 1) / 2`` the
    active relays' on-states and ``h`` the path. Every ``step``-th sample is a row of the
    normal equations ``R theta = b``; one or more projected coordinate-descent steps per
    sample move ``theta`` (``theta_j >= 0``, offset free) towards their solution.

    The rows' dense part ``dc^2 s s^T`` is accumulated lazily: a pair ``(i, j)`` is only
    written when one of the two relays switches (``tau`` = row of the last switch). With
    ``phi_j = dc s_j - delta_j`` (``delta_j`` non-zero only for the relays switched within
    the path's memory M, from the event ring ``ev_*`` and the step response ``C``), a row
    also has the products ``-dc delta_j s_i`` with the on-states: they are held as
    ``E_j = sum delta_j`` and written (times the on-states) once relay j's last event
    leaves the memory, a relay i that switches meanwhile correcting its own entry (its
    state before held for the rows before). So a sample costs O(on-relays) per switch, per
    end of a transient and per changed weight, O(touched^2) per row, and O(weighted relays)
    per coordinate step. Nothing grows with the run. Allocation-free.
    """
    La = s.shape[0]
    off = La
    gate = theta_pub.shape[0] > 0
    k = int(mem[R_K])
    dc = mem[R_DC]
    N = int(mem[R_N])
    ycum = mem[R_YCUM]
    M = C.shape[0]
    cap = ev_slot.shape[0]
    head = int(mem[R_HEAD])
    count = int(mem[R_COUNT])
    if mem[R_STARTED] == 0.0:
        switch_relays(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, u, u, True,
                      idx, sgn)
        sth = 0.0
        for i in range(state.shape[0]):
            sl = slot_of[i]
            if sl >= 0:
                s[sl] = 1.0 if state[i] > 0.0 else 0.0
                sth += s[sl] * theta[sl]
                _list_set(lists, L_ON, L_ONPOS, mem, R_NON, sl, s[sl] == 1.0)
        mem[R_STHETA] = sth
        for i in range(ybuf.shape[0]):
            ybuf[i] = y  # the path rests under the first sample
        mem[R_STARTED] = 1.0
    else:
        n = switch_relays(alpha, beta, order_a, a_sorted, order_b, b_sorted, state,
                          mem[R_UPREV], u, False, idx, sgn)
        for j in range(n):
            sl = slot_of[idx[j]]
            if sl < 0:
                continue
            new = 1.0 if sgn[j] > 0.0 else 0.0
            old = s[sl]
            if new == old:
                continue
            _flush(sl, s, tau, ysnap, oncnt, R, v, theta, b, N, ycum, dc, lists, mem)
            # the open transients' held products with s_sl so far were with the old state
            c0 = dc * (new - old)
            for q in range(int(mem[R_NOPEN])):
                jo = lists[L_OPEN, q]
                e = E[jo]
                if e != 0.0:
                    c = c0 * e
                    R[jo, sl] += c
                    if theta[jo] != 0.0:
                        v[sl] += theta[jo] * c
            s[sl] = new
            _list_set(lists, L_ON, L_ONPOS, mem, R_NON, sl, new == 1.0)
            tau[sl] = N
            ysnap[sl] = ycum
            ever[sl] = 1
            mem[R_STHETA] += (new - old) * theta[sl]
            if gate:
                mem[R_SPUB] += (new - old) * theta_pub[sl]
            if count == cap:  # full: drop the oldest event
                _drop_event(ev_slot[head], dc, R, v, theta, E, lists, mem)
                head += 1
                if head == cap:
                    head = 0
                count -= 1
            pos = head + count
            if pos >= cap:
                pos -= cap
            ev_slot[pos] = sl
            ev_t[pos] = k
            ev_d[pos] = new - old
            count += 1
            lists[L_EVCNT, sl] += 1
            _list_set(lists, L_OPEN, L_OPENPOS, mem, R_NOPEN, sl, True)
    # pre-filtered measurement a(q) y
    na = apre.shape[0]
    p = int(mem[R_YPOS])
    ybuf[p] = y
    yw = 0.0
    q = p
    for m in range(na):
        yw += apre[m] * ybuf[q]
        q -= 1
        if q < 0:
            q = na - 1
    p += 1
    if p == na:
        p = 0
    mem[R_YPOS] = p
    while count > 0 and k - ev_t[head] >= M:
        _drop_event(ev_slot[head], dc, R, v, theta, E, lists, mem)
        head += 1
        if head == cap:
            head = 0
        count -= 1
    step = int(mem[R_STEP])
    if k % step == 0 and k >= int(mem[R_SKIP]):
        # this row's transients delta_j (relays switched within the path's memory)
        nt = 0
        pos = head
        for _ in range(count):
            sl = ev_slot[pos]
            if touched[sl] == 0:
                touched[sl] = 1
                tlist[nt] = sl
                nt += 1
                delta[sl] = 0.0
            delta[sl] += ev_d[pos] * (dc - C[k - ev_t[pos]])
            pos += 1
            if pos == cap:
                pos = 0
        pred = dc * (mem[R_STHETA] + theta[off])
        for jj in range(nt):
            j = tlist[jj]
            pred -= delta[j] * theta[j]
        mem[R_ELAST] = yw - pred
        if gate:
            # the same row predicted by the weights in use (see AdaptiveGate)
            pp = dc * (mem[R_SPUB] + theta_pub[off])
            for jj in range(nt):
                j = tlist[jj]
                pp -= delta[j] * theta_pub[j]
            mem[R_EPUB2] += (yw - pp) * (yw - pp)
            mem[R_ECAND2] += mem[R_ELAST] * mem[R_ELAST]
            mem[R_NGATE] += 1.0
        # the rest of psi psi^T - dc^2 s s^T and of psi yw (psi = dc s - delta), written
        # by rows into Q (R_true = Q + Q^T), with v = Q^T theta kept up to date; the
        # products -dc delta_j s_i with the on-states are held as E_j = sum of delta_j
        # until relay j's transient is over (or a relay i switches meanwhile)
        for jj in range(nt):
            j = tlist[jj]
            dj = delta[j]
            cdj = dc * dj
            thj = theta[j]
            E[j] += dj
            R[off, j] -= cdj
            b[j] -= dj * yw
            for ii in range(nt):
                i = tlist[ii]
                c = 0.5 * delta[i] * dj
                R[j, i] += c
                v[i] += thj * c
        for jj in range(nt):
            touched[tlist[jj]] = 0
        ycum += yw
        N += 1
    # projected coordinate descent on 1/2 theta' R theta - b' theta + ridge/2 |theta - prior|^2:
    # ``cd_steps`` cyclic steps over every coordinate, then ``support_steps`` over the
    # weighted ones; a product with theta runs over the weighted relays only
    if N > 0:
        ridge = mem[R_RIDGE]
        cd = int(mem[R_CD])
        for _ in range(int(mem[R_NCD])):
            j = cd
            cd += 1
            if cd > La:
                cd = 0
            _coordinate(j, off, s, tau, ysnap, oncnt, ever, R, v, b, theta, prior, lists,
                        E, mem, N, ycum, dc, ridge)
        mem[R_CD] = cd
        cs = int(mem[R_CDS])
        for _ in range(int(mem[R_NCDS])):
            ns = int(mem[R_NSUP])
            if cs >= ns:
                cs = 0
                _coordinate(off, off, s, tau, ysnap, oncnt, ever, R, v, b, theta, prior,
                            lists, E, mem, N, ycum, dc, ridge)
                continue
            j = lists[L_SUP, cs]
            cs += 1
            _coordinate(j, off, s, tau, ysnap, oncnt, ever, R, v, b, theta, prior, lists,
                        E, mem, N, ycum, dc, ridge)
        mem[R_CDS] = cs
    mem[R_N] = N
    mem[R_YCUM] = ycum
    mem[R_HEAD] = head
    mem[R_COUNT] = count
    mem[R_UPREV] = u
    mem[R_K] = k + 1
    return mem[R_ELAST]


@njit
def _rls_run(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, idx, sgn, slot_of,
             s, tau, ysnap, oncnt, ever, R, v, b, theta, prior, ev_slot, ev_t, ev_d, C,
             apre, ybuf, delta, touched, tlist, lists, E, theta_pub, mem, u, y, e_out):
    for k in range(u.shape[0]):
        e_out[k] = rls_step(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, idx,
                            sgn, slot_of, s, tau, ysnap, oncnt, ever, R, v, b, theta, prior,
                            ev_slot, ev_t, ev_d, C, apre, ybuf, delta, touched, tlist,
                            lists, E, theta_pub, mem, u[k], y[k])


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

    def __init__(self, alpha, beta, path: LinearPath, initial_weight: float = 0.0,
                 offset: float | None = None, step: int = 10, cd_steps: int = 2,
                 ridge: float = 1.0, prefilter=None, tol: float = 1e-6,
                 refine: int | None = None, refine_after: int = 60_000,
                 refine_fraction: float = 0.01, event_capacity: int = 1 << 20,
                 solve_every: int = 0, support_steps: int = 0, true_weights=None) -> None:
        self._init_grid(alpha, beta, initial_weight, offset, true_weights)
        self._coarse = (self.alpha.copy(), self.beta.copy())
        if offset is not None:
            raise ValueError("offset: RecursiveNNLSIdentifier estimates the offset; "
                             "expected None")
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
            raise ValueError(f"refine_fraction: expected 0 <= fraction < 1, got "
                             f"{refine_fraction!r}")
        if not (0 < tol < 1):
            raise ValueError(f"tol: expected 0 < tol < 1, got {tol!r}")
        self.path = path
        self.step = int(step)
        self.cd_steps = int(cd_steps)
        self.ridge = float(ridge)
        if isinstance(prefilter, str):
            if prefilter != "sensor":
                raise ValueError(f"prefilter: expected 'sensor', FIR coefficients or None, "
                                 f"got {prefilter!r}")
            # whiten the sensor noise (F's denominator), then sum each row's step samples
            prefilter = np.convolve(path.noise_whitener, np.ones(self.step))
        self.prefilter = (np.ones(1) if prefilter is None
                          else _as_1d("prefilter", prefilter).copy())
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
            if n < 2 or not np.allclose(np.diff(thr), (hi - lo) / (n - 1), rtol=1e-6,
                                        atol=1e-12):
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
        ok = (ia >= 0) & (ia < nf) & (ib >= 0) & (ib < nf) & \
            (np.abs(lo + ia * hf - a) < 0.25 * hf) & (np.abs(lo + ib * hf - b) < 0.25 * hf)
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
        self._ev = (np.zeros(cap, dtype=np.int64), np.zeros(cap, dtype=np.int64),
                    np.zeros(cap))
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
        for row, pos, slot, members in ((L_SUP, L_SPOS, R_NSUP, self._theta[:-1] > 0.0),
                                        (L_ON, L_ONPOS, R_NON, self._s == 1.0)):
            idx = np.flatnonzero(members)
            self._lists[row, :] = -1
            self._lists[pos, :] = -1
            self._lists[row, :idx.size] = idx
            self._lists[pos, idx] = np.arange(idx.size)
            self.mem_[slot] = idx.size

    def _refine_now(self) -> None:
        theta = self._theta[:-1]
        coarse_a, coarse_b = self.alpha, self.beta
        lo, hf, nf = self._fine
        a, b = refine_relays(coarse_a, coarse_b, 0.5 * theta, hf * self.refine,
                             self.refine, self.refine_fraction)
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
            raise ValueError("start_adapting: the online refinement has not happened yet "
                             "(refine_after beyond the identification phase)")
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
        t = self._tracked
        return rls_step(*t.arrays(), self._state_t, self._idx_t, self._sgn_t, self._slot_of,
                        self._s, self._tau, self._ysnap, self._oncnt, self._ever_a, self._R,
                        self._v, self._b, self._theta, self._prior, *self._ev, self.C_,
                        self.prefilter, self._ybuf, self._delta, self._touched, self._tlist,
                        self._lists, self._E, self._theta_pub, self.mem_, float(u),
                        float(y))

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
            self._kernel_chunk(u[k:k + n], y[k:k + n], e[k:k + n])
            k += n
            if self.solve_every and int(self.mem_[R_K]) % self.solve_every == 0:
                self._support_solve()

    def _kernel_chunk(self, u: np.ndarray, y: np.ndarray, e: np.ndarray) -> None:
        t = self._tracked
        _rls_run(*t.arrays(), self._state_t, self._idx_t, self._sgn_t, self._slot_of,
                 self._s, self._tau, self._ysnap, self._oncnt, self._ever_a, self._R,
                 self._v, self._b, self._theta, self._prior, *self._ev, self.C_, self.prefilter,
                 self._ybuf, self._delta, self._touched, self._tlist, self._lists,
                 self._E, self._theta_pub, self.mem_, u, y, e)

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
        if self.index_.n != self.alpha.size or not np.array_equal(self.index_.alpha,
                                                                   self.alpha):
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
