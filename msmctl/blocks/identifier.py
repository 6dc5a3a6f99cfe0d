"""The recursive Preisach identifier's sample (thesis eqs. 4.1-4.6) as a block of the
closed loop: the adaptive mode of section 5.1 runs it every sample on the feedforward
model's weights, so it lives beside the other blocks and the loop imports nothing from
:mod:`msmctl.identification` (which builds its estimators on these kernels).

:func:`switch_relays` finds the relays an input move switches by range scans over sorted
thresholds (:class:`~msmctl.identification.relays.RelayIndex` sorts them); its rule is
:func:`~msmctl.blocks.hysteresis._kernels.relay_rule`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.hysteresis._kernels import relay_rule


class IdentArrays(NamedTuple):
    """The arrays :func:`ident_step` works on, as one kernel argument.

    ``alpha`` ... ``b_sorted`` are the relay thresholds and their sorted copies
    (:meth:`~msmctl.identification.relays.RelayIndex.arrays`); ``state`` the relay states,
    ``w`` the weights, ``mem`` the scalar memory (``M_*``); ``idx``/``sgn``/``wold``
    (length L) receive the switched relays, their new states and their weights before the
    correction. All zero-length (``mem`` excepted) for a loop without an identifier.
    """

    alpha: np.ndarray
    beta: np.ndarray
    order_a: np.ndarray
    a_sorted: np.ndarray
    order_b: np.ndarray
    b_sorted: np.ndarray
    state: np.ndarray
    w: np.ndarray
    mem: np.ndarray
    idx: np.ndarray
    sgn: np.ndarray
    wold: np.ndarray


@njit
def switch_relays(
    alpha, beta, order_a, a_sorted, order_b, b_sorted, state, x_prev, x, full, idx, sgn
):
    """Apply input ``x`` to the relays; record which switched and in which direction.

    After any sample at input ``x_prev`` every relay with ``beta >= x_prev`` is -1 and every
    relay with ``alpha <= x_prev < ...`` above its beta is +1, so on an up-move only relays
    with ``alpha`` in ``[x_prev, x]`` can switch (on), on a down-move only those with
    ``beta`` in ``[x, x_prev]`` (off): a binary search plus a scan over that range.
    ``full`` forces a pass over all relays (first sample, or a state set from outside).

    Returns the number ``n`` of switched relays; ``idx[:n]`` holds their indices and
    ``sgn[:n]`` the new states (+1 for S+, -1 for S-).
    """
    if full:
        return _switch_scan(alpha, beta, state, x, None, 0, alpha.shape[0], idx, sgn)
    if x > x_prev:
        lo = np.searchsorted(a_sorted, x_prev, side="left")
        hi = np.searchsorted(a_sorted, x, side="right")
        return _switch_scan(alpha, beta, state, x, order_a, lo, hi, idx, sgn)
    if x < x_prev:
        lo = np.searchsorted(b_sorted, x, side="left")
        hi = np.searchsorted(b_sorted, x_prev, side="right")
        return _switch_scan(alpha, beta, state, x, order_b, lo, hi, idx, sgn)
    return 0


@njit(inline="always")
def _switch_scan(alpha, beta, state, x, order, lo, hi, idx, sgn):
    # relays order[lo:hi] (or lo:hi itself without an order) under x; switched ones are
    # recorded in idx/sgn, their count returned
    n = 0
    for j in range(lo, hi):
        i = j if order is None else order[j]
        old = state[i]
        relay_rule(state, i, alpha[i], beta[i], x)
        s = state[i]
        if s != old:
            idx[n] = i
            sgn[n] = s
            n += 1
    return n


#: layout of the plain identifier's scalar memory ``mem``
M_UPREV, M_YPREV, M_SHAT, M_OFFSET, M_STARTED, M_NSW, M_GAIN, M_OFFGAIN, M_FIXOFF = range(9)
MEM_SIZE = 9


@njit
def ident_step(
    alpha, beta, order_a, a_sorted, order_b, b_sorted, state, w, mem, idx, sgn, wold, u, y
):
    """One sample of the direct recursive identifier (eqs. 4.1-4.6); returns e(k).

    ``state`` (relay states), ``w`` (weights) and ``mem`` (see ``M_*``) are updated in
    place; ``idx``/``sgn``/``wold`` (length L) receive the switched relays, their new states
    and their weights before the correction (``mem[M_NSW]`` of them). Allocation-free, so a
    closed-loop kernel can call it every sample (the adaptive mode of section 5.1).
    """
    if mem[M_STARTED] == 0.0:
        n = switch_relays(
            alpha, beta, order_a, a_sorted, order_b, b_sorted, state, u, u, True, idx, sgn
        )
        sh = 0.0
        for i in range(w.shape[0]):
            sh += w[i] * state[i]
        mem[M_SHAT] = sh
        if mem[M_FIXOFF] == 0.0:
            mem[M_OFFSET] = y - sh
        mem[M_UPREV] = u
        mem[M_YPREV] = y
        mem[M_STARTED] = 1.0
        mem[M_NSW] = 0.0
        return 0.0
    n = switch_relays(
        alpha, beta, order_a, a_sorted, order_b, b_sorted, state, mem[M_UPREV], u, False, idx, sgn
    )
    # predicted increment: each switched relay moves the output by 2 w_i sgn_i (eq. 4.1)
    dyhat = 0.0
    for j in range(n):
        i = idx[j]
        wold[j] = w[i]
        dyhat += 2.0 * sgn[j] * w[i]
    e = (y - mem[M_YPREV]) - dyhat
    if n > 0:
        r = mem[M_GAIN] * e / (2.0 * n)
        for j in range(n):
            w[idx[j]] += sgn[j] * r
        # level with the new weights: the switch plus the switched relays' corrections
        mem[M_SHAT] += dyhat + 0.5 * mem[M_GAIN] * e
    if mem[M_FIXOFF] == 0.0:
        mem[M_OFFSET] += mem[M_OFFGAIN] * (y - mem[M_SHAT] - mem[M_OFFSET])
    mem[M_UPREV] = u
    mem[M_YPREV] = y
    mem[M_NSW] = n
    return e
