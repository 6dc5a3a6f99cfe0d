"""Identification experiments: simulate a measurement, identify, validate (thesis ch. 4, 5.1).

The functions here are what the ``identification`` experiment kind calls:

* :func:`measure` -- the true hysteresis output ``x = H(u)``, optionally through normalised
  G and its 2 ms delay, plus laser noise and the 10 Hz filter F: ``y = F(G_n(H(u)) + n)``.
* :func:`identify` -- one identification method on one excitation, returning
  ``{"signals", "metrics", "model", "estimator"}``.
* :func:`run_identification_spec` -- the ``identification`` experiment kind (spec ->
  RunResult), with :func:`control_phase` for Table 5.1.
* :func:`fig4_2`, :func:`fig4_8`, :func:`table5_1_identification` -- the thesis's runs.

Validation metrics are :func:`msmctl.kinds.metrics.validate`; figures live in
:mod:`msmctl.report.figures`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from msmctl.backends.paramset import from_controller, open_loop
from msmctl.blocks.hysteresis import PiecewiseActuator, Preisach
from msmctl.blocks.loop import (
    run_closed_loop,
)
from msmctl.blocks.lti import DiscreteLTI, actuator_coefficients, delay_samples
from msmctl.blocks.sensor import Sensor
from msmctl.build import (
    build_blocks,
    build_model,
    dynamics_tf,
    hysteresis_only_plant,
    make_path,
    mesh_thresholds,
)
from msmctl.errors import SpecError
from msmctl.identification import (
    FilteredPreisachIdentifier,
    KPFit,
    LinearPath,
    PreisachNNLS,
    RecursiveNNLSIdentifier,
    RecursivePreisachIdentifier,
    RefinedPreisachNNLS,
)
from msmctl.kinds.adaptive import TargetHandOvers, run_adaptive_rls
from msmctl.kinds.metrics import (
    tracking_metrics,
    validate,
    validate_output,
    validation_metrics,
)
from msmctl.kinds.on_target import (
    Link,
    keep_phase,
    log_signals,
    run_on_link,
    target_metrics,
)
from msmctl.kinds.recorded import Recorded, fill_lost, lost_problem, read_recorded
from msmctl.safety import check_current_limits
from msmctl.signals import (
    generate,
    increasing_sine,
    inner_reversals,
    random_sine,
    smoothed_random,
    time_vector,
    triangle,
)
from msmctl.spec.schema import DynamicsSpec, PlantSpec, PreisachSpec, TrackingExperiment
from msmctl.store import RunResult
from msmctl.thesis import ACTUATOR_DELAY_S, LASER_NOISE_STD_M, SENSOR_FILTER_HZ

METHODS = ("recursive", "recursive_unfiltered", "nnls", "kp", "rls")


# ---------------------------------------------------------------------------------------
# plant and measurement
# ---------------------------------------------------------------------------------------


def measure(true_model, u: np.ndarray, fs: float, *, dynamics: bool = False,
            noise_std: float = 0.0, filter_hz: float | None = None, seed: int = 0,
            delay_s: float = ACTUATOR_DELAY_S, g_tf=None, quantisation: float = 0.0
            ) -> dict[str, np.ndarray]:
    """Simulate the open-loop measurement of a hysteresis model.

    Built from the blocks of :mod:`msmctl.blocks.lti` and :mod:`msmctl.blocks.sensor` (not from
    :class:`LinearPath`, so the identifiers' path is checked against an independent chain).
    Every block starts at rest under the first sample. ``g_tf`` is the dynamics (default:
    the thesis's normalised G), ``quantisation`` the reading's step (m, 0 = none).

    Returns
    -------
    dict
        ``x_h`` = H(u), ``x`` = actuator displacement, ``y_meas`` = noisy reading,
        ``y`` = filtered reading (all in the model's output units).
    """

    u = np.ascontiguousarray(u, dtype=np.float64)
    true_model.reset()
    xh = true_model.apply(u)
    x = xh
    if dynamics:
        g = DiscreteLTI(actuator_coefficients(normalised=True) if g_tf is None else g_tf, fs)
        d = delay_samples(delay_s, fs, key="dynamics.delay")
        xd = np.concatenate([np.full(d, xh[0]), xh[: xh.size - d]]) if d else xh
        x = g.simulate(xd, g.new_state(xh[0]))
    sens = Sensor(fs=fs, noise_std=noise_std, quantisation=quantisation, filter_hz=filter_hz)
    y_meas, y = sens.measure(x, seed=seed, state=sens.new_state(x[0]))
    return {"x_h": xh, "x": x, "y_meas": y_meas, "y": y}


# ---------------------------------------------------------------------------------------
# identification and validation
# ---------------------------------------------------------------------------------------


def identify(true_model, excitation_u: np.ndarray, fs: float = 2000.0,
             method: str = "recursive", *, dynamics: bool = False, noise_std: float = 0.0,
             filter_hz: float | None = None, grid: dict[str, Any] | None = None,
             seed: int = 0, options: dict[str, Any] | None = None,
             through_path: bool = True, delay_s: float = ACTUATOR_DELAY_S, g_tf=None,
             quantisation: float = 0.0, progress=None) -> dict[str, Any]:
    """Identify a hysteresis model from a simulated measurement of ``true_model``.

    Parameters
    ----------
    true_model : HysteresisModel
        The plant's hysteresis (its weights are used only for the weight-error history).
    excitation_u : array_like
        Input (A).
    fs : float
        Sampling rate (Hz).
    method : {"recursive", "recursive_unfiltered", "nnls", "kp", "rls"}
        ``recursive`` uses :class:`RecursivePreisachIdentifier` when the path is trivial and
        :class:`FilteredPreisachIdentifier` otherwise; ``recursive_unfiltered`` is the
        thesis's approach (filtered data, unfiltered model) kept for comparison; ``rls`` is
        :class:`RecursiveNNLSIdentifier` (online NNLS on the level through the path;
        ``refine_after`` in s).
    dynamics, noise_std, filter_hz, seed, delay_s, g_tf, quantisation
        Measurement chain (see :func:`measure`); the identifiers' path is built from the
        same dynamics, delay and filter.
    grid : dict, optional
        ``{"n", "lo", "hi"}`` of the Preisach mesh (default 35, 0.001, 4.99).
    options : dict, optional
        Extra estimator settings (e.g. ``gain``, ``step``).
    through_path : bool
        Offline fits: regress through the known path (Hammerstein); False fits the
        unfiltered model to the filtered data.
    progress : callable, optional
        ``progress(done, total)`` of the offline NNLS fits' stages (the refined fit is the
        longest run of the thesis specs).

    Returns
    -------
    dict
        ``signals`` (u, x_h, y, y_model, diff_error, weight_error), ``metrics``
        (n_relays, n_unswitched, fit_rmse, ...), ``model`` (the identified
        HysteresisModel), ``estimator``.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    u = np.ascontiguousarray(excitation_u, dtype=np.float64)
    meas = measure(true_model, u, fs, dynamics=dynamics, noise_std=noise_std,
                   filter_hz=filter_hz, seed=seed, delay_s=delay_s, g_tf=g_tf,
                   quantisation=quantisation)
    path = make_path(fs, dynamics, filter_hz, delay_s, g_tf)
    res = identify_measured(u, meas["y"], fs, method, path=path, grid=grid, options=options,
                            through_path=through_path,
                            true_weights=_true_weights(true_model, method, grid),
                            progress=progress)
    res["signals"] = {"u": u, "x_h": meas["x_h"], **res["signals"]}
    res["metrics"]["model_rmse_on_excitation"] = float(
        np.sqrt(np.mean((res["signals"]["y_model"] - meas["x_h"])**2)))
    return res


def _true_weights(true_model, method: str, grid: dict[str, Any] | None):
    """The true model's weights (times its scale) where it is a Preisach model on the
    identifier's own mesh (for the weight-error history), else None."""
    if method not in ("recursive", "recursive_unfiltered", "nnls", "rls"):
        return None
    alpha, beta = mesh_thresholds(grid)
    if hasattr(true_model, "weights") and getattr(true_model, "alpha", None) is not None \
            and np.array_equal(true_model.alpha, alpha) \
            and np.array_equal(true_model.beta, beta):
        return np.asarray(true_model.weights) * float(getattr(true_model, "scale", 1.0))
    return None


def identify_measured(u: np.ndarray, y: np.ndarray, fs: float, method: str = "recursive", *,
                      path: LinearPath | None = None, grid: dict[str, Any] | None = None,
                      options: dict[str, Any] | None = None, through_path: bool = True,
                      true_weights: np.ndarray | None = None, progress=None
                      ) -> dict[str, Any]:
    """Identify a hysteresis model from a measurement alone: current ``u`` (A) in,
    measurement ``y`` (m, or the model's units) out, through the known linear ``path``.

    What :func:`identify` does after simulating its measurement, and what identification
    from recorded data and on hardware does with theirs.

    Parameters
    ----------
    u, y : array_like
        Current (A) and measurement, one sample each per period.
    fs : float
        Sampling rate (Hz).
    method : {"recursive", "recursive_unfiltered", "nnls", "kp", "rls"}
        See :func:`identify`.
    path : LinearPath or None
        What lies between the hysteresis and ``y`` (:func:`msmctl.build.make_path`).
    grid, options, through_path
        See :func:`identify`.
    true_weights : numpy.ndarray, optional
        Known true weights on the mesh (simulation only), for ``weight_error``.
    progress : callable, optional
        See :func:`identify`.

    Returns
    -------
    dict
        ``signals`` (y, y_model = the identified model on ``u``, diff_error and
        weight_error where the method has them), ``metrics``, ``model``, ``estimator``.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    opts = dict(options or {})
    u = np.ascontiguousarray(u, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    metrics: dict[str, float] = {}
    signals = {"y": y}
    if method in ("recursive", "recursive_unfiltered", "nnls", "rls"):
        alpha, beta = mesh_thresholds(grid)
    tw = true_weights
    if method == "recursive" and path is not None:
        est = FilteredPreisachIdentifier(alpha, beta, path, true_weights=tw, **opts).fit(u, y)
    elif method in ("recursive", "recursive_unfiltered"):
        est = RecursivePreisachIdentifier(alpha, beta, true_weights=tw, **opts).fit(u, y)
    elif method == "rls":
        if "refine_after" in opts:
            opts["refine_after"] = max(1, int(round(float(opts["refine_after"]) * fs)))
        est = RecursiveNNLSIdentifier(alpha, beta, path if path is not None else LinearPath(),
                                      true_weights=tw, **opts).fit(u, y)
    elif method == "nnls":
        refine = opts.pop("refine", None)
        refine_fraction = opts.pop("refine_fraction", None)
        nnls_kw = {"path": path if through_path else None, "step": 10, "skip": 0, **opts}
        if refine:
            est = RefinedPreisachNNLS(alpha, beta, subdivisions=int(refine),
                                      **({} if refine_fraction is None
                                         else {"fraction": refine_fraction}),
                                      **nnls_kw).fit(u, y, progress)
            metrics["n_relays_coarse"] = float(alpha.size)
        else:
            est = PreisachNNLS(alpha, beta, **nnls_kw).fit(u, y, progress)
        metrics["fit_residual_rms"] = est.residual_rms_
    else:
        est = KPFit(path=path if through_path else None, **{"step": 10, **opts}).fit(u, y)
        metrics["fit_residual_rms"] = est.cost_
        metrics["kp_nfev"] = float(est.nfev_)
    if method == "kp":
        model = est.model_
    else:
        model = est.to_model()
        metrics["n_relays"] = float(est.n_relays)
        metrics["n_unswitched"] = float(est.n_unswitched_)
        if getattr(est, "diff_error_", None) is not None:
            de = est.diff_error_
            signals["diff_error"] = de
            tail = de[-max(1, int(fs)):]
            metrics["diff_error_rms_last_s"] = float(np.sqrt(np.mean(tail**2)))
            head = de[1: 1 + int(fs)]
            metrics["diff_error_rms_first_s"] = float(np.sqrt(np.mean(head**2)))
        if getattr(est, "weight_error_", None) is not None:
            signals["weight_error"] = est.weight_error_
            metrics["weight_error_final"] = float(est.weight_error_[-1])
    model.reset()
    signals["y_model"] = model.apply(u)
    return {"signals": signals, "metrics": metrics, "model": model, "estimator": est}


def through_chain(model, u: np.ndarray, fs: float, chain: dict[str, Any]) -> np.ndarray:
    """A model's output passed through the measurement chain without noise: what the
    measurement would read if the model were the plant (same blocks as :func:`measure`).

    Parameters
    ----------
    model : HysteresisModel
        Reset, then driven by ``u`` (A).
    u : array_like
        Current (A).
    fs : float
        Sampling rate (Hz).
    chain : dict
        :func:`measure`'s keywords ``dynamics``, ``filter_hz``, ``delay_s``, ``g_tf``.

    Returns
    -------
    numpy.ndarray
        The filtered reading (model units, m for a metre model).
    """
    return measure(model, u, fs, noise_std=0.0, **chain)["y"]


def measured_validation(model, u: np.ndarray, y: np.ndarray, fs: float,
                        chain: dict[str, Any], start: int = 0) -> dict[str, float]:
    """Compare a model with a measurement: the model's output through the chain
    (:func:`through_chain`) against ``y``, from sample ``start`` on.

    The model is driven by the whole ``u`` (its memory sees the history before ``start``);
    only the samples from ``start`` on are compared (a held-out tail).

    Returns
    -------
    dict
        ``val_rmse`` (y's units), ``val_nrmse`` (RMSE / peak-to-peak of the measurement),
        ``val_max_abs``, ``val_p2p``, and ``y_path`` (the model through the chain, array).
    """
    y_path = through_chain(model, u, fs, chain)
    err = y_path[start:] - y[start:]
    rmse = float(np.sqrt(np.mean(err**2)))
    p2p = float(np.ptp(y[start:]))
    return {"val_rmse": rmse, "val_nrmse": rmse / p2p if p2p > 0 else float("nan"),
            "val_max_abs": float(np.max(np.abs(err))), "val_p2p": p2p, "y_path": y_path}


def validation_input(u_exc: np.ndarray, fs: float, duration: float = 20.0,
                     seed: int = 12345) -> np.ndarray:
    """A held-out input inside the excitation's range: a random-amplitude sine around the
    range's middle, then smoothed random levels (minor loops at many places).

    Parameters
    ----------
    u_exc : array_like
        The excitation, whose ``[min, max]`` bounds the validation input.
    fs : float
        Sampling rate (Hz).
    duration : float
        Length (s), half of each part.
    seed : int
        Seed of the random parts (distinct from the excitation's).
    """

    lo, hi = float(np.min(u_exc)), float(np.max(u_exc))
    rng = np.random.default_rng(seed)
    n = int(round(duration * fs / 2))
    t = time_vector(fs, n)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    a = random_sine(t, 0.2 * half, half, 0.7, mid, rng)
    b = smoothed_random(t, lo, hi, 0.8, 1.5, fs, rng)
    # start from the low end so both models start from the same (negative) saturation
    return np.clip(np.concatenate([np.full(int(fs * 0.1), lo), a, b]), lo, hi)


# ---------------------------------------------------------------------------------------
# thesis experiments
# ---------------------------------------------------------------------------------------


def fig4_2_inputs(fs: float = 2000.0, duration: float = 30.0, seed: int = 0
                  ) -> dict[str, np.ndarray]:
    """The three excitations of section 4.2 (1 Hz, 0..5 A).

    ``sine``: 2.5 - 2.5 cos(2 pi t), the whole range from the negative saturation;
    ``increasing``: amplitude growing from 0.25 to 2.5 A around 2.5 A;
    ``sine_then_random``: the sine, then ``duration`` s of random-amplitude sine with
    non-zero mean (amplitudes 0.2..2.4 A around 2.5 A).
    """

    n = int(round(duration * fs))
    t = time_vector(fs, n)
    sine = 2.5 - 2.5 * np.cos(2 * np.pi * t)
    inc = increasing_sine(t, 0.25, 2.5, 1.0, 2.5, phase=-np.pi / 2)
    rnd = random_sine(t, 0.2, 2.4, 1.0, 2.5, np.random.default_rng(seed))
    return {"sine": sine, "increasing": np.clip(inc, 0.0, 5.0),
            "sine_then_random": np.concatenate([sine, rnd])}


def fig4_2(fs: float = 2000.0, duration: float = 30.0, n: int = 35, seed: int = 1,
           cases: tuple[str, ...] = ("sine", "increasing", "sine_then_random"),
           val_duration: float = 20.0) -> dict[str, dict[str, Any]]:
    """Section 4.2: online identification of a known random 35x35 Preisach model (630
    relays, 2 kHz, initial weights 1e-9), noise-free, for each excitation.

    Returns
    -------
    dict
        case -> the :func:`identify` result with the :func:`validate` metrics merged in.
    """

    true = Preisach.grid(n, 0.001, 4.99, density="random", seed=seed)
    inputs = fig4_2_inputs(fs, duration, seed)
    out = {}
    for case in cases:
        u = inputs[case]
        res = identify(true, u, fs, "recursive", grid={"n": n})
        res["metrics"].update(validate(res["model"], true, validation_input(u, fs,
                                                                            val_duration)))
        res["true_model"] = true
        out[case] = res
    return out


def fig4_8_inputs(fs: float = 2000.0, seed: int = 0, rich_duration: float = 120.0
                  ) -> dict[str, np.ndarray]:
    """Excitations of section 4.3: the thesis's 0.1 Hz 0..5 A triangle (two periods) and a
    richer one (random levels, smoothed: reversals all over the Preisach plane)."""

    t = time_vector(fs, int(round(20.0 * fs)))
    tri = triangle(t, 2.5, 0.1, 2.5, phase=-np.pi / 2)
    rng = np.random.default_rng(seed)
    tr = time_vector(fs, int(round(rich_duration * fs)))
    rich = np.concatenate([tri, smoothed_random(tr, 0.0, 5.0, 1.0, 1.0, fs, rng)])
    return {"triangle": tri, "rich": rich}


def fig4_8(fs: float = 2000.0, seed: int = 3, n: int = 35,
           methods: tuple[str, ...] = ("recursive", "recursive_unfiltered", "nnls", "kp"),
           excitations: tuple[str, ...] = ("triangle", "rich"),
           noise_std: float = LASER_NOISE_STD_M,
           filter_hz: float | None = SENSOR_FILTER_HZ, dynamics: bool = True,
           options: dict[str, dict[str, Any]] | None = None,
           val_duration: float = 20.0) -> dict[str, dict[str, Any]]:
    """Section 4.3 in simulation: PiecewiseActuator + normalised G + 8 um noise + 10 Hz F.

    Returns
    -------
    dict
        ``"<excitation>/<method>"`` -> :func:`identify` result with validation metrics
        (``val_rmse_m`` in m; validated within the excitation's input range).
    """

    true = PiecewiseActuator()
    inputs = fig4_8_inputs(fs, seed)
    # noisy differential data: a small NLMS step and strong regularisation (measured on the
    # rich excitation: gain 0.05, eps 10 -> val_rmse_m ~ 27 um; gain 0.5 diverges)
    opts = {"recursive": {"gain": 0.05, "eps": 10.0}, "nnls": {"step": 20},
            **(options or {})}
    out = {}
    for exc in excitations:
        u = inputs[exc]
        u_val = validation_input(u, fs, val_duration)
        for m in methods:
            res = identify(true, u, fs, m, dynamics=dynamics, noise_std=noise_std,
                           filter_hz=filter_hz, grid={"n": n}, seed=seed,
                           options=opts.get(m))
            res["metrics"].update(validate(res["model"], true, u_val))
            res["true_model"] = true
            out[f"{exc}/{m}"] = res
    return out


def table5_1_identification(fs: float = 2000.0, duration: float = 30.0, n: int = 35,
                            seed: int = 5) -> dict[str, Any]:
    """First half of section 5.1: 30 s of online identification with a random input on a
    smooth (gaussian-density) Preisach plant; the identified model is the feedforward's.

    Returns
    -------
    dict
        The :func:`identify` result with validation metrics, plus ``true_model``; its
        ``estimator`` can keep adapting in closed loop through
        :meth:`RecursivePreisachIdentifier.kernel_arrays` and
        :func:`msmctl.identification.ident_step`.
    """

    true = Preisach.grid(n, 0.001, 4.99, density="gaussian")
    t = time_vector(fs, int(round(duration * fs)))
    u = smoothed_random(t, 0.0, 5.0, 0.25, 4.0, fs, np.random.default_rng(seed))
    res = identify(true, u, fs, "recursive", grid={"n": n})
    res["metrics"].update(validate(res["model"], true, validation_input(u, fs)))
    res["true_model"] = true
    return res


# ---------------------------------------------------------------------------------------
# the ``identification`` experiment kind
# ---------------------------------------------------------------------------------------

#: identifier settings each method's estimator takes (others in a spec are ignored and
#: listed in the run's ``ignored_settings`` metric)
METHOD_SETTINGS = {
    "recursive": ("initial_weight", "gain", "offset_gain"),
    "recursive_filtered": ("initial_weight", "gain", "eps", "offset_gain"),
    "recursive_unfiltered": ("initial_weight", "gain", "offset_gain"),
    "nnls": ("step", "refine", "refine_fraction"),
    "kp": ("step",),
    "rls": ("initial_weight", "step", "refine", "refine_fraction", "cd_steps", "ridge",
            "refine_after", "prefilter", "support_steps"),
}
_ALL_SETTINGS = ("initial_weight", "gain", "eps", "offset_gain", "step", "refine",
                 "refine_fraction", "cd_steps", "ridge", "refine_after", "prefilter",
                 "support_steps")


def excitation_input(spec: Any) -> np.ndarray:
    """The excitation of an identification spec: its segments concatenated.

    Each segment lasts ``identifier.duration`` when the spec has a control phase (the
    identification phase of Table 5.1), else ``sim.duration``; segment ``i`` draws from
    the run's random stream ``1 + i``.
    """

    fs = spec.sim.fs
    dur = spec.identifier.duration if spec.control is not None and \
        spec.identifier.duration is not None else spec.sim.duration
    n = int(round(dur * fs))
    return np.concatenate([generate(seg, fs, n, seed=spec.seed, stream=1 + i)
                           for i, seg in enumerate(spec.excitation)])


def run_identification_spec(spec: Any, *, progress=None, link: Link | None = None
                            ) -> RunResult:
    """Run an ``identification`` spec (thesis ch. 4; Table 5.1 with a ``control`` phase).

    Three sources of the measurement, one identification (:func:`identify_measured`):

    * simulation (:func:`run_simulated`): the true ``model`` measured through
      ``plant.dynamics`` and the ``sensor``, validated against the true ``H(u)``;
    * hardware (``link`` given, :func:`run_on_target`): the excitation drives the target,
      validated against a second measured run;
    * recorded data (``measurement: {from: FILE}``, :func:`run_recorded`), validated
      against a held-out part of the measurement or a second file.

    Parameters
    ----------
    spec : IdentificationExperiment
        The validated spec.
    progress : callable, optional
        ``progress(done, total)``.
    link : msmctl.backends.udp.Link, optional
        The hardware link (``--backend udp``); None on the simulation backend.

    Returns
    -------
    RunResult
        ``model`` is the identified model (after the control phase if it adapted).

    Raises
    ------
    SpecError
        A recorded measurement on the udp backend, or bad recorded data.
    """
    if spec.measurement is not None:
        if link is not None:
            raise SpecError("a recorded measurement is identified on the host; run it "
                            "without --backend udp", key="measurement")
        return run_recorded(spec, progress=progress)
    if link is not None:
        return run_on_target(spec, link, progress=progress)
    return run_simulated(spec, progress=progress)


def _settings(spec: Any) -> tuple[dict[str, Any], list[str], dict[str, Any]]:
    """``(options, ignored, mesh)``: the identifier settings the method's estimator takes
    (only those set), the names of the others that are set, and the mesh."""
    ids = spec.identifier
    dyn = spec.plant.dynamics
    key = "recursive_filtered" if ids.method == "recursive" and (
        dyn is not None or spec.sensor.filter_hz is not None) else ids.method
    given = {k: getattr(ids, k) for k in _ALL_SETTINGS if getattr(ids, k) is not None}
    opts = {k: v for k, v in given.items() if k in METHOD_SETTINGS[key]}
    mesh = {"n": ids.mesh.n, "lo": ids.mesh.lo, "hi": ids.mesh.hi}
    return opts, sorted(set(given) - set(opts)), mesh


def _chain(spec: Any) -> dict[str, Any]:
    """The measurement chain of a spec as :func:`measure`'s keywords: ``dynamics``,
    ``filter_hz``, ``delay_s``, ``g_tf`` (the identifiers' path is built from the same)."""
    dyn = spec.plant.dynamics
    g_tf, delay_s = dynamics_tf(dyn) if dyn is not None else (None, 0.0)
    return {"dynamics": dyn is not None, "filter_hz": spec.sensor.filter_hz,
            "delay_s": delay_s, "g_tf": g_tf}


def _limits(spec: Any) -> tuple[float, float]:
    """The spec's coil current limits (A), checked within the rated range."""
    return check_current_limits(*spec.plant.current_limits, key="plant.current_limits")


def run_simulated(spec: Any, *, progress=None) -> RunResult:
    """An identification spec on the simulation backend.

    The true ``model`` is driven by the concatenated excitation (clamped to
    ``plant.current_limits``), measured through ``plant.dynamics`` (null: none; normalised
    to unit DC gain) and the ``sensor`` (noise, quantisation, filter), identified with
    ``identifier`` (only its settings that are set and that the method's estimator takes,
    see :data:`METHOD_SETTINGS`) and validated against the true ``H(u)`` on
    :func:`validation_input`.

    Metrics: ``val_reference = "true_model"``; ``val_nrmse``; ``val_rmse_m`` (m) for a
    metre-scale true model, else ``val_rmse`` in the model's units (``output_units`` says
    which); ``val_meas_rmse_m`` (``val_meas_rmse``): the identified model through the chain
    against a simulated measurement of the validation input, as the hardware and recorded
    runs validate; ``n_relays``, ``n_unswitched``; ``diff_error_rms_first_s`` / ``_last_s``
    (online methods); with a control phase, the tracking metrics of :func:`control_phase`
    (``mse_m2`` for a metre model, else ``mse`` in the model's units squared).

    Signals: ``t`` (s), ``u`` (A), ``x_h`` = H(u), ``y`` (measurement), ``y_model`` (the
    identified model on ``u``), ``diff_error`` (online methods), all in the model's units;
    with a control phase also ``ctrl_*`` (see :func:`control_phase`).
    """

    start = time.perf_counter()
    fs = spec.sim.fs
    true = build_model(spec.model, seed=spec.seed)
    units = getattr(true, "output_units", "m")
    ids = spec.identifier
    if spec.control is not None and ids.duration is None:
        raise SpecError("a control phase needs the identification phase's length",
                        key="identifier.duration")
    if spec.control is not None and ids.duration >= spec.sim.duration:
        raise SpecError(f"expected identifier.duration < sim.duration "
                        f"({spec.sim.duration:g} s), got {ids.duration:g}",
                        key="identifier.duration")
    lo, hi = _limits(spec)
    u = np.clip(excitation_input(spec), lo, hi)
    chain = _chain(spec)
    method = ids.method
    opts, ignored, mesh = _settings(spec)
    tail = 1 if spec.control is None else 2  # validation, and the control phase
    fit_steps = [1]  # the fit's own stages, as it reports them (NNLS: 2, refined: 4)

    def fit_progress(done: int, total: int) -> None:
        fit_steps[0] = total
        progress(done, total + tail)

    res = identify(true, u, fs, method, dynamics=chain["dynamics"],
                   noise_std=float(spec.sensor.noise_std), filter_hz=chain["filter_hz"],
                   grid=mesh, seed=spec.seed + 7919, options=opts,
                   through_path=ids.through_path, delay_s=chain["delay_s"],
                   g_tf=chain["g_tf"], quantisation=float(spec.sensor.quantisation),
                   progress=fit_progress if progress is not None else None)
    if progress is not None:
        progress(fit_steps[0], fit_steps[0] + tail)
    model = res["model"]
    metrics: dict[str, Any] = {"method": method, "output_units": units,
                               "excitation_s": u.size / fs, "mesh_n": ids.mesh.n,
                               "val_reference": "true_model"}
    if ignored:
        metrics["ignored_settings"] = ",".join(ignored)
    metrics.update(res["metrics"])
    u_val = validation_input(u, fs, spec.validation.duration, spec.validation.seed)
    metrics.update(validation_metrics(model, true, u_val, units))
    metrics.update(_simulated_measured_validation(spec, true, model, u_val, chain, units))
    sig = res["signals"]
    signals = {"t": (np.arange(u.size) / fs, "s"), "u": (u, "A")}
    for name in ("x_h", "y", "y_model", "diff_error"):
        if name in sig:
            signals[name] = (sig[name], units)
    if "weight_error" in sig:
        signals["weight_error"] = (sig["weight_error"], units)
    status, message = "completed", ""
    if spec.control is not None:
        est = res["estimator"] if ids.adaptive else None
        if ids.adaptive and not isinstance(est, (RecursivePreisachIdentifier,
                                                 RecursiveNNLSIdentifier)):
            raise SpecError("identifier.adaptive: the adaptive mode needs the plain recursive "
                            "identifier (method recursive, plant.dynamics null, "
                            "sensor.filter_hz null) or method rls", key="identifier.adaptive")
        ctrl = control_phase(spec, true, model, est, u.size)
        for name, (v, un) in ctrl["signals"].items():
            signals[f"ctrl_{name}"] = (v, un)
        metrics.update(ctrl["metrics"])
        status, message = ctrl["status"], ctrl["message"]
        model = ctrl["model"]
        if ids.adaptive:
            metrics.update({f"final_{k}": v for k, v in
                            validation_metrics(model, true, u_val, units).items()})
    metrics["wall_time_s"] = time.perf_counter() - start
    if progress is not None:
        progress(1, 1)
    return RunResult(signals=signals, metrics=metrics, model=model, status=status,
                     message=message)


def _simulated_measured_validation(spec: Any, true, model, u_val: np.ndarray,
                                   chain: dict[str, Any], units: str) -> dict[str, float]:
    """``val_meas_rmse_m`` (``val_meas_rmse`` for a unit-scale model) and
    ``val_meas_nrmse``: the validation input measured on the simulated plant (noise drawn
    with the validation's seed) against the identified model through the same chain,
    the comparison a hardware or recorded run makes (without the true model)."""
    meas = measure(true, u_val, spec.sim.fs, noise_std=float(spec.sensor.noise_std),
                   seed=spec.validation.seed + 7919,
                   quantisation=float(spec.sensor.quantisation), **chain)
    v = measured_validation(model, u_val, meas["y"], spec.sim.fs, chain)
    name = "val_meas_rmse_m" if units == "m" else "val_meas_rmse"
    return {name: v["val_rmse"], "val_meas_nrmse": v["val_nrmse"]}


# ---------------------------------------------------------------------------------------
# identification from measured data: recorded files and hardware
# ---------------------------------------------------------------------------------------


def identify_from_data(spec: Any, u: np.ndarray, y: np.ndarray,
                       val: tuple[np.ndarray, np.ndarray] | None = None,
                       *, t: np.ndarray | None = None, val_t: np.ndarray | None = None
                       ) -> tuple[dict[str, tuple[np.ndarray, str]], dict[str, Any], Any]:
    """Identify a model from a measurement alone and validate it against measured data.

    The identification is :func:`identify_measured` through the spec's path (plant.dynamics
    G, its delay and the sensor filter F); the validation compares the identified model's
    output through the same chain (:func:`measured_validation`) with the measurement.

    Parameters
    ----------
    spec : IdentificationExperiment
        Its identifier, plant.dynamics, sensor.filter_hz and validation are used.
    u, y : numpy.ndarray
        Current (A) and measurement (m, after the path), at ``sim.fs``.
    val : (u_val, y_val), optional
        A second measurement to validate on. Without it the last ``validation.duration``
        seconds of ``u, y`` are held out: the model is fitted on the samples before, then
        driven by the whole record (its memory sees the history) and compared on the tail.
    t, val_t : numpy.ndarray, optional
        Time stamps (s) to store (default ``k / fs``).

    Returns
    -------
    signals : dict
        ``t`` (s), ``u`` (A), ``y``, ``y_model`` (the model on u), ``y_path`` (the model
        through the chain, comparable to ``y``), ``diff_error`` (online methods), all m;
        with ``val`` also ``val_t``, ``val_u``, ``val_y``, ``val_y_path``.
    metrics : dict
        ``val_reference = "measurement"``, ``val_rmse_m`` (= ``val_meas_rmse_m``),
        ``val_nrmse``, ``val_max_abs_m``, ``val_p2p_m``, ``fit_rmse_m`` (the model through the
        chain on the samples it was fitted to), ``excitation_s``, ``validation_s`` and the
        method's own metrics.
    model : HysteresisModel
        The identified model.
    """
    fs = spec.sim.fs
    ids = spec.identifier
    n_fit = u.size - (0 if val is not None else hold_out_samples(spec, u.size))
    chain = _chain(spec)
    opts, ignored, mesh = _settings(spec)
    path = make_path(fs, chain["dynamics"], chain["filter_hz"], chain["delay_s"],
                     chain["g_tf"])
    res = identify_measured(u[:n_fit], y[:n_fit], fs, ids.method, path=path, grid=mesh,
                            options=opts, through_path=ids.through_path)
    model = res["model"]
    metrics: dict[str, Any] = {"method": ids.method, "output_units": "m",
                               "excitation_s": n_fit / fs, "mesh_n": ids.mesh.n,
                               "val_reference": "measurement"}
    if ignored:
        metrics["ignored_settings"] = ",".join(ignored)
    metrics.update(res["metrics"])
    if val is None:
        v = measured_validation(model, u, y, fs, chain, start=n_fit)
        y_path = v["y_path"]
        metrics["validation_s"] = (u.size - n_fit) / fs
    else:
        v = measured_validation(model, val[0], val[1], fs, chain)
        y_path = through_chain(model, u, fs, chain)
        metrics["validation_s"] = val[0].size / fs
    fit = y_path[:n_fit] - y[:n_fit]
    metrics["fit_rmse_m"] = float(np.sqrt(np.mean(fit**2)))
    metrics.update(val_rmse_m=v["val_rmse"], val_meas_rmse_m=v["val_rmse"],
                   val_rmse=v["val_rmse"], val_nrmse=v["val_nrmse"],
                   val_max_abs_m=v["val_max_abs"], val_p2p_m=v["val_p2p"])
    model.reset()
    signals = {"t": (np.arange(u.size) / fs if t is None else t, "s"), "u": (u, "A"),
               "y": (y, "m"), "y_model": (model.apply(u), "m"), "y_path": (y_path, "m")}
    if "diff_error" in res["signals"]:
        signals["diff_error"] = (res["signals"]["diff_error"], "m")
    if val is not None:
        signals.update(val_t=(np.arange(val[0].size) / fs if val_t is None else val_t, "s"),
                       val_u=(val[0], "A"), val_y=(val[1], "m"),
                       val_y_path=(v["y_path"], "m"))
    return signals, metrics, model


def hold_out_samples(spec: Any, n: int, shown: str | None = None) -> int:
    """Samples at the end of an ``n``-sample measurement held out for validation (the last
    ``validation.duration`` s); refuses a hold-out that leaves too little to identify."""
    fs = spec.sim.fs
    n_val = int(round(spec.validation.duration * fs))
    if n - n_val < max(2, int(round(0.5 * fs))):
        raise SpecError(f"expected a held-out validation shorter than the measurement "
                        f"({n / fs:g} s) by at least 0.5 s, got {spec.validation.duration:g} "
                        f"s (or validate on a second file: validation.from)", file=shown,
                        key="validation.duration")
    return n_val


def load_recorded(spec: Any, shown: str | None = None) -> tuple[Recorded, Recorded | None]:
    """The recorded measurement of a spec and its validation file (None: held out).

    Raises
    ------
    SpecError
        Bad data (see :func:`msmctl.kinds.recorded.read_recorded`) or a hold-out too long.
    """
    m = spec.measurement
    cols = {"t": m.t, "u": m.u, "y": m.y}
    rec = read_recorded(m.from_, cols, spec.sim.fs, key="measurement", shown=shown,
                        max_samples=spec.sim.n_samples)
    val = None
    v = spec.validation
    if v.from_ is not None:
        val = read_recorded(v.from_, {"t": v.t, "u": v.u, "y": v.y}, spec.sim.fs,
                            key="validation", shown=shown)
    else:
        hold_out_samples(spec, rec.u.size, shown)
    return rec, val


def check(spec: Any, shown: str) -> list[str]:
    """What can be known before an identification run: a recorded measurement (and
    validation file) is read and checked. Returns warnings: an excitation (or recorded
    current) that turns back only at the ends of its range (:func:`excitation_warning`)."""
    if spec.identifier.adaptive and spec.identifier.method == "rls":
        _adapt_settings(spec, shown)  # a delay that rounds to a whole window: refused now
    if getattr(spec, "measurement", None) is not None:
        rec, val = load_recorded(spec, shown)
        # the samples the fit sees (as identify_from_data holds out the validation tail)
        n_fit = rec.u.size - (0 if val is not None else hold_out_samples(spec, rec.u.size))
        u, key = rec.u[:n_fit], "measurement"
    else:
        lo, hi = _limits(spec)
        u, key = np.clip(excitation_input(spec), lo, hi), "excitation"
    note = excitation_warning(u)
    return [] if note is None else [f"{shown}: {key}: {note}"]


def excitation_warning(u: np.ndarray) -> str | None:
    """Why the current ``u`` (A) cannot identify a Preisach model beyond its major loop, or
    None: it never turns back inside its range (:func:`msmctl.signals.inner_reversals`),
    so it fixes the weights' sums along the loop's two branches but not how they spread
    over the Preisach plane, and the fit is one of many that match the record equally
    well (measured: validation RMSE 2.1-32.5 um at one fit residual on records that
    differed in a few held samples)."""
    if u.size < 3 or inner_reversals(u) > 0:
        return None
    return (f"the current turns back only at the ends of its range ({float(np.min(u)):g}.."
            f"{float(np.max(u)):g} A): it traces the major loop alone, which does not fix "
            f"how the weights spread over the Preisach plane, so the fit is one of many "
            f"equally good ones; add reversals inside the range (e.g. a smoothed_random "
            f"segment)")


def run_recorded(spec: Any, *, progress=None) -> RunResult:
    """Identify from a recorded measurement (``measurement: {from: FILE}``).

    The file's current and position (see :mod:`msmctl.kinds.recorded`) go through
    :func:`identify_from_data`; validation on its last ``validation.duration`` s or on the
    file ``validation.from``. Metrics add ``measurement_source`` (``csv``, ``hdf5``,
    ``run:<kind>``), ``measurement_samples``, ``measurement_rate_hz`` and ``lost_samples``
    (readings a udp run file lost on the wire, interpolated).
    """
    start = time.perf_counter()
    rec, val = load_recorded(spec)
    signals, metrics, model = identify_from_data(
        spec, rec.u, rec.y, None if val is None else (val.u, val.y), t=rec.t,
        val_t=None if val is None else val.t)
    metrics.update(measurement_source=rec.source, measurement_samples=int(rec.u.size),
                   measurement_rate_hz=rec.rate_hz, lost_samples=rec.lost)
    if val is not None:
        metrics["val_lost_samples"] = val.lost
    metrics["wall_time_s"] = time.perf_counter() - start
    if progress is not None:
        progress(1, 1)
    return RunResult(signals=signals, metrics=metrics, model=model)


def record_on_target(u: np.ndarray, spec: Any, link: Link, progress=None,
                     phase: str = "excitation") -> dict[str, Any]:
    """Drive msmtarget with the current ``u`` (A) open loop and make its log a
    measurement: the sensor filter F applied on the host (as the simulated measurement
    applies it), and with ``plant.dynamics: null`` the readings moved one sample earlier
    (the target reads ``H(u_{k-1})`` at tick k). A log cut short (a fault) is refused;
    NaN readings (none in a whole log) would be interpolated by
    :func:`msmctl.kinds.recorded.fill_lost` within its limits.

    Returns
    -------
    dict
        ``u`` (A, as applied), ``y`` (m, filtered and aligned), ``y_meas`` (m, the raw
        reading), ``t`` (s), ``metrics`` (``target_*``, ``lost_samples``,
        ``lost_longest_gap``, ``u_not_as_sent``), ``status`` and ``message`` (why it cannot
        be used).
    """
    fs = spec.sim.fs
    lo, hi = _limits(spec)
    blob = open_loop(u, fs=fs, u_lo=lo, u_hi=hi, **link.policy(fs))
    run, target = run_on_link(link, blob, progress=progress)
    recs = run.records
    metrics = target_metrics(run, target)
    out = {"u": np.ascontiguousarray(recs["u"], dtype=np.float64),
           "y_meas": np.ascontiguousarray(recs["y_meas"], dtype=np.float64),
           "t": np.arange(recs.size, dtype=np.float64) / fs, "metrics": metrics,
           "status": run.status, "message": run.message,
           "u_applied": np.ascontiguousarray(recs["u"], dtype=np.float64),
           "h": np.ascontiguousarray(recs["h"], dtype=np.float64)}
    # the next phase needs the target free: the log is kept by the host from here on
    keep_phase(link, run, blob, phase)
    res = out
    if res["status"] != "completed":
        return out
    if out["y_meas"].size != u.size:
        return {**out, "status": "failed", "message": f"the target sent "
                f"{out['y_meas'].size} of {u.size} samples"}
    try:
        y, lost, longest = fill_lost(out["y_meas"])
    except ValueError as exc:
        return {**out, "status": "failed", "message": str(exc)}
    out["metrics"].update(lost_samples=lost, lost_longest_gap=longest)
    problem = lost_problem(y.size, lost, longest, fs)
    if problem is not None:
        return {**out, "status": "failed", "message": problem}
    if spec.sensor.filter_hz is not None:
        sens = Sensor(fs=fs, filter_hz=spec.sensor.filter_hz)
        # F at rest under the first displacement, as the simulated measurement starts:
        # the true one where the target knows it (its sim I/O), else the first reading
        x0 = float(recs["x"][0]) if recs.size and np.isfinite(recs["x"][0]) else float(y[0])
        y = sens.measure(y, seed=0, state=sens.new_state(x0))[1]
    u_applied = out["u"]
    out["metrics"]["u_not_as_sent"] = int(np.count_nonzero(u_applied != u))
    if spec.plant.dynamics is None:
        y, u_applied = y[1:], u_applied[:-1]
    return {**out, "y": y, "u": u_applied, "t": out["t"][: u_applied.size],
            "h": out["h"][: u_applied.size]}


def run_on_target(spec: Any, link: Link, *, progress=None) -> RunResult:
    """Identify on hardware: the excitation (clamped to ``plant.current_limits``) drives
    the target open loop, the model is identified from the measurement alone
    (:func:`identify_from_data`), and :func:`validation_input` is a second run on the
    target, compared with the model through the chain (``val_reference =
    "measurement"``).

    Signals as :func:`identify_from_data`, plus ``y_meas`` and ``val_y_meas`` (m, the raw
    readings, NaN where lost); metrics add the excitation run's ``udp_*``,
    ``lost_samples``, ``lost_longest_gap`` and the validation run's ``val_udp_*``,
    ``val_lost_samples``, ``val_lost_longest_gap``.
    """
    start = time.perf_counter()
    lo, hi = _limits(spec)
    u = np.clip(excitation_input(spec), lo, hi)
    exc = record_on_target(u, spec, link)
    if progress is not None:
        progress(1, 3)
    if exc["status"] != "completed":
        return _target_failure(exc, "excitation")
    # the intended excitation, as in simulation (what was applied may differ slightly)
    u_val = validation_input(u, spec.sim.fs, spec.validation.duration,
                             spec.validation.seed)
    val = record_on_target(u_val, spec, link, phase="validation")
    if progress is not None:
        progress(2, 3)
    if val["status"] != "completed":
        res = _target_failure(val, "validation")
        res.signals.update({f"exc_{k}": v for k, v in _raw_signals(exc).items()})
        return res
    signals, metrics, model = identify_from_data(spec, exc["u"], exc["y"],
                                                 (val["u"], val["y"]), t=exc["t"],
                                                 val_t=val["t"])
    signals["y_meas"] = (exc["y_meas"], "m")
    signals["val_y_meas"] = (val["y_meas"], "m")
    truth = np.isfinite(exc["h"]).all() and np.isfinite(val["h"]).all()
    if truth:
        # the target's I/O knows H(u) (msmtarget's sim): validate against it, as the
        # simulation validates against the true model; the measured validation stays too
        signals["x_h"] = (exc["h"], "m")
        metrics["model_rmse_on_excitation"] = float(
            np.sqrt(np.mean((signals["y_model"][0] - exc["h"]) ** 2)))
        metrics.update(val_meas_nrmse=metrics["val_nrmse"], val_reference="true_model",
                       **validate_output(model, val["u"], val["h"]))
    metrics.update(exc["metrics"])
    metrics.update({f"val_{k}": v for k, v in val["metrics"].items()})
    status, message = "completed", ""
    if spec.control is not None:
        # Table 5.1 on hardware: the identified model in the feedforward, on the target
        est = _adaptive_estimator(spec, exc["u"], exc["y"])
        ctrl = control_on_target(spec, model, est, u.size, link)
        for name, (v, un) in ctrl["signals"].items():
            signals[f"ctrl_{name}"] = (v, un)
        metrics.update({f"ctrl_{k}" if k.startswith("udp_") else k: v
                        for k, v in ctrl["metrics"].items()})
        status, message = ctrl["status"], ctrl["message"]
        model = ctrl["model"]
        if est is not None and truth:
            metrics.update({f"final_{k}": v for k, v in
                            validate_output(model, val["u"], val["h"]).items()})
    metrics["wall_time_s"] = time.perf_counter() - start
    if progress is not None:
        progress(1, 1)
    return RunResult(signals=signals, metrics=metrics, model=model, status=status,
                     message=message)


def _adaptive_estimator(spec: Any, u: np.ndarray, y: np.ndarray):
    """With ``identifier.adaptive``, the plain recursive identifier in the state the
    identification phase left it (fitted again on the same data, with the same settings:
    the same arithmetic as the fit that gave the model); else None."""
    ids = spec.identifier
    if not ids.adaptive:
        return None
    chain = _chain(spec)
    if ids.method == "rls":  # the online NNLS through the path (msmctl.kinds.adaptive)
        opts, _, mesh = _settings(spec)
        path = make_path(spec.sim.fs, chain["dynamics"], chain["filter_hz"],
                         chain["delay_s"], chain["g_tf"])
        return identify_measured(u, y, spec.sim.fs, "rls", path=path, grid=mesh,
                                 options=opts)["estimator"]
    if ids.method != "recursive" or chain["dynamics"] or chain["filter_hz"] is not None:
        raise SpecError("identifier.adaptive: the adaptive mode needs the plain recursive "
                        "identifier (method recursive, plant.dynamics null, "
                        "sensor.filter_hz null)", key="identifier.adaptive")
    opts, _, mesh = _settings(spec)
    alpha, beta = mesh_thresholds(mesh)
    return RecursivePreisachIdentifier(alpha, beta, **opts).fit(u, y)


def _raw_signals(rec: dict[str, Any]) -> dict[str, tuple[np.ndarray, str]]:
    return {"t": (rec["t"], "s"), "u": (rec["u"], "A"), "y_meas": (rec["y_meas"], "m")}


def _target_failure(rec: dict[str, Any], what: str) -> RunResult:
    """The run result of a target run that cannot be identified from: its raw signals,
    its metrics, status failed (or the run's own, e.g. interrupted)."""
    status = rec["status"] if rec["status"] != "completed" else "failed"
    if status not in ("failed", "interrupted", "diverged"):
        status = "failed"
    return RunResult(signals=_raw_signals(rec), metrics=dict(rec["metrics"]), status=status,
                     message=f"{what} run on the target: {rec['message'] or status}")


def control_phase(spec: Any, true, model, estimator, n_ident: int) -> dict[str, Any]:
    """Track ``control.reference`` with the identified ``model`` as the feedforward.

    The run covers ``sim.duration``; the first ``n_ident`` samples were the identification
    phase, so control runs from ``t = n_ident / fs`` on a fresh plant (the true hysteresis
    after ``plant.dynamics``; null: the hysteresis alone, one sample of delay), and the
    ``control.window`` is in the run's time. With ``estimator`` (the plain recursive
    identifier, ``identifier.adaptive: true``), the closed loop keeps identifying
    the feedforward's weights in place while it runs.

    Returns
    -------
    dict
        ``signals`` (t, r, u, u_ff, x, y_meas, y_model, and diff_error when adaptive),
        ``metrics`` (tracking metrics with ``mse_m2``/``rmse_m`` for a metre model, else
        ``mse``/``rmse`` in its units), ``model`` (the feedforward's model after the run),
        ``status``, ``message``.
    """

    fs = spec.sim.fs
    ctl = spec.control
    plant, controller, info, r, units = _control_blocks(spec, true, model, n_ident)
    noise = controller.sensor.noise(r.size, seed=spec.seed + 104729) \
        if controller.sensor.noise_std > 0 else np.zeros(r.size)
    q = float(spec.sensor.quantisation)
    extra: dict[str, np.ndarray] = {}
    if estimator is not None and controller.ff is None:
        raise SpecError("identifier.adaptive: the adaptive mode adapts the feedforward's "
                        "model; control.controller.mode feedback has none",
                        key="identifier.adaptive")
    if estimator is None:
        sig, done = run_closed_loop(plant, controller, r, noise, q)
        # mode feedback has no feedforward: the identified model is unchanged
        final = controller.ff.model if controller.ff is not None else model
    elif isinstance(estimator, RecursiveNNLSIdentifier):
        # the online NNLS through the path: hand-overs every identifier.adapt_every s
        controller.ff.model = _relay_copy(model)
        controller.reset()
        every, gate, verify, delay = _adapt_settings(spec)
        sig, done = run_adaptive_rls(plant, controller, r, noise, q, estimator, every, gate,
                                     verify=verify, delay=delay)
        final = _ff_model(controller, model)
        extra["diff_error"] = sig["diff_error"]
        extra["handed_over"] = sig["handed_over"]
        info = {**info, **_adapt_info(every, gate, delay, fs),
                "adapt_offers": estimator.offers_, "adapt_accepted": estimator.accepted_,
                "adapt_reverted": estimator.reverted_}
    else:
        controller.ff.model = _relay_copy(model)
        controller.reset()
        sig, done = run_closed_loop(plant, controller, r, noise, q, identifier=estimator)
        final = _ff_model(controller, model)
        extra["diff_error"] = sig["diff_error"]
    t = n_ident / fs + np.arange(sig["r"].size) / fs
    m = tracking_metrics(t, sig["r"], sig["x"], sig["u"], fs,
                         tuple(ctl.window) if ctl.window else None)
    if units != "m":
        m = {k.replace("_m2", "").replace("_m", "") if k.startswith(("mse", "rmse", "max"))
             else k: v for k, v in m.items()}
    metrics = {**info, **m, "adaptive": int(estimator is not None),
               "control_start_s": n_ident / fs}
    status, message = "completed", ""
    if done < r.size:
        status = "diverged"
        message = f"non-finite or runaway state at t = {t[-1] if t.size else 0.0:.6g} s"
    message = _stability_note(info, message)
    signals = {"t": (t, "s"), "r": (sig["r"], units), "u": (sig["u"], "A"),
               "u_ff": (sig["u_ff"], "A"), "x": (sig["x"], units),
               "y_meas": (sig["y_meas"], units), "y_model": (sig["y_model"], units)}
    signals.update({k: (v, units) for k, v in extra.items()})
    return {"signals": signals, "metrics": metrics, "model": final, "status": status,
            "message": message}


def _adapt_settings(spec: Any, shown: str | None = None
                    ) -> tuple[int, bool, float | None, int]:
    """``(every, gate, verify, delay)`` of the adaptive rls identifier: samples between
    hand-overs (``identifier.adapt_every`` s, default 1 s), whether the gate is on, the
    margin of the check of each hand-over by the tracking error (None: no check), and the
    samples from a point to its decision's use (``identifier.adapt_delay`` s, default 0)."""
    ids = spec.identifier
    fs = spec.sim.fs
    every = max(1, int(round((1.0 if ids.adapt_every is None else ids.adapt_every) * fs)))
    delay = int(round((ids.adapt_delay or 0.0) * fs))
    if delay >= every:
        raise SpecError(f"expected fewer samples than adapt_every ({every} at {fs:g} Hz), "
                        f"got {delay}", file=shown, key="identifier.adapt_delay")
    return every, bool(ids.adapt_gate), ids.adapt_verify, delay


def _adapt_info(every: int, gate: bool, delay: int, fs: float) -> dict[str, float]:
    """The adaptive settings a run's metrics record; ``adapt_delay_s`` only with a delay,
    so the metrics of specs without the key stay as they were."""
    info = {"adapt_delay_s": delay / fs} if delay else {}
    return {**info, "adapt_every_s": every / fs, "adapt_gate": int(gate)}


def _relay_copy(model) -> Preisach:
    """The identified model, relay-evaluated at scale 1: the form the adaptive loop adapts
    in place (its weights in output units)."""
    return Preisach(model.alpha, model.beta, model.weights, scale=1.0, offset=model.offset,
                    evaluator="relay")


def _ff_weights(controller) -> np.ndarray:
    """The feedforward's relay weights inside the controller's kernel parameters (a view)."""
    L = int(controller.mpi[0])
    return controller.mpf[2 + 2 * L: 2 + 3 * L]


def _ff_model(controller, model) -> Preisach:
    """The feedforward's model after an adaptive run: the identified relays, the weights
    the loop ended with."""
    return Preisach(model.alpha, model.beta, _ff_weights(controller).copy(), scale=1.0,
                    offset=float(controller.mpf[1]))


def _stability_note(info: dict[str, Any], message: str) -> str:
    if info.get("ff_beyond_stability_limit"):
        note = (f"feedforward loop gain K*h*s = {info['ff_loop_gain']:.3g} is beyond the "
                f"stability limit {info['ff_stability_limit']:g}: expect oscillation")
        return f"{message}; {note}" if message else note
    return message


def _control_blocks(spec: Any, true, model, n_ident: int):
    """The control phase's plant, controller (the identified ``model`` as the feedforward),
    info, reference (the samples after ``n_ident``) and output units."""
    fs = spec.sim.fs
    n = spec.sim.n_samples
    ctl = spec.control
    units = getattr(true, "output_units", "m")
    r = generate(ctl.reference, fs, n, seed=spec.seed, stream=101)[n_ident:]
    # a tracking spec over the same blocks, so build_blocks makes plant and controller;
    # constructed, not validated: identified weights may be slightly negative
    ff = ctl.controller.feedforward.model_copy(update={"model": PreisachSpec.model_construct(
        type="preisach", alpha=list(model.alpha), beta=list(model.beta),
        weights=list(model.weights), scale=model.scale, offset=model.offset)})
    dyn = spec.plant.dynamics
    if dyn is not None:  # identification's convention: normalised unless told otherwise
        dyn = dyn.model_copy(update={"normalise": dyn.normalise is not False})
    plant_spec = PlantSpec.model_construct(hysteresis=spec.model, dynamics=dyn,
                                           current_limits=(0.0, 5.0))
    tspec = TrackingExperiment.model_construct(
        sim=spec.sim, seed=spec.seed, plant=plant_spec, sensor=spec.sensor,
        controller=ctl.controller.model_copy(update={"feedforward": ff}),
        reference=ctl.reference, window=ctl.window, kind="tracking", name=spec.name)
    if dyn is None:
        # build_blocks needs a G: build with the default, then swap in the bare hysteresis

        plant_spec.dynamics = DynamicsSpec()
    plant, controller, info = build_blocks(tspec)
    plant.hysteresis = true
    if dyn is None:
        plant = hysteresis_only_plant(true, fs)
    else:
        plant.reset()
    return plant, controller, info, r, units


def control_on_target(spec: Any, model, estimator, n_ident: int, link: Link
                      ) -> dict[str, Any]:
    """:func:`control_phase` on msmtarget: the same controller compiled into a parameter
    set and run on the target; with ``estimator`` (``method: rls``) the identifier keeps
    learning on the host from the telemetry and hands its weights over by SWAP
    (:class:`~msmctl.kinds.adaptive.TargetHandOvers`).

    Returns the same dict as :func:`control_phase`, with the log's signals (``x`` where
    the target knows it, its ``sim`` I/O; the metrics then on ``r - x``, else on the
    reading ``y_meas``: ``error_signal`` says which) and the ``target_*`` metrics. The
    plain recursive identifier (``method: recursive``) adapts at every sample, inside the
    loop, which the target does not run: refused.
    """
    fs = spec.sim.fs
    ctl = spec.control
    true = build_model(spec.model, seed=spec.seed)  # only to build the blocks' shapes
    _, controller, info, r, units = _control_blocks(spec, true, model, n_ident)
    host = None
    if estimator is not None:
        if controller.ff is None:
            raise SpecError("identifier.adaptive: the adaptive mode adapts the feedforward's "
                            "model; control.controller.mode feedback has none",
                            key="identifier.adaptive")
        if not isinstance(estimator, RecursiveNNLSIdentifier):
            raise SpecError("identifier.adaptive: on the udp backend the adaptive mode needs "
                            "method rls (hand-overs by SWAP); method recursive adapts inside "
                            "the loop at every sample, which msmtarget does not run",
                            key="identifier.adaptive")
        controller.ff.model = _relay_copy(model)
        controller.reset()
        every, gate, verify, delay = _adapt_settings(spec)
        host = TargetHandOvers(controller, estimator, r.size, every, gate, verify=verify,
                               delay=delay)
        info = {**info, **_adapt_info(every, gate, delay, fs)}
    else:
        controller.reset()
    blob = from_controller(controller, r, **link.policy(fs))
    run, target = run_on_link(link, blob, on_records=host and host.records,
                              work=host and host.work)
    keep_phase(link, run, blob, "control")
    recs = run.records
    sig = {k: v for k, (v, _) in log_signals(recs, fs).items()}
    t = n_ident / fs + sig["t"]
    error = "x" if recs.size and np.isfinite(sig["x"]).all() else "y_meas"
    m = tracking_metrics(t, sig["r"], sig[error], sig["u"], fs,
                         tuple(ctl.window) if ctl.window else None)
    if units != "m":
        m = {k.replace("_m2", "").replace("_m", "") if k.startswith(("mse", "rmse", "max"))
             else k: v for k, v in m.items()}
    metrics = {**info, **m, "adaptive": int(estimator is not None),
               "control_start_s": n_ident / fs, "error_signal": error,
               **target_metrics(run, target)}
    final = controller.ff.model if controller.ff is not None else model
    extra: dict[str, np.ndarray] = {}
    if host is not None:
        swapped = (recs["flags"] & 2) != 0
        k = recs.size
        metrics.update(adapt_offers=estimator.offers_, adapt_accepted=estimator.accepted_,
                       adapt_reverted=estimator.reverted_,
                       adapt_late_points=int(np.count_nonzero(
                           (host.decided[:k] != 0) & ~swapped)))
        final = _ff_model(controller, model)
        extra = {"diff_error": host.diff_error[:k], "handed_over": host.decided[:k]}
    signals = {"t": (t, "s"), "r": (sig["r"], units), "u": (sig["u"], "A"),
               "u_ff": (sig["u_ff"], "A"), "x": (sig["x"], units),
               "y_meas": (sig["y_meas"], units), "y_model": (sig["y_model"], units)}
    signals.update({k: (v, units) for k, v in extra.items()})
    for name in ("tick_wake_latency", "tick_exec_time"):
        signals[name] = (sig[name], "s")
    return {"signals": signals, "metrics": metrics, "model": final, "status": run.status,
            "message": _stability_note(info, run.message)}


# ---------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------


