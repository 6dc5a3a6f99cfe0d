"""Identification experiments: simulate a measurement, identify, validate (thesis ch. 4, 5.1).

The functions here are what the ``identification`` experiment kind calls:

* :func:`measure` -- the true hysteresis output ``x = H(u)``, optionally through normalised
  G and its 2 ms delay, plus laser noise and the 10 Hz filter F: ``y = F(G_n(H(u)) + n)``.
* :func:`identify` -- one identification method on one excitation, returning
  ``{"signals", "metrics", "model", "estimator"}``.
* :func:`validate` -- ``val_rmse``/``val_nrmse``/``val_rmse_m`` of an identified model
  against the true ``H(u)`` (before dynamics and noise) on a held-out input.
* :func:`fig4_2`, :func:`fig4_8`, :func:`table5_1_identification` -- the thesis's runs.
* ``plot_*`` -- figures (matplotlib Agg, imported inside the functions).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from msmctl.identification import (
    FilteredPreisachIdentifier,
    KPFit,
    LinearPath,
    PreisachNNLS,
    RecursivePreisachIdentifier,
)

METHODS = ("recursive", "recursive_unfiltered", "nnls", "kp")


# ---------------------------------------------------------------------------------------
# plant and measurement
# ---------------------------------------------------------------------------------------


def make_path(fs: float, dynamics: bool = True, filter_hz: float | None = 10.0,
              delay_s: float = 0.002) -> LinearPath | None:
    """The linear path from hysteresis output to the filtered measurement.

    Parameters
    ----------
    fs : float
        Sampling rate (Hz).
    dynamics : bool
        Include normalised G(s) (unit DC gain) and its delay ``delay_s``.
    filter_hz : float or None
        Sensor filter cut-off (Hz); None for no filter.
    delay_s : float
        Actuator delay (s), a whole number of samples.

    Returns
    -------
    LinearPath or None
        None when there is neither dynamics nor filter.
    """
    from msmctl.dynamics import DiscreteLTI, actuator_tf, delay_samples, sensor_filter_tf

    blocks = []
    delay = 0
    if dynamics:
        blocks.append(DiscreteLTI(actuator_tf(normalised=True), fs))
        delay = delay_samples(delay_s, fs, key="dynamics.delay")
    if filter_hz is not None:
        blocks.append(DiscreteLTI(sensor_filter_tf(filter_hz), fs))
    if not blocks and delay == 0:
        return None
    return LinearPath(blocks, delay)


def measure(true_model, u: np.ndarray, fs: float, *, dynamics: bool = False,
            noise_std: float = 0.0, filter_hz: float | None = None, seed: int = 0,
            delay_s: float = 0.002) -> dict[str, np.ndarray]:
    """Simulate the open-loop measurement of a hysteresis model.

    Built from the blocks of :mod:`msmctl.dynamics` and :mod:`msmctl.sensor` (not from
    :class:`LinearPath`, so the identifiers' path is checked against an independent chain).
    Every block starts at rest under the first sample.

    Returns
    -------
    dict
        ``x_h`` = H(u), ``x`` = actuator displacement, ``y_meas`` = noisy reading,
        ``y`` = filtered reading (all in the model's output units).
    """
    from msmctl.dynamics import DiscreteLTI, actuator_tf, delay_samples
    from msmctl.sensor import Sensor

    u = np.ascontiguousarray(u, dtype=np.float64)
    true_model.reset()
    xh = true_model.apply(u)
    x = xh
    if dynamics:
        g = DiscreteLTI(actuator_tf(normalised=True), fs)
        d = delay_samples(delay_s, fs, key="dynamics.delay")
        xd = np.concatenate([np.full(d, xh[0]), xh[: xh.size - d]]) if d else xh
        x = g.simulate(xd, g.new_state(xh[0]))
    sens = Sensor(fs=fs, noise_std=noise_std, filter_hz=filter_hz)
    y_meas, y = sens.measure(x, seed=seed, state=sens.new_state(x[0]))
    return {"x_h": xh, "x": x, "y_meas": y_meas, "y": y}


# ---------------------------------------------------------------------------------------
# identification and validation
# ---------------------------------------------------------------------------------------


def _grid(grid: dict[str, Any] | None):
    from msmctl.hysteresis.preisach import grid_thresholds

    g = {"n": 35, "lo": 0.001, "hi": 4.99, **(grid or {})}
    return grid_thresholds(int(g["n"]), float(g["lo"]), float(g["hi"]))


def identify(true_model, excitation_u: np.ndarray, fs: float = 2000.0,
             method: str = "recursive", *, dynamics: bool = False, noise_std: float = 0.0,
             filter_hz: float | None = None, grid: dict[str, Any] | None = None,
             seed: int = 0, options: dict[str, Any] | None = None,
             through_path: bool = True) -> dict[str, Any]:
    """Identify a hysteresis model from a simulated measurement of ``true_model``.

    Parameters
    ----------
    true_model : HysteresisModel
        The plant's hysteresis (its weights are used only for the weight-error history).
    excitation_u : array_like
        Input (A).
    fs : float
        Sampling rate (Hz).
    method : {"recursive", "recursive_unfiltered", "nnls", "kp"}
        ``recursive`` uses :class:`RecursivePreisachIdentifier` when the path is trivial and
        :class:`FilteredPreisachIdentifier` otherwise; ``recursive_unfiltered`` is the
        thesis's approach (filtered data, unfiltered model) kept for comparison.
    dynamics, noise_std, filter_hz, seed
        Measurement chain (see :func:`measure`).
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
                   filter_hz=filter_hz, seed=seed)
    y = meas["y"]
    path = make_path(fs, dynamics, filter_hz)
    metrics: dict[str, float] = {}
    signals = {"u": u, "x_h": meas["x_h"], "y": y}
    if method in ("recursive", "recursive_unfiltered", "nnls"):
        alpha, beta = _grid(grid)
        tw = None
        if hasattr(true_model, "weights") and getattr(true_model, "alpha", None) is not None \
                and np.array_equal(true_model.alpha, alpha) \
                and np.array_equal(true_model.beta, beta):
            tw = np.asarray(true_model.weights) * float(getattr(true_model, "scale", 1.0))
    if method == "recursive" and path is not None:
        est = FilteredPreisachIdentifier(alpha, beta, path, true_weights=tw, **opts).fit(u, y)
    elif method in ("recursive", "recursive_unfiltered"):
        est = RecursivePreisachIdentifier(alpha, beta, true_weights=tw, **opts).fit(u, y)
    elif method == "nnls":
        est = PreisachNNLS(alpha, beta, path=path if through_path else None,
                           **{"step": 10, "skip": 0, **opts}).fit(u, y)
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
    from msmctl.signals import random_sine, smoothed_random, time_vector

    lo, hi = float(np.min(u_exc)), float(np.max(u_exc))
    rng = np.random.default_rng(seed)
    n = int(round(duration * fs / 2))
    t = time_vector(fs, n)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    a = random_sine(t, 0.2 * half, half, 0.7, mid, rng)
    b = smoothed_random(t, lo, hi, 0.8, 1.5, fs, rng)
    # start from the low end so both models start from the same (negative) saturation
    return np.clip(np.concatenate([np.full(int(fs * 0.1), lo), a, b]), lo, hi)


def validate(identified, true_model, u_val: np.ndarray) -> dict[str, float]:
    """Compare an identified model with the true hysteresis on a held-out input.

    Both models are reset and driven by ``u_val``; no dynamics, no noise.

    Returns
    -------
    dict
        ``val_rmse`` (output units), ``val_nrmse`` (RMSE / peak-to-peak of the true output),
        ``val_rmse_m`` (the same as ``val_rmse``, named for models in metres),
        ``val_max_abs`` and ``val_p2p``.
    """
    u = np.ascontiguousarray(u_val, dtype=np.float64)
    identified.reset()
    true_model.reset()
    yi = identified.apply(u)
    yt = true_model.apply(u)
    err = yi - yt
    rmse = float(np.sqrt(np.mean(err**2)))
    p2p = float(np.ptp(yt))
    return {"val_rmse": rmse, "val_nrmse": rmse / p2p if p2p > 0 else float("nan"),
            "val_rmse_m": rmse, "val_max_abs": float(np.max(np.abs(err))), "val_p2p": p2p}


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
    from msmctl.signals import increasing_sine, random_sine, time_vector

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
    from msmctl.hysteresis import Preisach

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
    from msmctl.signals import smoothed_random, time_vector, triangle

    t = time_vector(fs, int(round(20.0 * fs)))
    tri = triangle(t, 2.5, 0.1, 2.5, phase=-np.pi / 2)
    rng = np.random.default_rng(seed)
    tr = time_vector(fs, int(round(rich_duration * fs)))
    rich = np.concatenate([tri, smoothed_random(tr, 0.0, 5.0, 1.0, 1.0, fs, rng)])
    return {"triangle": tri, "rich": rich}


def fig4_8(fs: float = 2000.0, seed: int = 3, n: int = 35,
           methods: tuple[str, ...] = ("recursive", "recursive_unfiltered", "nnls", "kp"),
           excitations: tuple[str, ...] = ("triangle", "rich"), noise_std: float = 8e-6,
           filter_hz: float | None = 10.0, dynamics: bool = True,
           options: dict[str, dict[str, Any]] | None = None,
           val_duration: float = 20.0) -> dict[str, dict[str, Any]]:
    """Section 4.3 in simulation: PiecewiseActuator + normalised G + 8 um noise + 10 Hz F.

    Returns
    -------
    dict
        ``"<excitation>/<method>"`` -> :func:`identify` result with validation metrics
        (``val_rmse_m`` in m; validated within the excitation's input range).
    """
    from msmctl.hysteresis import PiecewiseActuator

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
    from msmctl.hysteresis import Preisach
    from msmctl.signals import smoothed_random, time_vector

    true = Preisach.grid(n, 0.001, 4.99, density="gaussian")
    t = time_vector(fs, int(round(duration * fs)))
    u = smoothed_random(t, 0.0, 5.0, 0.25, 4.0, fs, np.random.default_rng(seed))
    res = identify(true, u, fs, "recursive", grid={"n": n})
    res["metrics"].update(validate(res["model"], true, validation_input(u, fs)))
    res["true_model"] = true
    return res


# ---------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------


def plot_density(true_model, identified, path: str) -> None:
    """Heat maps of true and identified weights on the Preisach plane (alpha vs beta, A)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 4), constrained_layout=True)
    wt = np.asarray(true_model.weights) * float(getattr(true_model, "scale", 1.0))
    wi = np.asarray(identified.weights) * float(getattr(identified, "scale", 1.0))
    vmax = float(max(wt.max(), wi.max()))
    for ax, m, w, title in ((axes[0], true_model, wt, "true"),
                            (axes[1], identified, wi, "identified")):
        sc = ax.scatter(m.beta, m.alpha, c=w, s=30, marker="s", cmap="viridis", vmin=0,
                        vmax=vmax)
        ax.set_xlabel("beta (A)")
        ax.set_ylabel("alpha (A)")
        ax.set_title(f"{title} weights")
        ax.set_aspect("equal")
    fig.colorbar(sc, ax=axes, label="weight (output units)")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_diff_error(diff_error: np.ndarray, fs: float, path: str) -> None:
    """|e(k)| over time on a log scale (zeros shown at 1e-10, as in the thesis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(diff_error.size) / fs
    fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
    ax.semilogy(t, np.maximum(np.abs(diff_error), 1e-10), lw=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|differential error| (output units)")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_loops(u: np.ndarray, y_data: np.ndarray, y_model: np.ndarray, path: str,
               units: str = "m") -> None:
    """Model vs data hysteresis loops (output against input current)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = 1e6 if units == "m" else 1.0
    lab = "um" if units == "m" else units
    fig, ax = plt.subplots(figsize=(5, 4), constrained_layout=True)
    ax.plot(u, y_data * k, lw=0.8, label="data")
    ax.plot(u, y_model * k, lw=0.8, ls="--", label="model")
    ax.set_xlabel("coil current (A)")
    ax.set_ylabel(f"output ({lab})")
    ax.legend()
    fig.savefig(path, dpi=100)
    plt.close(fig)
