"""Identification from recorded data (``measurement: {from: FILE}``, issue #11 item 2).

Round trip: an identification spec is simulated, its u and y are written to CSV (and to a
plain HDF5 file, and the run file itself is used), and identifying from the file gives the
same model as identifying the simulation directly. The CSV is written with 17 significant
digits, which round-trips every float64 exactly, and the identification from a file runs
the very arithmetic the simulated run runs after its measurement (``identify_measured``),
so the weights are compared for equality, not within a tolerance. A CSV written with 9
digits (what a logger might write) moves the weights of relays that switch together (the
NNLS is ill-conditioned in them), so there the models' predictions are compared: within 5 %
of the model's own validation error.
Then every refusal: one line, exit 2, nothing written.
"""

from __future__ import annotations

import json
import textwrap

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

import msmctl
from msmctl.blocks.hysteresis import PiecewiseActuator
from msmctl.build import dynamics_tf
from msmctl.cli.app import app
from msmctl.errors import SpecError
from msmctl.identification.measurement import measure, validation_input
from msmctl.spec import load_runs
from msmctl.spec.schema import DynamicsSpec
from msmctl.store import RunResult, read_run, write_run

FS = 2000.0
DYN = {"num": [45.57], "den": [1.0, 737.9, 5.439e5], "delay": 0.002, "normalise": True}
VAL = {"duration": 1.0, "seed": 7}
#: 3 s of the 1 Hz triangle over the whole range and a 12-mesh: seconds, not minutes
SIM = textwrap.dedent(f"""\
    name: sim
    kind: identification
    seed: 2
    sim: {{fs: {FS}, duration: 3.0}}
    model: {{type: piecewise}}
    plant: {{dynamics: {json.dumps(DYN)}}}
    sensor: {{noise_std: laser, filter_hz: 10.0}}
    identifier: {{method: nnls, mesh: {{n: 12}}}}
    excitation:
      - {{type: triangle, amplitude: 2.5, offset: 2.5, frequency: 1.0,
          phase: -1.5707963267948966, units: A}}
    validation: {json.dumps(VAL)}
""")


def identifier(method: str) -> str:
    """The identifier block of ``method`` (YAML): the 12-mesh where the method has a mesh."""
    return "{method: kp}" if method == "kp" else f"{{method: {method}, mesh: {{n: 12}}}}"


def file_spec(
    measurement: str, validation: str | None = "val.csv", method: str = "nnls", extra: str = ""
) -> str:
    """An identification spec reading ``measurement`` (relative to the spec's folder)."""
    val = f"{{from: {validation}}}" if validation else "{duration: 1.0}"
    return (
        textwrap.dedent(f"""\
        name: from-file
        kind: identification
        sim: {{fs: {FS}, duration: 100.0}}
        plant: {{dynamics: {json.dumps(DYN)}}}
        sensor: {{filter_hz: 10.0}}
        identifier: {identifier(method)}
        measurement: {measurement}
        validation: {val}
    """)
        + extra
    )


def write_csv(path, t, u, y, names=("t", "u", "y"), fmt="%.17g", delimiter=","):
    np.savetxt(
        path,
        np.column_stack([t, u, y]),
        delimiter=delimiter,
        header=delimiter.join(names),
        comments="",
        fmt=fmt,
    )


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """The simulated runs (one per method), their CSV files and the validation CSV."""
    root = tmp_path_factory.mktemp("ident_from_file")
    (root / "sim.yaml").write_text(SIM)
    runs = {}
    for method in ("nnls", "kp", "recursive"):
        (rec,) = msmctl.run_spec(
            root / "sim.yaml", [f"identifier={identifier(method)}"], out=root / "sim"
        )
        assert rec.status == "completed", rec.attrs["message"]
        runs[method] = rec
    s = runs["nnls"].signals
    write_csv(root / "meas.csv", s["t"], s["u"], s["y"])
    # the validation the simulated run made: its input, measured with its noise seed
    u_val = validation_input(s["u"], FS, VAL["duration"], VAL["seed"])
    g, d = dynamics_tf(DynamicsSpec(**DYN))
    y_val = measure(
        PiecewiseActuator(),
        u_val,
        FS,
        dynamics=True,
        noise_std=8e-6,
        filter_hz=10.0,
        seed=VAL["seed"] + 7919,
        delay_s=d,
        g_tf=g,
    )["y"]
    write_csv(root / "val.csv", np.arange(u_val.size) / FS, u_val, y_val)
    return root, runs


def identify_from(root, text: str, name: str = "f.yaml"):
    (root / name).write_text(text)
    (rec,) = msmctl.run_spec(root / name, out=root / f"out-{name}")
    assert rec.status == "completed", rec.attrs["message"]
    return rec


@pytest.mark.parametrize("method", ["nnls", "kp", "recursive"])
def test_csv_round_trip_gives_the_same_model(data, method):
    root, runs = data
    sim = runs[method]
    rec = identify_from(root, file_spec("{from: meas.csv}", method=method), f"{method}.yaml")
    for name, a in sim.model_arrays[0].items():
        np.testing.assert_array_equal(rec.model_arrays[0][name], a, err_msg=name)
    # attributes (scale, offset, ...; NaN where unset) as JSON, where NaN equals NaN
    assert json.dumps(rec.model_arrays[1], sort_keys=True, default=str) == json.dumps(
        sim.model_arrays[1], sort_keys=True, default=str
    )
    m = rec.metrics
    assert m["val_reference"] == "measurement" and sim.metrics["val_reference"] == "true_model"
    # the same model through the same chain against the same validation measurement
    assert m["val_rmse_m"] == sim.metrics["val_meas_rmse_m"]
    assert m["measurement_source"] == "csv" and m["measurement_samples"] == 6000
    assert rec.units["y_path"] == "m" and rec.units["u"] == "A" and rec.units["t"] == "s"


def test_run_file_and_plain_hdf5_give_the_same_model(data):
    root, runs = data
    sim = runs["nnls"]
    rec = identify_from(root, file_spec(f"{{from: {sim.path}}}"), "run.yaml")
    np.testing.assert_array_equal(rec.model.weights, sim.model.weights)
    assert rec.metrics["measurement_source"] == "run:identification"
    s = sim.signals
    with h5py.File(root / "log.h5", "w") as f:
        f["log/time"], f["log/i"], f["log/x"] = s["t"], s["u"], s["y"]
        f["log/i"].attrs["units"] = "A"
    rec = identify_from(
        root, file_spec("{from: log.h5, t: log/time, u: log/i, y: log/x}"), "h5.yaml"
    )
    np.testing.assert_array_equal(rec.model.weights, sim.model.weights)


def test_nine_digit_csv_with_named_columns_gives_nearly_the_same_model(data):
    root, runs = data
    s = runs["nnls"].signals
    write_csv(
        root / "logger.csv",
        s["t"],
        s["u"],
        s["y"],
        names=("time", "I", "pos"),
        fmt="%.9g",
        delimiter=";",
    )
    rec = identify_from(root, file_spec("{from: logger.csv, t: time, u: I, y: pos}"), "logger.yaml")
    # rounded data move the weights of relays that switch together under a triangle (the
    # NNLS is ill-conditioned in them), not the model's output: compare what it predicts
    sim = runs["nnls"]
    u_val = validation_input(sim.signals["u"], FS, 1.0, 7)
    ya, yb = (m.reset() or m.apply(u_val) for m in (sim.model, rec.model))
    # measured: 0.11 um apart at most, against the model's own 14 um validation error
    assert np.abs(ya - yb).max() < 0.05 * sim.metrics["val_rmse_m"]


def test_held_out_tail_validates_and_the_model_is_reusable(data):
    root, runs = data
    rec = identify_from(root, file_spec("{from: meas.csv}", validation=None), "tail.yaml")
    m = rec.metrics
    assert m["excitation_s"] == pytest.approx(2.0) and m["validation_s"] == pytest.approx(1.0)
    assert m["val_reference"] == "measurement" and 0 < m["val_rmse_m"] < 5e-5
    assert "val_u" not in rec.signals and rec.signals["y_path"].size == 6000
    # {from: run.h5}: the identified model drives a hysteresis spec
    (root / "h.yaml").write_text(
        textwrap.dedent(f"""\
        name: h
        kind: hysteresis
        sim: {{fs: {FS}, duration: 0.5}}
        model: {{from: {rec.path}}}
        input: {{type: sine, amplitude: 2.5, offset: 2.5, frequency: 2.0}}
    """)
    )
    (h,) = msmctl.run_spec(root / "h.yaml", out=root / "h")
    assert h.status == "completed" and h.metrics["y_pp"] > 1e-4


def test_config_hashes_of_specs_without_the_new_keys_do_not_change():
    # the new keys (measurement, validation.from, plant.current_limits) stay out of dumps
    spec = load_runs_from(SIM)
    dumped = spec.resolved
    assert "measurement" not in dumped and "from" not in dumped["validation"]
    assert "current_limits" not in dumped["plant"]


def load_runs_from(text):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "s.yaml").write_text(text)
        (run,) = load_runs(Path(tmp) / "s.yaml")
    return run


# --------------------------------------------------------------------------- refusals
def _tracking_run_file(path):
    write_run(
        path,
        RunResult(
            signals={
                "t": (np.arange(10) / FS, "s"),
                "u": (np.zeros(10), "A"),
                "y": (np.zeros(10), "m"),
            }
        ),
        config_text="kind: tracking\n",
        config_hash="0" * 64,
        seed=0,
        schema_version=1,
        kind="tracking",
        name="trk",
    )


def _bad_files(root):
    t = np.arange(2000) / FS
    u = 2.5 + 2.5 * np.sin(2 * np.pi * t)
    y = 1e-4 * u
    write_csv(root / "slow.csv", np.arange(2000) / 1000.0, u, y)
    t_jit = t.copy()
    t_jit[500] += 0.2 / FS
    write_csv(root / "jitter.csv", t_jit, u, y)
    t_back = t.copy()
    t_back[700] = t_back[698]
    write_csv(root / "backwards.csv", t_back, u, y)
    y_nan = y.copy()
    y_nan[10] = np.nan
    write_csv(root / "nan.csv", t, u, y_nan)
    write_csv(root / "nocol.csv", t, u, y, names=("t", "u", "x"))
    (root / "empty.csv").write_text("")
    (root / "header.csv").write_text("t,u,y\n")
    (root / "text.csv").write_text("t,u,y\n0,1,abc\n")
    (root / "short.csv").write_text("t,u,y\n0,1\n")
    (root / "binary.dat").write_bytes(b"\xff\xfe\x00garbage")
    with h5py.File(root / "units.h5", "w") as f:
        f["t"], f["u"], f["y"] = t, u, y * 1e6
        f["y"].attrs["units"] = "um"
    _tracking_run_file(root / "track.h5")
    write_csv(root / "ok.csv", t, u, y)


REFUSALS = [
    ("rate", "{from: slow.csv}", "val.csv", "measurement.t", "1000 Hz"),
    ("non-uniform", "{from: jitter.csv}", "val.csv", "measurement.t", "non-uniform"),
    ("non-monotonic", "{from: backwards.csv}", "val.csv", "measurement.t", "increasing"),
    ("nan", "{from: nan.csv}", "val.csv", "measurement.y", "non-finite"),
    ("missing-column", "{from: nocol.csv}", "val.csv", "measurement.y", "no column 'y'"),
    ("empty", "{from: empty.csv}", "val.csv", "measurement.from", "empty"),
    ("header-only", "{from: header.csv}", "val.csv", "measurement.from", "no data rows"),
    ("not-a-number", "{from: text.csv}", "val.csv", "measurement.y", "not a number"),
    ("short-row", "{from: short.csv}", "val.csv", "measurement.from", "fields"),
    ("binary", "{from: binary.dat}", "val.csv", "measurement.from", "UTF-8"),
    ("units", "{from: units.h5}", "val.csv", "measurement.y", "'um'"),
    ("tracking-run", "{from: track.h5}", "val.csv", "measurement.from", "tracking run"),
    ("no-file", "{from: nowhere.csv}", "val.csv", "measurement.from", "nowhere.csv"),
    ("bad-validation-file", "{from: ok.csv}", "nan.csv", "validation.y", "nan.csv"),
    ("hold-out-too-long", "{from: ok.csv}", None, "validation.duration", "shorter"),
]


@pytest.mark.parametrize("case", REFUSALS, ids=[c[0] for c in REFUSALS])
def test_bad_recorded_data_is_refused_with_one_line(data, case, tmp_path):
    root, _ = data
    _, measurement, validation, key, needle = case
    _bad_files(tmp_path)
    (tmp_path / "val.csv").write_bytes((root / "val.csv").read_bytes())
    spec = tmp_path / "s.yaml"
    text = file_spec(measurement, validation)
    if case[0] == "hold-out-too-long":
        text = text.replace("{duration: 1.0}", "{duration: 0.9}")
    spec.write_text(text)
    res = CliRunner().invoke(app, ["run", str(spec), "--out", str(tmp_path / "out")])
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and key in lines[0] and needle in lines[0], lines
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.h5"))


@pytest.mark.parametrize(
    "extra,key",
    [
        ("model: {type: piecewise}\n", "model"),
        ("excitation: [{type: sine, amplitude: 1, frequency: 1}]\n", "excitation"),
    ],
)
def test_a_measurement_replaces_model_and_excitation(data, extra, key):
    root, _ = data
    with pytest.raises(SpecError, match=f"{key}: not with a recorded measurement"):
        load_runs_from_root(root, file_spec("{from: meas.csv}") + extra)


def test_validation_file_needs_a_measurement(data):
    root, _ = data
    text = SIM.replace(json.dumps(VAL), "{from: val.csv}")
    with pytest.raises(SpecError, match="validation.from"):
        load_runs_from_root(root, text)


def test_a_measurement_is_not_run_on_the_udp_backend(data):
    root, _ = data
    (root / "udp.yaml").write_text(file_spec("{from: meas.csv}"))
    res = CliRunner().invoke(
        app,
        [
            "run",
            str(root / "udp.yaml"),
            "--backend",
            "udp",
            "--target",
            "127.0.0.1:9",
            "--out",
            str(root / "u"),
        ],
    )
    assert res.exit_code == 2 and "measurement" in res.stderr


def load_runs_from_root(root, text):
    (root / "x.yaml").write_text(text)
    return load_runs(root / "x.yaml")


def test_read_run_of_the_file_run_has_no_true_model_signals(data):
    root, _ = data
    rec = read_run(identify_from(root, file_spec("{from: meas.csv}"), "again.yaml").path)
    assert "x_h" not in rec.signals and {"val_u", "val_y", "val_y_path"} <= set(rec.signals)
