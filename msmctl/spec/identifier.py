"""Identifier specs: one class per ``method``, each owning its settings and building its
estimator.

:data:`IdentifierSpec` is a discriminated union on ``method`` (left out: ``recursive``).
A method refuses a setting it does not take (pydantic's ``extra="forbid"``), so every
setting a spec gives is used. ``build(path, fs)`` returns the method's estimator from
:mod:`msmctl.identification`, unfitted; every estimator has ``fit(u, y, progress)``,
``partial_fit(u, y)`` and ``to_model()``.

Run identity: every identifier dumps the same layout (:data:`LAYOUT`): the keys of the one
identifier spec that served every method before this split, with its defaults where a
method has no such setting, so the config hash of an existing spec is unchanged. A stored
config therefore holds, e.g., ``gain: null`` under ``method: nnls``; such a key at its
layout default is accepted on input and means nothing.

Adding a method: write its class (``method: Literal["name"]``, its settings, ``build``),
add it to :data:`IdentifierSpec`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Union

from pydantic import Discriminator, Field, Tag, model_serializer, model_validator

from msmctl.spec.blocks import Block, NonNegFloat, PosFloat, omit_later_keys

if TYPE_CHECKING:  # the estimators import numba: only when an identifier is built
    from msmctl.identification.path import LinearPath

#: a label of a run or identifier, used in run file names
Label = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.+=-]{1,40}$")]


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

    def thresholds(self) -> tuple[Any, Any]:
        """The relays' ``(alpha, beta)`` thresholds (A)."""
        from msmctl.blocks.hysteresis.preisach import grid_thresholds

        return grid_thresholds(int(self.n), float(self.lo), float(self.hi))


#: the dumped layout of every identifier (run identity): key -> value where a method has
#: no such setting, in the order the keys are dumped
LAYOUT: dict[str, Any] = {
    "method": None,
    "label": None,
    "mesh": None,
    "initial_weight": None,
    "gain": None,
    "eps": None,
    "offset_gain": None,
    "step": None,
    "refine": None,
    "refine_fraction": None,
    "through_path": True,
    "duration": None,
    "adaptive": False,
}


def _layout_default(key: str) -> Any:
    return MeshSpec().model_dump() if key == "mesh" else LAYOUT[key]


def _is_layout_default(key: str, value: Any) -> bool:
    if key == "mesh":
        try:
            return MeshSpec.model_validate(value) == MeshSpec()
        except ValueError:
            return False
    return value is LAYOUT[key]  # None, True or False


class IdentifierBase(Block):
    """Settings every method has: ``label`` (in run file names) and ``duration``, the
    identification phase's length (s) when a ``control`` phase follows."""

    method: str
    label: Label | None = None
    duration: PosFloat | None = None

    #: the estimator settings the method passes on when they are set (spec key ->
    #: estimator keyword)
    _SETTINGS: ClassVar[dict[str, str]] = {}

    @model_validator(mode="before")
    @classmethod
    def _drop_layout_defaults(cls, data: Any) -> Any:
        """A layout key the method does not have, at its layout default, is dropped: it
        is what a stored config of this method holds (see the module docstring)."""
        if isinstance(data, dict):
            own = cls.model_fields
            data = {
                k: v
                for k, v in data.items()
                if k in own or k not in LAYOUT or not _is_layout_default(k, v)
            }
        return data

    @model_serializer(mode="wrap")
    def _dump_in_layout(self, handler: Any) -> dict[str, Any]:
        data = omit_later_keys(self, handler(self))
        out = {k: data.pop(k) if k in data else _layout_default(k) for k in LAYOUT}
        out.update(data)
        return out

    def _options(self) -> dict[str, Any]:
        """The estimator keywords of the settings that are set (others: its defaults)."""
        return {
            kw: getattr(self, key)
            for key, kw in self._SETTINGS.items()
            if getattr(self, key) is not None
        }

    def build(self, path: LinearPath | None, fs: float, *, true_weights: Any = None) -> Any:
        """The method's estimator, unfitted.

        Parameters
        ----------
        path : LinearPath or None
            What lies between the hysteresis and the measurement
            (:func:`msmctl.build.make_path`; None: nothing).
        fs : float
            Sampling rate (Hz), for settings given in seconds.
        true_weights : numpy.ndarray, optional
            Known weights on the mesh (simulation): online estimators record their weight
            error against them.

        Returns
        -------
        estimator
            With ``fit(u, y, progress=None)``, ``partial_fit(u, y)`` and ``to_model()``.
        """
        raise NotImplementedError  # pragma: no cover (every method defines it)


class _MeshMixin(Block):
    mesh: MeshSpec = Field(default_factory=MeshSpec)


class RecursiveSpec(IdentifierBase, _MeshMixin):
    """``recursive``: eqs. 4.1-4.6 online (:class:`RecursivePreisachIdentifier`), or
    through the known path when there is one (plant dynamics or a sensor filter:
    :class:`FilteredPreisachIdentifier`, whose NLMS step is regularised by ``eps``).
    ``adaptive: true`` keeps it identifying during a control phase (plain identifier only).
    """

    method: Literal["recursive"] = "recursive"
    initial_weight: NonNegFloat | None = None
    gain: PosFloat | None = None
    eps: PosFloat | None = None
    offset_gain: NonNegFloat | None = None
    adaptive: bool = False

    _SETTINGS = {"initial_weight": "initial_weight", "gain": "gain", "offset_gain": "offset_gain"}

    def build(self, path: LinearPath | None, fs: float, *, true_weights: Any = None) -> Any:
        from msmctl.identification import (
            FilteredPreisachIdentifier,
            RecursivePreisachIdentifier,
        )

        alpha, beta = self.mesh.thresholds()
        opts = self._options()
        if path is None:
            return RecursivePreisachIdentifier(alpha, beta, true_weights=true_weights, **opts)
        if self.eps is not None:
            opts["eps"] = self.eps
        return FilteredPreisachIdentifier(alpha, beta, path, true_weights=true_weights, **opts)


class RecursiveUnfilteredSpec(IdentifierBase, _MeshMixin):
    """``recursive_unfiltered``: the thesis's approach (section 4.3), the plain recursive
    identifier on the filtered data, kept for comparison."""

    method: Literal["recursive_unfiltered"] = "recursive_unfiltered"
    initial_weight: NonNegFloat | None = None
    gain: PosFloat | None = None
    offset_gain: NonNegFloat | None = None

    _SETTINGS = RecursiveSpec._SETTINGS

    def build(self, path: LinearPath | None, fs: float, *, true_weights: Any = None) -> Any:
        from msmctl.identification import RecursivePreisachIdentifier

        alpha, beta = self.mesh.thresholds()
        return RecursivePreisachIdentifier(
            alpha, beta, true_weights=true_weights, **self._options()
        )


class NNLSSpec(IdentifierBase, _MeshMixin):
    """``nnls``: offline non-negative least squares (:class:`PreisachNNLS`) on every
    ``step``-th sample (default 10), through the path unless ``through_path: false``.
    ``refine: M``: fit the mesh, then again with the mesh M times finer around the relays
    that carry more than ``refine_fraction`` (default 1 %) of the weight
    (:class:`RefinedPreisachNNLS`)."""

    method: Literal["nnls"] = "nnls"
    step: Annotated[int, Field(ge=1)] | None = None
    refine: Annotated[int, Field(ge=1, le=64)] | None = None
    refine_fraction: Annotated[float, Field(ge=0, lt=1)] | None = None
    through_path: bool = True

    @model_validator(mode="after")
    def _fraction_needs_refine(self) -> NNLSSpec:
        if self.refine_fraction is not None and self.refine is None:
            raise ValueError("refine_fraction: only with refine (the mesh's subdivisions)")
        return self

    def build(self, path: LinearPath | None, fs: float, *, true_weights: Any = None) -> Any:
        from msmctl.identification import PreisachNNLS, RefinedPreisachNNLS

        alpha, beta = self.mesh.thresholds()
        kw = {
            "path": path if self.through_path else None,
            "step": 10 if self.step is None else self.step,
            "skip": 0,
        }
        if not self.refine:
            return PreisachNNLS(alpha, beta, **kw)
        if self.refine_fraction is not None:
            kw["fraction"] = self.refine_fraction
        return RefinedPreisachNNLS(alpha, beta, subdivisions=int(self.refine), **kw)


class KPIdentifierSpec(IdentifierBase):
    """``kp``: offline fit of a Krasnosel'skii-Pokrovskii model (:class:`KPFit`, from the
    actuator's staircase) on every ``step``-th sample (default 10), through the path
    unless ``through_path: false``. It has no mesh."""

    method: Literal["kp"] = "kp"
    step: Annotated[int, Field(ge=1)] | None = None
    through_path: bool = True

    def build(self, path: LinearPath | None, fs: float, *, true_weights: Any = None) -> Any:
        from msmctl.identification import KPFit

        return KPFit(
            path=path if self.through_path else None, step=10 if self.step is None else self.step
        )


class RLSSpec(IdentifierBase, _MeshMixin):
    """``rls``: online recursive NNLS on the measurement's level through the path
    (:class:`RecursiveNNLSIdentifier`): ``step`` samples per row, ``cd_steps`` coordinate
    steps per sample, ``ridge`` (in rows), ``prefilter: sensor`` whitens the sensor noise
    in the rows, ``support_steps`` extra steps over the weighted relays; ``refine: M``
    refines the mesh online after ``refine_after`` s around the relays with more than
    ``refine_fraction`` of the weight.

    ``adaptive: true`` keeps it identifying during a control phase; the feedforward takes
    the learning weights at hand-over points every ``adapt_every`` s (default 1 s), with
    ``adapt_gate`` only where they predicted the rows since the last point better than the
    weights in use; with ``adapt_verify`` (a margin) a hand-over after which the tracking
    error grew by more than that fraction is taken back at the next point; a point's
    decision goes in use ``adapt_delay`` s after the point (default 0: on hardware the
    identifier then decides while the loop runs on)."""

    method: Literal["rls"] = "rls"
    initial_weight: NonNegFloat | None = None
    step: Annotated[int, Field(ge=1)] | None = None
    refine: Annotated[int, Field(ge=1, le=64)] | None = None
    refine_fraction: Annotated[float, Field(ge=0, lt=1)] | None = None
    adaptive: bool = False
    cd_steps: Annotated[int, Field(ge=0, le=1000)] | None = None
    ridge: NonNegFloat | None = None
    refine_after: PosFloat | None = None
    adapt_every: PosFloat | None = None
    adapt_gate: bool = True
    adapt_verify: NonNegFloat | None = None
    adapt_delay: NonNegFloat | None = None
    prefilter: Literal["sensor"] | None = None
    support_steps: Annotated[int, Field(ge=0, le=1000)] | None = None

    _LATER_KEYS = (
        "cd_steps",
        "ridge",
        "refine_after",
        "adapt_every",
        "adapt_gate",
        "adapt_verify",
        "prefilter",
        "support_steps",
        "adapt_delay",
    )
    _SETTINGS = {
        "initial_weight": "initial_weight",
        "step": "step",
        "refine": "refine",
        "refine_fraction": "refine_fraction",
        "cd_steps": "cd_steps",
        "ridge": "ridge",
        "prefilter": "prefilter",
        "support_steps": "support_steps",
    }

    @model_validator(mode="after")
    def _consistent(self) -> RLSSpec:
        for key in ("refine_after", "refine_fraction"):
            if getattr(self, key) is not None and self.refine is None:
                raise ValueError(f"{key}: only with refine (the mesh's subdivisions)")
        every = 1.0 if self.adapt_every is None else self.adapt_every
        if self.adapt_delay is not None and not self.adapt_delay < every:
            raise ValueError(
                f"adapt_delay: expected less than adapt_every ({every:g} s), "
                f"got {self.adapt_delay:g}"
            )
        return self

    def build(self, path: LinearPath | None, fs: float, *, true_weights: Any = None) -> Any:
        from msmctl.identification import LinearPath, RecursiveNNLSIdentifier

        alpha, beta = self.mesh.thresholds()
        opts = self._options()
        if self.refine_after is not None:  # s -> samples
            opts["refine_after"] = max(1, int(round(float(self.refine_after) * fs)))
        return RecursiveNNLSIdentifier(
            alpha, beta, LinearPath() if path is None else path, true_weights=true_weights, **opts
        )


def _method_tag(value: Any) -> str | None:
    if isinstance(value, dict):
        return value.get("method", "recursive")
    return getattr(value, "method", None)


#: the identifier of an identification spec, one class per ``method``
IdentifierSpec = Annotated[
    Union[  # noqa: UP007 (a tagged union reads better as Union[...])
        Annotated[RecursiveSpec, Tag("recursive")],
        Annotated[RecursiveUnfilteredSpec, Tag("recursive_unfiltered")],
        Annotated[NNLSSpec, Tag("nnls")],
        Annotated[KPIdentifierSpec, Tag("kp")],
        Annotated[RLSSpec, Tag("rls")],
    ],
    Discriminator(_method_tag),
]
#: the methods, in the order of :data:`IdentifierSpec`
METHODS = ("recursive", "recursive_unfiltered", "nnls", "kp", "rls")
