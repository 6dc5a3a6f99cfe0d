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
from msmctl.kinds.metrics import tracking_metrics, validate, validation_metrics
from msmctl.signals import (
    generate,
    increasing_sine,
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
             quantisation: float = 0.0) -> dict[str, Any]:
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

    Returns
    -------
    dict
        ``signals`` (u, x_h, y, y_model, diff_error, weight_error), ``metrics``
        (n_relays, n_unswitched, fit_rmse, ...), ``model`` (the identified
        HysteresisModel), ``estimator``.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    opts = dict(options or {})
    u = np.ascontiguousarray(excitation_u, dtype=np.float64)
    meas = measure(true_model, u, fs, dynamics=dynamics, noise_std=noise_std,
                   filter_hz=filter_hz, seed=seed, delay_s=delay_s, g_tf=g_tf,
                   quantisation=quantisation)
    y = meas["y"]
    path = make_path(fs, dynamics, filter_hz, delay_s, g_tf)
    metrics: dict[str, float] = {}
    signals = {"u": u, "x_h": meas["x_h"], "y": y}
    if method in ("recursive", "recursive_unfiltered", "nnls", "rls"):
        alpha, beta = mesh_thresholds(grid)
        tw = None
        if hasattr(true_model, "weights") and getattr(true_model, "alpha", None) is not None \
                and np.array_equal(true_model.alpha, alpha) \
                and np.array_equal(true_model.beta, beta):
            tw = np.asarray(true_model.weights) * float(getattr(true_model, "scale", 1.0))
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
                                      **nnls_kw).fit(u, y)
            metrics["n_relays_coarse"] = float(alpha.size)
        else:
            est = PreisachNNLS(alpha, beta, **nnls_kw).fit(u, y)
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
    y_model = model.apply(u)
    signals["y_model"] = y_model
    metrics["model_rmse_on_excitation"] = float(np.sqrt(np.mean((y_model - meas["x_h"])**2)))
    return {"signals": signals, "metrics": metrics, "model": model, "estimator": est}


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
            "refine_after"),
}
_ALL_SETTINGS = ("initial_weight", "gain", "eps", "offset_gain", "step", "refine",
                 "refine_fraction", "cd_steps", "ridge", "refine_after")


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


def run_identification_spec(spec: Any, *, progress=None) -> RunResult:
    """Run an ``identification`` spec (thesis ch. 4; Table 5.1 with a ``control`` phase).

    The true ``model`` is driven by the concatenated excitation, measured through
    ``plant.dynamics`` (null: none; normalised to unit DC gain) and the ``sensor`` (noise,
    quantisation, filter), identified with ``identifier`` (only its settings that are set
    and that the method's estimator takes, see :data:`METHOD_SETTINGS`) and validated
    against the true ``H(u)`` on :func:`validation_input`.

    Metrics: ``val_nrmse``; ``val_rmse_m`` (m) for a metre-scale true model, else
    ``val_rmse`` in the model's units (``output_units`` says which); ``n_relays``,
    ``n_unswitched``; ``diff_error_rms_first_s`` / ``_last_s`` (online methods); with a
    control phase, the tracking metrics of :func:`control_phase` (``mse_m2`` for a metre
    model, else ``mse`` in the model's units squared).

    Signals: ``t`` (s), ``u`` (A), ``x_h`` = H(u), ``y`` (measurement), ``y_model`` (the
    identified model on ``u``), ``diff_error`` (online methods), all in the model's units;
    with a control phase also ``ctrl_*`` (see :func:`control_phase`).

    Returns
    -------
    RunResult
        ``model`` is the identified model (after the control phase if it adapted).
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
    u = excitation_input(spec)
    dyn = spec.plant.dynamics
    g_tf, delay_s = dynamics_tf(dyn) if dyn is not None else (None, 0.0)
    filter_hz = spec.sensor.filter_hz
    method = ids.method
    key = "recursive_filtered" if method == "recursive" and (
        dyn is not None or filter_hz is not None) else method
    given = {k: getattr(ids, k) for k in _ALL_SETTINGS if getattr(ids, k) is not None}
    opts = {k: v for k, v in given.items() if k in METHOD_SETTINGS[key]}
    ignored = sorted(set(given) - set(opts))
    mesh = {"n": ids.mesh.n, "lo": ids.mesh.lo, "hi": ids.mesh.hi}
    res = identify(true, u, fs, method, dynamics=dyn is not None,
                   noise_std=float(spec.sensor.noise_std), filter_hz=filter_hz,
                   grid=mesh, seed=spec.seed + 7919, options=opts,
                   through_path=ids.through_path, delay_s=delay_s, g_tf=g_tf,
                   quantisation=float(spec.sensor.quantisation))
    if progress is not None:
        progress(1, 2 if spec.control is None else 3)
    model = res["model"]
    metrics: dict[str, Any] = {"method": method, "output_units": units,
                               "excitation_s": u.size / fs, "mesh_n": ids.mesh.n}
    if ignored:
        metrics["ignored_settings"] = ",".join(ignored)
    metrics.update(res["metrics"])
    u_val = validation_input(u, fs, spec.validation.duration, spec.validation.seed)
    metrics.update(validation_metrics(model, true, u_val, units))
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
        if ids.adaptive and not isinstance(est, RecursivePreisachIdentifier):
            raise SpecError("identifier.adaptive: the adaptive mode needs the plain recursive "
                            "identifier (method recursive, plant.dynamics null, "
                            "sensor.filter_hz null)", key="identifier.adaptive")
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
    else:
        relay = Preisach(model.alpha, model.beta, model.weights, scale=1.0,
                         offset=model.offset, evaluator="relay")
        controller.ff.model = relay
        controller.reset()
        sig, done = run_closed_loop(plant, controller, r, noise, q, identifier=estimator)
        L = relay.alpha.size
        w = controller.mpf[2 + 2 * L: 2 + 3 * L].copy()
        final = Preisach(model.alpha, model.beta, w, scale=1.0,
                         offset=float(controller.mpf[1]))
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
    if info.get("ff_beyond_stability_limit"):
        note = (f"feedforward loop gain K*h*s = {info['ff_loop_gain']:.3g} is beyond the "
                f"stability limit {info['ff_stability_limit']:g}: expect oscillation")
        message = f"{message}; {note}" if message else note
    signals = {"t": (t, "s"), "r": (sig["r"], units), "u": (sig["u"], "A"),
               "u_ff": (sig["u_ff"], "A"), "x": (sig["x"], units),
               "y_meas": (sig["y_meas"], units), "y_model": (sig["y_model"], units)}
    signals.update({k: (v, units) for k, v in extra.items()})
    return {"signals": signals, "metrics": metrics, "model": final, "status": status,
            "message": message}


# ---------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------


