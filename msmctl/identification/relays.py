"""Relay states of a Preisach mesh driven by an input: the switching rule once, the
state histories the NNLS regresses on, and groups of relays with identical histories."""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.hysteresis._kernels import relay_rule
from msmctl.blocks.identifier import switch_relays  # noqa: F401  (the identifiers' scan)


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
def _relay_states(alpha, beta, state, u, out):
    # out[k, i]: relay states after sample k (int8); the obvious O(N L) loop
    for k in range(u.shape[0]):
        x = u[k]
        for i in range(alpha.shape[0]):
            relay_rule(state, i, alpha[i], beta[i], x)
            out[k, i] = np.int8(state[i])


@njit
def _relay_history_keys(alpha, beta, state, u, c, keys, ever):
    # keys[i] = sum_k gamma_i(k) c_k: equal bits for equal state histories (same sums in
    # the same order), distinct ones differ unless c conspires; ever[i]: switched at all
    for k in range(u.shape[0]):
        x = u[k]
        ck = c[k]
        for i in range(alpha.shape[0]):
            old = state[i]
            relay_rule(state, i, alpha[i], beta[i], x)
            s = state[i]
            if k > 0 and s != old:
                ever[i] = 1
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


def _whole(name: str, value: Any, low: int) -> int:
    """``value`` as an int, refused unless it is a whole number >= ``low``."""
    if int(value) != value or value < low:
        raise ValueError(f"{name}: expected a whole number >= {low}, got {value!r}")
    return int(value)


def _check_uy(u, y) -> tuple[np.ndarray, np.ndarray]:
    u = _as_1d("u", u)
    y = _as_1d("y", y, u.shape[0])
    return u, y
