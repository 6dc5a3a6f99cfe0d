"""The known linear path from hysteresis output to measurement (G, delay, F), and relay
regressors passed through it like the data (section 4.3)."""

from __future__ import annotations

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.hysteresis._kernels import relay_rule
from msmctl.blocks.lti import lti_step_rows
from msmctl.identification.relays import _as_1d, _check_grid, _whole


class LinearPath:
    """A known linear path ``h`` from hysteresis output to measurement: state space + delay.

    The blocks (each a :class:`msmctl.blocks.lti.DiscreteLTI`, e.g. normalised G then F) are
    composed in series into one state-space model; the integer ``delay`` (samples) is applied
    at its input (LTI blocks commute). Sample timing follows :mod:`msmctl.blocks.lti`: output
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
    noise_whitener : numpy.ndarray
        FIR coefficients that whiten white noise added inside the path (the sensor
        noise before the filter F: F's denominator, set by :func:`msmctl.build.make_path`);
        ``[1.0]`` when the noise is added at the end.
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
        self.noise_whitener = np.ones(1)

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
    x = np.zeros((1, n))
    xn = np.zeros(n)
    vin = np.zeros(1)
    y = np.zeros(1)
    buf = np.zeros(delay)
    p = 0
    for k in range(v.shape[0]):
        vin[0] = v[k]
        if delay > 0:
            tmp = buf[p]
            buf[p] = vin[0]
            p += 1
            if p == delay:
                p = 0
            vin[0] = tmp
        y[0] = -0.0
        lti_step_rows(A, B, C, D, x, xn, vin, y)
        out[k] = y[0]


#: filter states below this magnitude are set to 0 in the regressors (see
#: :func:`filtered_relay_regressors`)
FLUSH_BELOW = 1e-250


@njit
def _filtered_relay_regressors(alpha, beta, state, A, B, C, D, dc, delay, u, step, flush, out):
    # every relay's state signal through the path, all columns in one pass over u. The path
    # filters gamma_i - gamma_i(0) from a zero state (so it starts at rest under the initial
    # states) and dc * gamma_i(0) is added back: out[r, i] = filtered state at sample r*step
    L = alpha.shape[0]
    n = A.shape[0]
    g0 = state.copy()
    x = np.zeros((L, n))
    xn = np.zeros(n)
    buf = np.zeros((max(delay, 1), L))
    # the rows the path must step this sample, gathered. A relay whose last step left its
    # filter state unchanged (a fixed point: at rest at 0, or settled under its switched
    # input) and whose input is the same again would repeat that step exactly, so it is
    # skipped: only relays near the input cost anything. (Its state may be the other zero,
    # +-0.0, from the one it would have; out adds dc * g0 != 0, so the bits are the same.)
    skip_steady = dc != 0.0
    rows = np.empty(L, dtype=np.int64)
    steady = np.zeros(L, dtype=np.bool_)
    vprev = np.zeros(L)
    xa = np.zeros((L, n))
    va = np.zeros(L)
    ya = np.zeros(L)
    y = np.zeros(L)
    p = 0
    r = 0
    for k in range(u.shape[0]):
        xk = u[k]
        m = 0
        for i in range(L):
            relay_rule(state, i, alpha[i], beta[i], xk)
            v = state[i] - g0[i]
            if delay > 0:
                tmp = buf[p, i]
                buf[p, i] = v
                v = tmp
            if steady[i] and v == vprev[i]:
                continue
            # a relay back at its initial state leaves its filter decaying toward 0, for
            # tens of thousands of samples as subnormal floats (each multiply ~100 cycles)
            for a in range(n):
                xv = x[i, a]
                if abs(xv) < flush:
                    xv = 0.0
                    x[i, a] = 0.0
                xa[m, a] = xv
            va[m] = v
            ya[m] = -0.0
            rows[m] = i
            vprev[i] = v
            m += 1
        lti_step_rows(A, B, C, D, xa[:m], xn, va[:m], ya[:m])
        for j in range(m):
            i = rows[j]
            same = skip_steady
            for a in range(n):
                if xa[j, a] != x[i, a]:
                    same = False
                x[i, a] = xa[j, a]
            steady[i] = same
            y[i] = ya[j]
        if k % step == 0:
            for i in range(L):
                out[r, i] = y[i] + dc * g0[i]
            r += 1
        if delay > 0:
            p += 1
            if p == delay:
                p = 0


def filtered_relay_regressors(
    alpha,
    beta,
    u,
    path: LinearPath,
    step: int = 1,
    state=None,
    flush: float = FLUSH_BELOW,
    out: np.ndarray | None = None,
) -> np.ndarray:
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
    flush : float
        Filter states of magnitude below this are set to 0 before each sample (0: never).
        A relay back at its initial state has a filter state decaying toward 0, which
        otherwise spends tens of thousands of samples as subnormal floats, where every
        multiply is far slower. A regressor is ``dc * gamma_i(0) = +-dc`` plus the filtered
        part, so a state of 1e-250 is some 234 orders of magnitude below the last bit of the
        regressor: flushing leaves every regressor bit-identical (checked on the thesis's
        Fig. 4.8 record, and in the tests); a relay whose filter has reached a fixed
        point under an unchanged input is skipped (it would repeat its step exactly).
    out : numpy.ndarray, optional
        Where to write the regressors: float64, shape ``(ceil(len(u) / step), L)``, any
        memory layout (e.g. the leading columns of a Fortran-ordered least-squares matrix,
        so the caller needs no second copy).

    Returns
    -------
    numpy.ndarray
        ``(ceil(len(u) / step), L)`` float64 regressors, in the units of the relay states.
        For fixed weights ``w``, ``phi @ w`` equals ``path`` applied to ``sum w_i gamma_i``.
    """
    a, b = _check_grid(alpha, beta)
    u = _as_1d("u", u)
    _whole("step", step, 1)
    if not (np.isfinite(flush) and 0.0 <= flush < 1e-100):
        raise ValueError(f"flush: expected 0 <= flush < 1e-100, got {flush!r}")
    st = -np.ones(a.shape[0]) if state is None else _as_1d("state", state, a.shape[0]).copy()
    if u.shape[0]:
        # at rest under the states after the first sample, as filter_signal rests at v[0]
        st = np.where(u[0] <= b, -1.0, np.where(u[0] >= a, 1.0, st))
    rows = (u.shape[0] + step - 1) // step
    if out is None:
        out = np.empty((rows, a.shape[0]))
    elif out.shape != (rows, a.shape[0]) or out.dtype != np.float64:
        raise ValueError(
            f"out: expected float64 of shape {(rows, a.shape[0])}, got {out.dtype} {out.shape}"
        )
    _filtered_relay_regressors(
        a,
        b,
        st,
        path.A,
        path.B,
        path.C,
        path.D,
        path.dc_gain(),
        path.delay,
        u,
        int(step),
        float(flush),
        out,
    )
    return out


def filter_signal(path: LinearPath | None, v: np.ndarray, v0: float | None = None) -> np.ndarray:
    """``path`` applied to ``v`` starting at rest under the constant ``v0`` (default
    ``v[0]``); the identity when ``path`` is None."""
    v = _as_1d("v", v)
    if path is None:
        return v.copy()
    base = float(v[0]) if v0 is None else float(v0)
    return path.simulate(v - base) + path.dc_gain() * base
