"""The only spec -> object factory: hysteresis models, plants, sensors, controllers,
measurement paths and the plant msmtarget simulates, from validated specs."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel

import msmctl.blocks.hysteresis as hyst
from msmctl._cache import code_version, memo
from msmctl.blocks.feedforward import STABILITY_LIMIT, Feedforward
from msmctl.blocks.hysteresis.preisach import grid_thresholds
from msmctl.blocks.loop import Controller, Plant
from msmctl.blocks.lti import (
    DiscreteLTI,
    actuator_coefficients,
    delay_samples,
    normalised,
    sensor_filter_coefficients,
)
from msmctl.blocks.pi import DiscretePI
from msmctl.blocks.sensor import Sensor
from msmctl.design import PIDesign, design_pi, pi_margins
from msmctl.errors import SpecError
from msmctl.identification import LinearPath
from msmctl.safety import check_current_limits
from msmctl.spec import RunConfig, load_runs
from msmctl.spec.schema import KPSpec, PiecewiseSpec, PIGains, PreisachSpec, StoredModelSpec
from msmctl.store import read_model
from msmctl.thesis import ACTUATOR_DELAY_S, SENSOR_FILTER_HZ


def build_model(spec: Any, *, seed: int = 0):
    """Build the hysteresis model a model spec describes.

    Parameters
    ----------
    spec : PreisachSpec | PiecewiseSpec | KPSpec | StoredModelSpec
        The validated model spec.
    seed : int
        The run's seed, used by a random Preisach density without its own ``seed``.

    Returns
    -------
    msmctl.blocks.hysteresis.base.HysteresisModel
    """

    if isinstance(spec, PreisachSpec):
        if spec.alpha is not None:
            return hyst.Preisach(
                np.asarray(spec.alpha),
                np.asarray(spec.beta),
                np.asarray(spec.weights),
                scale=spec.scale,
                offset=spec.offset,
            )
        density = np.asarray(spec.density) if isinstance(spec.density, list) else spec.density
        extra = {k: getattr(spec, k) for k in ("centre", "width") if getattr(spec, k) is not None}
        return hyst.Preisach.grid(
            n=spec.n,
            lo=spec.lo,
            hi=spec.hi,
            density=density,
            seed=spec.seed if spec.seed is not None else seed,
            scale=spec.scale,
            offset=spec.offset,
            **extra,
        )
    if isinstance(spec, PiecewiseSpec):
        kwargs = {
            k: getattr(spec, k)
            for k in ("rise_thresholds", "rise_levels", "fall_thresholds", "fall_levels")
            if getattr(spec, k) is not None
        }
        return hyst.PiecewiseActuator(**kwargs)
    if isinstance(spec, KPSpec):
        return hyst.KP(
            np.asarray(spec.alpha),
            np.asarray(spec.beta),
            np.asarray(spec.weights),
            np.asarray(spec.widths),
            offset=spec.offset,
        )
    if isinstance(spec, StoredModelSpec):
        return read_model(spec.from_)
    raise TypeError(f"not a model spec: {type(spec).__name__}")


_MODEL_SPECS = (PreisachSpec, PiecewiseSpec, KPSpec, StoredModelSpec)


def _model_specs(node: Any, path: str = "") -> Iterable[tuple[str, Any]]:
    """Every model spec inside a validated spec, with its dotted key path."""
    if isinstance(node, _MODEL_SPECS):
        yield path, node
    elif isinstance(node, BaseModel):
        for name in type(node).model_fields:
            yield from _model_specs(getattr(node, name), f"{path}.{name}" if path else name)
    elif isinstance(node, list | tuple):
        for i, item in enumerate(node):
            yield from _model_specs(item, f"{path}.{i}")


def preflight(run: RunConfig, shown: str) -> None:
    """Build every model of a run once, so bad parameters are reported before any run."""
    for path, spec in _model_specs(run.spec):
        try:
            build_model(spec, seed=run.spec.seed)
        except (ValueError, TypeError) as exc:
            note = f" (grid point {run.label})" if run.params else ""
            raise SpecError(f"{exc}{note}", file=shown, key=path) from None


def design_gains(spec: Any) -> tuple[float, float, dict[str, float]]:
    """PI gains of a spec: given directly, or by Bode synthesis (eq. 3.2) on its plant.

    The synthesis uses the plant's *linear* dynamics G (not normalised) and the sensor
    filter F, as the thesis did (eq. 3.3).
    """

    pi = spec.controller.pi
    if isinstance(pi, PIGains):
        return float(pi.kp), float(pi.ki), {}
    dyn = spec.plant.dynamics
    d = _design(
        (tuple(dyn.num), tuple(dyn.den)),
        spec.sensor.filter_hz,
        pi.bandwidth,
        pi.phase_margin_deg,
        dyn.delay,
    )
    info = {
        "pi_crossover_rad_s": d.crossover_rad_s,
        "pi_phase_margin_deg": d.phase_margin_deg,
        "pi_gain_margin_db": d.gain_margin_db,
    }
    return d.kp, d.ki, info


def plant_tf_for_design(spec: Any):
    """``(G, F, delay)`` as the PI design sees them: the plant's linear dynamics (not
    normalised, as eq. 3.3 did), the sensor filter (or None) and the delay."""
    dyn = spec.plant.dynamics
    F = sensor_filter_coefficients(spec.sensor.filter_hz) if spec.sensor.filter_hz else None
    return (list(dyn.num), list(dyn.den)), F, float(dyn.delay)


#: the code a PI design's value depends on: part of its cache key
_DESIGN_CODE = ("msmctl.design", "msmctl.blocks.lti", "msmctl.thesis")


def _design(
    G: tuple, filter_hz: float | None, bandwidth: float, phase_margin_deg: float, delay: float
) -> PIDesign:
    """:func:`msmctl.design.design_pi`, once per distinct design: a grid's points, later
    processes and workers share it through :func:`msmctl._cache.memo` (its margin search
    and scipy's import cost more than everything else a check does)."""

    def compute() -> dict[str, float]:
        F = sensor_filter_coefficients(filter_hz) if filter_hz else None
        return design_pi(
            G, F, bandwidth=bandwidth, phase_margin_deg=phase_margin_deg, delay=delay
        ).as_dict()

    inputs = {
        "G": [list(map(float, G[0])), list(map(float, G[1]))],
        "filter_hz": None if filter_hz is None else float(filter_hz),
        "bandwidth": float(bandwidth),
        "phase_margin_deg": float(phase_margin_deg),
        "delay": float(delay),
    }
    return PIDesign(**memo("pi_design", inputs, code_version(_DESIGN_CODE), compute))


def margins(kp: float, ki: float, spec: Any) -> tuple[float, float, float]:
    """:func:`msmctl.design.pi_margins` of given gains on a spec's design loop
    (:func:`plant_tf_for_design`), once per distinct input (:func:`msmctl._cache.memo`)."""
    G, F, delay = plant_tf_for_design(spec)
    inputs = {
        "kp": float(kp),
        "ki": float(ki),
        "G": [list(map(float, G[0])), list(map(float, G[1]))],
        "F": None if F is None else [np.asarray(c, dtype=float).tolist() for c in F],
        "delay": delay,
    }
    return tuple(
        memo(
            "pi_margins",
            inputs,
            code_version(_DESIGN_CODE),
            lambda: list(pi_margins(kp, ki, G, F, delay)),
        )
    )


#: the code a model's stroke depends on: part of its cache key
_STROKE_CODE = ("msmctl.blocks.hysteresis", "msmctl.build", "msmctl.spec.schema")


def model_stroke(spec: Any, lo: float, hi: float, *, seed: int = 0) -> tuple[float, float]:
    """The output range of a model's major loop over ``[lo, hi]`` A (up from ``lo``, then
    down again, 2001 points a branch, from the model's initial state).

    A value of the spec alone: once per distinct model spec, seed and range, in this
    process and later ones (:func:`msmctl._cache.memo`); a model read from a file is
    evaluated each time (its file may change under the same spec).
    """

    def compute() -> list[float]:
        model = build_model(spec, seed=seed)
        up = np.linspace(lo, hi, 2001)
        y = model.apply(np.concatenate([up, up[::-1]]))
        return [float(y.min()), float(y.max())]

    if isinstance(spec, StoredModelSpec):
        return tuple(compute())
    inputs = {
        "model": spec.model_dump(mode="json"),
        "type": type(spec).__name__,
        "seed": int(seed),
        "lo": float(lo),
        "hi": float(hi),
    }
    return tuple(memo("stroke", inputs, code_version(_STROKE_CODE), compute))


def build_blocks(spec: Any, *, shown: str | None = None):
    """Plant, controller and feedforward of a tracking spec.

    Returns
    -------
    plant : msmctl.blocks.loop.Plant
    controller : msmctl.blocks.loop.Controller
    info : dict
        Design figures (PI margins, feedforward loop gain) for the run's metrics.
    """

    fs = spec.sim.fs
    u_lo, u_hi = check_current_limits(
        *spec.plant.current_limits, file=shown, key="plant.current_limits"
    )
    dyn = spec.plant.dynamics
    hyst = build_model(spec.plant.hysteresis, seed=spec.seed) if spec.plant.hysteresis else None
    G = (list(dyn.num), list(dyn.den))
    if dyn.normalise:
        G = normalised(G)
    plant = Plant(hyst, G, dyn.delay, fs)

    sensor = Sensor(
        fs=fs,
        noise_std=float(spec.sensor.noise_std),
        quantisation=spec.sensor.quantisation,
        filter_hz=spec.sensor.filter_hz,
    )
    mode = spec.controller.mode
    info: dict[str, float] = {}
    pi = None
    if mode in ("feedback", "both"):
        kp, ki, info = design_gains(spec)
        pi = DiscretePI(kp, ki, fs, u_lo, u_hi)
        info.update(pi_kp=kp, pi_ki=ki)
    ff = None
    if mode in ("feedforward", "both"):
        ffs = spec.controller.feedforward
        if ffs.model is not None:
            model = build_model(ffs.model, seed=spec.seed)
        elif hyst is not None:
            # the thesis (sections 5.2-5.3) feeds forward with the plant's own model
            model = build_model(spec.plant.hysteresis, seed=spec.seed)
        else:
            raise SpecError(
                "a feedforward on a linear plant needs a model",
                file=shown,
                key="controller.feedforward.model",
            )
        ff = Feedforward(model, ffs.K, fs, ffs.substeps, u_lo, u_hi)
        gain = ff.loop_gain()
        info.update(
            ff_K=ffs.K,
            ff_substeps=ffs.substeps,
            ff_max_slope=ff.max_slope(),
            ff_loop_gain=gain,
            ff_stability_limit=STABILITY_LIMIT,
            ff_beyond_stability_limit=int(gain > STABILITY_LIMIT),
        )
    controller = Controller(mode, sensor, pi, ff, fs, u_lo, u_hi)
    return plant, controller, info


@dataclass
class SimPlant:
    """The plant side of a spec, as msmtarget's ``sim`` I/O simulates it: the actuator
    blocks, and the laser's noise (standard deviation, m, and seed) and quantisation (m).
    :func:`plant_file_for_spec` writes it as a plant file."""

    plant: Plant
    noise: float = 0.0
    quantisation: float = 0.0
    seed: int = 0

    @property
    def q(self) -> float:
        """The reading's quantisation step, m."""
        return self.quantisation


def target_plant(spec: Any):
    """The plant side of a tracking spec for msmtarget's sim I/O: actuator + laser.

    Returns a :class:`SimPlant` over :class:`msmctl.blocks.loop.Plant`, with the spec's
    sensor noise (same seed as the simulation) and quantisation.
    """

    plant, controller, _ = build_blocks(spec)
    return SimPlant(
        plant,
        noise=float(controller.sensor.noise_std),
        quantisation=float(spec.sensor.quantisation),
        seed=spec.seed + 7919,
    )


def make_path(
    fs: float,
    dynamics: bool = True,
    filter_hz: float | None = SENSOR_FILTER_HZ,
    delay_s: float = ACTUATOR_DELAY_S,
    g_tf=None,
) -> LinearPath | None:
    """The linear path from hysteresis output to the filtered measurement.

    Parameters
    ----------
    fs : float
        Sampling rate (Hz).
    dynamics : bool
        Include the dynamics ``g_tf`` and its delay ``delay_s``.
    filter_hz : float or None
        Sensor filter cut-off (Hz); None for no filter.
    delay_s : float
        Actuator delay (s), a whole number of samples.
    g_tf : control.TransferFunction, optional
        The dynamics (default: the thesis's G normalised to unit DC gain).

    Returns
    -------
    LinearPath or None
        None when there is neither dynamics nor filter.
    """

    blocks = []
    delay = 0
    if dynamics:
        blocks.append(
            DiscreteLTI(actuator_coefficients(normalised=True) if g_tf is None else g_tf, fs)
        )
        delay = delay_samples(delay_s, fs, key="dynamics.delay")
    if filter_hz is not None:
        blocks.append(DiscreteLTI(sensor_filter_coefficients(filter_hz), fs))
    if not blocks and delay == 0:
        return None
    path = LinearPath(blocks, delay)
    if filter_hz is not None:  # the noise enters before F: F's denominator whitens it
        f = blocks[-1]
        path.noise_whitener = np.poly(f.A[: f.order, : f.order])
    return path


def mesh_thresholds(grid: dict[str, Any] | None):

    g = {"n": 35, "lo": 0.001, "hi": 4.99, **(grid or {})}
    return grid_thresholds(int(g["n"]), float(g["lo"]), float(g["hi"]))


def dynamics_tf(dyn):
    """``(G, delay_s)`` of a DynamicsSpec (normalised to unit DC gain unless
    ``normalise: false``: the hysteresis model carries the static gain)."""

    G = (list(dyn.num), list(dyn.den))
    if dyn.normalise is not False:
        G = normalised(G)
    return G, float(dyn.delay)


def hysteresis_only_plant(true, fs: float):
    """A :class:`msmctl.blocks.loop.Plant` with no dynamics, ``x_k = H(u_{k-1})``: the hysteresis
    alone (thesis section 5.1), in the loop's advance-then-measure order."""

    return Plant(true, None, 0.0, fs)


def spec_plant(path: str, sets: Iterable[str] = ()) -> SimPlant:
    """The plant side of a spec file (its first run, with the ``--set`` overrides
    ``sets``): a tracking spec's actuator + laser, a
    hysteresis spec's model read one sample later, or an identification spec's true model
    behind its dynamics (:func:`identification_plant`).

    The same builder as the simulation backend (:func:`target_plant`), so msmtarget's
    simulated plant is the simulated one, bit for bit.
    """
    runs = load_runs(path, sets)
    spec = runs[0].spec
    if spec.kind == "hysteresis":
        # an open-loop spec: the model alone, read one sample later (no dynamics, no noise)
        return SimPlant(Plant(build_model(spec.model, seed=spec.seed), None, 0.0, spec.sim.fs))
    if spec.kind == "identification":
        return identification_plant(spec)
    if spec.kind != "tracking":
        raise ValueError(
            f"--plant: {path}: expected a tracking, hysteresis or "
            f"identification spec, got kind {spec.kind!r}"
        )
    return target_plant(spec)


def identification_plant(spec: Any) -> SimPlant:
    """The plant an identification spec simulates, for msmtarget's sim I/O: the true
    ``model``, then ``plant.dynamics`` (normalised unless ``normalise: false``; null: the
    model read one sample later) and the sensor's noise and quantisation (the filter is the
    host's). The same blocks and noise seed as the simulated measurement.
    """
    if spec.model is None:
        raise ValueError(
            "--plant: an identification spec with a recorded measurement has no plant to emulate"
        )
    true = build_model(spec.model, seed=spec.seed)
    dyn = spec.plant.dynamics
    if dyn is None:
        plant = hysteresis_only_plant(true, spec.sim.fs)
    else:
        G, delay = dynamics_tf(dyn)
        plant = Plant(true, G, delay, spec.sim.fs)
    return SimPlant(
        plant,
        noise=float(spec.sensor.noise_std),
        quantisation=float(spec.sensor.quantisation),
        seed=spec.seed + 7919,
    )


def plant_file_for_spec(
    spec_path: str, n_samples: int | None = None, sets: Iterable[str] = ()
) -> bytes:
    """The msmtarget ``sim`` plant file of a spec's plant (:func:`spec_plant`, with the
    overrides ``sets``): the same blocks and noise as ``--backend sim``, with ``n_samples``
    noise samples (default: the spec's longest run plus one, for the open-loop read-back).
    """
    from msmctl.backends.paramset import encode_plant

    lp = spec_plant(spec_path, sets)
    if n_samples is None:
        n_samples = max(_target_samples(r.spec) for r in load_runs(spec_path, sets))
    noise = (
        np.random.default_rng(lp.seed).normal(0.0, lp.noise, n_samples)
        if lp.noise > 0
        else np.zeros(n_samples)
    )
    lp.plant.reset()
    return encode_plant(lp.plant, noise, lp.q)


def _target_samples(spec: Any) -> int:
    """An upper bound of the samples of one target run of ``spec``: its run, plus one for
    the open-loop read-back; an identification's excitation segments (each a run long)
    and its validation."""
    n = int(spec.sim.n_samples) + 1
    if spec.kind == "identification":
        segments = len(spec.excitation or ()) or 1
        # the validation input leads with 0.1 s at the range's low end
        val = round((float(spec.validation.duration) + 0.1) * float(spec.sim.fs)) + 2
        n = max(segments * n, val)
    return n
