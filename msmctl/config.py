"""Experiment specs: schema, composition, overrides and grid expansion.

A spec is a YAML mapping validated by pydantic models that reject unknown keys. One spec
file becomes a list of fully resolved :class:`RunConfig` objects in four steps:

1. **load** the YAML (syntax errors name the line and column);
2. **compose**: wherever a mapping holds ``include: <file>`` (or a list of files), the
   included file's mapping is the base and the mapping's own keys override it, deeply.
   Files are looked up relative to the including file's directory, then in the repository's
   ``configs/`` directory (or ``$MSMCTL_CONFIGS``); included files may include others;
3. **override**: each ``--set key.path=value`` (value parsed as YAML) replaces one key;
4. **expand** ``grid: {dotted.key: [values, ...]}`` into the cross product of runs, each
   point validated before anything runs.

Every user error is a :class:`msmctl.errors.SpecError` with the file, the dotted key path
and what was expected. The identity of a run is :func:`config_hash`: the sha256 of the
canonical JSON of its resolved spec.

Adding an experiment kind: write its spec class (``kind: Literal["name"]``) and add it to
:data:`ExperimentSpec`; the kind's function goes into ``msmctl.experiments.EXPERIMENTS``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationError,
    model_validator,
)

from msmctl.errors import SpecError

SCHEMA_VERSION = 1
#: the largest number of samples one run may have (a guard against typos like fs: 2e9)
MAX_SAMPLES = 200_000_000
#: laser repeatability at 2 kHz (thesis Table 3.2), the ``noise_std: laser`` preset, in m
LASER_NOISE_STD = 8e-6
#: the actuator's current range (A), the default clip range and current limits
CURRENT_RANGE = (0.0, 5.0)


class Block(BaseModel):
    """Base of every spec block: unknown keys and non-finite numbers are rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)


PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Pair = tuple[float, float]


def _check_pair(pair: Pair | None, name: str) -> None:
    if pair is not None and not pair[0] < pair[1]:
        raise ValueError(f"{name}: expected [low, high] with low < high, got {list(pair)}")


# --------------------------------------------------------------------------- simulation
class SimSpec(Block):
    """Sampling: ``fs`` (Hz, default the thesis's 2 kHz) and ``duration`` (s)."""

    fs: PosFloat = 2000.0
    duration: PosFloat

    @model_validator(mode="after")
    def _size(self) -> SimSpec:
        if self.n_samples > MAX_SAMPLES:
            raise ValueError(
                f"fs * duration = {self.fs * self.duration:.3g} samples; expected at most "
                f"{MAX_SAMPLES:.0e}"
            )
        return self

    @property
    def n_samples(self) -> int:
        """Number of samples, t = 0, 1/fs, ..., strictly below ``duration``."""
        return max(1, int(math.floor(self.duration * self.fs + 1e-9)))


# --------------------------------------------------------------------------- hysteresis models
class PreisachSpec(Block):
    """Preisach model: the thesis mesh of Appendix A.1, or an explicit relay set.

    Mesh keys: ``n`` (discretisation level, L = n(n+1)/2 relays), ``lo``/``hi`` (A),
    ``density`` (``random`` | ``uniform`` | ``gaussian`` | a list of L weights), ``seed``
    (default: the spec's ``seed``), ``centre: [alpha, beta]`` and ``width`` (A, gaussian
    only; default centre at 60 %/40 % of [lo, hi], width a fifth of it). Explicit: ``alpha``,
    ``beta``, ``weights`` (lists of equal length, beta <= alpha). ``scale``/``offset`` map the
    weighted relay sum to the output (m).
    """

    type: Literal["preisach"] = "preisach"
    n: Annotated[int, Field(ge=1, le=2000)] = 35
    lo: float = 0.001
    hi: float = 4.99
    density: Literal["random", "uniform", "gaussian"] | list[float] = "random"
    seed: Annotated[int, Field(ge=0)] | None = None
    centre: Pair | None = None
    width: Annotated[float, Field(gt=0)] | None = None
    scale: float = 1.0
    offset: float = 0.0
    alpha: list[float] | None = None
    beta: list[float] | None = None
    weights: list[float] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> PreisachSpec:
        explicit = [k for k in ("alpha", "beta", "weights") if getattr(self, k) is not None]
        if explicit:
            if len(explicit) != 3:
                missing = sorted({"alpha", "beta", "weights"} - set(explicit))
                raise ValueError(f"an explicit relay set needs alpha, beta and weights; "
                                 f"missing {', '.join(missing)}")
            if not len(self.alpha) == len(self.beta) == len(self.weights) >= 1:
                raise ValueError("alpha, beta and weights: expected non-empty lists of equal "
                                 "length")
            if any(b > a for a, b in zip(self.alpha, self.beta, strict=True)):
                raise ValueError("beta: expected beta <= alpha for every relay")
        else:
            if not self.lo < self.hi:
                raise ValueError(f"lo, hi: expected lo < hi, got lo={self.lo}, hi={self.hi}")
            if isinstance(self.density, list) and len(self.density) != self.n_relays:
                raise ValueError(f"density: expected {self.n_relays} weights for n={self.n}, "
                                 f"got {len(self.density)}")
        for name in ("weights", "density"):
            values = getattr(self, name)
            if isinstance(values, list) and any(w < 0 for w in values):
                raise ValueError(f"{name}: expected non-negative weights")
        return self

    @property
    def n_relays(self) -> int:
        """Number of relays L."""
        if self.alpha is not None:
            return len(self.alpha)
        return self.n * (self.n + 1) // 2


class PiecewiseSpec(Block):
    """The actuator's measured three-step hysteresis (thesis Appendix B.2).

    ``rise_thresholds``/``fall_thresholds`` (A, two per level, increasing) and
    ``rise_levels``/``fall_levels`` (m); each left out takes the thesis's value.
    """

    type: Literal["piecewise"] = "piecewise"
    rise_thresholds: list[float] | None = None
    rise_levels: list[float] | None = None
    fall_thresholds: list[float] | None = None
    fall_levels: list[float] | None = None


class KPSpec(Block):
    """Krasnosel'skii-Pokrovskii model: operators with thresholds, weights and ramp widths."""

    type: Literal["kp"] = "kp"
    alpha: list[float]
    beta: list[float]
    weights: list[float]
    widths: list[NonNegFloat]
    offset: float = 0.0

    @model_validator(mode="after")
    def _consistent(self) -> KPSpec:
        if not len(self.alpha) == len(self.beta) == len(self.weights) == len(self.widths) >= 1:
            raise ValueError("alpha, beta, weights, widths: expected non-empty lists of equal "
                             "length")
        if any(b > a for a, b in zip(self.alpha, self.beta, strict=True)):
            raise ValueError("beta: expected beta <= alpha for every operator")
        return self


class StoredModelSpec(Block):
    """A model stored in a run file's ``model`` group: ``{from: path/to/run.h5}``."""

    from_: str = Field(alias="from", min_length=1)


def _model_tag(value: Any) -> str | None:
    if isinstance(value, dict):
        return "from" if "from" in value else value.get("type")
    if isinstance(value, BaseModel):
        return "from" if isinstance(value, StoredModelSpec) else getattr(value, "type", None)
    return None


ModelSpec = Annotated[
    Union[  # noqa: UP007 (a tagged union reads better as Union[...])
        Annotated[PreisachSpec, Tag("preisach")],
        Annotated[PiecewiseSpec, Tag("piecewise")],
        Annotated[KPSpec, Tag("kp")],
        Annotated[StoredModelSpec, Tag("from")],
    ],
    Discriminator(_model_tag),
]


# --------------------------------------------------------------------------- signals
class SignalBase(Block):
    """Keys every signal has: ``units`` (what the numbers mean; signals are unit-agnostic),
    an optional ``clip: [low, high]`` and an optional ``label`` (used in run file names)."""

    units: str = "A"
    clip: Pair | None = None
    label: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.+=-]{1,40}$")] | None = None

    @model_validator(mode="after")
    def _clip(self) -> SignalBase:
        _check_pair(self.clip, "clip")
        return self


Amp = Annotated[float, Field(ge=-1e12, le=1e12)]  # bounded so sums and products stay finite
Freq = Annotated[float, Field(gt=0, le=1e9)]


class SineSpec(SignalBase):
    """``offset + amplitude * sin(2 pi frequency t + phase)`` (phase in rad)."""

    type: Literal["sine"] = "sine"
    amplitude: Amp
    frequency: Freq
    offset: Amp = 0.0
    phase: float = 0.0


class IncreasingSineSpec(SignalBase):
    """A sine whose amplitude grows linearly from ``amplitude_start`` to ``amplitude_end``
    over the run (Fig. 2.9b, Fig. 4.5a)."""

    type: Literal["increasing_sine"] = "increasing_sine"
    amplitude_start: Amp = 0.0
    amplitude_end: Amp
    frequency: Freq
    offset: Amp = 0.0
    phase: float = 0.0


class RandomSineSpec(SignalBase):
    """A sine around a non-zero mean whose amplitude is redrawn uniformly in
    [``amplitude_min``, ``amplitude_max``] every period, at the mean crossing, so the signal
    stays continuous (Fig. 2.9d, Fig. 4.5b)."""

    type: Literal["random_sine"] = "random_sine"
    amplitude_min: Amp = 0.0
    amplitude_max: Amp
    frequency: Freq
    offset: Amp
    seed: Annotated[int, Field(ge=0)] | None = None

    @model_validator(mode="after")
    def _range(self) -> RandomSineSpec:
        if self.amplitude_min > self.amplitude_max:
            raise ValueError("amplitude_min: expected amplitude_min <= amplitude_max")
        return self


class ProductSineSpec(SignalBase):
    """``offset + amplitude * prod_k sin(2 pi f_k t + phase_k)`` (Fig. 2.9c)."""

    type: Literal["product_sine"] = "product_sine"
    amplitude: Amp
    frequencies: Annotated[list[Freq], Field(min_length=1, max_length=16)]
    phases: list[float] | None = None
    offset: Amp = 0.0

    @model_validator(mode="after")
    def _phases(self) -> ProductSineSpec:
        if self.phases is not None and len(self.phases) != len(self.frequencies):
            raise ValueError("phases: expected one phase per frequency")
        return self


class TriangleSpec(SignalBase):
    """A triangle wave with the sine's shape parameters: it rises through ``offset`` at
    phase 0 and peaks at ``offset + amplitude`` (use phase -pi/2 to start at the minimum)."""

    type: Literal["triangle"] = "triangle"
    amplitude: Amp
    frequency: Freq
    offset: Amp = 0.0
    phase: float = 0.0


class RampSpec(SignalBase):
    """``start`` until ``t0``, linear to ``end`` at ``t1`` (default: the end of the run), then
    held."""

    type: Literal["ramp"] = "ramp"
    start: Amp = 0.0
    end: Amp
    t0: NonNegFloat = 0.0
    t1: PosFloat | None = None

    @model_validator(mode="after")
    def _times(self) -> RampSpec:
        if self.t1 is not None and not self.t0 < self.t1:
            raise ValueError("t1: expected t0 < t1")
        return self


class StepSpec(SignalBase):
    """``initial`` before ``time``, ``level`` from then on."""

    type: Literal["step"] = "step"
    level: Amp
    time: NonNegFloat = 0.0
    initial: Amp = 0.0


class MultiStepSpec(SignalBase):
    """``initial``, then ``levels[k]`` from ``times[k]`` on (times increasing)."""

    type: Literal["multi_step"] = "multi_step"
    times: Annotated[list[NonNegFloat], Field(min_length=1)]
    levels: Annotated[list[Amp], Field(min_length=1)]
    initial: Amp = 0.0

    @model_validator(mode="after")
    def _lists(self) -> MultiStepSpec:
        if len(self.times) != len(self.levels):
            raise ValueError("times, levels: expected lists of equal length")
        if any(b <= a for a, b in itertools.pairwise(self.times)):
            raise ValueError("times: expected strictly increasing times")
        return self


class PulseTrainSpec(SignalBase):
    """``high`` for ``duty * period`` of every ``period``, ``low`` otherwise, from ``delay``
    on, for ``count`` pulses (default: until the end); the thesis's initialisation input
    (Fig. 3.2)."""

    type: Literal["pulse_train"] = "pulse_train"
    high: Amp
    low: Amp = 0.0
    period: PosFloat
    duty: Annotated[float, Field(gt=0, lt=1)] = 0.5
    delay: NonNegFloat = 0.0
    count: Annotated[int, Field(ge=1)] | None = None


class SmoothedRandomSpec(SignalBase):
    """Random levels, uniform in [``low``, ``high``], held for ``hold`` seconds each and
    smoothed by a critically damped second-order low-pass at ``cutoff_hz``; its impulse
    response is non-negative, so the signal never leaves [low, high]."""

    type: Literal["smoothed_random"] = "smoothed_random"
    low: Amp
    high: Amp
    hold: PosFloat = 0.5
    cutoff_hz: Freq = 2.0
    seed: Annotated[int, Field(ge=0)] | None = None

    @model_validator(mode="after")
    def _range(self) -> SmoothedRandomSpec:
        if not self.low < self.high:
            raise ValueError("low, high: expected low < high")
        return self


SignalSpec = Annotated[
    Union[  # noqa: UP007
        SineSpec,
        IncreasingSineSpec,
        RandomSineSpec,
        ProductSineSpec,
        TriangleSpec,
        RampSpec,
        StepSpec,
        MultiStepSpec,
        PulseTrainSpec,
        SmoothedRandomSpec,
    ],
    Field(discriminator="type"),
]


# --------------------------------------------------------------------------- closed loop blocks
class DynamicsSpec(Block):
    """Linear actuator dynamics G(s) = num/den with an input delay (thesis eq. 2.5), at most
    second order (coefficients in descending powers of s).

    ``normalise``: scale G to unit DC gain (the "hysteresis in series with normalised G"
    plant of section 5.2); left out, it is true exactly when the plant has a hysteresis.
    """

    num: Annotated[list[float], Field(min_length=1, max_length=3)] = [45.57]
    den: Annotated[list[float], Field(min_length=1, max_length=3)] = [1.0, 737.9, 5.439e5]
    delay: NonNegFloat = 0.002
    normalise: bool | None = None

    @model_validator(mode="after")
    def _proper(self) -> DynamicsSpec:
        if len(self.num) > len(self.den):
            raise ValueError("num: improper transfer function (more numerator coefficients "
                             "than denominator)")
        if self.den[0] == 0:
            raise ValueError("den: the leading coefficient must not be 0")
        return self


class PlantSpec(Block):
    """The plant: ``hysteresis`` (None: the linear plant G alone) then ``dynamics``; the
    coil current is limited to ``current_limits`` (A)."""

    hysteresis: ModelSpec | None = None
    dynamics: DynamicsSpec = Field(default_factory=DynamicsSpec)
    current_limits: Pair = CURRENT_RANGE

    @model_validator(mode="after")
    def _resolve(self) -> PlantSpec:
        _check_pair(self.current_limits, "current_limits")
        if self.dynamics.normalise is None:
            self.dynamics.normalise = self.hysteresis is not None
        return self


class SensorSpec(Block):
    """The displacement sensor: Gaussian noise (m, or ``laser`` = 8 um), quantisation step
    (m, 0 = none) and the second-order low-pass filter F(s) at ``filter_hz`` (None = none)."""

    noise_std: NonNegFloat | Literal["laser"] = 0.0
    quantisation: NonNegFloat = 0.0
    filter_hz: PosFloat | None = 10.0

    @model_validator(mode="after")
    def _preset(self) -> SensorSpec:
        if self.noise_std == "laser":
            self.noise_std = LASER_NOISE_STD
        return self


class PIGains(Block):
    """PI gains given directly: R(s) = kp + ki/s."""

    kp: float
    ki: float


class PIDesign(Block):
    """PI by Bode synthesis (eq. 3.2): crossover ``bandwidth`` (rad/s), phase margin (deg)."""

    bandwidth: PosFloat = 31.4
    phase_margin_deg: Annotated[float, Field(gt=0, lt=180)] = 80.0


def _pi_tag(value: Any) -> str:
    if isinstance(value, dict):
        return "gains" if ("kp" in value or "ki" in value) else "design"
    return "gains" if isinstance(value, PIGains) else "design"


PISpec = Annotated[
    Union[Annotated[PIGains, Tag("gains")], Annotated[PIDesign, Tag("design")]],  # noqa: UP007
    Discriminator(_pi_tag),
]


class FeedforwardSpec(Block):
    """Inversion-free feedforward (eq. 3.4): integral gain ``K``, internal ``substeps`` per
    sample, and the model of the hysteresis it regulates."""

    K: PosFloat = 1e6
    substeps: Annotated[int, Field(ge=1, le=1000)] = 1
    model: ModelSpec | None = None


class ControllerSpec(Block):
    """Controller: ``mode`` (feedback | feedforward | both), the PI and the feedforward."""

    mode: Literal["feedback", "feedforward", "both"] = "both"
    pi: PISpec = Field(default_factory=PIDesign)
    feedforward: FeedforwardSpec = Field(default_factory=FeedforwardSpec)


Window = Pair


# --------------------------------------------------------------------------- experiments
class ExperimentBase(Block):
    """Keys every experiment spec has."""

    schema_version: Literal[1] = SCHEMA_VERSION
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
    description: str = ""
    seed: Annotated[int, Field(ge=0)] = 0
    sim: SimSpec
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] | None = None


class HysteresisExperiment(ExperimentBase):
    """Open-loop response of a hysteresis model to an input signal (thesis section 2.3)."""

    kind: Literal["hysteresis"]
    model: ModelSpec
    input: SignalSpec


def _default_plant() -> PlantSpec:
    return PlantSpec(hysteresis=PiecewiseSpec())


class TrackingExperiment(ExperimentBase):
    """Closed-loop position control (thesis ch. 3 and 5): a reference in metres, a plant
    (default: the actuator's staircase hysteresis + normalised G + 2 ms delay), the laser
    sensor, and a controller in mode feedback, feedforward or both.

    ``window: [t0, t1]`` (s) is where MSE, RMSE and the maximum error are taken (default:
    the whole run); energy is always over the whole run. ``controller.feedforward.model``
    left out means the plant's own hysteresis model (the thesis's sections 5.2-5.3).
    """

    kind: Literal["tracking"]
    plant: PlantSpec = Field(default_factory=_default_plant)
    sensor: SensorSpec = Field(default_factory=SensorSpec)
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    reference: SignalSpec
    window: Window | None = None

    @model_validator(mode="after")
    def _check(self) -> TrackingExperiment:
        _check_pair(self.window, "window")
        if self.reference.units != "m":
            raise ValueError("reference.units: a tracking reference is a displacement, "
                             f"expected 'm', got {self.reference.units!r}")
        return self


class MeshSpec(Block):
    """A Preisach mesh of Appendix A.1: ``n`` (L = n(n+1)/2 relays), thresholds ``lo..hi`` (A)."""

    n: Annotated[int, Field(ge=1, le=2000)] = 35
    lo: float = 0.001
    hi: float = 4.99

    @model_validator(mode="after")
    def _range(self) -> MeshSpec:
        if not self.lo < self.hi:
            raise ValueError(f"lo, hi: expected lo < hi, got lo={self.lo}, hi={self.hi}")
        return self


class IdentifierSpec(Block):
    """How to identify: ``method`` (recursive: eqs. 4.1-4.6 online, through the sensor's
    filter when there is one; recursive_unfiltered: the thesis's filtered data against an
    unfiltered model; nnls: offline non-negative least squares; kp: offline KP fit), the
    mesh, and the estimator's settings (left out: the estimator's defaults). ``refine: M``
    (nnls): fit the mesh, then again with the mesh M times finer around the relays that
    carry more than ``refine_fraction`` (default 1 %) of the weight."""

    method: Literal["recursive", "recursive_unfiltered", "nnls", "kp"] = "recursive"
    label: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.+=-]{1,40}$")] | None = None
    mesh: MeshSpec = Field(default_factory=MeshSpec)
    initial_weight: NonNegFloat | None = None
    gain: PosFloat | None = None
    eps: PosFloat | None = None
    offset_gain: NonNegFloat | None = None
    step: Annotated[int, Field(ge=1)] | None = None
    refine: Annotated[int, Field(ge=1, le=64)] | None = None
    refine_fraction: Annotated[float, Field(ge=0, lt=1)] | None = None
    through_path: bool = True
    duration: PosFloat | None = None
    adaptive: bool = False


class IdentPlantSpec(Block):
    """What lies between the hysteresis and the sensor: ``dynamics`` (null: nothing)."""

    dynamics: DynamicsSpec | None = Field(default_factory=DynamicsSpec)


class ValidationSpec(Block):
    """The held-out validation input: its ``duration`` (s) and ``seed``."""

    duration: PosFloat = 20.0
    seed: Annotated[int, Field(ge=0)] = 12345


class ControlPhaseSpec(Block):
    """Control with the identified model as the feedforward (Table 5.1)."""

    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    reference: SignalSpec
    window: Window | None = None


class IdentificationExperiment(ExperimentBase):
    """Hysteresis identification (thesis ch. 4): a true ``model`` measured through
    ``plant.dynamics`` and the ``sensor``, excited by the concatenated ``excitation``
    segments (each ``sim.duration`` long unless the segment is shorter), identified by
    ``identifier``, validated on a held-out input; optionally followed by ``control``."""

    kind: Literal["identification"]
    model: ModelSpec
    plant: IdentPlantSpec = Field(default_factory=IdentPlantSpec)
    sensor: SensorSpec = Field(default_factory=SensorSpec)
    identifier: IdentifierSpec = Field(default_factory=IdentifierSpec)
    excitation: Annotated[list[SignalSpec], Field(min_length=1, max_length=64)]
    validation: ValidationSpec = Field(default_factory=ValidationSpec)
    control: ControlPhaseSpec | None = None


# Add new kinds here (and their functions to msmctl.experiments.EXPERIMENTS).
ExperimentSpec = Annotated[
    Union[HysteresisExperiment, TrackingExperiment, IdentificationExperiment],  # noqa: UP007
    Field(discriminator="kind"),
]
_SPEC_ADAPTER: TypeAdapter = TypeAdapter(ExperimentSpec)


# --------------------------------------------------------------------------- loading
def configs_dir() -> Path:
    """The shared blocks' directory: ``$MSMCTL_CONFIGS`` or the repository's ``configs/``."""
    env = os.environ.get("MSMCTL_CONFIGS")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "configs"


def _read_yaml(path: Path, shown: str) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SpecError(f"cannot read file: {reason}", file=shown) from None
    return parse_yaml(text, shown)


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats: ``1e6`` and ``1.0e6`` are numbers.

    YAML 1.1 (PyYAML's default) wants a sign in the exponent and reads ``1.0e6`` as a
    string, which would leave strings in grid parameters and run-file attributes.
    """


_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:float"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_FLOAT_12 = re.compile(r"""^(?:
    [-+]?(?:[0-9][0-9_]*)?\.[0-9_]*(?:[eE][-+]?[0-9]+)?
  | [-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
  | [-+]?\.(?:inf|Inf|INF)
  | \.(?:nan|NaN|NAN))$""", re.X)
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


def load_yaml(text: str) -> Any:
    """Parse YAML text with :class:`_Loader` (safe, YAML 1.2 floats)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


def parse_yaml(text: str, shown: str) -> Any:
    """Parse YAML text; a syntax error becomes a :class:`SpecError` with line and column."""
    try:
        return load_yaml(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else None
        what = exc.problem or exc.context or "invalid YAML"
        raise SpecError(f"YAML syntax error: {what}", file=shown, key=where) from None
    except yaml.YAMLError as exc:
        raise SpecError(f"YAML error: {exc}", file=shown) from None


def _find_include(name: Any, base_dir: Path, shown: str, key: str) -> Path:
    if not isinstance(name, str) or not name:
        raise SpecError("expected a file name (or a list of file names)", file=shown, key=key)
    for root in (base_dir, configs_dir()):
        candidate = (root / name).resolve()
        if candidate.is_file():
            return candidate
    raise SpecError(f"included file {name!r} not found next to the spec or in "
                    f"{configs_dir()}", file=shown, key=key)


def deep_merge(base: Any, over: Any) -> Any:
    """Merge mapping ``over`` into ``base`` recursively (``over`` wins); new objects."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = deep_merge(base[k], v) if k in base else v
        return out
    return over


def compose(data: Any, base_dir: Path, shown: str, key: str = "", _stack: tuple = ()) -> Any:
    """Resolve every ``include:`` in ``data`` (see the module docstring)."""
    if isinstance(data, list):
        return [compose(v, base_dir, shown, _join(key, i), _stack) for i, v in enumerate(data)]
    if not isinstance(data, dict):
        return data
    own = {k: compose(v, base_dir, shown, _join(key, k), _stack)
           for k, v in data.items() if k != "include"}
    if "include" not in data:
        return own
    names = data["include"]
    names = names if isinstance(names, list) else [names]
    merged: dict = {}
    inc_key = _join(key, "include")
    for name in names:
        path = _find_include(name, base_dir, shown, inc_key)
        if path in _stack:
            raise SpecError(f"include cycle through {path.name}", file=shown, key=inc_key)
        block = _read_yaml(path, str(path))
        if not isinstance(block, dict):
            raise SpecError("expected a mapping in an included file", file=str(path))
        block = compose(block, path.parent, str(path), "", (*_stack, path))
        merged = deep_merge(merged, block)
    return deep_merge(merged, own)


def _join(key: str, part: Any) -> str:
    return f"{key}.{part}" if key else str(part)


def set_path(data: dict, path: str, value: Any, shown: str, origin: str) -> None:
    """Set the dotted ``path`` in ``data`` (list items by index), creating mappings on the
    way; the key's existence is checked later, by validation."""
    parts = path.split(".")
    if not path or any(not p for p in parts):
        raise SpecError(f"{origin}: expected a dotted key path like sim.fs", file=shown,
                        key=path or "<empty>")
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        here = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise SpecError(f"{origin}: expected a list index below {len(node)}",
                                file=shown, key=here)
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                if node.get(part) is None:
                    node[part] = {}
                node = node[part]
        else:
            prev = ".".join(parts[:i])
            raise SpecError(f"{origin}: {prev} holds {type(node).__name__}, not a mapping",
                            file=shown, key=here)


def parse_override(text: str, shown: str) -> tuple[str, Any]:
    """Split ``key.path=value`` and parse the value as YAML."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SpecError(f"--set {text!r}: expected key.path=value", file=shown)
    try:
        value = load_yaml(raw) if raw.strip() else None
    except yaml.YAMLError:
        raise SpecError(f"--set: cannot parse the value {raw!r} as YAML", file=shown,
                        key=key) from None
    return key, value


# --------------------------------------------------------------------------- validation
@dataclass
class RunConfig:
    """One fully resolved run: the validated spec (without ``grid``), its grid point."""

    spec: Any
    params: dict[str, Any] = field(default_factory=dict)
    label: str = "run"

    @property
    def resolved(self) -> dict:
        """The resolved spec as plain JSON-compatible data (aliases, no grid)."""
        return self.spec.model_dump(mode="json", by_alias=True, exclude={"grid"})

    @property
    def config_hash(self) -> str:
        """sha256 of the canonical JSON of :attr:`resolved`."""
        return config_hash(self.resolved)

    @property
    def yaml_text(self) -> str:
        """The resolved spec as YAML (what run files store)."""
        return yaml.safe_dump(self.resolved, sort_keys=False, allow_unicode=True)


def config_hash(resolved: dict) -> str:
    """Stable hash of a resolved config: sha256 of JSON with sorted keys, no spaces."""
    text = json.dumps(resolved, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


_MESSAGES = {
    "missing": "required key is missing",
    "extra_forbidden": "unknown key",
    "finite_number": "expected a finite number",
}


def _error_path(loc: Sequence[Any], data: Any) -> str:
    """Dotted key path of a pydantic error location, without union member tags."""
    parts: list[str] = []
    node = data
    for i, item in enumerate(loc):
        more = i < len(loc) - 1
        if isinstance(node, dict):
            if item in (node.get("type"), node.get("kind")) and item not in node:
                continue  # a discriminated union's tag
            if item in node and not (item == "from" and more):
                parts.append(str(item))
                node = node[item]
                continue
            if item in ("gains", "design", "from") and more:
                continue
        elif isinstance(node, list) and isinstance(item, int) and item < len(node):
            parts.append(str(item))
            node = node[item]
            continue
        elif isinstance(item, str) and i > 0 and not isinstance(node, dict | list):
            continue  # a plain union's member name after a scalar
        parts.append(str(item))
        node = None
    return ".".join(parts)


_EXPECTED = {
    "int_parsing": "expected an integer", "int_type": "expected an integer",
    "int_from_float": "expected an integer", "float_parsing": "expected a number",
    "float_type": "expected a number", "string_type": "expected a string",
    "bool_parsing": "expected true or false", "bool_type": "expected true or false",
    "list_type": "expected a list", "tuple_type": "expected a list",
    "dict_type": "expected a mapping", "model_type": "expected a mapping",
    "model_attributes_type": "expected a mapping",
}
_BOUNDS = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="),
           "less_than": ("lt", "<"), "less_than_equal": ("le", "<=")}


def _describe(err: dict) -> str:
    kind = err["type"]
    ctx = err.get("ctx") or {}
    if kind == "missing" and err["loc"] and isinstance(err["loc"][-1], int):
        msg = "expected a list of two numbers [low, high]"
    elif kind in _MESSAGES:
        msg = _MESSAGES[kind]
    elif kind in _EXPECTED:
        msg = _EXPECTED[kind]
    elif kind in _BOUNDS:
        key, op = _BOUNDS[kind]
        msg = f"expected a number {op} {ctx.get(key)}"
    elif kind == "string_pattern_mismatch":
        msg = f"expected a string matching {ctx.get('pattern')}"
    elif kind == "literal_error":
        msg = f"expected {ctx.get('expected', 'one of the allowed values')}"
    elif kind in ("too_short", "too_long"):
        msg = err["msg"].replace("List should have", "expected")
        msg = msg.replace("Tuple should have", "expected").split(" after validation")[0]
    elif kind == "union_tag_not_found":
        msg = f"expected a {ctx.get('discriminator', 'type')} key"
    else:
        msg = err["msg"]
        for prefix in ("Value error, ", "Assertion failed, "):
            if msg.startswith(prefix):
                msg = msg[len(prefix):]
        if msg.startswith("Input should be "):
            msg = "expected " + msg[len("Input should be "):]
    if kind not in ("missing", "extra_forbidden", "value_error", "union_tag_not_found") and \
            "input" in err and not isinstance(err["input"], dict | list):
        msg += f" (got {err['input']!r})"
    return msg


def _union_first(errors: list[dict]) -> list[dict]:
    """Prefer errors that are not the noise of trying every member of a plain union."""
    return sorted(errors, key=lambda e: (e["type"] in ("float_type", "int_type", "none_required",
                                                       "string_type", "list_type",
                                                       "literal_error", "dict_type"),
                                         len(e["loc"])))


def validate_spec(data: Any, shown: str, *, origin: dict[str, str] | None = None) -> Any:
    """Validate composed spec data; the first error becomes a one-line :class:`SpecError`.

    ``origin`` maps key paths set by ``--set`` or ``grid`` to a note appended to errors
    located at or below them.
    """
    if not isinstance(data, dict):
        raise SpecError(f"expected a mapping of keys at the top level, got "
                        f"{type(data).__name__}", file=shown)
    try:
        return _SPEC_ADAPTER.validate_python(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        err = _union_first(errors)[0]
        path = _error_path(err["loc"], data)
        msg = _describe(err)
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            ctx = err.get("ctx") or {}
            disc = str(ctx.get("discriminator", "")).strip("'")
            if disc.startswith("_model_tag"):
                disc = "type"
                if err["type"] == "union_tag_not_found":
                    msg = "expected a type key (preisach, piecewise, kp) or a from key"
            elif disc.startswith("_"):
                disc = ""
            if disc:
                path = _join(path, disc)
            if "expected_tags" in ctx:
                msg = f"expected one of {ctx['expected_tags']}"
                if "tag" in ctx:
                    msg += f" (got {ctx['tag']!r})"
        for key, note in (origin or {}).items():
            if path == key or path.startswith(key + "."):
                msg += f" ({note})"
                break
        if len(errors) > 1:
            msg += f" [and {len(errors) - 1} more error{'s' if len(errors) > 2 else ''}]"
        raise SpecError(msg, file=shown, key=path or None) from None


def _label_value(value: Any) -> str:
    if isinstance(value, list):  # e.g. a list of excitation segments
        return "+".join(_label_value(v) for v in value) or "none"
    if isinstance(value, dict):
        return str(value.get("label") or value.get("type") or value.get("kind")
                   or value.get("method") or "block")
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def grid_label(params: dict[str, Any]) -> str:
    """Short file-name-safe label of a grid point, e.g. ``n=20_fs=2000``."""
    if not params:
        return "run"
    text = "_".join(f"{k.split('.')[-1]}={_label_value(v)}" for k, v in params.items())
    text = re.sub(r"[^A-Za-z0-9_.+=-]", "-", text)
    return text[:80]


def load_runs(path: str | os.PathLike, sets: Iterable[str] = ()) -> list[RunConfig]:
    """Load, compose, override, expand and validate a spec file into its runs.

    Parameters
    ----------
    path : path-like
        The YAML spec.
    sets : iterable of str
        ``key.path=value`` overrides (values parsed as YAML), applied before validation.

    Returns
    -------
    list of RunConfig
        One per grid point (one if the spec has no grid), all validated.

    Raises
    ------
    SpecError
        For any bad input, naming the file, the key path and what was expected.
    """
    path = Path(path)
    shown = str(path)
    data = _read_yaml(path, shown)
    if data is None:
        raise SpecError("the file is empty; expected a mapping of keys", file=shown)
    if not isinstance(data, dict):
        raise SpecError(f"expected a mapping of keys at the top level, got "
                        f"{type(data).__name__}", file=shown)
    data = compose(data, path.resolve().parent, shown)
    return expand(data, shown, sets)


def load_runs_from_text(text: str, shown: str = "<config>", sets: Iterable[str] = (),
                        base_dir: str | os.PathLike = ".") -> list[RunConfig]:
    """Like :func:`load_runs`, for YAML text (e.g. the ``config`` stored in a run file)."""
    data = parse_yaml(text, shown)
    if not isinstance(data, dict):
        raise SpecError("expected a mapping of keys at the top level", file=shown)
    return expand(compose(data, Path(base_dir), shown), shown, sets)


def expand(data: dict, shown: str, sets: Iterable[str] = ()) -> list[RunConfig]:
    """Apply overrides, expand the grid and validate every point (see :func:`load_runs`)."""
    data = json.loads(json.dumps(data, default=str))  # a private deep copy of plain data
    origin: dict[str, str] = {}
    for text in sets:
        key, value = parse_override(text, shown)
        set_path(data, key, value, shown, "--set")
        origin[key] = f"set by --set {key}"
    grid = data.pop("grid", None)
    if grid is None:
        grid = {}
    if not isinstance(grid, dict):
        raise SpecError("expected a mapping of dotted keys to lists of values", file=shown,
                        key="grid")
    # a --set of a grid axis fixes that key: the axis is dropped, the set value stays
    for key in origin:
        grid.pop(key, None)
    keys = list(grid)
    for key in keys:
        if key in ("grid", "kind", "schema_version") or key.startswith("grid."):
            raise SpecError("this key cannot be a grid axis", file=shown, key=f"grid.{key}")
        values = grid[key]
        if not isinstance(values, list) or not values:
            raise SpecError("expected a non-empty list of values", file=shown,
                            key=f"grid.{key}")
    points = list(itertools.product(*(grid[k] for k in keys))) if keys else [()]
    if len(points) > 100_000:
        raise SpecError(f"the grid has {len(points)} points; expected at most 100000",
                        file=shown, key="grid")
    runs = []
    for point in points:
        params = dict(zip(keys, point, strict=True))
        item = json.loads(json.dumps(data))
        notes = dict(origin)
        for key, value in params.items():
            set_path(item, key, json.loads(json.dumps(value)), shown, f"grid key {key}")
            notes[key] = f"grid key {key}={_label_value(value)}"
        spec = validate_spec(item, shown, origin=notes)
        runs.append(RunConfig(spec=spec, params=params, label=grid_label(params)))
    return runs
