"""Identifier specs by composition: one class per method, each refusing the settings of
the others, building its estimator, and dumping the layout that keeps run identities; every
estimator has the same fit / partial_fit / to_model surface."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from msmctl.blocks.hysteresis import KP, Preisach
from msmctl.identification import (
    FilteredPreisachIdentifier,
    KPFit,
    LinearPath,
    PreisachNNLS,
    RecursiveNNLSIdentifier,
    RecursivePreisachIdentifier,
    RefinedPreisachNNLS,
)
from msmctl.spec.identifier import LAYOUT, METHODS, IdentifierSpec

ADAPTER = TypeAdapter(IdentifierSpec)
FS = 2000.0

#: the keys the single identifier spec of schema version 1 dumped, in order
LEGACY_KEYS = [
    "method",
    "label",
    "mesh",
    "initial_weight",
    "gain",
    "eps",
    "offset_gain",
    "step",
    "refine",
    "refine_fraction",
    "through_path",
    "duration",
    "adaptive",
]


def test_every_method_dumps_the_legacy_layout_and_reads_it_back():
    for method in METHODS:
        spec = ADAPTER.validate_python({"method": method})
        dump = spec.model_dump(mode="json")
        assert list(dump) == LEGACY_KEYS == list(LAYOUT), method
        assert dump["mesh"] == {"n": 35, "lo": 0.001, "hi": 4.99}
        # a stored config holds the layout's keys the method lacks, at their defaults
        assert ADAPTER.validate_python(dump) == spec


def test_a_later_key_is_dumped_only_away_from_its_default():
    spec = ADAPTER.validate_python(
        {"method": "rls", "cd_steps": 2, "adaptive": True, "adapt_every": 0.5}
    )
    dump = spec.model_dump(mode="json")
    assert list(dump) == LEGACY_KEYS + ["cd_steps", "adapt_every"]
    assert dump["cd_steps"] == 2 and "adapt_gate" not in dump


def test_left_out_method_is_recursive():
    assert ADAPTER.validate_python({}).method == "recursive"


@pytest.mark.parametrize(
    "data, key",
    [
        ({"method": "nnls", "gain": 0.5}, "gain"),
        ({"method": "kp", "mesh": {"n": 5}}, "mesh"),
        ({"method": "recursive", "step": 10}, "step"),
        ({"method": "recursive_unfiltered", "eps": 1.0}, "eps"),
        ({"method": "rls", "through_path": False}, "through_path"),
        ({"method": "nnls", "adaptive": True}, "adaptive"),
    ],
)
def test_a_setting_the_method_does_not_take_is_refused(data, key):
    with pytest.raises(ValidationError) as exc:
        ADAPTER.validate_python(data)
    (err,) = exc.value.errors()
    assert err["type"] == "extra_forbidden" and err["loc"][-1] == key


def test_a_layout_key_away_from_its_default_is_still_refused():
    # only the layout default is what a stored config holds: another value is a setting
    with pytest.raises(ValidationError):
        ADAPTER.validate_python({"method": "kp", "gain": 0.0})
    with pytest.raises(ValidationError):
        ADAPTER.validate_python({"method": "nnls", "adaptive": True})


@pytest.mark.parametrize(
    "data, path, cls",
    [
        ({"method": "recursive"}, None, RecursivePreisachIdentifier),
        ({"method": "recursive", "eps": 2.0}, LinearPath(), FilteredPreisachIdentifier),
        ({"method": "recursive_unfiltered"}, LinearPath(), RecursivePreisachIdentifier),
        ({"method": "nnls"}, None, PreisachNNLS),
        ({"method": "nnls", "refine": 2}, None, RefinedPreisachNNLS),
        ({"method": "kp"}, None, KPFit),
        ({"method": "rls", "refine": 2, "refine_after": 0.5}, None, RecursiveNNLSIdentifier),
    ],
)
def test_build_makes_the_methods_estimator_with_its_settings(data, path, cls):
    mesh = {} if data["method"] == "kp" else {"mesh": {"n": 6}}
    est = ADAPTER.validate_python({**mesh, **data}).build(path, FS)
    assert type(est) is cls
    if "eps" in data:
        assert est.eps == 2.0
    if "refine_after" in data:
        assert est.refine_after == 1000  # s -> samples at FS
    if cls is not KPFit:
        assert est.n_relays == 21


def _record(n: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / FS
    u = 2.5 + 2.4 * np.sin(2 * np.pi * 3.0 * t) * np.sin(2 * np.pi * 0.37 * t)
    true = Preisach.grid(6, density="random", seed=4)
    true.reset()
    return u, true.apply(u)


@pytest.mark.parametrize("method", METHODS)
def test_every_estimator_has_fit_partial_fit_and_to_model(method):
    u, y = _record()
    extra = {"max_nfev": 5} if method == "kp" else {}
    est = ADAPTER.validate_python(
        {"method": method, "mesh": {"n": 6}} if method != "kp" else {"method": "kp"}
    ).build(None, FS)
    for key, value in extra.items():
        setattr(est, key, value)
    calls = []
    assert est.fit(u[:2000], y[:2000], lambda d, t: calls.append((d, t))) is est
    assert calls and calls[-1][0] == calls[-1][1]  # the last stage reports done
    assert est.partial_fit(u[2000:], y[2000:]) is est
    model = est.to_model()
    assert isinstance(model, KP if method == "kp" else Preisach)
    model.reset()
    assert np.all(np.isfinite(model.apply(u)))


def test_offline_partial_fit_is_the_fit_on_the_joined_record():
    u, y = _record()
    for make in (
        lambda: ADAPTER.validate_python({"method": "nnls", "mesh": {"n": 6}}),
        lambda: ADAPTER.validate_python({"method": "nnls", "mesh": {"n": 6}, "refine": 2}),
    ):
        whole = make().build(None, FS).fit(u, y)
        parts = make().build(None, FS).fit(u[:1500], y[:1500]).partial_fit(u[1500:], y[1500:])
        np.testing.assert_array_equal(parts.weights_, whole.weights_)
        np.testing.assert_array_equal(parts.alpha, whole.alpha)
        assert parts.offset_ == whole.offset_


def test_kp_partial_fit_is_the_fit_on_the_joined_record():
    u, y = _record(2000)
    whole = KPFit(max_nfev=3).fit(u, y)
    parts = KPFit(max_nfev=3).fit(u[:800], y[:800]).partial_fit(u[800:], y[800:])
    np.testing.assert_array_equal(parts.to_model().to_vector(), whole.to_model().to_vector())
    assert parts.residual_rms_ == whole.residual_rms_ == whole.cost_
