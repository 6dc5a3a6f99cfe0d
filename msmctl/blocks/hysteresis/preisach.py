"""The discrete Preisach model (thesis eqs. 2.7-2.10, mesh of Appendix A.1).

``y = offset + scale * sum_i mu_i * gamma_i`` over relays ``gamma_i`` with thresholds
``beta_i <= alpha_i``. Two numba evaluators give the same outputs:

* ``"relay"``: every relay per sample (any relay set, any initial state; the reference);
* ``"fast"``: the stack of dominant input extrema and a cumulative weight table, amortised
  O(1) per sample independent of the number of relays; it needs the negative saturated
  initial state (all relays -1).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl.blocks.hysteresis import _kernels as K
from msmctl.blocks.hysteresis.base import HysteresisModel, smallest_gap

#: lower bound of the random density of Appendix A.1
RANDOM_W0 = 1e-9
DENSITIES = ("uniform", "random", "gaussian")
EVALUATORS = ("auto", "fast", "relay")


def _float_vector(name: str, value: Any) -> np.ndarray:
    # a read-only float64 array is taken as is (the model makes its arrays read-only, so
    # sharing one is safe): Preisach.grid hands its mesh over without a second copy
    if (
        isinstance(value, np.ndarray)
        and value.dtype == np.float64
        and value.base is None
        and not value.flags.writeable
        and value.flags.c_contiguous
    ):
        arr = value
    else:
        arr = np.array(value, dtype=np.float64, copy=True)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


def _inverse_spacing(vals: np.ndarray) -> float:
    """``1 / spacing`` of sorted ``vals`` if evenly spaced (O(1) rank guess), else 0."""
    if vals.size < 2:
        return 0.0
    step = (vals[-1] - vals[0]) / (vals.size - 1)
    grid = np.linspace(vals[0], vals[-1], vals.size)
    return float(1.0 / step) if np.max(np.abs(vals - grid)) <= 1e-6 * step else 0.0


def grid_thresholds(n: int, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds of the Appendix A.1 mesh: ``L = n(n+1)/2`` relays in the thesis's order.

    ``alpha_i = linspace(hi, lo, n)[i]`` is paired with ``beta_j = linspace(lo, hi, n)[j]``
    for ``j = 0 .. n-1-i``. The diagonal pairs may differ from ``alpha == beta`` by float
    rounding; the actual values are kept.

    Parameters
    ----------
    n : int
        Discretisation level (>= 1).
    lo, hi : float
        Lowest and highest threshold (A), ``lo < hi``.

    Returns
    -------
    alpha, beta : numpy.ndarray
        Threshold arrays of length ``n(n+1)/2``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: expected an integer >= 1, got {n!r}")
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"lo, hi: must be finite, got {lo!r}, {hi!r}")
    if not lo < hi:
        raise ValueError(f"lo, hi: need lo < hi, got lo={lo!r}, hi={hi!r}")
    a = np.linspace(hi, lo, n)
    b = np.linspace(lo, hi, n)
    # the values themselves, repeated: no int64 index arrays (n = 3000: 4.5 M relays, each
    # index array 36 MB)
    return np.repeat(a, np.arange(n, 0, -1)), np.concatenate([b[: n - i] for i in range(n)])


def grid_density(
    density: str | Any,
    alpha: np.ndarray,
    beta: np.ndarray,
    *,
    lo: float,
    hi: float,
    seed: int | None = None,
    centre: tuple[float, float] | None = None,
    width: float | None = None,
) -> np.ndarray:
    """Weights for a relay set: ``"uniform"``, ``"random"``, ``"gaussian"`` or an array.

    ``"random"`` is uniform in ``[1e-9, 1]`` (``numpy.random.default_rng(seed)``) and the
    named densities are normalised to sum 1. ``"gaussian"`` is
    ``exp(-((a - ca)^2 + (b - cb)^2) / (2 width^2))`` with ``centre = (ca, cb)`` (A) and
    ``width`` (A); defaults: centre at 60 % / 40 % of ``[lo, hi]``, width a fifth of it.
    An explicit array is used as given (length checked, not normalised).
    """
    size = alpha.size
    if not isinstance(density, str):
        w = _float_vector("density", density)
        if w.size != size:
            raise ValueError(f"density: expected {size} weights, got {w.size}")
        return w
    if density == "uniform":
        return np.full(size, 1.0 / size)
    if density == "random":
        w = np.random.default_rng(seed).random(size)
        w *= 1.0 - RANDOM_W0  # in place: W0 + (1 - W0) r, then / sum, the same bits
        w += RANDOM_W0
        w /= w.sum()
        return w
    if density == "gaussian":
        span = hi - lo
        ca, cb = (lo + 0.6 * span, lo + 0.4 * span) if centre is None else centre
        wd = span / 5.0 if width is None else float(width)
        if not (np.isfinite(ca) and np.isfinite(cb)):
            raise ValueError(f"centre: must be finite, got {centre!r}")
        if not (np.isfinite(wd) and wd > 0):
            raise ValueError(f"width: must be a positive number, got {width!r}")
        w = np.exp(-((alpha - ca) ** 2 + (beta - cb) ** 2) / (2.0 * wd**2))
        if not w.sum() > 0:
            raise ValueError("width: the gaussian density underflows to zero on this mesh")
        return w / w.sum()
    raise ValueError(
        f"density: unknown density {density!r}; expected one of {DENSITIES} or an array"
    )


class RelayParams:
    """Named views into the kernel parameters of a relay-evaluated Preisach model.

    ``params_f`` is ``[scale, offset, alpha(L), beta(L), weights(L)]`` (layout constants
    ``RELAY_*`` in :mod:`msmctl.blocks.hysteresis._kernels`); the properties are views, so
    writing the weights or the offset changes the model the kernel evaluates (the adaptive
    loop corrects a feedforward model's weights in place this way).

    Parameters
    ----------
    params_f, params_i : numpy.ndarray
        As from :meth:`Preisach.kernel_params` with ``evaluator="relay"``.
    """

    def __init__(self, params_f: np.ndarray, params_i: np.ndarray) -> None:
        self.params_f = params_f
        self.n = int(params_i[0])

    def _block(self, b: int) -> slice:
        start = K.RELAY_HEADER_F + b * self.n
        return slice(start, start + self.n)

    @property
    def alpha(self) -> np.ndarray:
        """Up thresholds (A), a view."""
        return self.params_f[self._block(K.RELAY_ALPHA)]

    @property
    def beta(self) -> np.ndarray:
        """Down thresholds (A), a view."""
        return self.params_f[self._block(K.RELAY_BETA)]

    @property
    def weights(self) -> np.ndarray:
        """Relay weights, a view."""
        return self.params_f[self._block(K.RELAY_WEIGHTS)]

    @property
    def weights_index(self) -> int:
        """Index of the first weight in ``params_f`` (for a partial parameter update)."""
        return self._block(K.RELAY_WEIGHTS).start

    #: index of the offset in ``params_f``
    offset_index = K.RELAY_OFFSET

    @property
    def scale(self) -> float:
        """Output scale."""
        return float(self.params_f[K.RELAY_SCALE])

    @property
    def offset(self) -> float:
        """Output offset."""
        return float(self.params_f[K.RELAY_OFFSET])

    @offset.setter
    def offset(self, value: float) -> None:
        self.params_f[K.RELAY_OFFSET] = value


class Preisach(HysteresisModel):
    """Discrete Preisach model over any relay set.

    Parameters
    ----------
    alpha, beta : array_like
        Up / down thresholds (A) of the ``L`` relays, ``beta <= alpha`` elementwise (up to
        float rounding, ``16 eps max|threshold|``, as on the diagonal of the thesis mesh,
        where such a relay behaves as ``alpha == beta``: ``x <= beta`` wins).
    weights : array_like
        Relay weights ``mu_i``, length ``L``.
    state : array_like, optional
        Initial relay states (+-1); all -1 (negative saturation) if omitted.
    scale, offset : float
        Output ``offset + scale * sum_i mu_i gamma_i``; 1 and 0 give the plain sum.
    evaluator : {"auto", "fast", "relay"}
        ``"auto"`` uses the fast evaluator when the initial state is all -1.

    Attributes
    ----------
    alpha, beta, weights : numpy.ndarray
        Read-only copies of the parameters.
    state : numpy.ndarray
        Current relay states (computed on demand for the fast evaluator).
    n, lo, hi : int, float, float or None
        Mesh parameters for :meth:`grid` models, else None.
    evaluator : str
        ``"fast"`` or ``"relay"``.
    """

    @property
    def output_units(self) -> str:
        """``"1"`` for the plain weighted relay sum, ``"m"`` once scale/offset map it to metres."""
        return "1" if (self.scale == 1.0 and self.offset == 0.0) else "m"

    def __init__(
        self,
        alpha: Any,
        beta: Any,
        weights: Any,
        state: Any = None,
        scale: float = 1.0,
        offset: float = 0.0,
        *,
        evaluator: str = "auto",
        n: int | None = None,
        lo: float | None = None,
        hi: float | None = None,
    ) -> None:
        a = _float_vector("alpha", alpha)
        b = _float_vector("beta", beta)
        w = _float_vector("weights", weights)
        if a.size < 1:
            raise ValueError("alpha: need at least one relay")
        if b.size != a.size:
            raise ValueError(f"beta: expected {a.size} values (len(alpha)), got {b.size}")
        if w.size != a.size:
            raise ValueError(f"weights: expected {a.size} values (len(alpha)), got {w.size}")
        # allow float rounding on the diagonal (linspace(hi, lo) vs linspace(lo, hi))
        tol = 16.0 * np.finfo(np.float64).eps * max(np.abs(a).max(), np.abs(b).max())
        bad = np.flatnonzero(b - a > tol)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"beta: beta > alpha for relay {i} (beta={b[i]!r}, alpha={a[i]!r})")
        if state is None:
            s0 = -np.ones(a.size)
        else:
            s0 = _float_vector("state", state)
            if s0.size != a.size:
                raise ValueError(f"state: expected {a.size} values (len(alpha)), got {s0.size}")
            if not np.all((s0 == 1.0) | (s0 == -1.0)):
                raise ValueError("state: relay states must be +1 or -1")
        scale, offset = float(scale), float(offset)
        if not (np.isfinite(scale) and np.isfinite(offset)):
            raise ValueError(f"scale, offset: must be finite, got {scale!r}, {offset!r}")
        if evaluator not in EVALUATORS:
            raise ValueError(f"evaluator: expected one of {EVALUATORS}, got {evaluator!r}")
        saturated = bool(np.all(s0 == -1.0))
        if evaluator == "fast" and not saturated:
            raise ValueError("evaluator: 'fast' needs the all -1 initial state; use 'relay'")
        for arr in (a, b, w, s0):
            arr.flags.writeable = False
        self.alpha, self.beta, self.weights, self._state0 = a, b, w, s0
        self.scale, self.offset = scale, offset
        self.n, self.lo, self.hi = n, lo, hi
        self.evaluator = (
            "fast" if evaluator == "fast" or (evaluator == "auto" and saturated) else "relay"
        )
        self.kind = K.KIND_PREISACH_FAST if self.evaluator == "fast" else K.KIND_PREISACH_RELAY
        self._params = self._build_params()
        super().__init__()

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def grid(
        cls,
        n: int = 35,
        lo: float = 0.001,
        hi: float = 4.99,
        density: str | Any = "random",
        seed: int | None = None,
        centre: tuple[float, float] | None = None,
        width: float | None = None,
        scale: float = 1.0,
        offset: float = 0.0,
        *,
        evaluator: str = "auto",
    ) -> Preisach:
        """The thesis mesh of Appendix A.1 with a named or explicit density.

        Parameters
        ----------
        n : int
            Discretisation level; ``L = n(n+1)/2`` relays.
        lo, hi : float
            Threshold range (A).
        density : {"uniform", "random", "gaussian"} or array_like
            See :func:`grid_density`.
        seed : int, optional
            Seed of the ``"random"`` density.
        centre, width : optional
            Centre ``(alpha, beta)`` and width (A) of the ``"gaussian"`` density.
        scale, offset, evaluator
            As for :class:`Preisach`.
        """
        alpha, beta = grid_thresholds(n, lo, hi)
        w = grid_density(
            density, alpha, beta, lo=float(lo), hi=float(hi), seed=seed, centre=centre, width=width
        )
        for arr in (alpha, beta, w):  # read-only: the model takes them without a copy
            arr.flags.writeable = False
        return cls(
            alpha, beta, w, scale=scale, offset=offset, evaluator=evaluator,
            n=int(n), lo=float(lo), hi=float(hi),
        )  # fmt: skip

    def _build_params(self) -> tuple[np.ndarray, np.ndarray]:
        if self.evaluator == "relay":
            # the RELAY_* layout of _kernels (RelayParams names its parts)
            pf = np.concatenate([[self.scale, self.offset], self.alpha, self.beta, self.weights])
            return pf, np.array([self.alpha.size], dtype=np.int64)
        # built in place (n = 3000: 4.5 M relays, a 72 MB table): ranks by searchsorted
        # rather than unique's inverse (which sorts and keeps three more arrays of L), and
        # the table filled and summed inside the final parameter array, no copies
        avals = np.unique(self.alpha)
        bvals = np.unique(self.beta)
        ia = np.searchsorted(avals, self.alpha)
        ib = np.searchsorted(bvals, self.beta)
        na, nb = avals.size, bvals.size
        nt = (na + 1) * (nb + 1)
        pf = np.empty(K.FAST_HEADER_F + nt + na + nb)
        table = pf[K.FAST_HEADER_F : K.FAST_HEADER_F + nt].reshape(na + 1, nb + 1)
        # table[a, b]: summed weight of the relays of ranks < a and < b (as np.add.at and
        # cumsum along each axis: the same sums in the same order, so the same bits)
        K.cumulative_table(ia, ib, self.weights, table)
        total = float(self.weights.sum())
        pf[: K.FAST_HEADER_F] = [
            self.scale,
            self.offset,
            total,
            _inverse_spacing(avals),
            _inverse_spacing(bvals),
        ]
        pf[K.FAST_HEADER_F + nt : K.FAST_HEADER_F + nt + na] = avals
        pf[K.FAST_HEADER_F + nt + na :] = bvals
        # the stack holds alternating extrema with distinct chain indices in 0..na+nb,
        # plus two sentinels and the slot being written
        cap = na + nb + 4
        pi = np.array([na, nb, cap], dtype=np.int64)
        self._ranks = (ia, ib)  # searchsorted gives int64
        return pf, pi

    # -- HysteresisModel ----------------------------------------------------------------
    def kernel_params(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the cached ``(params_f, params_i)`` of the chosen evaluator."""
        return self._params

    def relay_params(self) -> RelayParams:
        """Named views into :meth:`kernel_params` (a relay-evaluated model only)."""
        if self.evaluator != "relay":
            raise ValueError(f"evaluator: relay_params needs 'relay', got {self.evaluator!r}")
        return RelayParams(*self._params)

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh state arrays: relay states, or the fast evaluator's two-sentinel stack."""
        if self.evaluator == "relay":
            return self._state0.copy(), np.zeros(0, dtype=np.int64)
        cap = int(self._params[1][2])
        state_f = np.zeros(cap)
        state_i = np.zeros(K.FAST_HEADER_I + 3 * cap, dtype=np.int64)
        state_i[0] = 1  # top: the minimum sentinel
        state_i[K.FAST_HEADER_I + 0] = K.FAST_SENTINEL_MAX  # entry 0: c
        state_i[K.FAST_HEADER_I + 3] = K.FAST_SENTINEL_MIN  # entry 1: c
        state_f[1] = -float(self.weights.sum())  # output of the all -1 state
        return state_f, state_i

    @property
    def state(self) -> np.ndarray:
        """Current relay states (+-1) as a new 1-D float array."""
        if self.evaluator == "relay":
            return self.state_f.copy()
        # replaying the stack's extrema gives the same relay states as the full history
        ia, ib = self._ranks
        gamma = -np.ones(self.alpha.size)
        for k in range(2, int(self.state_i[0]) + 1):
            o = K.FAST_HEADER_I + 3 * k
            p, s = self.state_i[o + 1], self.state_i[o + 2]
            gamma[ib >= s] = -1.0
            gamma[(ib < s) & (ia < p)] = 1.0
        return gamma

    def slope_window(self) -> float:
        """One threshold spacing (A): a discrete Preisach model is a staircase that jumps at
        every threshold, so its slope is taken over one step."""
        return smallest_gap(np.concatenate([self.alpha, self.beta]))

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Datasets ``alpha, beta, weights, state`` (the *initial* relay states) and attrs."""
        ds = {
            "alpha": self.alpha.copy(),
            "beta": self.beta.copy(),
            "weights": self.weights.copy(),
            "state": self._state0.copy(),
        }
        attrs = {
            "model": "preisach",
            "scale": self.scale,
            "offset": self.offset,
            "n": -1 if self.n is None else self.n,
            "lo": np.nan if self.lo is None else self.lo,
            "hi": np.nan if self.hi is None else self.hi,
            "evaluator": self.evaluator,
        }
        return ds, attrs

    @classmethod
    def from_arrays(cls, datasets: dict[str, np.ndarray], attrs: dict[str, Any]) -> Preisach:
        """Rebuild a model from :meth:`to_arrays` output (same outputs bit for bit)."""
        if attrs.get("model", "preisach") != "preisach":
            raise ValueError(f"model: expected 'preisach', got {attrs.get('model')!r}")
        n = int(attrs.get("n", -1))
        lo = float(attrs.get("lo", np.nan))
        hi = float(attrs.get("hi", np.nan))
        return cls(
            datasets["alpha"], datasets["beta"], datasets["weights"], state=datasets["state"],
            scale=float(attrs.get("scale", 1.0)), offset=float(attrs.get("offset", 0.0)),
            evaluator=str(attrs.get("evaluator", "auto")),
            n=None if n < 0 else n,
            lo=None if np.isnan(lo) else lo,
            hi=None if np.isnan(hi) else hi,
        )  # fmt: skip

    def __repr__(self) -> str:
        mesh = f"n={self.n}, " if self.n is not None else ""
        return f"Preisach({mesh}L={self.alpha.size}, evaluator={self.evaluator!r})"
