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

Relay rule (identical to :func:`msmctl.hysteresis._kernels.relay_step`): ``x <= beta``
gives -1, else ``x >= alpha`` gives +1, else the state is kept.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl._numba import njit

# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------


def _as_1d(name: str, x, n: int | None = None) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name}: expected length {n}, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a


def _check_grid(alpha, beta) -> tuple[np.ndarray, np.ndarray]:
    a = _as_1d("alpha", alpha)
    b = _as_1d("beta", beta, a.shape[0])
    if a.shape[0] == 0:
        raise ValueError("alpha: the grid has no relays")
    # float rounding on the thesis mesh's diagonal (linspace(hi, lo) vs linspace(lo, hi))
    tol = 16.0 * np.finfo(np.float64).eps * max(float(np.abs(a).max()), float(np.abs(b).max()))
    if np.any(b - a > tol):
        raise ValueError("alpha, beta: every relay needs alpha >= beta (Preisach half-plane)")
    return a, b


def _check_uy(u, y) -> tuple[np.ndarray, np.ndarray]:
    u = _as_1d("u", u)
    y = _as_1d("y", y, u.shape[0])
    return u, y


# ---------------------------------------------------------------------------------------
# relay kernels
# ---------------------------------------------------------------------------------------


class RelayIndex:
    """Relay thresholds sorted once so a sample's switched relays are found by range scan.

    Parameters
    ----------
    alpha, beta : array_like
        Up and down thresholds (A), ``alpha >= beta``.

    Attributes
    ----------
    order_a, a_sorted : numpy.ndarray
        Permutation sorting ``alpha`` and the sorted values (up-moves scan these).
    order_b, b_sorted : numpy.ndarray
        The same for ``beta`` (down-moves).
    """

    def __init__(self, alpha, beta) -> None:
        self.alpha, self.beta = _check_grid(alpha, beta)
        self.order_a = np.argsort(self.alpha, kind="stable").astype(np.int64)
        self.a_sorted = np.ascontiguousarray(self.alpha[self.order_a])
        self.order_b = np.argsort(self.beta, kind="stable").astype(np.int64)
        self.b_sorted = np.ascontiguousarray(self.beta[self.order_b])

    @property
    def n(self) -> int:
        """Number of relays ``L``."""
        return int(self.alpha.shape[0])

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(alpha, beta, order_a, a_sorted, order_b, b_sorted)`` for the kernels."""
        return (self.alpha, self.beta, self.order_a, self.a_sorted, self.order_b, self.b_sorted)


@njit
def _relay_rule(a, b, s, x):
    if x <= b:
        return -1.0
    if x >= a:
        return 1.0
    return s


@njit
def switch_relays(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, x_prev, x, full,
                  idx, sgn):
    """Apply input ``x`` to the relays; record which switched and in which direction.

    After any sample at input ``x_prev`` every relay with ``beta >= x_prev`` is -1 and every
    relay with ``alpha <= x_prev < ...`` above its beta is +1, so on an up-move only relays
    with ``alpha`` in ``[x_prev, x]`` can switch (on), on a down-move only those with
    ``beta`` in ``[x, x_prev]`` (off): a binary search plus a scan over that range.
    ``full`` forces a pass over all relays (first sample, or a state set from outside).

    Returns the number ``n`` of switched relays; ``idx[:n]`` holds their indices and
    ``sgn[:n]`` the new states (+1 for S+, -1 for S-).
    """
    n = 0
    if full:
        for i in range(alpha.shape[0]):
            s = _relay_rule(alpha[i], beta[i], state[i], x)
            if s != state[i]:
                state[i] = s
                idx[n] = i
                sgn[n] = s
                n += 1
        return n
    if x > x_prev:
        lo = np.searchsorted(a_sorted, x_prev, side="left")
        hi = np.searchsorted(a_sorted, x, side="right")
        for j in range(lo, hi):
            i = order_a[j]
            s = _relay_rule(alpha[i], beta[i], state[i], x)
            if s != state[i]:
                state[i] = s
                idx[n] = i
                sgn[n] = s
                n += 1
    elif x < x_prev:
        lo = np.searchsorted(b_sorted, x, side="left")
        hi = np.searchsorted(b_sorted, x_prev, side="right")
        for j in range(lo, hi):
            i = order_b[j]
            s = _relay_rule(alpha[i], beta[i], state[i], x)
            if s != state[i]:
                state[i] = s
                idx[n] = i
                sgn[n] = s
                n += 1
    return n


@njit
def _relay_states(alpha, beta, state, u, out):
    # out[k, i]: relay states after sample k (int8); the obvious O(N L) loop
    for k in range(u.shape[0]):
        x = u[k]
        for i in range(alpha.shape[0]):
            s = _relay_rule(alpha[i], beta[i], state[i], x)
            state[i] = s
            out[k, i] = np.int8(s)


@njit
def _relay_history_keys(alpha, beta, state, u, c, keys, ever):
    # keys[i] = sum_k gamma_i(k) c_k: equal bits for equal state histories (same sums in
    # the same order), distinct ones differ unless c conspires; ever[i]: switched at all
    for k in range(u.shape[0]):
        x = u[k]
        ck = c[k]
        for i in range(alpha.shape[0]):
            s = _relay_rule(alpha[i], beta[i], state[i], x)
            if k > 0 and s != state[i]:
                ever[i] = 1
            state[i] = s
            keys[i] += s * ck


def relay_groups(alpha, beta, u, state=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group the relays whose state histories over ``u`` are identical.

    Such relays have identical regressors: no data from ``u`` can tell their weights
    apart, only their sum. Fitting one column per group shrinks a fine mesh to the
    distinct histories the excitation produces (a few hundred for n = 100..200).

    Returns
    -------
    rep : numpy.ndarray
        Index of one representative relay per group.
    group : numpy.ndarray
        Group number of each relay (``rep[group[i]]`` behaves like relay ``i``).
    switched : numpy.ndarray
        Boolean per relay: switched at least once after the first sample.
    """
    a, b = _check_grid(alpha, beta)
    u = _as_1d("u", u)
    st = -np.ones(a.shape[0]) if state is None else _as_1d("state", state, a.shape[0]).copy()
    # a fixed irrational sequence (not random numbers) as the hash coefficients
    c = np.cos(np.arange(u.shape[0]) * 0.6180339887498949 + 0.3) + 1.7
    keys = np.zeros(a.shape[0])
    ever = np.zeros(a.shape[0], dtype=np.int8)
    _relay_history_keys(a, b, st, u, c, keys, ever)
    _, rep, group = np.unique(keys, return_index=True, return_inverse=True)
    return rep.astype(np.int64), group.astype(np.int64), ever.astype(bool)


def relay_states(alpha, beta, u, state=None) -> np.ndarray:
    """Relay states over an input record (the regressors of a Preisach model).

    Parameters
    ----------
    alpha, beta : array_like
        Thresholds (A).
    u : array_like
        Input samples (A).
    state : array_like, optional
        Initial relay states (default all -1, as in thesis Appendix A.1).

    Returns
    -------
    numpy.ndarray
        ``(len(u), L)`` int8 array of +-1.
    """
    a, b = _check_grid(alpha, beta)
    u = _as_1d("u", u)
    st = -np.ones(a.shape[0]) if state is None else _as_1d("state", state, a.shape[0]).copy()
    out = np.empty((u.shape[0], a.shape[0]), dtype=np.int8)
    _relay_states(a, b, st, u, out)
    return out


# ---------------------------------------------------------------------------------------
# linear path between the hysteresis output and the measurement
# ---------------------------------------------------------------------------------------


class LinearPath:
    """A known linear path ``h`` from hysteresis output to measurement: state space + delay.

    The blocks (each a :class:`msmctl.dynamics.DiscreteLTI`, e.g. normalised G then F) are
    composed in series into one state-space model; the integer ``delay`` (samples) is applied
    at its input (LTI blocks commute). Sample timing follows :mod:`msmctl.dynamics`: output
    from the current state, then the state advances.

    Parameters
    ----------
    blocks : sequence of DiscreteLTI
        Blocks in signal order.
    delay : int
        Input delay in samples.

    Attributes
    ----------
    A, B, C, D : numpy.ndarray / float
        Composite discrete state space.
    delay : int
    """

    def __init__(self, blocks=(), delay: int = 0) -> None:
        if int(delay) != delay or delay < 0:
            raise ValueError(f"delay: expected a whole number of samples >= 0, got {delay!r}")
        self.delay = int(delay)
        A = np.zeros((0, 0))
        B = np.zeros(0)
        C = np.zeros(0)
        D = 1.0
        for blk in blocks:
            # series: x1 <- A1 x1 + B1 u, v = C1 x1 + D1 u; x2 <- A2 x2 + B2 v, y = C2 x2 + D2 v
            o = blk.order  # the minimal realisation: the kernels' zero padding is not needed
            A2, B2, C2, D2 = blk.A[:o, :o], blk.B[:o], blk.C[:o], float(blk.D)
            n1, n2 = A.shape[0], A2.shape[0]
            An = np.zeros((n1 + n2, n1 + n2))
            An[:n1, :n1] = A
            An[n1:, :n1] = np.outer(B2, C)
            An[n1:, n1:] = A2
            B = np.concatenate([B, B2 * D])
            C = np.concatenate([D2 * C, C2])
            D = D2 * D
            A = An
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.B = np.ascontiguousarray(B, dtype=np.float64)
        self.C = np.ascontiguousarray(C, dtype=np.float64)
        self.D = float(D)

    @property
    def order(self) -> int:
        """Number of states of the composite model."""
        return int(self.A.shape[0])

    def dc_gain(self) -> float:
        """Static gain of the path (1 for normalised G and F)."""
        if self.order == 0:
            return self.D
        return float(self.C @ np.linalg.solve(np.eye(self.order) - self.A, self.B) + self.D)

    def simulate(self, v) -> np.ndarray:
        """Filter a signal through the path from rest (zero state, zero delay buffer)."""
        v = _as_1d("v", v)
        out = np.empty_like(v)
        _path_run(self.A, self.B, self.C, self.D, self.delay, v, out)
        return out

    def impulse_response(self, tol: float = 1e-9, max_len: int = 20000) -> np.ndarray:
        """Truncated impulse response ``g``: cut where the remaining tail of ``|g|`` is
        below ``tol`` times its total (estimated from the slowest pole's decay)."""
        n = max_len
        imp = np.zeros(n)
        imp[0] = 1.0
        g = self.simulate(imp)
        tail = np.cumsum(np.abs(g[::-1]))[::-1]
        total = tail[0] if tail[0] > 0 else 1.0
        keep = np.nonzero(tail > tol * total)[0]
        m = int(keep[-1]) + 1 if keep.size else 1
        return np.ascontiguousarray(g[:m])


@njit
def _path_run(A, B, C, D, delay, v, out):
    n = A.shape[0]
    x = np.zeros(n)
    xn = np.zeros(n)
    buf = np.zeros(delay)
    p = 0
    for k in range(v.shape[0]):
        vin = v[k]
        if delay > 0:
            tmp = buf[p]
            buf[p] = vin
            p += 1
            if p == delay:
                p = 0
            vin = tmp
        y = D * vin
        for i in range(n):
            y += C[i] * x[i]
        for i in range(n):
            acc = B[i] * vin
            for j in range(n):
                acc += A[i, j] * x[j]
            xn[i] = acc
        for i in range(n):
            x[i] = xn[i]
        out[k] = y


@njit
def _filtered_relay_regressors(alpha, beta, state, A, B, C, D, dc, delay, u, step, out):
    # every relay's state signal through the path, all columns in one pass over u. The path
    # filters gamma_i - gamma_i(0) from a zero state (so it starts at rest under the initial
    # states) and dc * gamma_i(0) is added back: out[r, i] = filtered state at sample r*step
    L = alpha.shape[0]
    n = A.shape[0]
    g0 = state.copy()
    x = np.zeros((L, n))
    xn = np.zeros(n)
    buf = np.zeros((max(delay, 1), L))
    p = 0
    r = 0
    for k in range(u.shape[0]):
        xk = u[k]
        keep = k % step == 0
        for i in range(L):
            s = _relay_rule(alpha[i], beta[i], state[i], xk)
            state[i] = s
            vin = s - g0[i]
            if delay > 0:
                tmp = buf[p, i]
                buf[p, i] = vin
                vin = tmp
            y = D * vin
            for a in range(n):
                y += C[a] * x[i, a]
            for a in range(n):
                acc = B[a] * vin
                for b in range(n):
                    acc += A[a, b] * x[i, b]
                xn[a] = acc
            for a in range(n):
                x[i, a] = xn[a]
            if keep:
                out[r, i] = y + dc * g0[i]
        if delay > 0:
            p += 1
            if p == delay:
                p = 0
        if keep:
            r += 1


def filtered_relay_regressors(alpha, beta, u, path: LinearPath, step: int = 1,
                              state=None) -> np.ndarray:
    """Hammerstein regressors: each relay's state signal filtered through ``path``.

    The path starts at rest under the relay states of the first sample (a plant that has
    sat there for a long time), as :func:`filter_signal` rests under ``v[0]``.

    Parameters
    ----------
    alpha, beta : array_like
        Thresholds (A).
    u : array_like
        Input record (A).
    path : LinearPath
        The linear path (e.g. normalised G, delay, F).
    step : int
        Keep every ``step``-th row (memory stays bounded; the filter still runs on every
        sample).
    state : array_like, optional
        Relay states before the first sample (default all -1).

    Returns
    -------
    numpy.ndarray
        ``(ceil(len(u) / step), L)`` float64 regressors, in the units of the relay states.
        For fixed weights ``w``, ``phi @ w`` equals ``path`` applied to ``sum w_i gamma_i``.
    """
    a, b = _check_grid(alpha, beta)
    u = _as_1d("u", u)
    if int(step) != step or step < 1:
        raise ValueError(f"step: expected a whole number >= 1, got {step!r}")
    st = -np.ones(a.shape[0]) if state is None else _as_1d("state", state, a.shape[0]).copy()
    if u.shape[0]:
        # at rest under the states after the first sample, as filter_signal rests at v[0]
        st = np.where(u[0] <= b, -1.0, np.where(u[0] >= a, 1.0, st))
    rows = (u.shape[0] + step - 1) // step
    out = np.empty((rows, a.shape[0]))
    _filtered_relay_regressors(a, b, st, path.A, path.B, path.C, path.D, path.dc_gain(),
                               path.delay, u, int(step), out)
    return out


def filter_signal(path: LinearPath | None, v: np.ndarray, v0: float | None = None) -> np.ndarray:
    """``path`` applied to ``v`` starting at rest under the constant ``v0`` (default
    ``v[0]``); the identity when ``path`` is None."""
    v = _as_1d("v", v)
    if path is None:
        return v.copy()
    base = float(v[0]) if v0 is None else float(v0)
    return path.simulate(v - base) + path.dc_gain() * base


# ---------------------------------------------------------------------------------------
# online recursive identification (thesis section 4.1)
# ---------------------------------------------------------------------------------------

#: layout of the plain identifier's scalar memory ``mem``
M_UPREV, M_YPREV, M_SHAT, M_OFFSET, M_STARTED, M_NSW, M_GAIN, M_OFFGAIN, M_FIXOFF = range(9)
MEM_SIZE = 9


@njit
def ident_step(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, w, mem, idx, sgn,
               wold, u, y):
    """One sample of the direct recursive identifier (eqs. 4.1-4.6); returns e(k).

    ``state`` (relay states), ``w`` (weights) and ``mem`` (see ``M_*``) are updated in
    place; ``idx``/``sgn``/``wold`` (length L) receive the switched relays, their new states
    and their weights before the correction (``mem[M_NSW]`` of them). Allocation-free, so a
    closed-loop kernel can call it every sample (the adaptive mode of section 5.1).
    """
    if mem[M_STARTED] == 0.0:
        n = switch_relays(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, u, u,
                          True, idx, sgn)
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
    n = switch_relays(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, mem[M_UPREV],
                      u, False, idx, sgn)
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


@njit
def _ident_run(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, w, mem, idx, sgn,
               wold, u, y, w_true, werr_sq, e_out, werr_out, ever):
    track = w_true.shape[0] > 0
    for k in range(u.shape[0]):
        e = ident_step(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, w, mem, idx,
                       sgn, wold, u[k], y[k])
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


class _PreisachEstimatorBase:
    """Shared grid handling, model export and storage of the Preisach identifiers."""

    def _init_grid(self, alpha, beta, initial_weight, offset, true_weights):
        self.index_ = RelayIndex(alpha, beta)
        self.alpha = self.index_.alpha
        self.beta = self.index_.beta
        if not np.isfinite(initial_weight):
            raise ValueError(f"initial_weight: expected a finite number, got {initial_weight!r}")
        self.initial_weight = float(initial_weight)
        if offset is not None and not np.isfinite(offset):
            raise ValueError(f"offset: expected a finite number or None, got {offset!r}")
        self.offset = offset
        self.true_weights = (None if true_weights is None
                             else _as_1d("true_weights", true_weights, self.index_.n))

    @property
    def n_relays(self) -> int:
        """Number of relays ``L``."""
        return self.index_.n

    def predict(self, u) -> np.ndarray:
        """Output of the identified hysteresis model on ``u`` from the initial relay states
        (offset + sum w_i gamma_i, in the measurement's units; no linear path)."""
        g = relay_states(self.alpha, self.beta, u)
        return self.offset_ + g @ self.weights_

    def to_model(self):
        """The identified model as a :class:`msmctl.hysteresis.Preisach` (scale 1, offset)."""
        from msmctl.hysteresis import Preisach

        return Preisach(self.alpha.copy(), self.beta.copy(), self.weights_.copy(),
                        scale=1.0, offset=float(self.offset_))


class RecursivePreisachIdentifier(_PreisachEstimatorBase):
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

    def __init__(self, alpha, beta, initial_weight: float = 1e-9, offset: float | None = None,
                 gain: float = 1.0, offset_gain: float = 1e-3, true_weights=None) -> None:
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
        L = self.n_relays
        self.weights_ = np.full(L, self.initial_weight)
        self.state_ = -np.ones(L)
        self.mem_ = np.zeros(MEM_SIZE)
        self.mem_[M_GAIN] = self.gain
        self.mem_[M_OFFGAIN] = self.offset_gain
        if self.offset is not None:
            self.mem_[M_FIXOFF] = 1.0
            self.mem_[M_OFFSET] = float(self.offset)
        self._idx = np.zeros(L, dtype=np.int64)
        self._sgn = np.zeros(L)
        self._wold = np.zeros(L)
        self._werr_sq = np.zeros(1)
        if self.true_weights is not None:
            d = self.weights_ - self.true_weights
            self._werr_sq[0] = float(d @ d)
        self.diff_error_ = np.zeros(0)
        self.weight_error_ = None if self.true_weights is None else np.zeros(0)
        self._ever = np.zeros(L, dtype=np.int8)

    def fit(self, u, y) -> RecursivePreisachIdentifier:
        """Identify from scratch on a record (``u`` in A, ``y`` in output units)."""
        self._start()
        return self.partial_fit(u, y)

    def partial_fit(self, u, y) -> RecursivePreisachIdentifier:
        """Continue the online identification with more samples (state carries over)."""
        u, y = _check_uy(u, y)
        if not hasattr(self, "weights_"):
            self._start()
        e = np.empty(u.shape[0])
        werr = np.empty(u.shape[0] if self.true_weights is not None else 0)
        wt = self.true_weights if self.true_weights is not None else np.zeros(0)
        _ident_run(*self.index_.arrays(), self.state_, self.weights_, self.mem_, self._idx,
                   self._sgn, self._wold, u, y, wt, self._werr_sq, e, werr, self._ever)
        self.diff_error_ = np.concatenate([self.diff_error_, e])
        if self.true_weights is not None:
            self.weight_error_ = np.concatenate([self.weight_error_, werr])
        return self

    @property
    def switched_(self) -> np.ndarray:
        """Boolean per relay: switched at least once after the first sample."""
        return self._ever.astype(bool)

    @property
    def offset_(self) -> float:
        return float(self.mem_[M_OFFSET])

    @property
    def n_unswitched_(self) -> int:
        """Relays the data never switched (their weights stay at ``initial_weight``)."""
        return int(np.count_nonzero(~self.switched_))

    def kernel_arrays(self) -> dict[str, np.ndarray]:
        """The arrays :func:`ident_step` takes, for a closed-loop kernel (shared, mutable)."""
        if not hasattr(self, "weights_"):
            self._start()
        a = self.index_
        return {"alpha": a.alpha, "beta": a.beta, "order_a": a.order_a, "a_sorted": a.a_sorted,
                "order_b": a.order_b, "b_sorted": a.b_sorted, "state": self.state_,
                "w": self.weights_, "mem": self.mem_, "idx": self._idx, "sgn": self._sgn,
                "wold": self._wold}


# ---------------------------------------------------------------------------------------
# online identification through a known linear path (section 4.3, done right)
# ---------------------------------------------------------------------------------------

#: scalar memory layout of the filtered identifier
(F_UPREV, F_YPREV, F_STARTED, F_K, F_HEAD, F_COUNT, F_GAIN, F_EPS, F_OFFSET, F_OFFGAIN,
 F_FIXOFF, F_SHAT, F_NTOUCH, F_DPOS, F_NSW, F_DC, F_SH0) = range(17)
FMEM_SIZE = 17


@njit
def ident_step_filtered(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, w, mem,
                        idx, sgn, g, ev_rel, ev_t, ev_s, dphi, touched, tlist,
                        A, B, C, D, px, pxn, dbuf, u, y):
    """One sample of the recursive identifier through a known linear path; returns e_f(k).

    The measurement is ``y = h * (c + sum w_i gamma_i) + noise`` with ``h`` the path (impulse
    response ``g``, length M). Each relay's filtered regressor ``phi_i = h * gamma_i`` has
    increments ``dphi_i(k) = sum_s 2 sigma_s g(k - t_s)`` over its switches ``(t_s,
    sigma_s)`` within the last M samples, so only relays switched within the window have a
    non-zero regressor increment. Events ``(relay, time, sign)`` live in a chronological
    ring buffer (``ev_*``); per sample the cost is the number of events in the window.

    Update (NLMS on the differential error with filtered regressors):
    ``e_f = y(k) - y(k-1) - sum_i w_i dphi_i(k)``, ``w_i += gain e_f dphi_i / (eps +
    ||dphi||^2)``. The offset is tracked on the level, with the model output filtered
    through the path's state space (``A, B, C, D``, ``px``/``pxn`` states, ``dbuf`` delay).
    """
    L = w.shape[0]
    M = g.shape[0]
    cap = ev_rel.shape[0]
    k = int(mem[F_K])
    if mem[F_STARTED] == 0.0:
        switch_relays(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, u, u, True,
                      idx, sgn)
        sh = 0.0
        for i in range(L):
            sh += w[i] * state[i]
        mem[F_SHAT] = sh
        # the path rests under the first model output: filter sh - sh0, add dc * sh0
        mem[F_SH0] = sh
        for i in range(px.shape[0]):
            px[i] = 0.0
        for i in range(dbuf.shape[0]):
            dbuf[i] = 0.0
        if mem[F_FIXOFF] == 0.0:
            mem[F_OFFSET] = y - mem[F_DC] * sh
        mem[F_UPREV] = u
        mem[F_YPREV] = y
        mem[F_STARTED] = 1.0
        mem[F_K] = 1.0
        mem[F_NSW] = 0.0
        return 0.0
    n = switch_relays(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, mem[F_UPREV],
                      u, False, idx, sgn)
    head = int(mem[F_HEAD])
    count = int(mem[F_COUNT])
    sh = mem[F_SHAT]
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
    # expire events older than the impulse response
    while count > 0 and k - ev_t[head] >= M:
        head += 1
        if head == cap:
            head = 0
        count -= 1
    # accumulate the regressor increments of the relays with events in the window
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
    mem[F_SHAT] = sh
    # filtered model level for the offset estimate (path applied to sum w gamma)
    vin = sh - mem[F_SH0]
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
    ns = A.shape[0]
    yf = D * vin + mem[F_DC] * mem[F_SH0]
    for a in range(ns):
        yf += C[a] * px[a]
    for a in range(ns):
        acc = B[a] * vin
        for b in range(ns):
            acc += A[a, b] * px[b]
        pxn[a] = acc
    for a in range(ns):
        px[a] = pxn[a]
    if mem[F_FIXOFF] == 0.0 and k > M:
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
def _ident_run_filtered(alpha, beta, order_a, a_sorted, order_b, b_sorted, state, w, mem, idx,
                        sgn, g, ev_rel, ev_t, ev_s, dphi, touched, tlist, A, B, C, D, px, pxn,
                        dbuf, u, y, w_true, e_out, werr_out, werr_every, ever):
    track = w_true.shape[0] > 0
    for k in range(u.shape[0]):
        e_out[k] = ident_step_filtered(alpha, beta, order_a, a_sorted, order_b, b_sorted,
                                       state, w, mem, idx, sgn, g, ev_rel, ev_t, ev_s, dphi,
                                       touched, tlist, A, B, C, D, px, pxn, dbuf, u[k], y[k])
        for j in range(int(mem[F_NSW])):
            ever[idx[j]] = 1
        if track:
            if k % werr_every == 0:
                s = 0.0
                for i in range(w.shape[0]):
                    d = w[i] - w_true[i]
                    s += d * d
                werr_out[k // werr_every] = np.sqrt(s)


class FilteredPreisachIdentifier(_PreisachEstimatorBase):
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

    def __init__(self, alpha, beta, path: LinearPath, initial_weight: float = 1e-9,
                 offset: float | None = None, gain: float = 0.5, eps: float = 1e-3,
                 offset_gain: float = 1e-3, tol: float = 1e-7, true_weights=None,
                 werr_every: int = 20) -> None:
        self._init_grid(alpha, beta, initial_weight, offset, true_weights)
        if not isinstance(path, LinearPath):
            raise ValueError("path: expected a msmctl.identification.LinearPath")
        if not (0.0 < gain < 2.0):
            raise ValueError(f"gain: expected 0 < gain < 2, got {gain!r}")
        if not (eps >= 0.0):
            raise ValueError(f"eps: expected eps >= 0, got {eps!r}")
        if int(werr_every) != werr_every or werr_every < 1:
            raise ValueError(f"werr_every: expected a whole number >= 1, got {werr_every!r}")
        self.path = path
        self.gain = float(gain)
        self.eps = float(eps)
        self.offset_gain = float(offset_gain)
        self.tol = float(tol)
        self.werr_every = int(werr_every)

    def _start(self) -> None:
        L = self.n_relays
        self.g_ = self.path.impulse_response(self.tol)
        M = self.g_.shape[0]
        self.weights_ = np.full(L, self.initial_weight)
        self.state_ = -np.ones(L)
        self.mem_ = np.zeros(FMEM_SIZE)
        self.mem_[F_GAIN] = self.gain
        self.mem_[F_EPS] = self.eps * (2.0 * float(np.max(np.abs(self.g_)))) ** 2
        self.mem_[F_OFFGAIN] = self.offset_gain
        if self.offset is not None:
            self.mem_[F_FIXOFF] = 1.0
            self.mem_[F_OFFSET] = float(self.offset)
        cap = L * M
        self._ev = (np.zeros(cap, dtype=np.int64), np.zeros(cap, dtype=np.int64), np.zeros(cap))
        self._idx = np.zeros(L, dtype=np.int64)
        self._sgn = np.zeros(L)
        self._dphi = np.zeros(L)
        self._touched = np.zeros(L, dtype=np.int8)
        self._tlist = np.zeros(L, dtype=np.int64)
        n = self.path.order
        self._px = np.zeros(n)
        self._pxn = np.zeros(n)
        self._dbuf = np.zeros(self.path.delay)
        self.mem_[F_DC] = self.path.dc_gain()
        self.diff_error_ = np.zeros(0)
        self.weight_error_ = None if self.true_weights is None else np.zeros(0)
        self._ever = np.zeros(L, dtype=np.int8)

    def fit(self, u, y) -> FilteredPreisachIdentifier:
        """Identify from scratch on a record of input ``u`` (A) and measurement ``y``."""
        self._start()
        return self.partial_fit(u, y)

    def partial_fit(self, u, y) -> FilteredPreisachIdentifier:
        """Continue the online identification with more samples."""
        u, y = _check_uy(u, y)
        if not hasattr(self, "weights_"):
            self._start()
        e = np.empty(u.shape[0])
        wt = self.true_weights if self.true_weights is not None else np.zeros(0)
        nrec = (u.shape[0] + self.werr_every - 1) // self.werr_every if wt.size else 0
        werr = np.empty(nrec)
        p = self.path
        _ident_run_filtered(*self.index_.arrays(), self.state_, self.weights_, self.mem_,
                            self._idx, self._sgn, self.g_, *self._ev, self._dphi,
                            self._touched, self._tlist, p.A, p.B, p.C, p.D, self._px,
                            self._pxn, self._dbuf, u, y, wt, e, werr, self.werr_every,
                            self._ever)
        self.diff_error_ = np.concatenate([self.diff_error_, e])
        if self.true_weights is not None:
            self.weight_error_ = np.concatenate([self.weight_error_, werr])
        return self

    @property
    def offset_(self) -> float:
        """Model offset ``c`` before the path (the level offset divided by the DC gain)."""
        return float(self.mem_[F_OFFSET]) / float(self.mem_[F_DC])

    @property
    def switched_(self) -> np.ndarray:
        """Boolean per relay: switched at least once after the first sample."""
        return self._ever.astype(bool)

    @property
    def n_unswitched_(self) -> int:
        return int(np.count_nonzero(~self.switched_))


# ---------------------------------------------------------------------------------------
# offline fits
# ---------------------------------------------------------------------------------------


class PreisachNNLS(_PreisachEstimatorBase):
    """Offline Preisach weights by non-negative least squares, with a free offset.

    Solves ``min ||Phi w + c 1 - y||`` over ``w >= 0`` and free ``c`` with
    :func:`scipy.optimize.lsq_linear`, where ``Phi`` holds the relay states over the record
    -- or, with a ``path``, the relay states filtered through it (Hammerstein structure:
    hysteresis, then normalised G, delay and sensor filter F), so the fit compares like
    with like. Relays the excitation never switched are constant columns confounded with
    the offset: they are dropped (weight 0) and counted in ``n_unswitched_``.

    Parameters
    ----------
    alpha, beta : array_like
        Relay thresholds (A).
    path : LinearPath, optional
        Known linear path between hysteresis and measurement.
    step : int
        Keep every ``step``-th sample as a regression row (bounded memory).
    skip : int
        Samples dropped at the start (filter transient from rest).
    merge : bool
        Fit one column per group of relays with identical state histories
        (:func:`relay_groups`) and share the group's weight equally among its relays:
        the same least-squares problem without its indistinguishable columns, so a fine
        mesh costs only its distinct columns.

    Attributes
    ----------
    weights_, offset_ : as for the online identifiers
    n_columns_ : int
        Columns of the regression (distinct switched histories when merging).
    n_unswitched_ : int
    switched_ : numpy.ndarray
    residual_rms_ : float
        RMS residual of the fit on the kept rows (units of ``y``).
    """

    def __init__(self, alpha, beta, path: LinearPath | None = None, step: int = 10,
                 skip: int = 0, merge: bool = True) -> None:
        self._init_grid(alpha, beta, 0.0, None, None)
        self.merge = bool(merge)
        if path is not None and not isinstance(path, LinearPath):
            raise ValueError("path: expected a msmctl.identification.LinearPath or None")
        if int(step) != step or step < 1:
            raise ValueError(f"step: expected a whole number >= 1, got {step!r}")
        if int(skip) != skip or skip < 0:
            raise ValueError(f"skip: expected a whole number >= 0, got {skip!r}")
        self.path = path
        self.step = int(step)
        self.skip = int(skip)

    def regressors(self, u) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi, switched)``: the (filtered) relay regressors on the kept rows and which
        relays switched at least once over ``u``."""
        u = _as_1d("u", u)
        g = relay_states(self.alpha, self.beta, u)
        switched = np.any(g != g[:1], axis=0)
        if self.path is None:
            phi = g[:: self.step].astype(np.float64)
        else:
            phi = filtered_relay_regressors(self.alpha, self.beta, u, self.path, self.step)
        return phi, switched

    def fit(self, u, y) -> PreisachNNLS:
        """Fit on a record (``u`` in A, ``y`` measured, same length)."""
        from scipy.optimize import lsq_linear

        u, y = _check_uy(u, y)
        if self.merge:
            rep, group, sw = relay_groups(self.alpha, self.beta, u)
            # one column per switched group; unswitched relays are constant columns
            cols = rep[sw[rep]]
            sub = (self.alpha[cols], self.beta[cols])
            if self.path is None:
                phi = relay_states(*sub, u)[:: self.step].astype(np.float64)
            else:
                phi = filtered_relay_regressors(*sub, u, self.path, self.step)
        else:
            phi, sw = self.regressors(u)
            cols = np.nonzero(sw)[0]
            phi = phi[:, cols]
        yr = y[:: self.step]
        r0 = (self.skip + self.step - 1) // self.step
        phi, yr = phi[r0:], yr[r0:]
        if yr.shape[0] < 2:
            raise ValueError("u: record too short for the given step and skip")
        X = np.column_stack([phi, np.full(yr.shape[0], self.path.dc_gain()
                                          if self.path is not None else 1.0)])
        lb = np.concatenate([np.zeros(cols.size), [-np.inf]])
        res = lsq_linear(X, yr, bounds=(lb, np.full(cols.size + 1, np.inf)), method="bvls",
                         tol=1e-12, lsmr_tol="auto")
        w = np.zeros(self.n_relays)
        if self.merge:
            # share each group's weight equally (any split gives the same fit)
            gw = np.zeros(rep.size)
            gw[_positions(rep, cols)] = res.x[:-1]
            size = np.bincount(group, minlength=rep.size)
            w = np.where(sw, gw[group] / size[group], 0.0)
        else:
            w[cols] = res.x[:-1]
        # dropped relays sat at their initial state (-1) the whole time: weight 0, offset
        # absorbs them
        self.weights_ = w
        self._offset = float(res.x[-1])
        self.switched_ = sw
        self.n_columns_ = int(cols.size)
        self.residual_rms_ = float(np.sqrt(np.mean((X @ res.x - yr) ** 2)))
        return self

    @property
    def offset_(self) -> float:
        return self._offset

    @property
    def n_unswitched_(self) -> int:
        return int(np.count_nonzero(~self.switched_))


class RefinedPreisachNNLS(PreisachNNLS):
    """:class:`PreisachNNLS` in two passes: on the given mesh, then on the mesh refined
    (:func:`refine_relays`) around the relays the first pass gave weight.

    A narrow switching ramp (the actuator's are 0.05-0.09 A wide) needs thresholds placed
    within a fraction of its width; a uniform mesh fine enough everywhere costs
    ``O(n^2)`` regressors. Measured on ``fig4_8_actuator.yaml`` (noise and filter on):
    n = 35 alone 13.4 um validation RMSE; refined with 8 subdivisions, 2268 relays, 1.7 um.

    Parameters
    ----------
    alpha, beta, path, step, skip, merge
        As for :class:`PreisachNNLS` (the coarse mesh).
    subdivisions : int
        The refined spacing is the coarse spacing divided by this.
    fraction : float
        Relays with more than this fraction of the coarse fit's total weight are refined.

    Attributes
    ----------
    alpha, beta : numpy.ndarray
        After :meth:`fit`, the refined relay set the weights belong to.
    coarse_ : PreisachNNLS
        The first pass.
    """

    def __init__(self, alpha, beta, path: LinearPath | None = None, step: int = 10,
                 skip: int = 0, merge: bool = True, subdivisions: int = 8,
                 fraction: float = 0.01) -> None:
        super().__init__(alpha, beta, path=path, step=step, skip=skip, merge=merge)
        if int(subdivisions) != subdivisions or subdivisions < 1:
            raise ValueError(f"subdivisions: expected a whole number >= 1, got {subdivisions!r}")
        if not 0 <= fraction < 1:
            raise ValueError(f"fraction: expected 0 <= fraction < 1, got {fraction!r}")
        self.subdivisions = int(subdivisions)
        self.fraction = float(fraction)

    def fit(self, u, y) -> RefinedPreisachNNLS:
        """Fit the coarse mesh, refine it around the weighted relays, fit again."""
        kw = {"path": self.path, "step": self.step, "skip": self.skip, "merge": self.merge}
        self.coarse_ = PreisachNNLS(self.alpha, self.beta, **kw).fit(u, y)
        thresholds = np.unique(np.concatenate([self.alpha, self.beta]))
        gaps = np.diff(thresholds)
        spacing = float(np.median(gaps[gaps > 1e-9])) if gaps.size else 1.0
        a, b = refine_relays(self.alpha, self.beta, self.coarse_.weights_, spacing,
                             self.subdivisions, self.fraction)
        fine = PreisachNNLS(a, b, **kw).fit(u, y)
        self._init_grid(a, b, 0.0, None, None)
        self.weights_, self._offset = fine.weights_, fine._offset
        self.switched_, self.n_columns_ = fine.switched_, fine.n_columns_
        self.residual_rms_ = fine.residual_rms_
        return self


def refine_relays(alpha, beta, weights, spacing: float, subdivisions: int = 8,
                  fraction: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """A relay set refined around the relays that carry weight.

    Keeps every relay of ``(alpha, beta)`` and adds, around each relay whose weight exceeds
    ``fraction`` of the total, a local grid of ``(2 subdivisions + 1)^2`` relays at
    ``spacing / subdivisions`` covering one ``spacing`` either side (only ``beta <= alpha``).
    A coarse fit finds where the switching happens; the refined set places thresholds
    there finely, without the cost of a uniformly fine mesh.

    Returns
    -------
    alpha, beta : numpy.ndarray
        The refined relay set, sorted, without duplicates (thresholds rounded to 1e-9 A).
    """
    alpha = _as_1d("alpha", alpha)
    beta = _as_1d("beta", beta, alpha.size)
    w = _as_1d("weights", weights, alpha.size)
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing: expected a positive threshold spacing in A, got {spacing!r}")
    if int(subdivisions) != subdivisions or subdivisions < 1:
        raise ValueError(f"subdivisions: expected a whole number >= 1, got {subdivisions!r}")
    if not 0 <= fraction < 1:
        raise ValueError(f"fraction: expected 0 <= fraction < 1, got {fraction!r}")
    offsets = np.arange(-subdivisions, subdivisions + 1) * (spacing / subdivisions)
    da, db = (d.ravel() for d in np.meshgrid(offsets, offsets, indexing="ij"))
    parts = [np.column_stack([alpha, beta])]
    for i in np.flatnonzero(w > fraction * w.sum()):
        a, b = alpha[i] + da, beta[i] + db
        keep = b <= a
        parts.append(np.column_stack([a[keep], b[keep]]))
    pairs = np.unique(np.round(np.concatenate(parts), 9), axis=0)
    return pairs[:, 0].copy(), pairs[:, 1].copy()


def _positions(rep: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Group numbers of the representative relays ``cols`` (a subset of ``rep``)."""
    where = np.full(int(rep.max()) + 1 if rep.size else 0, -1, dtype=np.int64)
    where[rep] = np.arange(rep.size)
    return where[cols]


class KPFit:
    """Krasnosel'skii-Pokrovskii operator fit by :func:`scipy.optimize.least_squares`.

    Fits the thresholds, weights, ramp widths and offset of a
    :class:`msmctl.hysteresis.KP` model (its ``to_vector``/``from_vector``) to a record,
    optionally through the known linear path (model output filtered like the data).

    Parameters
    ----------
    start : KP, optional
        Starting model; default ``KP.actuator_staircase()``.
    path : LinearPath, optional
        Known linear path between hysteresis and measurement.
    step : int
        Residual on every ``step``-th sample.
    skip : int
        Samples dropped at the start.
    max_nfev : int
        Evaluation budget of the optimiser.

    Attributes
    ----------
    model_ : KP
        The fitted model.
    cost_ : float
        RMS residual on the kept samples (units of ``y``).
    """

    def __init__(self, start=None, path: LinearPath | None = None, step: int = 10,
                 skip: int = 0, max_nfev: int = 200) -> None:
        if path is not None and not isinstance(path, LinearPath):
            raise ValueError("path: expected a msmctl.identification.LinearPath or None")
        if int(step) != step or step < 1:
            raise ValueError(f"step: expected a whole number >= 1, got {step!r}")
        self.start = start
        self.path = path
        self.step = int(step)
        self.skip = int(skip)
        self.max_nfev = int(max_nfev)

    def _model(self, vec):
        # the optimiser's vector is KP.to_vector() followed by the offset
        return self.start_.from_vector(vec[:-1], offset=float(vec[-1]))

    def _simulate(self, vec, u):
        m = self._model(vec)
        m.reset()
        out = m.apply(u)
        if self.path is not None:
            out = filter_signal(self.path, out, out[0])
        return out

    def fit(self, u, y) -> KPFit:
        """Fit on a record (``u`` in A, ``y`` measured)."""
        from scipy.optimize import least_squares

        from msmctl.hysteresis import KP

        u, y = _check_uy(u, y)
        self.start_ = KP.actuator_staircase() if self.start is None else self.start
        v0 = np.concatenate([self.start_.to_vector(), [self.start_.offset]])
        sl = slice(self.skip, None, self.step)
        scale = float(np.ptp(y)) or 1.0

        def resid(v):
            try:
                return (self._simulate(v, u)[sl] - y[sl]) / scale
            except ValueError:  # a step left the valid region (beta + width > alpha)
                return np.full(y[sl].shape[0], 10.0)

        x_scale = np.where(np.abs(v0) > 0, np.abs(v0), scale)
        res = least_squares(resid, v0, x_scale=x_scale, max_nfev=self.max_nfev,
                            diff_step=1e-3)
        self.model_ = self._model(res.x)
        self.cost_ = float(np.sqrt(np.mean(res.fun ** 2)) * scale)
        self.nfev_ = int(res.nfev)
        return self

    def predict(self, u) -> np.ndarray:
        """Output of the fitted KP model on ``u`` from its initial state (no path)."""
        self.model_.reset()
        return self.model_.apply(u)


def summary(est: Any) -> dict[str, float]:
    """A few scalar facts about a fitted Preisach estimator (for run metrics)."""
    out = {"n_relays": float(est.n_relays), "n_unswitched": float(est.n_unswitched_),
           "offset": float(est.offset_)}
    if getattr(est, "weight_error_", None) is not None and est.weight_error_.size:
        out["weight_error_final"] = float(est.weight_error_[-1])
    return out
