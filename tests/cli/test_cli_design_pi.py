"""``msmctl design-pi``: output formats, plant files, and one-line errors."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from msmctl.cli.app import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, ["design-pi", *args])


def test_json_defaults_reproduce_eq_3_3():
    res = run("--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert set(doc) == {"kp", "ki", "crossover_rad_s", "phase_margin_deg", "gain_margin_db"}
    assert doc["kp"] == pytest.approx(11279.0, rel=5e-3)
    assert doc["ki"] == pytest.approx(306138.0, rel=5e-3)
    assert doc["crossover_rad_s"] == pytest.approx(31.4, rel=1e-6)
    assert doc["phase_margin_deg"] == pytest.approx(80.0, abs=1e-6)
    assert doc["gain_margin_db"] == pytest.approx(18.16, abs=0.01)


def test_table_output_names_every_figure():
    res = run("--bandwidth", "20", "--phase-margin", "75")
    assert res.exit_code == 0, res.output
    for word in ("kp", "ki", "crossover", "phase margin", "gain margin", "20"):
        assert word in res.stdout


def test_plant_file_whole_spec_other_keys_ignored(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "kind: tracking\nsim: {fs: 2000, duration: 1}\n"
        "plant:\n  hysteresis: null\n  current_limits: [0, 5]\n"
        "  dynamics: {num: [45.57], den: [1, 737.9, 5.439e5], delay: 0.0}\n"
        "sensor: {filter_hz: null, noise_std: laser}\n"
    )
    res = run("--plant", str(spec), "--json", "--phase-margin", "100")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    # no filter, no delay: R(j w_a) = exp(j (phi_m - pi)) / G(j w_a), computed by hand
    s = 1j * 31.4
    r = complex(math.cos(math.radians(-80)), math.sin(math.radians(-80))) * (
        (s * s + 737.9 * s + 5.439e5) / 45.57
    )
    assert doc["kp"] == pytest.approx(r.real, rel=1e-9)
    assert doc["ki"] == pytest.approx(-31.4 * r.imag, rel=1e-9)


def test_plant_file_missing_keys_take_thesis_values(tmp_path):
    spec = tmp_path / "p.yaml"
    spec.write_text("plant: {dynamics: {}}\n")
    res = run("--plant", str(spec), "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["kp"] == pytest.approx(json.loads(run("--json").stdout)["kp"])


def test_plant_file_includes_are_resolved(tmp_path):
    (tmp_path / "g.yaml").write_text("dynamics: {num: [90.0], den: [1, 737.9, 5.439e5]}\n")
    spec = tmp_path / "s.yaml"
    spec.write_text("plant: {include: g.yaml}\n")
    res = run("--plant", str(spec), "--json")
    assert res.exit_code == 0, res.output
    base = json.loads(run("--json").stdout)
    # twice the plant gain, half the regulator gains
    assert json.loads(res.stdout)["kp"] == pytest.approx(base["kp"] * 45.57 / 90.0, rel=1e-9)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("plant: {dynamics: {num: [1], den: [0, 1]}}\n", "plant.dynamics.den"),
        ("plant: {dynamics: {num: abc}}\n", "plant.dynamics.num"),
        ("plant: {dynamics: {num: [1, 2, 3], den: [1, 1]}}\n", "plant.dynamics.num"),
        ("plant: {dynamics: {delay: -1}}\n", "plant.dynamics.delay"),
        ("plant: {dynamics: {nmu: [1]}}\n", "plant.dynamics.nmu"),
        ("plant: {dynamics: [1, 2]}\n", "plant.dynamics"),
        ("plant: {dynamics: {}}\nsensor: {filter_hz: -3}\n", "sensor.filter_hz"),
        ("sim: {fs: 2000}\n", "plant"),
        ("- just\n- a list\n", "mapping"),
        ("plant: {dynamics: {num: [1}\n", "YAML syntax error"),
    ],
)
def test_bad_plant_files_give_one_line_and_exit_2(tmp_path, text, needle):
    spec = tmp_path / "bad.yaml"
    spec.write_text(text)
    res = run("--plant", str(spec))
    assert res.exit_code == 2
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.output
    assert str(spec) in lines[0] and needle in lines[0]


def test_missing_file_and_infeasible_design_exit_2(tmp_path):
    res = run("--plant", str(tmp_path / "nope.yaml"))
    assert res.exit_code == 2 and "cannot read file" in res.stderr
    res = run("--bandwidth", "100")
    assert res.exit_code == 2 and "no PI reaches 80 deg" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = run("--bandwidth", "-1")
    assert res.exit_code == 2 and "bandwidth" in res.stderr
