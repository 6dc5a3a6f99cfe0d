"""Spec schema, composition, overrides, grid expansion and config identity."""

from __future__ import annotations

import typing

import pytest
import yaml
from helpers import TINY_SPEC, write_yaml

from msmctl.errors import SpecError
from msmctl.signals import GENERATORS
from msmctl.spec import compose, schema


def _load(tmp_path, data, sets=()):
    return compose.load_runs(write_yaml(tmp_path / "spec.yaml", data), sets)


def test_defaults_are_the_thesis_values(tmp_path):
    (run,) = _load(tmp_path, {**TINY_SPEC, "sim": {"duration": 1.0}})
    assert run.spec.sim.fs == 2000.0 and run.spec.sim.n_samples == 2000
    assert run.spec.schema_version == schema.SCHEMA_VERSION
    plant = schema.PlantSpec()
    assert plant.current_limits == (0.0, 5.0)
    assert plant.dynamics.num == [45.57] and plant.dynamics.den == [1.0, 737.9, 5.439e5]
    assert plant.dynamics.delay == 0.002 and plant.dynamics.normalise is False
    assert schema.PlantSpec(hysteresis={"type": "piecewise"}).dynamics.normalise is True
    assert schema.SensorSpec(noise_std="laser").noise_std == 8e-6
    assert schema.SensorSpec().filter_hz == 10.0
    ctrl = schema.ControllerSpec()
    assert isinstance(ctrl.pi, schema.PIDesign)
    assert (ctrl.pi.bandwidth, ctrl.pi.phase_margin_deg) == (31.4, 80.0)
    assert isinstance(schema.ControllerSpec(pi={"kp": 11279, "ki": 306138}).pi, schema.PIGains)
    stored = schema.ControllerSpec(feedforward={"model": {"from": "run.h5"}}).feedforward.model
    assert isinstance(stored, schema.StoredModelSpec) and stored.from_ == "run.h5"


def test_every_signal_type_has_a_generator():
    union = typing.get_args(typing.get_args(schema.SignalSpec)[0])
    types = {cls.model_fields["type"].default for cls in union}
    assert types == set(GENERATORS)


def test_include_from_configs_dir_and_spec_dir_with_deep_override(tmp_path):
    (tmp_path / "blocks").mkdir()
    write_yaml(tmp_path / "blocks" / "mine.yaml", {"include": "../base.yaml", "offset": 2.0})
    write_yaml(
        tmp_path / "base.yaml", {"type": "sine", "amplitude": 1.0, "frequency": 3.0, "offset": 9.0}
    )
    spec = {
        **TINY_SPEC,
        "model": {"include": "hysteresis/thesis_mesh35.yaml", "n": 4},
        "input": {"include": "blocks/mine.yaml", "frequency": 5.0},
    }
    (run,) = _load(tmp_path, spec)
    assert run.spec.model.n == 4 and run.spec.model.hi == 4.99  # configs/ block + override
    assert run.spec.input.amplitude == 1.0  # from base.yaml, two includes deep
    assert run.spec.input.offset == 2.0  # the middle file overrides the base
    assert run.spec.input.frequency == 5.0  # the spec overrides both


def test_include_errors(tmp_path):
    write_yaml(tmp_path / "a.yaml", {"include": "b.yaml"})
    write_yaml(tmp_path / "b.yaml", {"include": "a.yaml"})
    with pytest.raises(SpecError, match="include cycle"):
        _load(tmp_path, {**TINY_SPEC, "input": {"include": "a.yaml"}})
    with pytest.raises(SpecError, match="input.include: included file 'nope.yaml' not found"):
        _load(tmp_path, {**TINY_SPEC, "input": {"include": "nope.yaml"}})


def test_overrides_parse_yaml_values_and_reach_list_items(tmp_path):
    spec = {
        **TINY_SPEC,
        "input": {"type": "product_sine", "amplitude": 1.0, "frequencies": [1.0, 2.0]},
    }
    (run,) = _load(
        tmp_path,
        spec,
        ["sim.fs=1e3", "input.frequencies.1=7", "model.density=uniform", "input.clip=[0, 5]"],
    )
    assert run.spec.sim.fs == 1000.0
    assert run.spec.input.frequencies == [1.0, 7.0]
    assert run.spec.model.density == "uniform"
    assert run.spec.input.clip == (0.0, 5.0)


def test_grid_is_a_cross_product_with_params_and_labels(tmp_path):
    spec = {**TINY_SPEC, "grid": {"model.n": [3, 4, 5], "input.frequency": [1.0, 2.0]}}
    runs = _load(tmp_path, spec)
    assert len(runs) == 6
    assert [r.params for r in runs[:2]] == [
        {"model.n": 3, "input.frequency": 1.0},
        {"model.n": 3, "input.frequency": 2.0},
    ]
    assert [(r.spec.model.n, r.spec.input.frequency) for r in runs][-1] == (5, 2.0)
    assert runs[0].label == "n=3_frequency=1"
    assert len({r.config_hash for r in runs}) == 6
    assert all("grid" not in r.resolved for r in runs)


def test_config_hash_is_canonical(tmp_path):
    (a,) = _load(tmp_path, TINY_SPEC)
    reordered = dict(reversed(list(TINY_SPEC.items())))
    (b,) = _load(tmp_path, {**reordered, "sim": {"duration": 0.2}})  # fs left to default
    assert a.config_hash == b.config_hash
    (c,) = _load(tmp_path, TINY_SPEC, ["seed=4"])
    assert c.config_hash != a.config_hash
    # the stored YAML text resolves to the same identity
    (d,) = compose.load_runs_from_text(a.yaml_text)
    assert d.config_hash == a.config_hash and d.resolved == a.resolved
    assert len(a.config_hash) == 64


def test_grid_over_whole_blocks_uses_labels(tmp_path):
    sine = {"type": "sine", "amplitude": 1.0, "frequency": 1.0, "label": "s1"}
    spec = {**TINY_SPEC, "grid": {"input": [sine, {"include": "signals/sine_0_5A.yaml"}]}}
    runs = _load(tmp_path, spec)
    assert [r.label for r in runs] == ["input=s1", "input=sine"]
    assert runs[1].spec.input.offset == 2.5


@pytest.mark.parametrize(
    "mutate, key, expected",
    [
        (lambda d: d.update(nope=1), "nope", "unknown key"),
        (lambda d: d["model"].update(n="x"), "model.n", "expected an integer"),
        (lambda d: d.pop("sim"), "sim", "required key is missing"),
        (lambda d: d["sim"].update(fs=0), "sim.fs", "expected a number > 0"),
        (lambda d: d["sim"].update(duration=-2), "sim.duration", "expected a number > 0"),
        (lambda d: d["sim"].update(duration=1e9), "sim", "expected at most"),
        (lambda d: d["input"].update(type="sinus"), "input.type", "expected one of 'sine'"),
        (lambda d: d["model"].update(type="x"), "model.type", "expected one of 'preisach'"),
        (lambda d: d.update(kind="other"), "kind", "expected one of 'hysteresis'"),
        (lambda d: d["model"].update(alpha=[1.0]), "model", "needs alpha, beta and weights"),
        (
            lambda d: d["model"].update(alpha=[1.0], beta=[2.0], weights=[1.0]),
            "model",
            "beta <= alpha",
        ),
        (lambda d: d["input"].update(amplitude=float("nan")), "input.amplitude", "finite"),
        (lambda d: d.update(name="bad name/"), "name", "expected a string matching"),
    ],
    ids=[
        "unknown",
        "type",
        "missing",
        "fs",
        "duration",
        "too-long",
        "signal-type",
        "model-type",
        "kind",
        "explicit-partial",
        "beta-alpha",
        "nan",
        "name",
    ],
)
def test_errors_name_the_key_and_what_was_expected(tmp_path, mutate, key, expected):
    data = yaml.safe_load(yaml.safe_dump(TINY_SPEC))
    mutate(data)
    with pytest.raises(SpecError) as info:
        _load(tmp_path, data)
    err = info.value
    assert err.key == key and expected in err.message and err.file.endswith("spec.yaml")
    assert "\n" not in str(err)


def test_set_and_grid_errors_say_where_the_value_came_from(tmp_path):
    with pytest.raises(SpecError, match=r"sim\.fz: unknown key \(set by --set sim\.fz\)"):
        _load(tmp_path, TINY_SPEC, ["sim.fz=3"])
    with pytest.raises(SpecError, match=r"model\.m: unknown key \(grid key model\.m=1\)"):
        _load(tmp_path, {**TINY_SPEC, "grid": {"model.m": [1]}})
    with pytest.raises(SpecError, match="expected key.path=value"):
        _load(tmp_path, TINY_SPEC, ["sim.fs"])
    with pytest.raises(SpecError, match="not a mapping"):
        _load(tmp_path, TINY_SPEC, ["seed.x=1"])
    with pytest.raises(SpecError, match="grid.model.n: expected a non-empty list"):
        _load(tmp_path, {**TINY_SPEC, "grid": {"model.n": []}})


def test_yaml_syntax_error_has_line_and_column(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\nsim: {duration: 1\nkind: hysteresis\n")
    with pytest.raises(SpecError) as info:
        compose.load_runs(path)
    assert info.value.key.startswith("line 3, column")


def test_set_of_a_grid_axis_fixes_that_key(tmp_path):
    from msmctl.spec import load_runs

    spec = tmp_path / "g.yaml"
    spec.write_text(
        "name: g\nkind: hysteresis\nsim: {duration: 0.01}\n"
        "model: {type: preisach, n: 3}\ninput: {type: sine, amplitude: 1, frequency: 1}\n"
        "grid: {model.n: [3, 4], sim.fs: [1000, 2000]}\n"
    )
    runs = load_runs(spec, ["model.n=5"])
    assert [r.spec.model.n for r in runs] == [5, 5]
    assert [r.params for r in runs] == [{"sim.fs": 1000}, {"sim.fs": 2000}]


def test_set_inside_a_grid_axis_applies_to_every_point(tmp_path):
    # --set input.amplitude=2 under the axis `input`: each point's mapping replaced the set
    # value silently before; now the set applies on top of every point
    from msmctl.spec import load_runs

    spec = tmp_path / "i.yaml"
    spec.write_text(
        "name: i\nkind: hysteresis\nsim: {duration: 0.01}\nmodel: {type: piecewise}\n"
        "input: {type: sine, amplitude: 1, frequency: 1}\n"
        "grid:\n  input:\n    - {type: sine, label: a, amplitude: 1, frequency: 1}\n"
        "    - {type: sine, label: b, amplitude: 3, frequency: 2}\n"
    )
    runs = load_runs(spec, ["input.amplitude=2"])
    assert [(r.spec.input.amplitude, r.spec.input.frequency) for r in runs] == [(2, 1), (2, 2)]
    assert [r.label for r in runs] == ["input=a", "input=b"]
    plain = load_runs(spec)
    assert [r.spec.input.amplitude for r in plain] == [1, 3]
    with pytest.raises(SpecError, match="input.amplitude"):
        load_runs(spec, ["input.amplitude=-x"])


def test_list_valued_grid_points_get_readable_labels(tmp_path):
    from msmctl.spec import load_runs

    spec = tmp_path / "l.yaml"
    spec.write_text(
        "name: l\nkind: hysteresis\nsim: {duration: 0.01}\nmodel: {type: piecewise}\n"
        "input: {type: sine, amplitude: 1, frequency: 1}\n"
        "grid:\n  input:\n    - {type: sine, label: a, amplitude: 1, frequency: 1}\n"
        "    - {type: step, level: 1}\n"
    )
    assert [r.label for r in load_runs(spec)] == ["input=a", "input=step"]


def test_list_valued_grid_point_label_joins_its_items():
    from msmctl.spec import grid_label

    point = {"excitation": [{"type": "sine", "label": "sine"}, {"type": "random_sine"}]}
    assert grid_label(point) == "excitation=sine+random_sine"
