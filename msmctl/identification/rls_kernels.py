"""The numba kernels of :class:`~msmctl.identification.rls.RecursiveNNLSIdentifier`:
one sample of recursive non-negative least squares on the measurement's level
(:func:`rls_step`), a run of them (:func:`_rls_run`), and the inline helpers they share.

The layouts of the scalar memory ``mem`` (``R_*``) and of the integer lists (``L_*``) are
defined here because the kernels index them; the identifier class reads them back.
"""

from __future__ import annotations

from msmctl._numba import njit
from msmctl.identification.relays import switch_relays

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
