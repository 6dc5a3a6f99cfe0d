"""The closed loop of the thesis (Fig. 3.8), one sample at a time.

Two step functions split the loop where the wire splits it on hardware:

* :func:`plant_output` / :func:`plant_advance` -- the actuator: hysteresis ``H`` (or none,
  for the linear plant), the 2 ms delay and the (normalised) dynamics ``G``; then
  :func:`measure` adds the laser's noise and quantisation. The UDP target emulator runs
  these.
* :func:`controller_step` -- what the host computes from a measurement: the filter ``F``,
  the PI on ``r - y``, the inversion-free feedforward, their sum through the current
  limiter. The UDP host backend runs this.

:func:`simulate` composes both into one numba kernel for a whole run. Sample ``k``::

    x_k      = plant_output(...)                 # from currents up to k-1 (G strictly proper)
    y_meas_k = measure(x_k, noise_k)
    u_k      = controller_step(r_k, y_meas_k)    # filter, PI, feedforward, limiter
    plant_advance(u_k)                           # H(u_k) -> delay -> G state update

Mode flags (``use_fb``, ``use_ff``) select feedback, feedforward or both; ``use_id`` runs
the recursive identifier in the loop on the feedforward model's weights (adaptive control).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from msmctl._numba import njit
from msmctl.blocks.feedforward import FFArgs, ff_step
from msmctl.blocks.hysteresis._kernels import KIND_PREISACH_RELAY, RELAY_OFFSET, hyst_step
from msmctl.blocks.hysteresis.preisach import RelayParams
from msmctl.blocks.identifier import M_OFFSET, MEM_SIZE, IdentArrays, ident_step
from msmctl.blocks.lti import (
    DelayLine,
    DiscreteLTI,
    LTIArgs,
    delay_core,
    lti2_coefs,
    lti2_next,
    lti2_out,
    lti_output,
)
from msmctl.blocks.pi import PIArgs, pi_core, saturate
from msmctl.blocks.sensor import measure

#: plant "kind" for a linear plant: no hysteresis block, G sees the current itself
KIND_LINEAR = -1
#: a plant output beyond this (m, or the model's units) is taken as divergence: far beyond
#: any physical stroke, and beyond a unit-scale model's saturation at 1
DIVERGED_M = 1e6

MODES = ("feedback", "feedforward", "both")


@njit(inline="always")
def plant_output(gC, gx):
    """Displacement ``x_k`` (m) from the plant state (G strictly proper: no feedthrough)."""
    return lti_output(gC, 0.0, gx, 0.0)


@njit(inline="always")
def plant_core(kind, has_delay, pf, pi, sf, si, g, gx0, gx1, dbuf, dpos, u):
    """:func:`plant_advance` with G's state and the delay's position in registers.

    ``g`` starts with G's ``(a00, a01, a10, a11, b0, b1)`` (as from
    :func:`~msmctl.blocks.lti.lti2_coefs`); ``has_delay`` is ``len(dbuf) > 0`` (a constant
    in the compiled closed loop). Returns ``(H(u), gx0, gx1, dpos)``. The one definition of
    the plant's sample: :func:`plant_advance` (the UDP target) and the closed-loop kernel
    both call it.
    """
    h = u if kind == KIND_LINEAR else hyst_step(kind, pf, pi, sf, si, u)
    d = h
    if has_delay:
        d, dpos = delay_core(dbuf, dpos, h)
    gx0, gx1 = lti2_next(g[0], g[1], g[2], g[3], g[4], g[5], gx0, gx1, d)
    return h, gx0, gx1, dpos


class PlantArgs(NamedTuple):
    """The plant's share of the loop kernels' arguments (see :class:`Plant`).

    ``pf, pi, sf, si`` are the hysteresis model flattened with its state (empty for the
    linear plant), ``gA, gB, gC, gx`` G's matrices and state, ``dbuf, dpos`` the delay
    line; the states are updated in place.
    """

    pf: np.ndarray
    pi: np.ndarray
    sf: np.ndarray
    si: np.ndarray
    gA: np.ndarray
    gB: np.ndarray
    gC: np.ndarray
    gx: np.ndarray
    dbuf: np.ndarray
    dpos: np.ndarray


class Limits(NamedTuple):
    """The sampling period (s) and the current limits (A) the controller works within."""

    Ts: float
    u_lo: float
    u_hi: float


class Outputs(NamedTuple):
    """The arrays a closed-loop run writes, one value per sample (:data:`OUTPUT_NAMES`,
    then the identifier's e(k), zero-length without one)."""

    u: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    x: np.ndarray
    h: np.ndarray
    y_meas: np.ndarray
    y: np.ndarray
    y_model: np.ndarray
    e: np.ndarray


@njit(inline="always")
def plant_advance(kind, plant, u):
    """Advance the plant (a :class:`PlantArgs`) with current ``u`` (A): ``H(u)`` -> delay
    -> ``G`` state update.

    Returns the hysteresis output ``H(u)`` (m for the actuator models; ``u`` itself for
    :data:`KIND_LINEAR`).
    """
    gA, gx, dpos = plant.gA, plant.gx, plant.dpos
    g = (gA[0, 0], gA[0, 1], gA[1, 0], gA[1, 1], plant.gB[0], plant.gB[1])
    h, gx[0], gx[1], dpos[0] = plant_core(
        kind,
        plant.dbuf.shape[0] > 0,
        plant.pf,
        plant.pi,
        plant.sf,
        plant.si,
        g,
        gx[0],
        gx[1],
        plant.dbuf,
        dpos[0],
        u,
    )
    return h


@njit(inline="always")
def controller_core(use_fb, use_ff, r, y_meas, fc, fx0, fx1, pi, integ, ff, substeps, mkind, lim):
    """:func:`controller_step` with the filter's and the integrator's state in registers.

    ``fc`` is F's :func:`~msmctl.blocks.lti.lti2_coefs` tuple, ``pi`` a
    :class:`~msmctl.blocks.pi.PIArgs`, ``ff`` a :class:`~msmctl.blocks.feedforward.FFArgs`
    (its ``substeps`` and ``kind`` given apart, so that a compiled loop can pass them as
    constants) and ``lim`` the :class:`Limits`. Returns ``(u, y, u_ff, u_fb, y_model, fx0,
    fx1, integ)``. The one definition of the controller's sample: :func:`controller_step`
    (the UDP host) and the closed-loop kernel both call it.
    """
    u_ff = 0.0
    if use_ff:
        u_ff = ff_step(
            ff.K, ff.h, substeps, lim.u_lo, lim.u_hi, mkind, ff.pf, ff.pi, ff.sf, ff.si, ff.state, r
        )
    u, y, u_fb, fx0, fx1, integ = measured_core(
        use_fb, r, y_meas, u_ff, fc, fx0, fx1, pi.kp, pi.ki, integ, lim
    )
    return u, y, u_ff, u_fb, ff.state[1], fx0, fx1, integ


@njit(inline="always")
def measured_core(use_fb, r, y_meas, u_ff, fc, fx0, fx1, kp, ki, integ, lim):
    """The part of :func:`controller_core` that needs the reading: the filter, the PI (its
    anti-windup sees the feedforward share ``u_ff``) and the limiter. The feedforward needs
    only the reference, so the UDP host computes it ahead (:func:`feedforward_ahead`) and
    runs only this between a sample's arrival and its command. Returns ``(u, y, u_fb, fx0,
    fx1, integ)``."""
    y = lti2_out(fc[6], fc[7], fc[8], fx0, fx1, y_meas)
    fx0, fx1 = lti2_next(fc[0], fc[1], fc[2], fc[3], fc[4], fc[5], fx0, fx1, y_meas)
    u_fb = 0.0
    if use_fb:
        u_fb, integ = pi_core(kp, ki, lim.Ts, lim.u_lo, lim.u_hi, integ, r - y, u_ff)
    return saturate(u_ff + u_fb, lim.u_lo, lim.u_hi), y, u_fb, fx0, fx1, integ


@njit(inline="always")
def controller_step(use_fb, use_ff, r, y_meas, filt, pi, ff, lim, out):
    """One controller sample; returns the limited coil current ``u`` (A).

    Filters the reading (``y = F y_meas``, ``filt`` an
    :class:`~msmctl.blocks.lti.LTIArgs`), runs the feedforward (``ff``) on ``r`` and the
    PI (``pi``) on ``r - y`` (its anti-windup sees the feedforward share), and limits the
    sum to ``lim``. ``out`` receives ``[y, u_ff, u_fb, y_model]``.
    """
    fx, ps = filt.x, pi.state
    u, out[0], out[1], out[2], out[3], fx[0], fx[1], ps[0] = controller_core(
        use_fb, use_ff, r, y_meas, lti2_coefs(filt.A, filt.B, filt.C, filt.D), fx[0], fx[1],
        pi, ps[0], ff, ff.substeps, ff.kind, lim,
    )  # fmt: skip
    return u


@njit
def feedforward_ahead(use_ff, r, ff, lim, ahead):
    """The feedforward's share of a sample, computed before its reading arrives: ``ahead``
    receives ``[u_ff, y_model]`` for :func:`measured_step`. With :func:`measured_step` the
    same arithmetic as :func:`controller_step`, split where the reading enters."""
    u_ff = 0.0
    if use_ff:
        u_ff = ff_step(
            ff.K,
            ff.h,
            ff.substeps,
            lim.u_lo,
            lim.u_hi,
            ff.kind,
            ff.pf,
            ff.pi,
            ff.sf,
            ff.si,
            ff.state,
            r,
        )
    ahead[0], ahead[1] = u_ff, ff.state[1]


@njit
def measured_step(use_fb, r, y_meas, filt, pi, lim, ahead, out):
    """The rest of the sample once the reading is in, with the share in ``ahead``; returns
    ``u`` (A) and fills ``out`` as :func:`controller_step` does."""
    fx, ps = filt.x, pi.state
    u, out[0], out[2], fx[0], fx[1], ps[0] = measured_core(
        use_fb, r, y_meas, ahead[0], lti2_coefs(filt.A, filt.B, filt.C, filt.D), fx[0], fx[1],
        pi.kp, pi.ki, ps[0], lim,
    )  # fmt: skip
    out[1], out[3] = ahead[0], ahead[1]
    return u


#: compiled variants of the closed loop, one per :func:`variant_key`
_KERNELS: dict[tuple, object] = {}


def variant_key(
    use_fb: bool,
    use_ff: bool,
    use_id: bool,
    pkind: int,
    mkind: int,
    substeps: int,
    delay: int,
    quantised: bool = True,
) -> tuple:
    """The compile-time constants of a closed-loop run: ``(use_fb, use_ff, use_id, plant
    kind, feedforward model kind, one sub-step, has a delay, quantised reading)``; blocks a
    mode leaves out are normalised away, so e.g. every feedback-only run shares one variant.

    ``quantised`` is ``q > 0``: without it the reading is ``x + noise`` as
    :func:`~msmctl.blocks.sensor.measure` gives it for ``q = 0``, and LLVM, which turns the
    run-time test on ``q`` into a select, no longer computes the division and rounding of
    every sample on the loop's critical path.
    """
    if not use_ff:
        mkind, substeps = KIND_LINEAR, 1
    return (
        bool(use_fb),
        bool(use_ff),
        bool(use_id),
        int(pkind),
        int(mkind),
        int(substeps) == 1,
        int(delay) > 0,
        bool(quantised),
    )


def kernel(key: tuple):
    """The closed-loop kernel compiled for ``key`` (see :func:`variant_key`), memoised.

    The flags and block kinds are closure constants, which numba compiles as constants: the
    unused blocks' branches vanish before reference counting is placed, so one variant's
    loop is as lean as a loop written by hand for that mode (run-time flags in a single
    kernel would cost reference counting and dispatch on every sample, many times the
    arithmetic; ``benchmarks/bench_loop.py`` compares the kernel with such a hand-written
    loop). numba caches closures on disk, keyed by the values of their cells, so every
    variant used is compiled once per kernel-source version (see
    :func:`msmctl._numba.enable_cache`).
    """
    k = _KERNELS.get(key)
    if k is None:
        k = _KERNELS[key] = _build(*key)
    return k


def _build(use_fb, use_ff, use_id, pkind, mkind, one_substep, has_delay, quantised=True):
    """Compile :func:`simulate`'s loop for one combination of constants."""

    @njit
    def closed_loop(r, noise, q, plant, filt, pi, ff, lim, ident, out):
        # block coefficients, small states and the arrays the loop writes in registers for
        # the whole run; the states go back to their arrays at every exit
        g = lti2_coefs(plant.gA, plant.gB, plant.gC, 0.0)
        fc = lti2_coefs(filt.A, filt.B, filt.C, filt.D)
        gx0, gx1 = plant.gx[0], plant.gx[1]
        fx0, fx1 = filt.x[0], filt.x[1]
        integ = pi.state[0]
        dp = plant.dpos[0]
        ppf, ppi, psf, psi, dbuf = plant.pf, plant.pi, plant.sf, plant.si, plant.dbuf
        mpf = ff.pf
        if use_id:  # (a constant: pruned with the identifier's branch below)
            alpha, beta, order_a, a_sorted, order_b, b_sorted, istate, w, imem, idx, sgn, wold = (
                ident
            )
        o_u, o_uff, o_ufb, o_x, o_h = out.u, out.u_ff, out.u_fb, out.x, out.h
        o_ymeas, o_y, o_ymodel, o_e = out.y_meas, out.y, out.y_model, out.e
        u_prev = 0.0
        done = r.shape[0]
        for k in range(r.shape[0]):
            x = lti2_out(g[6], g[7], 0.0, gx0, gx1, 0.0)  # plant_output
            if quantised:
                y_meas = measure(x, noise[k], q)
            else:  # measure's own arithmetic for q = 0
                y_meas = x + noise[k]
            if use_id:
                # x_k is the plant's answer to u_{k-1}: pair them (the identifier sees H)
                if k > 0:
                    o_e[k] = ident_step(
                        alpha,
                        beta,
                        order_a,
                        a_sorted,
                        order_b,
                        b_sorted,
                        istate,
                        w,
                        imem,
                        idx,
                        sgn,
                        wold,
                        u_prev,
                        y_meas,
                    )
                    mpf[RELAY_OFFSET] = imem[M_OFFSET]
                else:
                    o_e[k] = 0.0
            if one_substep:
                u, y, u_ff, u_fb, y_model, fx0, fx1, integ = controller_core(
                    use_fb, use_ff, r[k], y_meas, fc, fx0, fx1, pi, integ, ff, 1, mkind, lim
                )
            else:
                u, y, u_ff, u_fb, y_model, fx0, fx1, integ = controller_core(
                    use_fb,
                    use_ff,
                    r[k],
                    y_meas,
                    fc,
                    fx0,
                    fx1,
                    pi,
                    integ,
                    ff,
                    ff.substeps,
                    mkind,
                    lim,
                )
            if not (math.isfinite(x) and abs(x) < DIVERGED_M and math.isfinite(u)):
                done = k
                break
            h, gx0, gx1, dp = plant_core(
                pkind, has_delay, ppf, ppi, psf, psi, g, gx0, gx1, dbuf, dp, u
            )
            u_prev = u
            o_u[k] = u
            o_x[k] = x
            o_h[k] = h
            o_ymeas[k] = y_meas
            o_y[k] = y
            o_uff[k] = u_ff
            o_ufb[k] = u_fb
            o_ymodel[k] = y_model
        plant.gx[0] = gx0
        plant.gx[1] = gx1
        filt.x[0] = fx0
        filt.x[1] = fx1
        pi.state[0] = integ
        plant.dpos[0] = dp
        return done

    return closed_loop


def simulate(
    use_fb: bool,
    use_ff: bool,
    use_id: bool,
    r: np.ndarray,
    noise: np.ndarray,
    q: float,
    pkind: int,
    plant: PlantArgs,
    filt: LTIArgs,
    pi: PIArgs,
    ff: FFArgs,
    lim: Limits,
    ident: IdentArrays,
    out: Outputs,
) -> int:
    """Run the whole closed loop over ``r``; returns the number of samples completed.

    All state arrays are mutated in place and every output array (length ``len(r)``) is
    filled up to the returned count; a count below ``len(r)`` means the run diverged
    (a non-finite value, or a displacement beyond :data:`DIVERGED_M`) at that sample.

    Parameters
    ----------
    use_fb, use_ff, use_id : bool
        Feedback, feedforward, and the recursive identifier in the loop.
    r, noise : numpy.ndarray
        Reference and sensor noise, one value per sample.
    q : float
        Reading quantisation step (0: none).
    pkind : int
        The plant's hysteresis kind (or :data:`KIND_LINEAR`).
    plant, filt, pi, ff, lim
        The blocks' parameters and states (:class:`PlantArgs`, the filter F as
        :class:`~msmctl.blocks.lti.LTIArgs`, :class:`~msmctl.blocks.pi.PIArgs`,
        :class:`~msmctl.blocks.feedforward.FFArgs`, :class:`Limits`).
    ident : IdentArrays
        With ``use_id``, the recursive identifier
        (:func:`~msmctl.blocks.identifier.ident_step`) runs in the loop on ``(u_{k-1},
        y_meas_k)`` and ``out.e`` receives its e(k): ``ident.w`` is a view of ``ff.pf``
        (the feedforward model's weights, relay layout), so the feedforward uses every
        correction from the next sample on (the adaptive mode of section 5.1). Without
        it, those arrays are zero-length.
    out : Outputs
        The signals written.

    Notes
    -----
    The flags, the two kinds, ``ff.substeps == 1`` and ``len(plant.dbuf) > 0`` pick the
    compiled variant (:func:`kernel`); the loop is the composition of :func:`plant_core`
    (as :func:`plant_output` / :func:`plant_advance`), :func:`measure` and
    :func:`controller_core`, the functions the UDP target and host run.
    """
    run = kernel(
        variant_key(
            use_fb, use_ff, use_id, pkind, ff.kind, ff.substeps, plant.dbuf.shape[0], q > 0.0
        )
    )
    return run(r, noise, q, plant, filt, pi, ff, lim, ident, out)


# --- Python side: blocks that own parameters and state --------------------------------
class Plant:
    """The actuator: an optional hysteresis model, the input delay and the dynamics G.

    Parameters
    ----------
    hysteresis : HysteresisModel or None
        ``None`` gives the linear plant (G sees the current). With a model, ``dynamics``
        should be the unit-DC-gain G (section 5.2: the model carries the static gain).
    dynamics : control.TransferFunction or None
        Continuous G(s), strictly proper; ``None`` for no dynamics (the displacement is
        the hysteresis output one sample later, as a sampled loop sees it).
    delay : float
        Input delay, s (a whole number of samples at ``fs``).
    fs : float
        Sampling rate, Hz.
    """

    def __init__(self, hysteresis, dynamics, delay: float, fs: float) -> None:

        self.hysteresis = hysteresis
        self.G = DiscreteLTI.unit_delay(fs) if dynamics is None else DiscreteLTI(dynamics, fs)
        if self.G.D != 0.0:
            raise ValueError("plant.dynamics: G must be strictly proper (no feedthrough)")
        self.delay = DelayLine(delay, fs)
        self.fs = float(fs)
        self.reset()

    @property
    def kind(self) -> int:
        """Hysteresis dispatch code, or :data:`KIND_LINEAR`."""
        return KIND_LINEAR if self.hysteresis is None else self.hysteresis.kind

    def reset(self) -> None:
        """Zero current history: G at rest, delay line full of 0 A, model in its initial state."""
        self.gx = self.G.new_state()
        self.dbuf, self.dpos = self.delay.new_state()
        if self.hysteresis is None:
            self.hpf, self.hpi = np.zeros(0), np.zeros(0, dtype=np.int64)
            self.hsf, self.hsi = np.zeros(0), np.zeros(0, dtype=np.int64)
        else:
            self.hpf, self.hpi = self.hysteresis.kernel_params()
            self.hsf, self.hsi = self.hysteresis.initial_state()
            # the delay line holds H(0 A), the output the plant has been resting at
            h0 = hyst_step(self.kind, self.hpf, self.hpi, self.hsf, self.hsi, 0.0)
            self.dbuf[:] = h0
            self.gx = self.G.new_state(h0)

    def output(self) -> float:
        """Current displacement ``x_k`` (m)."""
        return plant_output(self.G.C, self.gx)

    def kernel_args(self) -> PlantArgs:
        """The plant's parameters and state for the kernels (its state arrays, shared)."""
        return PlantArgs(
            self.hpf,
            self.hpi,
            self.hsf,
            self.hsi,
            self.G.A,
            self.G.B,
            self.G.C,
            self.gx,
            self.dbuf,
            self.dpos,
        )

    def advance(self, u: float) -> float:
        """Apply current ``u`` (A) for one sample; returns ``H(u)``."""
        return plant_advance(self.kind, self.kernel_args(), float(u))


class Controller:
    """Filter F, PI and feedforward with their state, for :func:`controller_step`.

    Parameters
    ----------
    mode : {"feedback", "feedforward", "both"}
    sensor : msmctl.blocks.sensor.Sensor
        Its filter is F; its noise and quantisation belong to the plant side.
    pi : msmctl.blocks.pi.DiscretePI or None
        Required for feedback modes.
    feedforward : msmctl.blocks.feedforward.Feedforward or None
        Required for feedforward modes.
    fs, u_lo, u_hi : float
        Sampling rate (Hz) and current limits (A).
    """

    def __init__(self, mode, sensor, pi, feedforward, fs, u_lo=0.0, u_hi=5.0) -> None:
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
        self.use_fb = mode in ("feedback", "both")
        self.use_ff = mode in ("feedforward", "both")
        if self.use_fb and pi is None:
            raise ValueError(f"controller.pi: mode {mode!r} needs a PI controller")
        if self.use_ff and feedforward is None:
            raise ValueError(f"controller.feedforward: mode {mode!r} needs a feedforward")
        self.mode, self.sensor, self.pi, self.ff = mode, sensor, pi, feedforward
        self.fs, self.u_lo, self.u_hi = float(fs), float(u_lo), float(u_hi)
        self.out = np.zeros(4)
        self.reset()

    def reset(self) -> None:
        """Fresh filter, integrator and feedforward state."""
        self.fx = self.sensor.new_state()
        self.pi_state = np.zeros(1)
        self._ahead = np.zeros(2)  # [u_ff, y_model] of the sample prepared
        self._prepared = False
        if self.ff is not None:
            self.ff_state, self.msf, self.msi = self.ff.new_state()
            self.mpf, self.mpi = self.ff.model.kernel_params()
            self.mkind = self.ff.model.kind
        else:
            self.ff_state = np.zeros(2)
            self.msf, self.mpf = np.zeros(0), np.zeros(0)
            self.msi, self.mpi = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
            self.mkind = KIND_LINEAR

    def kernel_args(self) -> tuple[LTIArgs, PIArgs, FFArgs, Limits]:
        """The controller's share of the kernels' arguments: the filter F, the PI, the
        feedforward and the limits (their state arrays, shared)."""
        f = self.sensor.filter
        kp, ki = (self.pi.kp, self.pi.ki) if self.pi is not None else (0.0, 0.0)
        K, h, m = (self.ff.K, self.ff.h, self.ff.substeps) if self.ff is not None else (0.0, 0.0, 1)
        return (
            LTIArgs(f.A, f.B, f.C, f.D, self.fx),
            PIArgs(kp, ki, self.pi_state),
            FFArgs(K, h, m, self.mkind, self.mpf, self.mpi, self.msf, self.msi, self.ff_state),
            Limits(1.0 / self.fs, self.u_lo, self.u_hi),
        )

    def step(self, r: float, y_meas: float) -> float:
        """One sample from Python (the hardware loop): returns the current ``u`` (A)."""
        fil, pi, ff, lim = self.kernel_args()
        return controller_step(
            self.use_fb, self.use_ff, float(r), float(y_meas), fil, pi, ff, lim, self.out
        )

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the step functions the hardware loop calls,
        then :meth:`reset`: no compile inside the paced loop."""
        self.reset()
        self.step(0.0, 0.0)
        self.prepare(0.0)
        self.finish(0.0, 0.0)
        self.reset()

    @property
    def prepared(self) -> bool:
        """Whether :meth:`prepare` has computed the next sample's feedforward share."""
        return self._prepared

    def prepare(self, r: float) -> None:
        """The next sample's feedforward share, from its reference ``r`` alone (it needs no
        reading): the hardware host computes it after sending a command, so that between
        the next reading's arrival and its command only :meth:`finish` runs."""
        _, _, ff, lim = self.kernel_args()
        feedforward_ahead(self.use_ff, float(r), ff, lim, self._ahead)
        self._prepared = True

    def finish(self, r: float, y_meas: float) -> float:
        """The sample :meth:`prepare` began, once its reading is in: returns ``u`` (A). The
        two together are :meth:`step`, bit for bit."""
        if not self._prepared:
            raise RuntimeError("Controller.finish: no sample prepared (call prepare first)")
        self._prepared = False
        fil, pi, _, lim = self.kernel_args()
        return measured_step(
            self.use_fb, float(r), float(y_meas), fil, pi, lim, self._ahead, self.out
        )


SIGNAL_UNITS = {
    "t": "s", "r": "m", "u": "A", "u_ff": "A", "u_fb": "A", "x": "m", "h": "m",
    "y_meas": "m", "y": "m", "y_model": "m",
}  # fmt: skip


_NO_IDENTIFIER = IdentArrays(
    alpha=np.zeros(0), beta=np.zeros(0), order_a=np.zeros(0, dtype=np.int64),
    a_sorted=np.zeros(0), order_b=np.zeros(0, dtype=np.int64), b_sorted=np.zeros(0),
    state=np.zeros(0), w=np.zeros(0), mem=np.zeros(MEM_SIZE),
    idx=np.zeros(0, dtype=np.int64), sgn=np.zeros(0), wold=np.zeros(0),
)  # fmt: skip
#: the identifier's error output of a run without one
_NO_ERROR = np.zeros(0)


def _identifier_arrays(controller: Controller, identifier) -> IdentArrays:
    """The identifier's kernel arrays, its weights made one array with the feedforward's."""
    if controller.ff is None or controller.mkind != KIND_PREISACH_RELAY:
        raise ValueError(
            "controller.ff.model: the adaptive loop needs a relay-evaluated "
            "Preisach feedforward model (evaluator='relay')"
        )
    ka = dict(identifier.kernel_arrays())
    mp = RelayParams(controller.mpf, controller.mpi)
    if mp.n != ka["alpha"].size or not (
        np.array_equal(mp.alpha, ka["alpha"]) and np.array_equal(mp.beta, ka["beta"])
    ):
        raise ValueError("controller.ff.model: its relays differ from the identifier's grid")
    if mp.scale != 1.0:
        raise ValueError("controller.ff.model: expected scale 1 (weights in output units)")
    # the identifier continues on the feedforward's weights (same values, one array)
    mp.weights[:] = ka["w"]
    ka["w"] = mp.weights
    return IdentArrays(**ka)


#: the signals the kernel writes, in its argument order
OUTPUT_NAMES = ("u", "u_ff", "u_fb", "x", "h", "y_meas", "y", "y_model")


def allocate_outputs(n: int, identifier: bool = False) -> dict[str, np.ndarray]:
    """The kernel's output signals at full length ``n``, for :func:`run_closed_loop`'s
    ``out``: one block, its pages written once here.

    A run that fills fresh memory takes a page fault for every page it writes first; here
    they are taken before the kernel runs, so the kernel's time is its own and the same in
    the first run of a process as in the others (a block already resident costs a
    memset).

    Parameters
    ----------
    n : int
        Samples.
    identifier : bool
        Also ``diff_error`` (the identifier's e(k)).

    Returns
    -------
    dict of numpy.ndarray
        :data:`OUTPUT_NAMES` (and ``diff_error``), each C-contiguous of length ``n``.
    """
    names = OUTPUT_NAMES + (("diff_error",) if identifier else ())
    block = np.empty((len(names), int(n)))
    block.fill(0.0)
    return dict(zip(names, block, strict=True))


def _output_sink(
    out: dict[str, np.ndarray] | None, offset: int, n: int, with_error: bool
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """:func:`run_closed_loop`'s output arrays: ``(signals, e)``, :data:`OUTPUT_NAMES`
    (``n`` samples each, views of ``out`` from ``offset`` if given) and the identifier's
    e(k) (zero-length unless ``with_error``)."""
    if out is None:
        # empty, not zeros: the kernel writes every sample up to the count returned, and
        # the signals are cut there
        return {k: np.empty(n) for k in OUTPUT_NAMES}, np.empty(n if with_error else 0)
    sink = {}
    for k in OUTPUT_NAMES + (("diff_error",) if with_error else ()):
        a = out[k]
        if (
            a.dtype != np.float64
            or a.ndim != 1
            or not a.flags.c_contiguous
            or not 0 <= offset <= a.size - n
        ):
            raise ValueError(
                f"out[{k!r}]: expected a C-contiguous float64 vector of at "
                f"least {offset + n} samples"
            )
        sink[k] = a[offset : offset + n]
    return sink, sink.pop("diff_error") if with_error else _NO_ERROR


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    r: np.ndarray,
    noise: np.ndarray,
    quantisation: float = 0.0,
    identifier=None,
    *,
    out: dict[str, np.ndarray] | None = None,
    offset: int = 0,
) -> tuple[dict[str, np.ndarray], int]:
    """Simulate the closed loop over the reference ``r`` (m) with sensor noise ``noise`` (m).

    Parameters
    ----------
    plant, controller
        The blocks; their state is advanced in place (call ``reset`` for a fresh run).
    r, noise : numpy.ndarray
        Reference and noise samples, same length.
    quantisation : float
        Reading quantisation step, m (0 = none).
    identifier : RecursivePreisachIdentifier, optional
        Keep identifying in the loop (section 5.1): the identifier runs on ``(u_{k-1},
        y_meas_k)`` (a plant without dynamics answers one sample late) and corrects the
        feedforward model's weights in place. ``controller.ff.model`` must then be a
        relay-evaluated Preisach over the identifier's grid with scale 1; its ``weights``
        attribute goes stale (rebuild from ``controller.mpf``), and the identifier's
        ``weights_`` are updated at the end.
    out : dict of numpy.ndarray, optional
        Output signals to write into instead of fresh ones (e.g. from
        :func:`allocate_outputs`): :data:`OUTPUT_NAMES` (and ``diff_error`` with an
        identifier), float64, C-contiguous, at least ``offset + len(r)`` long. A run in
        chunks passes the same arrays with the chunk's offset, so nothing is allocated or
        copied per chunk.
    offset : int
        Where in ``out`` this call's first sample goes.

    Returns
    -------
    signals : dict
        ``t, r, u, u_ff, u_fb, x, h, y_meas, y, y_model`` (units in :data:`SIGNAL_UNITS`),
        plus ``diff_error`` (the identifier's e(k)) with an identifier, truncated to the
        samples completed. With ``out``: views of ``out`` over the samples this call
        wrote (no ``t`` and ``r``: the caller has them).
    done : int
        Samples completed; ``< len(r)`` means the run diverged there.
    """
    r = np.ascontiguousarray(r, dtype=np.float64)
    noise = np.ascontiguousarray(noise, dtype=np.float64)
    if noise.shape != r.shape:
        raise ValueError(f"noise: expected shape {r.shape}, got {noise.shape}")
    n = r.size
    ka = _NO_IDENTIFIER if identifier is None else _identifier_arrays(controller, identifier)
    sink, e = _output_sink(out, int(offset), n, identifier is not None)
    fil, pi, ff, lim = controller.kernel_args()
    done = simulate(
        controller.use_fb,
        controller.use_ff,
        identifier is not None,
        r,
        noise,
        float(quantisation),
        plant.kind,
        plant.kernel_args(),
        fil,
        pi,
        ff,
        lim,
        ka,
        Outputs(*(sink[k] for k in OUTPUT_NAMES), e),
    )
    if identifier is not None:
        identifier.weights_[:] = ka.w
    signals = {} if out is not None else {"t": np.arange(n) / controller.fs, "r": r}
    signals.update(sink)
    if identifier is not None:
        signals["diff_error"] = e
    return {k: v[:done] for k, v in signals.items()}, int(done)
