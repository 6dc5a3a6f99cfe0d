"""``msmctl run`` / ``msmctl validate`` end to end through typer's CliRunner."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import yaml
from helpers import TINY_SPEC, write_yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import msmctl.backends.sim as sim
from msmctl.blocks.hysteresis import Preisach
from msmctl.store import read_run


def _run_json(cli, spec, out, *extra):
    res = cli("run", spec, "--out", out, "--json", *extra)
    assert res.exit_code == 0, res.stderr
    return json.loads(res.stdout)  # exactly one JSON document on stdout


def test_run_writes_a_file_whose_output_equals_the_model_applied_directly(cli, tiny_spec, tmp_path):
    doc = _run_json(cli, tiny_spec, tmp_path / "out")
    (run,) = doc["runs"]
    assert run["status"] == "completed" and run["params"] == {}
    rec = read_run(run["file"])
    t, u, y = (rec.signals[k] for k in ("t", "u", "y"))
    assert rec.units["t"] == "s" and rec.units["u"] == "A"
    assert t.size == u.size == y.size == 400
    np.testing.assert_allclose(
        u, np.clip(2.5 + 2.5 * np.sin(2 * np.pi * 10 * t - np.pi / 2), 0, 5), atol=1e-12
    )
    model = Preisach.grid(n=5, density="random", seed=3)  # seed: the spec's seed
    assert np.array_equal(y, model.apply(u))
    assert np.array_equal(rec.model.weights, model.weights)
    assert rec.attrs["status"] == "completed" and rec.attrs["config_hash"] == run["config_hash"]
    assert run["file"].endswith(f"-{run['config_hash'][:8]}.h5")
    assert run["metrics"]["n_relays"] == 15
    assert run["metrics"]["y_max"] == pytest.approx(float(y.max()))


def test_stored_config_reproduces_the_signals_bit_for_bit(cli, tmp_path):
    spec = {
        **TINY_SPEC,
        "input": {
            "type": "random_sine",
            "amplitude_min": 0.5,
            "amplitude_max": 2.5,
            "offset": 2.5,
            "frequency": 20.0,
        },
        "grid": {"model.n": [4, 6]},
    }
    first = _run_json(cli, write_yaml(tmp_path / "s.yaml", spec), tmp_path / "a")["runs"]
    for run in first:
        rec = read_run(run["file"])
        again_spec = write_yaml(tmp_path / "again.yaml", rec.config_text)
        (again,) = _run_json(cli, again_spec, tmp_path / "b")["runs"]
        assert again["config_hash"] == run["config_hash"]
        rec2 = read_run(again["file"])
        for key, values in rec.signals.items():
            assert np.array_equal(rec2.signals[key], values), key


def test_grid_json_has_params_and_set_overrides(cli, tiny_spec, tmp_path):
    doc = _run_json(
        cli,
        tiny_spec,
        tmp_path / "o",
        "--set",
        "grid={model.n: [2, 3]}",
        "--set",
        "sim.duration=0.05",
    )
    assert [r["params"] for r in doc["runs"]] == [{"model.n": 2}, {"model.n": 3}]
    assert [r["metrics"]["n_relays"] for r in doc["runs"]] == [3, 6]
    assert all(r["metrics"]["n_samples"] == 100 for r in doc["runs"])


def test_default_output_directory_is_results_name(cli, tiny_spec, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = cli("run", tiny_spec)
    assert res.exit_code == 0, res.stderr
    files = list((tmp_path / "results" / "tiny").glob("*.h5"))
    assert len(files) == 1 and files[0].name.startswith("run-")
    assert "completed" in res.stdout  # the summary table


def test_validate_does_not_run(cli, tiny_spec, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = cli("validate", tiny_spec, "--set", "grid={seed: [1, 2, 3]}")
    assert res.exit_code == 0 and "ok, 3 runs" in res.stdout
    assert not (tmp_path / "results").exists()
    doc = json.loads(cli("validate", tiny_spec, "--json").stdout)
    assert doc["runs"][0]["config"]["sim"]["fs"] == 2000.0


def test_model_from_a_stored_run_reproduces_its_output(cli, tiny_spec, tmp_path):
    (first,) = _run_json(cli, tiny_spec, tmp_path / "a")["runs"]
    spec = {**TINY_SPEC, "model": {"from": first["file"]}}
    (second,) = _run_json(cli, write_yaml(tmp_path / "from.yaml", spec), tmp_path / "b")["runs"]
    assert np.array_equal(
        read_run(first["file"]).signals["y"], read_run(second["file"]).signals["y"]
    )
    missing = write_yaml(tmp_path / "m.yaml", {**TINY_SPEC, "model": {"from": "nope.h5"}})
    res = cli("run", missing, "--out", tmp_path / "c")
    assert res.exit_code == 2 and "m.yaml: model.from: " in res.stderr and "nope.h5" in res.stderr
    assert not (tmp_path / "c").exists()


def test_diverged_run_is_saved_with_the_time(cli, tmp_path):
    # 1e308 + 1e308 overflows once the output rises above zero
    spec = {**TINY_SPEC, "model": {**TINY_SPEC["model"], "scale": 1e308, "offset": 1e308}}
    res = cli("run", write_yaml(tmp_path / "d.yaml", spec), "--out", tmp_path / "o", "--json")
    assert res.exit_code == 0
    (run,) = json.loads(res.stdout)["runs"]
    assert run["status"] == "diverged" and "non-finite output at t = " in run["message"]
    rec = read_run(run["file"])
    assert rec.status == "diverged"
    k = rec.signals["y"].size
    assert 0 < k < 400 and np.all(np.isfinite(rec.signals["y"]))
    assert f"t = {k / 2000:.6g} s" in run["message"]
    assert "diverged" in res.stderr


def test_ctrl_c_saves_partial_run_as_interrupted_and_exits_130(cli, tmp_path, monkeypatch):
    monkeypatch.setattr(sim, "CHUNK", 100)
    calls = {"n": 0}
    real_apply = Preisach.apply

    def apply(self, u):
        calls["n"] += 1
        if calls["n"] == 4:  # call 1 is the compile warm-up; chunks 1 and 2 complete
            raise KeyboardInterrupt
        return real_apply(self, u)

    monkeypatch.setattr(Preisach, "apply", apply)
    spec = {**TINY_SPEC, "grid": {"seed": [1, 2]}}
    res = cli("run", write_yaml(tmp_path / "i.yaml", spec), "--out", tmp_path / "o", "--json")
    assert res.exit_code == 130
    (run,) = json.loads(res.stdout)["runs"]  # the second grid point never started
    assert run["status"] == "interrupted"
    rec = read_run(run["file"])
    assert rec.status == "interrupted" and rec.signals["y"].size == 200
    assert rec.signals["t"].size == rec.signals["u"].size == 200
    names = [p.name for p in (tmp_path / "o").iterdir() if p.name != ".msmctl.lock"]
    assert names == [run["file"].split("/")[-1]]


BAD_CASES = {
    "yaml-syntax": ("name: x\nsim: {duration: 1\nkind: hysteresis\n", [], "line 3, column"),
    "unknown-key": ({**TINY_SPEC, "colour": "red"}, [], "colour: unknown key"),
    "wrong-type": ({**TINY_SPEC, "seed": "abc"}, [], "seed: expected an integer"),
    "missing-key": (
        {k: v for k, v in TINY_SPEC.items() if k != "model"},
        [],
        "model: required key is missing",
    ),
    "fs-zero": (
        {**TINY_SPEC, "sim": {"fs": 0, "duration": 1}},
        [],
        "sim.fs: expected a number > 0",
    ),
    "duration-negative": (
        {**TINY_SPEC, "sim": {"duration": -1}},
        [],
        "sim.duration: expected a number > 0",
    ),
    "set-unknown-key": (
        TINY_SPEC,
        ["--set", "sim.rate=3"],
        "sim.rate: unknown key (set by --set sim.rate)",
    ),
    "grid-unknown-key": (
        {**TINY_SPEC, "grid": {"model.size": [1, 2]}},
        [],
        "model.size: unknown key (grid key model.size=1)",
    ),
    "grid-bad-point": (
        {**TINY_SPEC, "grid": {"sim.fs": [1000, -1]}},
        [],
        "sim.fs: expected a number > 0.0 (got -1) (grid key sim.fs=-1)",
    ),
    "model-rejects": (
        {
            **TINY_SPEC,
            "model": {
                "type": "kp",
                "alpha": [1.0],
                "beta": [0.5],
                "weights": [1.0],
                "widths": [0.9],
            },
        },
        [],
        "model: beta: need beta + width <= alpha",
    ),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_gives_one_line_exit_2_and_no_files(cli, tmp_path, case):
    data, extra, expected = BAD_CASES[case]
    spec = write_yaml(tmp_path / "bad.yaml", data)
    out = tmp_path / "out"
    res = cli("run", spec, "--out", out, *extra)
    assert res.exit_code == 2
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"msmctl: error: {spec}: ")
    assert expected in lines[0]
    assert (
        "Traceback" not in res.stderr
        and res.exception is None
        or isinstance(res.exception, SystemExit)
    )
    assert not out.exists()


@pytest.mark.parametrize("target", ["missing.yaml", "."], ids=["missing", "directory"])
def test_unreadable_file(cli, tmp_path, target):
    res = cli("run", tmp_path / target, "--out", tmp_path / "out")
    assert res.exit_code == 2 and "cannot read file" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_make_run_uses_the_same_function(tmp_path, capsys):
    from msmctl.runner.reproduce import main

    spec = write_yaml(tmp_path / "tiny.yaml", {**TINY_SPEC, "grid": {"model.n": [2, 3]}})
    assert main(specs=(str(spec),), results=str(tmp_path / "res")) == 0
    out = capsys.readouterr().out
    assert "2 runs" in out and out.count("completed") == 2
    assert len(list((tmp_path / "res" / "tiny").glob("*.h5"))) == 2


# --------------------------------------------------------------------------- property test
def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


SPEC_PATHS = list(_paths(TINY_SPEC))
JUNK = st.sampled_from(
    [
        None,
        True,
        -1,
        0,
        0.5,
        3,
        50,
        1e300,
        -1e300,
        math.nan,
        "x",
        "laser",
        "random",
        [],
        {},
        [1, 2],
        [0.0, 5.0],
        {"type": "sine"},
        {"include": "nope.yaml"},
        {"include": "signals/sine_0_5A.yaml"},
        "preisach",
        "kp",
        "piecewise",
        "gaussian",
    ]
)


@st.composite
def mutated_specs(draw):
    data = copy.deepcopy(TINY_SPEC)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(SPEC_PATHS))
        parent = data
        try:
            for p in path[:-1]:
                parent = parent[p]
            action = draw(st.sampled_from(["replace", "delete", "add"]))
            if action == "replace":
                parent[path[-1]] = draw(JUNK)
            elif action == "delete" and isinstance(parent, dict):
                parent.pop(path[-1])
            elif isinstance(parent, dict):
                parent[draw(st.sampled_from(["extra", "n", "grid", "fs", "seed"]))] = draw(JUNK)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed or replaced this path
    text = yaml.safe_dump(data)
    if draw(st.booleans()) and draw(st.booleans()):
        pos = draw(st.integers(0, len(text)))
        text = text[:pos] + draw(st.sampled_from([":", "{", "- ", "\t", "'", "]"])) + text[pos:]
    return text


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(text=mutated_specs())
def test_random_mutations_never_give_a_traceback(cli, tmp_path, text):
    spec = tmp_path / "m.yaml"
    spec.write_text(text)
    before = set((tmp_path / "out").glob("*.h5"))  # examples share tmp_path
    res = cli("run", spec, "--out", tmp_path / "out", "--json")
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exc_info
    assert res.exit_code in (0, 2), res.stderr
    if res.exit_code == 2:
        assert len(res.stderr.strip().splitlines()) == 1
        assert res.stderr.startswith("msmctl: error: ")
        assert set((tmp_path / "out").glob("*.h5")) == before, "a run file was written"
    else:
        assert all(r["status"] in ("completed", "diverged") for r in json.loads(res.stdout)["runs"])
