"""The numba kernels of :class:`~msmctl.identification.rls.RecursiveNNLSIdentifier`:
one sample of recursive non-negative least squares on the measurement's level
(:func:`rls_step`), a run of them (:func:`_rls_run`), and the inline helpers they share.

The layouts of the scalar memory ``mem`` (``R_*``) and of the integer lists (``L_*``) are
defined here because the kernels index them; the identifier class reads them back.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from msmctl._numba import njit
from msmctl.identification.relays import switch_relays

#: layout of the scalar memory ``mem`` of :func:`rls_step`
(
    R_K,
    R_N,
    R_YCUM,
    R_HEAD,
    R_COUNT,
    R_STARTED,
    R_UPREV,
    R_CD,
    R_DC,
    R_RIDGE,
    R_STEP,
    R_SKIP,
    R_NCD,
    R_YPOS,
    R_STHETA,
    R_ELAST,
    R_SPUB,
    R_EPUB2,
    R_ECAND2,
    R_NGATE,
    R_NSUP,
    R_CDS,
    R_NCDS,
    R_NON,
    R_NOPEN,
) = range(25)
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
def _coordinate(
    j, off, s, tau, ysnap, oncnt, ever, R, v, b, theta, prior, lists, E, mem, N, ycum, dc, ridge
):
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


class RLSRelays(NamedTuple):
    """The tracked mesh of :func:`rls_step`: thresholds and their sorted copies
    (:meth:`~msmctl.identification.relays.RelayIndex.arrays`), the relay states, the switch
    scan's outputs ``idx``/``sgn``, and each tracked relay's slot among the active ones
    (``slot_of``, -1: not active)."""

    alpha: np.ndarray
    beta: np.ndarray
    order_a: np.ndarray
    a_sorted: np.ndarray
    order_b: np.ndarray
    b_sorted: np.ndarray
    state: np.ndarray
    idx: np.ndarray
    sgn: np.ndarray
    slot_of: np.ndarray


class RLSEquations(NamedTuple):
    """The normal equations of :func:`rls_step` over the active relays: on-states ``s``,
    the row of each one's last change ``tau`` with the measurement sum then ``ysnap``, the
    on-row counts ``oncnt``, ``ever`` (switched at all), ``R`` (its Q, ``R = Q + Q^T``),
    ``v = Q^T theta``, ``b``, the solution ``theta`` (offset last) and the ridge's
    ``prior``."""

    s: np.ndarray
    tau: np.ndarray
    ysnap: np.ndarray
    oncnt: np.ndarray
    ever: np.ndarray
    R: np.ndarray
    v: np.ndarray
    b: np.ndarray
    theta: np.ndarray
    prior: np.ndarray


class RLSPath(NamedTuple):
    """The path's memory in :func:`rls_step`: the ring of switch events (slot, sample,
    change of state), the step response ``C``, the prefilter ``apre`` and its buffer of
    measurements ``ybuf``."""

    ev_slot: np.ndarray
    ev_t: np.ndarray
    ev_d: np.ndarray
    C: np.ndarray
    apre: np.ndarray
    ybuf: np.ndarray


class RLSScratch(NamedTuple):
    """Per-row work arrays of :func:`rls_step` (``delta``, ``touched``, ``tlist``), the
    integer lists (``L_*`` rows), the held transients ``E``, and the weights in use
    ``theta_pub`` (zero-length: the adaptation gate is off)."""

    delta: np.ndarray
    touched: np.ndarray
    tlist: np.ndarray
    lists: np.ndarray
    E: np.ndarray
    theta_pub: np.ndarray


@njit(inline="always")
def _rls_start(rel, eq, path, sc, mem, u, y):
    # the first sample: every relay's state from scratch, the path at rest under y
    s, theta, lists = eq.s, eq.theta, sc.lists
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
    sth = 0.0
    for i in range(rel.state.shape[0]):
        sl = rel.slot_of[i]
        if sl >= 0:
            s[sl] = 1.0 if rel.state[i] > 0.0 else 0.0
            sth += s[sl] * theta[sl]
            _list_set(lists, L_ON, L_ONPOS, mem, R_NON, sl, s[sl] == 1.0)
    mem[R_STHETA] = sth
    for i in range(path.ybuf.shape[0]):
        path.ybuf[i] = y
    mem[R_STARTED] = 1.0


@njit(inline="always")
def _rls_switch(rel, eq, path, sc, mem, u, k, N, ycum, dc, head, count):
    # the relays u switched: flush their held products, record an event each; returns
    # the event ring's (head, count)
    s, tau, ysnap, oncnt, ever, R, v, b, theta, _ = eq
    ev_slot, ev_t, ev_d = path.ev_slot, path.ev_t, path.ev_d
    lists, E, theta_pub = sc.lists, sc.E, sc.theta_pub
    gate = theta_pub.shape[0] > 0
    cap = ev_slot.shape[0]
    idx, sgn = rel.idx, rel.sgn
    n = switch_relays(
        rel.alpha,
        rel.beta,
        rel.order_a,
        rel.a_sorted,
        rel.order_b,
        rel.b_sorted,
        rel.state,
        mem[R_UPREV],
        u,
        False,
        idx,
        sgn,
    )
    for j in range(n):
        sl = rel.slot_of[idx[j]]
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
    return head, count


@njit(inline="always")
def _rls_prefiltered(path, mem, y):
    # the pre-filtered measurement a(q) y, from the ring of the last measurements
    apre, ybuf = path.apre, path.ybuf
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
    return yw


@njit(inline="always")
def _rls_row(eq, path, sc, mem, k, dc, yw, head, count):
    # one row of the normal equations: its transients delta_j (the relays switched within
    # the path's memory), its level error, and the rest of psi psi^T - dc^2 s s^T and of
    # psi yw (psi = dc s - delta), written by rows into Q (R_true = Q + Q^T), with
    # v = Q^T theta kept up to date; the products -dc delta_j s_i with the on-states are
    # held as E_j = sum of delta_j until relay j's transient is over (or a relay i
    # switches meanwhile)
    R, v, b, theta = eq.R, eq.v, eq.b, eq.theta
    ev_slot, ev_t, ev_d, C = path.ev_slot, path.ev_t, path.ev_d, path.C
    delta, touched, tlist, E, theta_pub = sc.delta, sc.touched, sc.tlist, sc.E, sc.theta_pub
    off = eq.s.shape[0]
    cap = ev_slot.shape[0]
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
    if theta_pub.shape[0] > 0:
        # the same row predicted by the weights in use (see AdaptiveGate)
        pp = dc * (mem[R_SPUB] + theta_pub[off])
        for jj in range(nt):
            j = tlist[jj]
            pp -= delta[j] * theta_pub[j]
        mem[R_EPUB2] += (yw - pp) * (yw - pp)
        mem[R_ECAND2] += mem[R_ELAST] * mem[R_ELAST]
        mem[R_NGATE] += 1.0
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


@njit(inline="always")
def _rls_descend(eq, sc, mem, N, ycum, dc):
    # projected coordinate descent on 1/2 theta' R theta - b' theta + ridge/2 |theta - prior|^2:
    # ``cd_steps`` cyclic steps over every coordinate, then ``support_steps`` over the
    # weighted ones; a product with theta runs over the weighted relays only
    s, tau, ysnap, oncnt, ever, R, v, b, theta, prior = eq
    lists, E = sc.lists, sc.E
    La = s.shape[0]
    off = La
    ridge = mem[R_RIDGE]
    cd = int(mem[R_CD])
    for _ in range(int(mem[R_NCD])):
        j = cd
        cd += 1
        if cd > La:
            cd = 0
        _coordinate(
            j,
            off,
            s,
            tau,
            ysnap,
            oncnt,
            ever,
            R,
            v,
            b,
            theta,
            prior,
            lists,
            E,
            mem,
            N,
            ycum,
            dc,
            ridge,
        )
    mem[R_CD] = cd
    cs = int(mem[R_CDS])
    for _ in range(int(mem[R_NCDS])):
        ns = int(mem[R_NSUP])
        if cs >= ns:
            cs = 0
            _coordinate(
                off,
                off,
                s,
                tau,
                ysnap,
                oncnt,
                ever,
                R,
                v,
                b,
                theta,
                prior,
                lists,
                E,
                mem,
                N,
                ycum,
                dc,
                ridge,
            )
            continue
        j = lists[L_SUP, cs]
        cs += 1
        _coordinate(
            j,
            off,
            s,
            tau,
            ysnap,
            oncnt,
            ever,
            R,
            v,
            b,
            theta,
            prior,
            lists,
            E,
            mem,
            N,
            ycum,
            dc,
            ridge,
        )
    mem[R_CDS] = cs


@njit
def rls_step(rel, eq, path, sc, mem, u, y):
    """One sample of the recursive NNLS identifier; returns the last row's level error.

    Model (see :class:`~msmctl.identification.rls.RecursiveNNLSIdentifier`): ``a(q) y(k) =
    dc c' + sum_j theta_j phi_j(k) + noise`` with ``phi_j = (a h) * s_j``, ``s_j =
    (gamma_j + 1) / 2`` the active relays' on-states and ``h`` the path. Every ``step``-th
    sample is a row of the normal equations ``R theta = b``; one or more projected
    coordinate-descent steps per sample move ``theta`` (``theta_j >= 0``, offset free)
    towards their solution.

    The rows' dense part ``dc^2 s s^T`` is accumulated lazily: a pair ``(i, j)`` is only
    written when one of the two relays switches (``tau`` = row of the last switch). With
    ``phi_j = dc s_j - delta_j`` (``delta_j`` non-zero only for the relays switched within
    the path's memory M, from the event ring and the step response ``C``), a row also has
    the products ``-dc delta_j s_i`` with the on-states: they are held as ``E_j = sum
    delta_j`` and written (times the on-states) once relay j's last event leaves the
    memory, a relay i that switches meanwhile correcting its own entry (its state before
    held for the rows before). So a sample costs O(on-relays) per switch, per end of a
    transient and per changed weight, O(touched^2) per row, and O(weighted relays) per
    coordinate step. Nothing grows with the run. Allocation-free.

    Parameters
    ----------
    rel, eq, path, sc : RLSRelays, RLSEquations, RLSPath, RLSScratch
        The identifier's arrays, updated in place.
    mem : numpy.ndarray
        Its scalar memory (``R_*``).
    u, y : float
        The sample's input and measurement.
    """
    k = int(mem[R_K])
    dc = mem[R_DC]
    N = int(mem[R_N])
    ycum = mem[R_YCUM]
    M = path.C.shape[0]
    cap = path.ev_slot.shape[0]
    head = int(mem[R_HEAD])
    count = int(mem[R_COUNT])
    if mem[R_STARTED] == 0.0:
        _rls_start(rel, eq, path, sc, mem, u, y)
    else:
        head, count = _rls_switch(rel, eq, path, sc, mem, u, k, N, ycum, dc, head, count)
    yw = _rls_prefiltered(path, mem, y)
    while count > 0 and k - path.ev_t[head] >= M:
        _drop_event(path.ev_slot[head], dc, eq.R, eq.v, eq.theta, sc.E, sc.lists, mem)
        head += 1
        if head == cap:
            head = 0
        count -= 1
    if k % int(mem[R_STEP]) == 0 and k >= int(mem[R_SKIP]):
        _rls_row(eq, path, sc, mem, k, dc, yw, head, count)
        ycum += yw
        N += 1
    if N > 0:
        _rls_descend(eq, sc, mem, N, ycum, dc)
    mem[R_N] = N
    mem[R_YCUM] = ycum
    mem[R_HEAD] = head
    mem[R_COUNT] = count
    mem[R_UPREV] = u
    mem[R_K] = k + 1
    return mem[R_ELAST]


@njit
def _rls_run(rel, eq, path, sc, mem, u, y, e_out):
    for k in range(u.shape[0]):
        e_out[k] = rls_step(rel, eq, path, sc, mem, u[k], y[k])
