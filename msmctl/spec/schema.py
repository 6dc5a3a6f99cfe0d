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
:data:`ExperimentSpec`; the kind's function goes into ``msmctl.runner.execute.EXPERIMENTS``.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, Discriminator, Field, Tag, TypeAdapter, model_validator

from msmctl import thesis
from msmctl.spec.blocks import Block, NonNegFloat, Pair, PosFloat, Seed
from msmctl.spec.identifier import IdentifierSpec, RecursiveSpec

SCHEMA_VERSION = 1
#: the largest number of samples one run may have (a guard against typos like fs: 2e9)
MAX_SAMPLES = 200_000_000
#: laser repeatability at 2 kHz (thesis Table 3.2), the ``noise_std: laser`` preset, in m
LASER_NOISE_STD = thesis.LASER_NOISE_STD_M
#: the actuator's current range (A), the default clip range and current limits
CURRENT_RANGE = thesis.RATED_CURRENT_A


#: what a signal's numbers may mean: a current, a displacement or a plain number
UNITS = ("A", "m", "1")


def _check_window(window: Pair | None, t0: float, t1: float, name: str) -> None:
    """A window must lie inside the part of the run it measures."""
    if window is not None and not (t0 - 1e-9 <= window[0] and window[1] <= t1 + 1e-9):
        raise ValueError(
            f"{name}: expected a window inside the run's [{t0:g}, {t1:g}] s, got {list(window)}"
        )


def _check_delay(delay: float, fs: float, name: str) -> None:
    """The delay line holds whole samples: refuse a delay that is not one."""
    samples = delay * fs
    if abs(samples - round(samples)) > 1e-6:
        raise ValueError(
            f"{name}: expected a whole number of samples at sim.fs = {fs:g} Hz "
            f"(a multiple of {1 / fs:g} s), got {delay:g} s = {samples:g} "
            f"samples"
        )


def _check_pair(pair: Pair | None, name: str) -> None:
    if pair is not None and not pair[0] < pair[1]:
        raise ValueError(f"{name}: expected [low, high] with low < high, got {list(pair)}")


# --------------------------------------------------------------------------- simulation
class SimSpec(Block):
    """Sampling: ``fs`` (Hz, default the thesis's 2 kHz) and ``duration`` (s)."""

    fs: PosFloat = thesis.FS_HZ
    duration: PosFloat

    @model_validator(mode="after")
    def _size(self) -> SimSpec:
        if self.duration * self.fs < 1.0 - 1e-9:  # not one whole sample period
            raise ValueError(
                f"duration: expected at least one sampling period (1/fs = {1 / self.fs:.3g} "
                f"s), got {self.duration:.3g} s"
            )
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
    seed: Seed | None = None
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
                raise ValueError(
                    f"an explicit relay set needs alpha, beta and weights; "
                    f"missing {', '.join(missing)}"
                )
            if not len(self.alpha) == len(self.beta) == len(self.weights) >= 1:
                raise ValueError(
                    "alpha, beta and weights: expected non-empty lists of equal length"
                )
            if any(b > a for a, b in zip(self.alpha, self.beta, strict=True)):
                raise ValueError("beta: expected beta <= alpha for every relay")
        else:
            if not self.lo < self.hi:
                raise ValueError(f"lo, hi: expected lo < hi, got lo={self.lo}, hi={self.hi}")
            if isinstance(self.density, list) and len(self.density) != self.n_relays:
                raise ValueError(
                    f"density: expected {self.n_relays} weights for n={self.n}, "
                    f"got {len(self.density)}"
                )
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
            raise ValueError(
                "alpha, beta, weights, widths: expected non-empty lists of equal length"
            )
        if any(b > a for a, b in zip(self.alpha, self.beta, strict=True)):
            raise ValueError("beta: expected beta <= alpha for every operator")
        return self


class StoredModelSpec(Block):
    """A model stored in a run file's ``model`` group: ``{from: path/to/run.h5}``.

    The path is relative to the spec's own directory; composition makes it absolute and
    adds ``sha256``, the file's content hash, so the run's config hash covers the model
    itself and a stored config names exactly the model it ran with.
    """

    from_: str = Field(alias="from", min_length=1)
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")] | None = None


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

    units: Literal["A", "m", "1"] = "A"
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
    seed: Seed | None = None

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
    seed: Seed | None = None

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

    num: Annotated[list[float], Field(min_length=1, max_length=3)] = list(thesis.ACTUATOR_NUM)
    den: Annotated[list[float], Field(min_length=1, max_length=3)] = list(thesis.ACTUATOR_DEN)
    delay: NonNegFloat = thesis.ACTUATOR_DELAY_S
    normalise: bool | None = None

    @model_validator(mode="after")
    def _proper(self) -> DynamicsSpec:
        if len(self.num) > len(self.den):
            raise ValueError(
                "num: improper transfer function (more numerator coefficients than denominator)"
            )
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
    filter_hz: PosFloat | None = thesis.SENSOR_FILTER_HZ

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

    bandwidth: PosFloat = thesis.PI_BANDWIDTH_RAD_S
    phase_margin_deg: Annotated[float, Field(gt=0, lt=180)] = thesis.PI_PHASE_MARGIN_DEG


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
    """Controller: ``mode`` (feedback | feedforward | both), the PI and the feedforward.

    ``allow_unstable: true`` runs a PI whose closed loop has negative margins (refused
    otherwise, with the margins in the message); the run records the flag.
    """

    mode: Literal["feedback", "feedforward", "both"] = "both"
    pi: PISpec = Field(default_factory=PIDesign)
    feedforward: FeedforwardSpec = Field(default_factory=FeedforwardSpec)
    allow_unstable: bool = False

    _LATER_KEYS = ("allow_unstable",)


Window = Pair


# --------------------------------------------------------------------------- experiments
class HardwareSpec(Block):
    """What only the hardware backend uses: ``settle_s``, the time (s) the coil rests at
    0 A between two runs of a sweep on the target (the actuator's state relaxes; default
    1 s). The simulation backend ignores it."""

    settle_s: Annotated[float, Field(ge=0, le=3600)] = 1.0


class ExperimentBase(Block):
    """Keys every experiment spec has; ``hardware`` (:class:`HardwareSpec`) only matters on
    the hardware backend."""

    schema_version: Literal[1] = SCHEMA_VERSION
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
    description: str = ""
    seed: Seed = 0
    sim: SimSpec
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] | None = None
    hardware: HardwareSpec = Field(default_factory=HardwareSpec)

    _LATER_KEYS = ("hardware",)


class HysteresisExperiment(ExperimentBase):
    """Open-loop response of a hysteresis model to an input signal (thesis section 2.3).

    With a recorded ``measurement`` (``{from: FILE, t, u, y}``) the loop is the file's: it
    is read and checked, not simulated, and ``model`` and ``input`` may be left out.
    """

    kind: Literal["hysteresis"]
    model: ModelSpec | None = None
    input: SignalSpec | None = None
    measurement: RecordedSpec | None = None

    # model and input are required without a measurement (the validator says so); left
    # out, they stay out of the dump
    _LATER_KEYS = ("measurement", "model", "input")

    @model_validator(mode="after")
    def _check_sources(self) -> HysteresisExperiment:
        if self.measurement is None:
            for key in ("model", "input"):
                if getattr(self, key) is None:
                    raise ValueError(
                        f"{key}: required key is missing (or give a recorded "
                        f"measurement: {{from: FILE}})"
                    )
        return self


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
    allow_beyond_stroke: bool = False
    measurement: TrackingRecordedSpec | None = None

    _LATER_KEYS = ("allow_beyond_stroke", "measurement")

    @model_validator(mode="after")
    def _check(self) -> TrackingExperiment:
        _check_pair(self.window, "window")
        if self.reference.units != "m":
            raise ValueError(
                "reference.units: a tracking reference is a displacement, "
                f"expected 'm', got {self.reference.units!r}"
            )
        _check_window(self.window, 0.0, self.sim.duration, "window")
        _check_delay(self.plant.dynamics.delay, self.sim.fs, "plant.dynamics.delay")
        return self


class IdentPlantSpec(Block):
    """What lies between the hysteresis and the sensor: ``dynamics`` (null: nothing), and
    the coil's ``current_limits`` (A): the excitation is clamped to them on either backend
    (on hardware the host clamps every command; they must lie within the rated range)."""

    dynamics: DynamicsSpec | None = Field(default_factory=DynamicsSpec)
    current_limits: Pair = CURRENT_RANGE

    _LATER_KEYS = ("current_limits",)

    @model_validator(mode="after")
    def _limits(self) -> IdentPlantSpec:
        _check_pair(self.current_limits, "plant.current_limits")
        return self


#: a column (CSV header name) or dataset (HDF5 path) name in a recorded measurement file
ColumnName = Annotated[str, Field(min_length=1, max_length=200)]


class RecordedSpec(Block):
    """A measurement recorded elsewhere: ``{from: FILE, t, u, y}``.

    ``FILE`` is an msmctl run file (a ``hysteresis`` or ``identification`` run, either
    backend; ``t``/``u``/``y`` name its signals), or a CSV file (a header row naming the
    columns) or HDF5 file (datasets) holding time (s), coil current (A) and position (m).
    ``t``, ``u``, ``y`` are the column names (default ``t``, ``u``, ``y``). The position is
    the measurement as it reached the logger: ``plant.dynamics`` and ``sensor.filter_hz``
    describe the path it went through. Relative paths are relative to the spec's
    directory; composition makes them absolute and adds the file's ``sha256``.
    """

    from_: str = Field(alias="from", min_length=1)
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")] | None = None
    t: ColumnName = "t"
    u: ColumnName = "u"
    y: ColumnName = "y"


class TrackingRecordedSpec(RecordedSpec):
    """A tracking run recorded elsewhere: :class:`RecordedSpec` plus the reference ``r``
    (m, default ``r``) and, optionally, the feedforward and feedback shares ``u_ff``,
    ``u_fb`` (A). ``y`` is the position the error ``r - y`` is taken on. The run is not
    simulated: its metrics come from the file, with the spec's ``window``."""

    r: ColumnName = "r"
    u_ff: ColumnName | None = None
    u_fb: ColumnName | None = None


class ValidationSpec(Block):
    """The held-out validation: in simulation an input of ``duration`` (s) drawn with
    ``seed``; with a recorded ``measurement``, the measurement's last ``duration`` s, or a
    second recorded file ``from`` with columns ``t``, ``u``, ``y`` (as
    :class:`RecordedSpec`)."""

    duration: PosFloat = 20.0
    seed: Seed = 12345
    from_: str | None = Field(default=None, alias="from", min_length=1)
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")] | None = None
    t: ColumnName = "t"
    u: ColumnName = "u"
    y: ColumnName = "y"

    _LATER_KEYS = ("from_", "sha256", "t", "u", "y")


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
    model: ModelSpec | None = None
    plant: IdentPlantSpec = Field(default_factory=IdentPlantSpec)
    sensor: SensorSpec = Field(default_factory=SensorSpec)
    identifier: IdentifierSpec = Field(default_factory=RecursiveSpec)
    excitation: Annotated[list[SignalSpec], Field(min_length=1, max_length=64)] | None = None
    validation: ValidationSpec = Field(default_factory=ValidationSpec)
    control: ControlPhaseSpec | None = None
    measurement: RecordedSpec | None = None

    # model and excitation are required without a measurement (the validator says so);
    # left out, they stay out of the dump
    _LATER_KEYS = ("measurement", "model", "excitation")

    @model_validator(mode="after")
    def _check(self) -> IdentificationExperiment:
        self._check_sources()
        if self.plant.dynamics is not None:
            _check_delay(self.plant.dynamics.delay, self.sim.fs, "plant.dynamics.delay")
        if self.control is not None:
            ident = self.identifier.duration
            if ident is None:
                raise ValueError(
                    "identifier.duration: a control phase needs the "
                    "identification phase's length (s)"
                )
            if ident >= self.sim.duration:
                raise ValueError(
                    f"identifier.duration: expected < sim.duration "
                    f"({self.sim.duration:g} s), got {ident:g}"
                )
            _check_pair(self.control.window, "control.window")
            _check_window(self.control.window, ident, self.sim.duration, "control.window")
            if self.control.reference.units != "m":
                raise ValueError(
                    "control.reference.units: a tracking reference is a "
                    f"displacement, expected 'm', got "
                    f"{self.control.reference.units!r}"
                )
        if (
            getattr(self.identifier, "eps", None) is not None
            and self.plant.dynamics is None
            and self.sensor.filter_hz is None
        ):
            raise ValueError(
                "identifier.eps: regularises the identifier through a path; "
                "expected plant.dynamics or sensor.filter_hz (or no eps)"
            )
        return self

    def _check_sources(self) -> None:
        """A simulated run needs ``model`` and ``excitation``; a recorded ``measurement``
        replaces both (and cannot be followed by a simulated control phase)."""
        if self.measurement is None:
            for key in ("model", "excitation"):
                if getattr(self, key) is None:
                    raise ValueError(
                        f"{key}: required key is missing (or give a recorded "
                        f"measurement: {{from: FILE}})"
                    )
            if self.validation.from_ is not None:
                raise ValueError(
                    "validation.from: a recorded validation needs a recorded "
                    "measurement (measurement: {from: FILE}); a simulated "
                    "run validates against its true model"
                )
            return
        for key in ("model", "excitation", "control"):
            if getattr(self, key) is not None:
                raise ValueError(
                    f"{key}: not with a recorded measurement (measurement.from "
                    f"holds the data; there is no simulated plant)"
                )


# Add new kinds here (and their functions to msmctl.runner.execute.EXPERIMENTS).
ExperimentSpec = Annotated[
    Union[HysteresisExperiment, TrackingExperiment, IdentificationExperiment],  # noqa: UP007
    Field(discriminator="kind"),
]
SPEC_ADAPTER: TypeAdapter = TypeAdapter(ExperimentSpec)
