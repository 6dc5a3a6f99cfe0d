"""Offline Preisach identification by non-negative least squares, optionally through the
known linear path (a Hammerstein structure), and its two-pass refined variant."""

from __future__ import annotations

import numpy as np

from msmctl.identification.base import OfflineFit, _PreisachEstimatorBase
from msmctl.identification.path import LinearPath, filtered_relay_regressors
from msmctl.identification.relays import _as_1d, _check_uy, _whole, relay_groups, relay_states

#: least-squares strategies of :class:`PreisachNNLS`
SOLVERS = ("direct", "qr")


def _bvls(X: np.ndarray, lb: np.ndarray, ub: np.ndarray, solver: str) -> tuple[np.ndarray, float]:
    """``min ||A x - b||`` over ``lb <= x <= ub`` by BVLS, for ``X = [A, b]`` (Fortran
    order, overwritten by ``"qr"``). Returns ``(x, residual sum of squares)``."""
    from scipy.optimize import lsq_linear
    from threadpoolctl import threadpool_limits

    m, k1 = X.shape[0], X.shape[1] - 1
    # one BLAS thread: with two, OpenBLAS splits the QR's and BVLS's products differently
    # and the weights change in the last bits, so a rerun on another thread count would not
    # reproduce a stored run bit for bit (the refined fit shows it, with either solver)
    with threadpool_limits(limits=1, user_api="blas"):
        if solver == "qr" and m > k1:
            from scipy.linalg.lapack import dgeqrf

            qr, _, _, info = dgeqrf(X, overwrite_a=True)
            if info != 0:
                raise RuntimeError(f"QR factorisation failed (LAPACK info {info})")
            R = np.triu(qr[: k1 + 1, :])
            del qr
            A, b, extra = R[:k1, :k1], R[:k1, k1], float(R[k1, k1]) ** 2
        else:
            A, b, extra = X[:, :k1], X[:, k1], 0.0
        res = lsq_linear(A, b, bounds=(lb, ub), method="bvls", tol=1e-12, lsmr_tol="auto")
        return res.x, float(np.sum((A @ res.x - b) ** 2)) + extra


class PreisachNNLS(OfflineFit, _PreisachEstimatorBase):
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
    solver : {"direct", "qr"}
        ``"direct"`` (default) runs BVLS on the full matrix. ``"qr"`` factors
        ``[Phi, 1, y] = Q R`` once, in place, and runs BVLS on the square ``R``: the same
        problem (``||X w - y||^2 = ||R_w w - Q^T y||^2 + r^2``), but BVLS's repeated
        least-squares solves see ``columns + 1`` rows instead of one per kept sample, in
        2/3 of the memory; its weights agree with ``"direct"`` to rounding but not to the
        bit (``benchmarks/bench_identification.py`` compares them).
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

    def __init__(
        self,
        alpha,
        beta,
        path: LinearPath | None = None,
        step: int = 10,
        skip: int = 0,
        merge: bool = True,
        solver: str = "direct",
    ) -> None:
        self._init_grid(alpha, beta, 0.0, None, None)
        self.merge = bool(merge)
        if solver not in SOLVERS:
            raise ValueError(f"solver: expected one of {SOLVERS}, got {solver!r}")
        self.solver = solver
        if path is not None and not isinstance(path, LinearPath):
            raise ValueError("path: expected a msmctl.identification.LinearPath or None")
        _whole("step", step, 1)
        _whole("skip", skip, 0)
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

    def fit(self, u, y, progress=None) -> PreisachNNLS:
        """Fit on a record (``u`` in A, ``y`` measured, same length); ``progress(done,
        total)``, if given, hears of the fit's two stages (regressors, least squares)."""
        u, y = _check_uy(u, y)
        self.samples_ = (u, y)
        if self.merge:
            rep, group, sw = relay_groups(self.alpha, self.beta, u)
            # one column per switched group; unswitched relays are constant columns
            cols = rep[sw[rep]]
        else:
            g = relay_states(self.alpha, self.beta, u)
            sw = np.any(g != g[:1], axis=0)
            del g
            cols = np.nonzero(sw)[0]
        sub = (self.alpha[cols], self.beta[cols])
        yr = y[:: self.step]
        r0 = (self.skip + self.step - 1) // self.step
        if yr.shape[0] - r0 < 2:
            raise ValueError("u: record too short for the given step and skip")
        k = cols.size
        # the least-squares matrix [Phi, const, y], Fortran-ordered so LAPACK can factor it
        # in place; the regressors are written straight into its leading columns (n = 70:
        # one 220 MB matrix instead of the regressors, their column_stack and BVLS's copies)
        X = np.empty((yr.shape[0], k + 2), order="F")
        if self.path is None:
            X[:, :k] = relay_states(*sub, u)[:: self.step]
        else:
            filtered_relay_regressors(*sub, u, self.path, self.step, out=X[:, :k])
        X[:, k] = self.path.dc_gain() if self.path is not None else 1.0
        X[:, k + 1] = yr
        if r0:
            X = np.asfortranarray(X[r0:])
        rows = X.shape[0]
        if progress is not None:
            progress(1, 2)
        lb = np.concatenate([np.zeros(k), [-np.inf]])
        x, rss = _bvls(X, lb, np.full(k + 1, np.inf), self.solver)
        del X
        if progress is not None:
            progress(2, 2)
        w = np.zeros(self.n_relays)
        if self.merge:
            # share each group's weight equally (any split gives the same fit)
            gw = np.zeros(rep.size)
            gw[_positions(rep, cols)] = x[:-1]
            size = np.bincount(group, minlength=rep.size)
            w = np.where(sw, gw[group] / size[group], 0.0)
        else:
            w[cols] = x[:-1]
        # dropped relays sat at their initial state (-1) the whole time: weight 0, offset
        # absorbs them
        self.weights_ = w
        self._offset = float(x[-1])
        self.switched_ = sw
        self.n_columns_ = int(k)
        self.residual_rms_ = float(np.sqrt(rss / rows))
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
    ``O(n^2)`` regressors; ``experiments/thesis/fig4_8_actuator.yaml`` compares the coarse
    and the refined fit (``benchmarks/bench_identification.py`` their cost).

    Parameters
    ----------
    alpha, beta, path, step, skip, merge, solver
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

    def __init__(
        self,
        alpha,
        beta,
        path: LinearPath | None = None,
        step: int = 10,
        skip: int = 0,
        merge: bool = True,
        subdivisions: int = 8,
        fraction: float = 0.01,
        solver: str = "direct",
    ) -> None:
        super().__init__(alpha, beta, path=path, step=step, skip=skip, merge=merge, solver=solver)
        _whole("subdivisions", subdivisions, 1)
        if not 0 <= fraction < 1:
            raise ValueError(f"fraction: expected 0 <= fraction < 1, got {fraction!r}")
        self.subdivisions = int(subdivisions)
        self.fraction = float(fraction)
        # fit() replaces alpha/beta by the refined set: a later fit starts from this mesh
        self._mesh = (self.alpha, self.beta)

    def fit(self, u, y, progress=None) -> RefinedPreisachNNLS:
        """Fit the coarse mesh, refine it around the weighted relays, fit again;
        ``progress(done, total)``, if given, hears of four stages (each fit's regressors and
        least squares): the fine fit takes most of the time."""
        kw = {
            "path": self.path,
            "step": self.step,
            "skip": self.skip,
            "merge": self.merge,
            "solver": self.solver,
        }
        coarse_progress = fine_progress = None
        if progress is not None:

            def coarse_progress(done: int, total: int) -> None:
                progress(done, 2 * total)

            def fine_progress(done: int, total: int) -> None:
                progress(total + done, 2 * total)

        alpha, beta = self._mesh
        self.coarse_ = PreisachNNLS(alpha, beta, **kw).fit(u, y, coarse_progress)
        thresholds = np.unique(np.concatenate([alpha, beta]))
        gaps = np.diff(thresholds)
        spacing = float(np.median(gaps[gaps > 1e-9])) if gaps.size else 1.0
        a, b = refine_relays(
            alpha, beta, self.coarse_.weights_, spacing, self.subdivisions, self.fraction
        )
        fine = PreisachNNLS(a, b, **kw).fit(u, y, fine_progress)
        self.samples_ = fine.samples_
        self._init_grid(a, b, 0.0, None, None)
        self.weights_, self._offset = fine.weights_, fine._offset
        self.switched_, self.n_columns_ = fine.switched_, fine.n_columns_
        self.residual_rms_ = fine.residual_rms_
        return self


def refine_relays(
    alpha, beta, weights, spacing: float, subdivisions: int = 8, fraction: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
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
    _whole("subdivisions", subdivisions, 1)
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
