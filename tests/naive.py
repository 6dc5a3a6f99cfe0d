"""Slow, obviously correct reference implementations (pure Python / numpy, no numba).

Every fast path in msmctl is compared against one of these. Sections per concept.
"""

from __future__ import annotations

import math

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


# --- closed loop --------------------------------------------------------------------------


def naive_zoh(num, den, fs):
    """``(b, a)`` of the continuous ``num/den`` sampled with a zero-order hold at ``fs``
    (scipy's ``cont2discrete``), ``a[0] == 1``."""
    from scipy.signal import cont2discrete

    b, a, _ = cont2discrete((np.asarray(num, float), np.asarray(den, float)), 1.0 / fs, "zoh")
    b, a = [float(v) for v in np.ravel(b)], [float(v) for v in np.ravel(a)]
    return [v / a[0] for v in b], [v / a[0] for v in a]


class NaiveDifference:
    """A strictly proper discrete block as its difference equation,
    ``y_k = sum_i b_i u_{k-i} - sum_i a_i y_{k-i}`` (``i >= 1``; ``b_0`` must be 0), at
    rest under the input ``u0``: its output at ``k`` needs inputs up to ``k - 1`` only."""

    def __init__(self, b, a, u0=0.0):
        if abs(b[0]) > 1e-12 * max(abs(v) for v in b):
            raise ValueError("NaiveDifference: the block must be strictly proper (b_0 = 0)")
        self.b, self.a = list(b), list(a)
        order = len(a) - 1
        dc = sum(b) / sum(a)
        self.u_past = [float(u0)] * order  # u_{k-1}, u_{k-2}, ...
        self.y_past = [dc * float(u0)] * order

    def output(self):
        """``y_k`` from the past inputs and outputs."""
        acc = 0.0
        for i, u in enumerate(self.u_past, start=1):
            acc += self.b[i] * u
        for i, y in enumerate(self.y_past, start=1):
            acc -= self.a[i] * y
        return acc

    def push(self, u, y):
        """Record the sample's input ``u`` and output ``y`` (from :meth:`output`)."""
        self.u_past = [float(u)] + self.u_past[:-1]
        self.y_past = [float(y)] + self.y_past[:-1]


class NaiveRelayModel:
    """A Preisach model as its relays, one sample at a time (eq. 2.7, ``x <= beta`` first),
    all relays starting at -1; output ``offset + scale * sum_i mu_i gamma_i``."""

    def __init__(self, alpha, beta, weights, scale=1.0, offset=0.0):
        self.alpha = [float(v) for v in alpha]
        self.beta = [float(v) for v in beta]
        self.weights = [float(v) for v in weights]
        self.scale, self.offset = float(scale), float(offset)
        self.gamma = [-1.0] * len(self.alpha)

    @classmethod
    def of(cls, model):
        """The relays, weights, scale and offset of a :class:`msmctl.blocks.hysteresis.Preisach`
        (its parameters only: none of its code runs)."""
        return cls(model.alpha, model.beta, model.weights, model.scale, model.offset)

    def copy(self):
        twin = NaiveRelayModel(self.alpha, self.beta, self.weights, self.scale, self.offset)
        twin.gamma = list(self.gamma)
        return twin

    def step(self, u):
        """Apply the input ``u``; returns the output."""
        for i in range(len(self.gamma)):
            if u <= self.beta[i]:
                self.gamma[i] = -1.0
            elif u >= self.alpha[i]:
                self.gamma[i] = 1.0
        total = 0.0
        for w, g in zip(self.weights, self.gamma, strict=True):
            total += w * g
        return self.offset + self.scale * total


def _clip(v, lo, hi):
    return hi if v > hi else (lo if v < lo else v)


def naive_closed_loop(
    r,
    noise,
    *,
    mode,
    fs,
    plant_tf,
    delay,
    filter_tf,
    plant_model=None,
    kp=0.0,
    ki=0.0,
    ff_model=None,
    K=0.0,
    substeps=1,
    u_lo=0.0,
    u_hi=5.0,
    q=0.0,
):
    """The closed loop of Fig. 3.8 written out sample by sample in plain Python.

    Sample ``k``: the plant's displacement ``x_k`` (G strictly proper, from currents up to
    ``k - 1``); the reading ``y_meas = Q(x_k + noise_k)``, ``Q(v) = q floor(v / q + 1/2)``;
    the filtered reading ``y = F y_meas`` (F strictly proper: readings up to ``k - 1``);
    the inversion-free feedforward (eq. 3.4, ``substeps`` Euler steps of ``h = Ts / M`` on a
    scratch model, then one committed step to the final ``z``); the PI ``u_fb = kp e + I``
    on ``e = r_k - y`` with conditional integration (``I += ki Ts e`` unless the total
    ``u_ff + u_fb`` is beyond a limit and ``e`` pushes it further); ``u = sat(u_ff + u_fb)``;
    then the plant: ``h = H(u)``, ``delay`` samples of delay, G.

    Parameters
    ----------
    r, noise : sequence of float
        Reference and sensor noise, m.
    mode : {"feedback", "feedforward", "both"}
    fs : float
        Sampling rate, Hz.
    plant_tf, filter_tf : (num, den)
        Continuous G(s) and F(s), discretised here by ZOH.
    delay : int
        Input delay of the plant, samples.
    plant_model, ff_model : NaiveRelayModel or None
        The plant's hysteresis (None: G sees the current) and the feedforward's model.
    kp, ki, K, substeps, u_lo, u_hi, q
        PI gains, the feedforward's gain and sub-steps, the current limits (A) and the
        reading's quantisation step (m, 0: none).

    Returns
    -------
    dict of numpy.ndarray
        ``u, u_ff, u_fb, x, h, y_meas, y, y_model``, one value per sample.
    """
    use_fb, use_ff = mode in ("feedback", "both"), mode in ("feedforward", "both")
    Ts = 1.0 / fs
    h_rest = plant_model.step(0.0) if plant_model is not None else 0.0
    G = NaiveDifference(*naive_zoh(*plant_tf, fs), u0=h_rest)
    F = NaiveDifference(*naive_zoh(*filter_tf, fs))
    line = [h_rest] * delay  # oldest first
    integ = 0.0
    z, y_star = u_lo, 0.0
    if ff_model is not None:
        y_star = ff_model.step(u_lo)
    out = {k: [] for k in ("u", "u_ff", "u_fb", "x", "h", "y_meas", "y", "y_model")}
    for rk, nk in zip(r, noise, strict=True):
        rk, nk = float(rk), float(nk)
        x = G.output()
        y_meas = x + nk
        if q > 0.0:
            y_meas = q * math.floor(y_meas / q + 0.5)
        y = F.output()
        F.push(y_meas, y)
        u_ff = 0.0
        if use_ff:
            if substeps == 1:
                z = _clip(z + K * Ts * (rk - y_star), u_lo, u_hi)
                y_star = ff_model.step(z)
            else:
                scratch, h_sub = ff_model.copy(), Ts / substeps
                for _ in range(substeps):
                    z = _clip(z + K * h_sub * (rk - y_star), u_lo, u_hi)
                    y_star = scratch.step(z)
                y_star = ff_model.step(z)
            u_ff = z
        u_fb = 0.0
        if use_fb:
            e = rk - y
            u_fb = kp * e + integ
            total = u_ff + u_fb
            if not ((total > u_hi and e > 0.0) or (total < u_lo and e < 0.0)):
                integ += ki * Ts * e
        u = _clip(u_ff + u_fb, u_lo, u_hi)
        h = plant_model.step(u) if plant_model is not None else u
        if delay:
            line.append(h)
            g_in = line.pop(0)
        else:
            g_in = h
        G.push(g_in, x)
        for name, v in (
            ("u", u),
            ("u_ff", u_ff),
            ("u_fb", u_fb),
            ("x", x),
            ("h", h),
            ("y_meas", y_meas),
            ("y", y),
            ("y_model", y_star),
        ):
            out[name].append(v)
    return {k: np.array(v) for k, v in out.items()}
