"""Numba kernels of the hysteresis models, and the one dispatcher the closed loop calls.

Every model is flattened into ``(kind, params_f, params_i, state_f, state_i)`` (see
``base.py``); :func:`hyst_step` advances any of them by one sample. The layouts below are
private to this module and the model classes that build them.

Layouts
-------
``KIND_PREISACH_RELAY``
    ``params_f = [scale, offset, alpha(L), beta(L), weights(L)]``, ``params_i = [L]``,
    ``state_f = gamma(L)`` (relay states +-1), ``state_i`` empty.
``KIND_PREISACH_FAST``
    ``params_f = [scale, offset, total, ia, ib, T((na+1)*(nb+1)), A(na), B(nb)]`` with
    ``A`` / ``B`` the sorted distinct alpha / beta values, ``ia`` / ``ib`` their inverse
    spacing if evenly spaced (else 0), and ``T[a, b]`` the summed weight of the relays whose
    alpha rank is ``< a`` and beta rank is ``< b`` (a cumulative, Everett-style table);
    ``params_i = [na, nb, cap]``; ``state_f = Y(cap)`` (output at each stack entry),
    ``state_i = [k, (c, p, s) * cap]`` (top index, then per entry the chain index
    ``p + s`` and the ranks ``p``, ``s``).
``KIND_PIECEWISE``
    ``params_f = [rise_u(nr), rise_y(nr), fall_u(nd), fall_y(nd)]`` (knots of the two
    envelope curves, flat outside), ``params_i = [nr, nd]``, ``state_f = [y]``.
``KIND_KP``
    ``params_f = [offset, alpha(m), beta(m), weights(m), widths(m)]``, ``params_i = [m]``,
    ``state_f = g(m)`` (operator outputs in [-1, 1]).
"""

from __future__ import annotations

import numpy as np

from msmctl._numba import njit

KIND_PREISACH_RELAY = 0
KIND_PREISACH_FAST = 1
KIND_PIECEWISE = 2
KIND_KP = 3

#: ``params_f`` of ``KIND_PREISACH_RELAY``: the output's scale and offset, then the
#: thresholds and weights from :data:`RELAY_HEADER_F` on, each block ``L`` long (see
#: :class:`~msmctl.blocks.hysteresis.preisach.RelayParams` for named views)
RELAY_SCALE = 0
RELAY_OFFSET = 1
RELAY_HEADER_F = 2
#: block numbers of the relay layout: ``params_f[RELAY_HEADER_F + b * L + i]``
RELAY_ALPHA, RELAY_BETA, RELAY_WEIGHTS = 0, 1, 2

#: chain index of the two stack sentinels of the fast evaluator
FAST_SENTINEL_MAX = np.int64(2**62)
FAST_SENTINEL_MIN = np.int64(-1)
#: entries of ``state_i`` before the per-entry arrays (just the top index ``k``)
FAST_HEADER_I = 1
#: leading entries of ``params_f`` of the fast evaluator
#: (scale, offset, total, 1/spacing of A or 0, 1/spacing of B or 0)
FAST_HEADER_F = 5


# --- relays ---------------------------------------------------------------------------
@njit(inline="always")
def relay_rule(state, i, alpha, beta, x):
    """The relay rule of eq. 2.7 / 2.14, the one definition in msmctl: update relay ``i``
    of ``state`` (+-1) with thresholds ``alpha >= beta`` under input ``x``, in place.

    ``x <= beta`` switches to -1 first, else ``x >= alpha`` switches to +1, else the relay
    keeps its state; so a relay with ``alpha == beta == x`` goes to -1. Stores only on a
    switch condition: an unconditional store slows the relay loop
    (``benchmarks/bench_preisach.py``).
    """
    if x <= beta:
        state[i] = -1
    elif x >= alpha:
        state[i] = 1


@njit
def relay_step(alpha, beta, state, x):
    """Apply :func:`relay_rule` to every relay, in place.

    Parameters
    ----------
    alpha, beta : numpy.ndarray
        Up and down thresholds (A), same length.
    state : numpy.ndarray
        Relay states (+-1, float64 or int8), mutated in place.
    x : float
        Input sample (A).
    """
    for i in range(state.shape[0]):
        relay_rule(state, i, alpha[i], beta[i], x)


@njit
def _preisach_relay_step(params_f, params_i, state_f, x):
    # offsets, not slices: a slice is a new array, and reference counting it in every
    # sample of an inlined loop costs more than the relays themselves
    n = params_i[0]
    oa = RELAY_HEADER_F + RELAY_ALPHA * n
    ob = RELAY_HEADER_F + RELAY_BETA * n
    ow = RELAY_HEADER_F + RELAY_WEIGHTS * n
    acc = 0.0
    for i in range(n):
        relay_rule(state_f, i, params_f[oa + i], params_f[ob + i], x)
        acc += params_f[ow + i] * state_f[i]
    return params_f[RELAY_OFFSET] + params_f[RELAY_SCALE] * acc


# --- fast Preisach evaluator ----------------------------------------------------------
@njit(inline="always")
def _count_le(pf, off, n, inv_step, x):
    """How many of the sorted ``pf[off : off + n]`` are ``<= x``.

    ``inv_step > 0`` marks evenly spaced values: an O(1) guess from the spacing, then an
    exact correction for float edges; otherwise a binary search. No slices and one exit,
    so no reference counting per sample.
    """
    if x < pf[off]:
        g = 0
    elif x >= pf[off + n - 1]:
        g = n
    elif inv_step > 0.0:
        g = min(max(int((x - pf[off]) * inv_step) + 1, 1), n - 1)
        while g < n and pf[off + g] <= x:
            g += 1
        while g > 0 and pf[off + g - 1] > x:
            g -= 1
    else:
        lo, hi = 0, n  # invariant: vals[lo-1] <= x < vals[hi]
        while lo < hi:
            mid = (lo + hi) >> 1
            if pf[off + mid] <= x:
                lo = mid + 1
            else:
                hi = mid
        g = lo
    return g


@njit(inline="always")
def _count_lt(pf, off, n, inv_step, x):
    """How many of the sorted ``pf[off : off + n]`` are ``< x`` (see :func:`_count_le`)."""
    if x <= pf[off]:
        g = 0
    elif x > pf[off + n - 1]:
        g = n
    elif inv_step > 0.0:
        g = min(max(int((x - pf[off]) * inv_step) + 1, 1), n - 1)
        while g < n and pf[off + g] < x:
            g += 1
        while g > 0 and pf[off + g - 1] >= x:
            g -= 1
    else:
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) >> 1
            if pf[off + mid] < x:
                lo = mid + 1
            else:
                hi = mid
        g = lo
    return g


@njit(inline="always")
def _preisach_fast_step(params_f, params_i, state_f, state_i, x):
    """One sample of the Preisach model by the stack of dominant extrema.

    An input ``x`` acts on the relays only through ``p`` = #alpha values ``<= x`` (relays
    of alpha rank ``< p`` may switch up) and ``s`` = #beta values ``< x`` (relays of beta
    rank ``>= s`` switch down, first). Both grow with ``x``, so ``c = p + s`` orders the
    inputs exactly as the relays see them, and the stack runs on ``c``. Rising from the
    minimum ``m`` on top to ``x`` switches up the relays of rank ``(< p, [s_m, s))``;
    falling from the maximum ``M`` switches down those of rank ``(< p_M, [s, s_M))``.
    Stack entry ``j`` is a maximum for even ``j``, a minimum for odd ``j``; entries 0 and
    1 are sentinels (``+inf`` and the all -1 state).
    """
    na = params_i[0]
    nb = params_i[1]
    nt = nb + 1
    t0 = FAST_HEADER_F
    off_a = t0 + (na + 1) * nt
    p = _count_le(params_f, off_a, na, params_f[3], x)
    s = _count_lt(params_f, off_a + na, nb, params_f[4], x)
    c = p + s
    k = state_i[0]
    o = FAST_HEADER_I + 3 * k  # entry j lives at state_i[1 + 3j : 4 + 3j] = (c, p, s)
    # One exit, and every array's last use in the final block: numba reference-counts
    # the arrays of an inlined step, and its pruning of those counts fails when their
    # last uses (so their decrefs) fall in different branches (atomic operations on every
    # sample). Hence the unconditional stores of k and y at the end (on a
    # repeat they store the values already there).
    y = state_f[k]
    if c != state_i[o]:
        if c > state_i[o]:
            if (k & 1) == 0:  # top is the maximum of the current rise: extend it
                k -= 1
            while c >= state_i[FAST_HEADER_I + 3 * (k - 1)]:  # wiping out: drop pairs
                k -= 2
            sm = state_i[FAST_HEADER_I + 3 * k + 2]
            row = t0 + p * nt
            y = state_f[k] + 2.0 * (params_f[row + s] - params_f[row + sm])
        else:
            if (k & 1) == 1:  # top is the minimum of the current fall: extend it
                k -= 1
            while c <= state_i[FAST_HEADER_I + 3 * (k - 1)]:
                k -= 2
            row = t0 + state_i[FAST_HEADER_I + 3 * k + 1] * nt
            y = state_f[k] - 2.0 * (
                params_f[row + state_i[FAST_HEADER_I + 3 * k + 2]] - params_f[row + s]
            )
        k += 1
        o = FAST_HEADER_I + 3 * k
        state_i[o] = c
        state_i[o + 1] = p
        state_i[o + 2] = s
    state_i[0] = k
    state_f[k] = y
    return params_f[1] + params_f[0] * y


@njit
def _preisach_fast_apply(params_f, params_i, state_f, state_i, u_arr, out):
    """:func:`_preisach_fast_step` over a whole input array, with the top index in a
    register: the same arithmetic in the same order (so bit-identical outputs; a test
    compares the two), five times faster than calling the step per sample.

    The stack update is written out twice on purpose: sharing it through an inlined helper
    makes both this loop and the closed loop's step several times slower (numba
    reference-counts the arrays of an inlined helper with loops; see
    ``benchmarks/bench_preisach.py``), a plain call slower still. Keep the two in step."""
    na = params_i[0]
    nb = params_i[1]
    nt = nb + 1
    t0 = FAST_HEADER_F
    off_a = t0 + (na + 1) * nt
    k = state_i[0]
    for j in range(u_arr.shape[0]):
        x = u_arr[j]
        p = _count_le(params_f, off_a, na, params_f[3], x)
        s = _count_lt(params_f, off_a + na, nb, params_f[4], x)
        c = p + s
        o = FAST_HEADER_I + 3 * k
        if c == state_i[o]:
            out[j] = params_f[1] + params_f[0] * state_f[k]
            continue
        if c > state_i[o]:
            if (k & 1) == 0:
                k -= 1
            while c >= state_i[FAST_HEADER_I + 3 * (k - 1)]:
                k -= 2
            sm = state_i[FAST_HEADER_I + 3 * k + 2]
            row = t0 + p * nt
            y = state_f[k] + 2.0 * (params_f[row + s] - params_f[row + sm])
        else:
            if (k & 1) == 1:
                k -= 1
            while c <= state_i[FAST_HEADER_I + 3 * (k - 1)]:
                k -= 2
            row = t0 + state_i[FAST_HEADER_I + 3 * k + 1] * nt
            y = state_f[k] - 2.0 * (
                params_f[row + state_i[FAST_HEADER_I + 3 * k + 2]] - params_f[row + s]
            )
        k += 1
        o = FAST_HEADER_I + 3 * k
        state_i[o] = c
        state_i[o + 1] = p
        state_i[o + 2] = s
        state_f[k] = y
        out[j] = params_f[1] + params_f[0] * y
    state_i[0] = k


@njit
def cumulative_table(ia, ib, w, table):
    """Fill ``table`` (zeroed here) with the fast evaluator's cumulative weights, in place.

    ``table[a, b]`` = summed weight of the relays of alpha rank ``< a`` and beta rank
    ``< b``: relay ``r`` adds ``w[r]`` to cell ``(ia[r] + 1, ib[r] + 1)`` in relay order,
    then the cells are summed down the rows, then along them -- the order of
    ``np.add.at`` and two ``cumsum`` calls, so the same bits, without their copies.
    """
    table[:, :] = 0.0
    for r in range(ia.shape[0]):
        table[ia[r] + 1, ib[r] + 1] += w[r]
    na1, nb1 = table.shape
    for a in range(1, na1):
        for b in range(nb1):
            table[a, b] += table[a - 1, b]
    for a in range(na1):
        for b in range(1, nb1):
            table[a, b] += table[a, b - 1]


# --- piecewise actuator ---------------------------------------------------------------
@njit(inline="always")
def _interp_flat(pf, ox, oy, n, x):
    """Piecewise-linear curve through the knots ``pf[ox:ox+n]``, ``pf[oy:oy+n]`` (``n >= 2``,
    abscissae increasing), flat outside.

    Offsets, no slices, one exit, and ``pf`` read last in one unconditional block (the
    branches after it see only scalars): so inlined into a loop it needs no reference
    counting (numba cannot prune the counts of an array whose last uses fall in several
    branches). The flat ends take the end knots' values unchanged.
    """
    case = 2
    if x <= pf[ox]:
        j = 1
        case = 0
    elif x >= pf[ox + n - 1]:
        j = n - 1
        case = 1
    else:
        j = 1
        while pf[ox + j] < x:
            j += 1
    x0 = pf[ox + j - 1]
    x1 = pf[ox + j]
    y0 = pf[oy + j - 1]
    y1 = pf[oy + j]
    if case == 0:
        y = y0
    elif case == 1:
        y = y1
    else:
        y = y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return y


@njit(inline="always")
def _piecewise_step(params_f, params_i, state_f, x):
    # offsets into params_f rather than slices: slices are new arrays, reference-counted
    # on every sample of the inlined closed loop
    nr = params_i[0]
    nd = params_i[1]
    rise = _interp_flat(params_f, 0, nr, nr, x)
    o = 2 * nr
    fall = _interp_flat(params_f, o, o + nd, nd, x)
    y = min(fall, max(rise, state_f[0]))
    state_f[0] = y
    return y


# --- Krasnosel'skii-Pokrovskii --------------------------------------------------------
@njit
def kp_operator_step(alpha, beta, width, g, x):
    """Next output of one KP operator: ``min(Rdown(x), max(Rup(x), g))``.

    ``Rup`` rises from -1 at ``alpha - width`` to +1 at ``alpha``; ``Rdown`` rises from -1
    at ``beta`` to +1 at ``beta + width``. With ``width == 0`` this is the relay rule with
    the same precedence (``x <= beta`` wins).
    """
    if width > 0.0:
        rup = min(1.0, max(-1.0, 1.0 + 2.0 * (x - alpha) / width))
        rdown = min(1.0, max(-1.0, -1.0 + 2.0 * (x - beta) / width))
    else:
        rup = 1.0 if x >= alpha else -1.0
        rdown = -1.0 if x <= beta else 1.0
    return min(rdown, max(rup, g))


@njit
def _kp_step(params_f, params_i, state_f, x):
    m = params_i[0]
    acc = params_f[0]
    for i in range(m):
        g = kp_operator_step(
            params_f[1 + i], params_f[1 + m + i], params_f[1 + 3 * m + i], state_f[i], x
        )
        state_f[i] = g
        acc += params_f[1 + 2 * m + i] * g
    return acc


# --- dispatch -------------------------------------------------------------------------
@njit(inline="always")
def hyst_step(kind, params_f, params_i, state_f, state_i, u):
    """Advance one hysteresis model by one input sample and return its output.

    Parameters
    ----------
    kind : int
        One of the ``KIND_*`` codes.
    params_f, params_i : numpy.ndarray
        float64 / int64 parameters built by the model class (read only).
    state_f, state_i : numpy.ndarray
        float64 / int64 state, mutated in place.
    u : float
        Input sample (A).

    Returns
    -------
    float
        The model output (scale and offset applied); NaN for an unknown ``kind``.
    """
    if kind == KIND_PREISACH_FAST:
        return _preisach_fast_step(params_f, params_i, state_f, state_i, u)
    if kind == KIND_PREISACH_RELAY:
        return _preisach_relay_step(params_f, params_i, state_f, u)
    if kind == KIND_PIECEWISE:
        return _piecewise_step(params_f, params_i, state_f, u)
    if kind == KIND_KP:
        return _kp_step(params_f, params_i, state_f, u)
    return np.nan


@njit
def hyst_apply(kind, params_f, params_i, state_f, state_i, u_arr, out):
    """Run :func:`hyst_step` over ``u_arr``, writing the outputs into ``out``."""
    # one loop per kind (same results as calling hyst_step) so each loop body is inlined
    n = u_arr.shape[0]
    if kind == KIND_PREISACH_FAST:
        _preisach_fast_apply(params_f, params_i, state_f, state_i, u_arr, out)
    elif kind == KIND_PREISACH_RELAY:
        for j in range(n):
            out[j] = _preisach_relay_step(params_f, params_i, state_f, u_arr[j])
    elif kind == KIND_PIECEWISE:
        for j in range(n):
            out[j] = _piecewise_step(params_f, params_i, state_f, u_arr[j])
    elif kind == KIND_KP:
        for j in range(n):
            out[j] = _kp_step(params_f, params_i, state_f, u_arr[j])
    else:
        for j in range(n):
            out[j] = np.nan
