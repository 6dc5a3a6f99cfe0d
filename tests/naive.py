"""Slow, obviously correct reference implementations (pure Python / numpy, no numba).

Every fast path in msmctl is compared against one of these. Sections per concept.
"""

from __future__ import annotations

import numpy as np

# --- hysteresis ---------------------------------------------------------------------------


def naive_relays(alpha, beta, u, state=None):
    """Relay states after each input: eq. 2.7, ``x <= beta`` checked first.

    Returns an array of shape ``(len(u), len(alpha))``.
    """
    alpha = [float(a) for a in alpha]
    beta = [float(b) for b in beta]
    gamma = [-1.0] * len(alpha) if state is None else [float(s) for s in state]
    rows = []
    for x in u:
        x = float(x)
        for i in range(len(gamma)):
            if x <= beta[i]:
                gamma[i] = -1.0
            elif x >= alpha[i]:
                gamma[i] = 1.0
        rows.append(list(gamma))
    return np.array(rows).reshape(len(rows), len(alpha))


def naive_preisach(alpha, beta, weights, u, state=None, scale=1.0, offset=0.0):
    """Preisach output ``offset + scale * sum_i mu_i gamma_i`` by the plain relay loop."""
    g = naive_relays(alpha, beta, u, state)
    sums = [sum(w * s for w, s in zip(weights, row, strict=True)) for row in g]
    return np.array([offset + scale * total for total in sums])


def naive_piecewise(rise_u, rise_y, fall_u, fall_y, u):
    """``y_k = min(D(u_k), max(R(u_k), y_{k-1}))``, ``y_0 = 0``, curves by ``np.interp``."""
    y = 0.0
    out = []
    for x in u:
        r = float(np.interp(x, rise_u, rise_y))
        d = float(np.interp(x, fall_u, fall_y))
        y = min(d, max(r, y))
        out.append(y)
    return np.array(out)


def naive_kp(alpha, beta, weights, widths, u, offset=0.0):
    """Sum of KP operators, each written out branch by branch."""
    g = [-1.0] * len(alpha)
    out = []
    for x in u:
        for i in range(len(g)):
            a, b, w = alpha[i], beta[i], widths[i]
            if w == 0:
                up = 1.0 if x >= a else -1.0
                down = -1.0 if x <= b else 1.0
            else:
                # rising ramp: -1 at a - w, +1 at a; falling ramp: -1 at b, +1 at b + w
                up = -1.0 if x <= a - w else (1.0 if x >= a else -1.0 + 2.0 * (x - (a - w)) / w)
                down = -1.0 if x <= b else (1.0 if x >= b + w else -1.0 + 2.0 * (x - b) / w)
            g[i] = min(down, max(up, g[i]))
        out.append(offset + sum(wi * gi for wi, gi in zip(weights, g, strict=True)))
    return np.array(out)


# --- identification -----------------------------------------------------------------------


def naive_recursive_identify(alpha, beta, u, y, initial_weight=1e-9):
    """Direct recursive identification, the obvious O(L) way per sample (eqs. 4.1-4.6).

    Every relay is updated from the full state vector each sample; the switched set is the
    relays whose state changed; each gets ``sign * e / (2 A)``. Returns the weights.
    """
    alpha = np.asarray(alpha, dtype=float)
    beta = np.asarray(beta, dtype=float)
    w = np.full(alpha.size, float(initial_weight))
    s = -np.ones(alpha.size)
    for k, x in enumerate(u):
        new = np.where(x <= beta, -1.0, np.where(x >= alpha, 1.0, s))
        if k > 0:
            sw = np.flatnonzero(new != s)
            if sw.size:
                e = (y[k] - y[k - 1]) - np.sum((new[sw] - s[sw]) * w[sw])
                w[sw] += new[sw] * e / (2.0 * sw.size)
        s = new
    return w


def naive_filter(num_den_blocks, delay, v):
    """Series of scipy ``lfilter`` blocks (discrete ``(b, a)``) plus an input delay in
    samples, starting at rest under ``v[0]``."""
    from scipy.signal import lfilter, lfiltic

    x = np.concatenate([np.full(delay, v[0]), v[: len(v) - delay]]) if delay else np.asarray(v)
    for b, a in num_den_blocks:
        dc = np.sum(b) / np.sum(a)
        zi = lfiltic(b, a, np.full(len(a), dc * x[0]), np.full(len(b), x[0]))
        x = lfilter(b, a, x, zi=zi)[0]
    return x


def naive_inner_reversals(u, margin=0.05, dead_band=0.02):
    """Reversals inside the range, sample by sample: a state machine that follows the
    running extreme and counts it when the signal has come back by the dead band."""
    x = [float(v) for v in u if np.isfinite(v)]
    if len(x) < 3 or max(x) == min(x):
        return 0
    lo, hi = min(x), max(x)
    span = hi - lo
    count, ext, direction = 0, x[0], 0  # direction: +1 rising, -1 falling, 0 not yet
    for v in x[1:]:
        if direction == 0:
            if abs(v - ext) >= dead_band * span:
                direction, ext = (1 if v > ext else -1), v
        elif (v - ext) * direction > 0:
            ext = v
        elif abs(v - ext) >= dead_band * span:
            if lo + margin * span < ext < hi - margin * span:
                count += 1
            direction, ext = -direction, v
    return count
