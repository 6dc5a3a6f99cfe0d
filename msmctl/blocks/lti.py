"""Linear blocks of the loop: actuator dynamics G(s), sensor filter F(s), delay, discretisation.

Continuous models are :class:`control.TransferFunction` objects (thesis eq. 2.5 and 3.1);
:class:`DiscreteLTI` turns a continuous SISO transfer function into float64 state-space arrays
at the run's sampling rate, and the numba step functions :func:`lti_step` and
:func:`delay_step` advance one sample over caller-owned state arrays, so the simulation
kernel and the hardware loop run exactly the same arithmetic.

Sample-timing convention (used by every block here): at sample ``k`` a step function first
returns the output from the current state, then advances the state with the input of sample
``k``. A strictly proper block discretised by zero-order hold therefore answers to inputs
up to ``k - 1`` only, which is what a real sampled loop sees.

Closed-loop recipe for one sample ``k`` (plant G with a delay of ``d`` samples, D = 0)::

    x_k = lti_output(Gc, 0.0, xg, 0.0)            # displacement from inputs <= k - 1
    ... sensor, controller -> u_k ...
    lti_update(Ga, Gb, xg, delay_step(buf, pos, u_k))   # plant sees u_{k-d}

which is exact at the sample instants for a current held between samples (ZOH).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from msmctl._cache import code_version, memo
from msmctl._numba import njit
from msmctl.errors import SpecError
from msmctl.thesis import (
    ACTUATOR_DEN,
    ACTUATOR_MASS_KG,
    ACTUATOR_NUM,
    SENSOR_FILTER_HZ,
)

if TYPE_CHECKING:  # python-control is imported lazily: it is slow to import
    import control


_METHODS = {"zoh": "zoh", "tustin": "bilinear"}
#: state size of every block the step kernels run: G and F are second order; lower orders
#: are zero-padded (the extra states stay 0), higher ones are refused
KERNEL_ORDER = 2


# -- continuous models -------------------------------------------------------------------
# Transfer functions are passed around as ``(num, den)`` coefficient pairs (descending
# powers of s) or as python-control objects: every function here takes either. The run
# path uses pairs, so a worker process never imports python-control (1.6 s of start-up).
def actuator_coefficients(normalised: bool = False) -> tuple[list[float], list[float]]:
    """``(num, den)`` of G(s) (eq. 2.5), without the delay; see :func:`actuator_tf`."""
    num = [ACTUATOR_DEN[-1]] if normalised else list(ACTUATOR_NUM)
    return num, list(ACTUATOR_DEN)


def sensor_filter_coefficients(
    cutoff_hz: float = SENSOR_FILTER_HZ,
) -> tuple[list[float], list[float]]:
    """``(num, den)`` of F(s) = 1 / (1 + s / w_g)^2 (eq. 3.1); see :func:`sensor_filter_tf`."""
    if not (isinstance(cutoff_hz, int | float) and math.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise ValueError(f"cutoff_hz: expected a positive frequency in Hz, got {cutoff_hz!r}")
    wg = 2.0 * math.pi * cutoff_hz
    return [wg * wg], [1.0, 2.0 * wg, wg * wg]


def normalised(tf) -> tuple[np.ndarray, np.ndarray]:
    """``(num, den)`` of ``tf`` scaled to unit DC gain."""
    num, den = _siso_coefficients(tf)
    if den[-1] == 0 or num[-1] == 0:
        raise ValueError("tf: no finite non-zero DC gain to normalise")
    return num * (den[-1] / num[-1]), den


def actuator_tf(normalised: bool = False) -> control.TransferFunction:
    """Actuator dynamics G(s) of eq. 2.5, without the 2 ms input delay.

    Parameters
    ----------
    normalised : bool
        If true, scale the numerator to unit DC gain (the "hysteresis in series with
        normalised G" plant of thesis section 5.2, where the hysteresis model carries the
        static gain).

    Returns
    -------
    control.TransferFunction
        ``45.57 / (s^2 + 737.9 s + 5.439e5)`` (m/A), or ``5.439e5 / (...)`` if normalised.
        The delay is :data:`ACTUATOR_DELAY_S`, kept apart because it is exact in samples.
    """
    import control

    return control.tf(*actuator_coefficients(normalised))


def sensor_filter_tf(cutoff_hz: float = SENSOR_FILTER_HZ) -> control.TransferFunction:
    """Second-order low-pass filter F(s) = 1 / (1 + s / w_g)^2 of eq. 3.1.

    Parameters
    ----------
    cutoff_hz : float
        Cut-off frequency f_g in Hz; ``w_g = 2 pi f_g``.

    Returns
    -------
    control.TransferFunction
        Unit-DC-gain filter with a double real pole at ``-w_g``.
    """
    import control

    return control.tf(*sensor_filter_coefficients(cutoff_hz))


def actuator_physical_parameters(
    mass: float = ACTUATOR_MASS_KG, tf: control.TransferFunction | None = None
) -> dict[str, float]:
    """Stiffness, damping, natural frequency and damping ratio from G's denominator (eq. 2.6).

    The actuator is a mass-spring-damper ``m x'' + d x' + k x = force``, so the denominator
    ``s^2 + a1 s + a0`` of G gives ``k = m a0``, ``d = m a1``, ``omega_n = sqrt(a0)`` and
    ``zeta = a1 / (2 sqrt(a0))``.

    Parameters
    ----------
    mass : float
        Moving mass in kg (thesis: 0.0015 kg).
    tf : control.TransferFunction, optional
        A second-order transfer function; defaults to :func:`actuator_tf`.

    Returns
    -------
    dict
        ``{"k": N/m, "d": N s/m, "omega_n": rad/s, "zeta": 1}``.
    """
    if not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"mass: expected a positive mass in kg, got {mass!r}")
    _, den = _siso_coefficients(actuator_coefficients() if tf is None else tf)
    if den.size != 3:
        raise ValueError(f"tf: expected a second-order denominator, got order {den.size - 1}")
    a1, a0 = float(den[1] / den[0]), float(den[2] / den[0])
    if a0 <= 0:
        raise ValueError("tf: the denominator has no oscillatory mass-spring form (a0 <= 0)")
    omega_n = math.sqrt(a0)
    return {"k": mass * a0, "d": mass * a1, "omega_n": omega_n, "zeta": a1 / (2.0 * omega_n)}


def _siso_coefficients(tf) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (descending powers, leading zeros stripped) of a SISO TF:
    a ``(num, den)`` pair or a continuous python-control transfer function."""
    if isinstance(tf, tuple | list) and len(tf) == 2:
        raw_num, raw_den = tf
    else:
        if getattr(tf, "ninputs", 1) != 1 or getattr(tf, "noutputs", 1) != 1:
            raise ValueError("tf: expected a single-input single-output transfer function")
        if getattr(tf, "dt", 0) not in (0, None):
            raise ValueError("tf: expected a continuous-time transfer function (dt = 0)")
        raw_num, raw_den = tf.num[0][0], tf.den[0][0]
    num = np.trim_zeros(np.atleast_1d(np.asarray(raw_num, dtype=np.float64)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(raw_den, dtype=np.float64)), "f")
    if den.size == 0:
        raise ValueError("tf: the denominator is zero")
    if num.size == 0:
        num = np.zeros(1)
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ValueError("tf: coefficients must be finite")
    return num, den


# -- discretisation ----------------------------------------------------------------------
def _controllable_form(num: np.ndarray, den: np.ndarray):
    """State space of ``num/den`` in controllable canonical form (the form scipy's
    ``tf2ss`` gives): ``A = [[-a1, -a2, ...], [1, 0, ...], ...]``, ``B = e1``."""
    n = den.size - 1
    a = den / den[0]
    b = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
    d = float(b[0])
    if n == 0:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), d
    A = np.zeros((n, n))
    A[0, :] = -a[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros(n)
    B[0] = 1.0
    C = b[1:] - b[0] * a[1:]
    return A, B, C, d


def _expm(m: np.ndarray) -> np.ndarray:
    """scipy's ``expm(m)``, once per distinct matrix (:func:`msmctl._cache.memo`): a
    grid's blocks and later processes read it back, bit for bit, without importing
    scipy.linalg."""

    def compute() -> list:
        from scipy.linalg import expm

        return expm(m).tolist()

    value = memo("expm", m.tolist(), code_version(("msmctl.blocks.lti",)), compute)
    return np.array(value, dtype=np.float64)


def _discretise(A, B, C, D: float, ts: float, method: str):
    """Zero-order hold (exact for inputs held between samples: the matrix exponential of
    ``[[A, B], [0, 0]] ts``) or Tustin (bilinear) discretisation."""
    n = A.shape[0]
    if method == "zoh":
        m = np.zeros((n + 1, n + 1))
        m[:n, :n] = A * ts
        m[:n, n] = B * ts
        e = _expm(m)
        return e[:n, :n], e[:n, n], C.copy(), D
    ima = np.eye(n) - 0.5 * ts * A
    ad = np.linalg.solve(ima, np.eye(n) + 0.5 * ts * A)
    bd = np.linalg.solve(ima, ts * B)
    cd = np.linalg.solve(ima.T, C)
    return ad, bd, cd, D + 0.5 * float(C @ bd)


class DiscreteLTI:
    """A continuous SISO transfer function discretised at ``fs`` as float64 state space.

    The default method is zero-order hold: the coil current (and any block input) is held
    constant between samples, as the DAC and the current amplifier do, so the discrete
    model is exact at the sample instants for piecewise-constant inputs. ``"tustin"``
    (bilinear) is offered for filters that were implemented that way.

    Parameters
    ----------
    tf : (num, den) or control.TransferFunction
        Continuous-time, proper SISO transfer function of order 0 to 2 (the step kernels
        run second-order blocks; G and F are second order).
    fs : float
        Sampling rate in Hz.
    method : {"zoh", "tustin"}
        Discretisation method.

    Attributes
    ----------
    A : numpy.ndarray
        ``(2, 2)`` state matrix (zero-padded below order 2: the extra states stay 0).
    B, C : numpy.ndarray
        ``(2,)`` input and output vectors.
    D : float
        Feedthrough.
    order : int
        The true order ``n`` (0, 1 or 2); ``A[:n, :n]`` etc. is the minimal realisation.
    """

    def __init__(self, tf, fs: float, method: str = "zoh") -> None:
        if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
            raise ValueError(f"fs: expected a positive sampling rate in Hz, got {fs!r}")
        if method not in _METHODS:
            raise ValueError(f"method: expected one of {sorted(_METHODS)}, got {method!r}")
        num, den = _siso_coefficients(tf)
        if num.size > den.size:
            raise ValueError("tf: improper transfer function (numerator order > denominator)")
        self.fs = float(fs)
        self.method = method
        n = den.size - 1
        if n > KERNEL_ORDER:
            raise ValueError(
                f"tf: order {n}; the step kernels take blocks of order at most "
                f"{KERNEL_ORDER} (cascade higher-order dynamics)"
            )
        a, b, c, d = _controllable_form(num, den)
        if n:
            a, b, c, d = _discretise(a, b, c, d, 1.0 / self.fs, method)
        self._set(a, b, c, d, n)

    def _set(self, a, b, c, d: float, n: int) -> None:
        """Store the realisation zero-padded to :data:`KERNEL_ORDER` states."""
        k = KERNEL_ORDER
        self.A = np.zeros((k, k))
        self.B = np.zeros(k)
        self.C = np.zeros(k)
        self.A[:n, :n] = a
        self.B[:n] = b
        self.C[:n] = c
        self.D = float(d)
        self.order = n

    @classmethod
    def unit_delay(cls, fs: float) -> DiscreteLTI:
        """The one-sample delay ``y_k = u_{k-1}`` (A = 0, B = C = 1, D = 0): a plant with no
        dynamics, as a sampled loop sees it."""
        lti = cls(([1.0], [1.0]), fs)
        lti._set(np.zeros((1, 1)), np.ones(1), np.ones(1), 0.0, 1)
        return lti

    @property
    def Ts(self) -> float:
        """Sampling period in s."""
        return 1.0 / self.fs

    def new_state(self, u0: float = 0.0) -> np.ndarray:
        """A fresh state vector: zeros, or the steady state for a constant input ``u0``.

        Parameters
        ----------
        u0 : float
            Constant input the block has been at rest under (0 gives the zero state).

        Returns
        -------
        numpy.ndarray
            ``(2,)`` float64 state (padded), to be mutated in place by :func:`lti_step`.
        """
        x = np.zeros(KERNEL_ORDER)
        n = self.order
        if u0 != 0.0 and n:
            x[:n] = np.linalg.solve(np.eye(n) - self.A[:n, :n], self.B[:n] * u0)
        return x

    def dc_gain(self) -> float:
        """Static gain ``C (I - A)^-1 B + D`` of the discrete model."""
        n = self.order
        if n == 0:
            return self.D
        a, b, c = self.A[:n, :n], self.B[:n], self.C[:n]
        return float(c @ np.linalg.solve(np.eye(n) - a, b) + self.D)

    def simulate(self, u: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
        """Run :func:`lti_step` over an input array (a convenience for Python callers).

        Parameters
        ----------
        u : array_like
            1-D input samples.
        x : numpy.ndarray, optional
            State to start from and update in place; a fresh zero state by default.

        Returns
        -------
        numpy.ndarray
            Output samples, same length as ``u``.
        """
        u = np.ascontiguousarray(u, dtype=np.float64)
        if u.ndim != 1:
            raise ValueError(f"u: expected a 1-D array, got shape {u.shape}")
        if x is None:
            x = self.new_state()
        out = np.empty_like(u)
        _lti_run(self.A, self.B, self.C, self.D, x, u, out)
        return out


class LTIArgs(NamedTuple):
    """A second-order block's share of the loop kernels' arguments: its matrices
    (:class:`DiscreteLTI`'s ``A, B, C, D``) and its state ``x``, updated in place."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    x: np.ndarray


@njit(inline="always")
def lti2_out(c0, c1, d, x0, x1, u):
    """Output ``d u + c0 x0 + c1 x1`` of a second-order block with its state in scalars.

    The one definition of the output arithmetic: :func:`lti_output` (state in an array,
    for the hardware loop) and the closed-loop kernel (state in registers) both call it,
    so the two give the same bits.
    """
    return d * u + c0 * x0 + c1 * x1


@njit(inline="always")
def lti2_next(a00, a01, a10, a11, b0, b1, x0, x1, u):
    """Next state ``(x0, x1) <- A x + B u`` of a second-order block, state in scalars (the
    one definition of the update, see :func:`lti2_out`)."""
    return a00 * x0 + a01 * x1 + b0 * u, a10 * x0 + a11 * x1 + b1 * u


@njit(inline="always")
def lti2_coefs(A, B, C, D):
    """``(a00, a01, a10, a11, b0, b1, c0, c1, d)``: a block's arrays as a tuple of scalars,
    read once before a loop so the loop keeps them in registers."""
    return A[0, 0], A[0, 1], A[1, 0], A[1, 1], B[0], B[1], C[0], C[1], D


@njit(inline="always")
def lti_output(C, D, x, u):
    """Output ``C x + D u`` of a discrete state-space block from its current state (no update).

    In a feedback loop the plant's output at sample ``k`` is needed before its input of
    sample ``k`` exists: call ``lti_output`` with ``u = 0`` for a strictly proper block
    (``D == 0``, as ZOH gives for G), then :func:`lti_update` once the input is known.
    Blocks are second order (:data:`KERNEL_ORDER`; lower orders are zero-padded).
    """
    return lti2_out(C[0], C[1], D, x[0], x[1], u)


@njit(inline="always")
def lti_update(A, B, x, u):
    """Advance the state in place: ``x <- A x + B u`` (second order, allocation-free)."""
    # branch- and loop-free on purpose: inlined, branches or loops here put reference
    # counting into the caller's loop
    x[0], x[1] = lti2_next(A[0, 0], A[0, 1], A[1, 0], A[1, 1], B[0], B[1], x[0], x[1], u)


@njit(inline="always")
def lti_step(A, B, C, D, x, u):
    """One sample of a discrete state-space block: ``y = C x + D u``, then ``x <- A x + B u``.

    ``x`` is updated in place (no allocation up to order 2); returns ``y``. Works for
    order 0 (pure gain: empty arrays, ``y = D u``).
    """
    y = lti_output(C, D, x, u)
    lti_update(A, B, x, u)
    return y


@njit
def lti_step_rows(A, B, C, D, X, xn, v, y):
    """One sample of ``len(X)`` copies of a state-space block of any order: copy ``r`` has
    state ``X[r]`` and input ``v[r]``; ``y[r] <- D v[r] + y[r] + C X[r]``, then ``X[r] <- A
    X[r] + B v[r]`` (``xn``: scratch, length n).

    The one any-order step in msmctl (the identification path, its filtered regressors with
    one row per relay, the filtered identifier's model level). ``y`` comes in holding a
    value to add to ``D v`` first (``-0.0``, the exact additive identity, for nothing). A
    plain call per sample on purpose: inlined into the regressors' loop over relays it
    makes them several times slower (numba reference-counts the arrays of inlined helpers
    with loops).
    """
    n = A.shape[0]
    for r in range(X.shape[0]):
        u = v[r]
        out = D * u + y[r]
        for a in range(n):
            out += C[a] * X[r, a]
        for a in range(n):
            acc = B[a] * u
            for b in range(n):
                acc += A[a, b] * X[r, b]
            xn[a] = acc
        for a in range(n):
            X[r, a] = xn[a]
        y[r] = out


@njit
def _lti_run(A, B, C, D, x, u, out):
    for k in range(u.shape[0]):
        out[k] = lti_step(A, B, C, D, x, u[k])


# -- delay -------------------------------------------------------------------------------
def delay_samples(delay_s: float, fs: float, key: str | None = None) -> int:
    """The delay as an exact whole number of samples at ``fs``.

    Parameters
    ----------
    delay_s : float
        Delay in s (>= 0).
    fs : float
        Sampling rate in Hz.
    key : str, optional
        Spec key path to name in the error (e.g. ``"plant.dynamics.delay"``).

    Returns
    -------
    int
        ``delay_s * fs`` when it is a whole number within 1e-9 (relative).

    Raises
    ------
    SpecError
        If the delay is negative, not finite, or not a whole number of samples.
    """
    if not (math.isfinite(fs) and fs > 0):
        raise SpecError(f"fs must be a positive sampling rate in Hz, got {fs!r}", key=key)
    if not (math.isfinite(delay_s) and delay_s >= 0):
        raise SpecError(f"delay must be a finite time >= 0 s, got {delay_s!r}", key=key)
    exact = delay_s * fs
    n = round(exact)
    if abs(exact - n) > 1e-9 * max(1.0, abs(exact)):
        raise SpecError(
            f"delay {delay_s:g} s is not a whole number of samples at fs = {fs:g} Hz "
            f"({exact:.6g} samples)",
            key=key,
        )
    return int(n)


class DelayLine:
    """State for :func:`delay_step`: a ring buffer of ``n`` samples.

    Parameters
    ----------
    delay_s : float
        Delay in s; must be a whole number of samples (see :func:`delay_samples`).
    fs : float
        Sampling rate in Hz.
    """

    def __init__(self, delay_s: float, fs: float) -> None:
        self.n = delay_samples(delay_s, fs)

    def new_state(self, u0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(buf, pos)``: the ring buffer filled with ``u0`` and a 1-element int64 index.

        A zero delay gives a length-0 buffer, which :func:`delay_step` passes through.
        """
        return np.full(self.n, float(u0)), np.zeros(1, dtype=np.int64)


@njit(inline="always")
def delay_core(buf, p, u):
    """Delay ``u`` by ``len(buf) > 0`` samples with the ring position ``p`` in a register:
    returns ``(u stored len(buf) steps ago, next p)``; ``buf`` is updated in place.

    The one ring-buffer rule (:func:`delay_step` wraps it). Branch-free apart from the wrap,
    and ``buf`` is last used in its first block: inlined into a loop it needs no reference
    counting.
    """
    out = buf[p]
    buf[p] = u
    p += 1
    if p == buf.shape[0]:
        p = 0
    return out, p


@njit(inline="always")
def delay_step(buf, pos, u):
    """Delay ``u`` by ``len(buf)`` samples: return the sample stored ``len(buf)`` steps ago.

    ``buf`` (float64, length d) and ``pos`` (int64, length 1) are updated in place. A
    length-0 buffer means no delay: ``u`` is returned unchanged.
    """
    out = u
    if buf.shape[0] > 0:  # one exit only: an early return puts reference counting into loops
        out, p = delay_core(buf, pos[0], u)
        pos[0] = p
    return out
