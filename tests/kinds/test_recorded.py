"""Recorded runs of every kind (issue 23): ``msmctl export``'s sets "run elsewhere" (here:
simulated by msmctl), their logs written in every layout a rig writes (MAT v5 plain
vectors, Simulink Structure with time, Array in columns and in rows, dSPACE ControlDesk
X/Y, MAT v7.3, CSV, HDF5), imported as recorded tracking runs: the metrics equal the
simulated run's. And bad logs: one line naming the file, the column and what is wrong."""

from __future__ import annotations

import struct
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
import yaml

from msmctl.errors import SpecError
from msmctl.kinds import EXPERIMENTS
from msmctl.kinds.recorded import read_recorded
from msmctl.runner.export import export_spec
from msmctl.spec import load_runs, load_runs_from_text
from msmctl.spec.compose import file_sha256

SPEC = "experiments/thesis/table5_3_tracking.yaml"
#: short runs: the round trip, not the thesis's numbers, is under test
SHORT = ("sim.duration=1.0", "window=[0.5, 1.0]")
METRICS = ("mse_m2", "rmse_m", "max_abs_error_m", "energy_A2s")


# --------------------------------------------------------------------------- log layouts
def _v5_plain(path, s):
    scipy.io.savemat(path, {"t": s["t"], "r": s["r"], "u": s["u"], "y": s["y"]})
    return {}


def _struct_with_time(path, s):
    """To Workspace / Scope "Structure with time": one variable, a signal per label."""
    sig = np.zeros((1, 3), dtype=[("values", "O"), ("dimensions", "O"), ("label", "O")])
    for k, name in enumerate(("r", "u", "y")):
        sig[0, k] = (s[name].reshape(-1, 1), 1.0, name)
    scipy.io.savemat(
        path,
        {
            "logsout_swt": {
                "time": s["t"].reshape(-1, 1),
                "signals": sig,
                "blockName": "model/To Workspace",
            }
        },
    )
    return {}  # t, r, u, y: the labels, the time from the structure


def _array_columns(path, s):
    """Scope "Array": time in the first column."""
    data = np.column_stack([s["t"], s["r"], s["u"], s["y"]])
    scipy.io.savemat(path, {"ScopeData": data})
    return {
        "t": "ScopeData(:,1)",
        "r": "ScopeData(:,2)",
        "u": "ScopeData(:,3)",
        "y": "ScopeData(:,4)",
    }


def _array_rows(path, s):
    """To File: time in the first row."""
    scipy.io.savemat(path, {"ans": np.vstack([s["t"], s["r"], s["u"], s["y"]])})
    return {"t": "ans(1,:)", "r": "ans(2,:)", "u": "ans(3,:)", "y": "ans(4,:)"}


def _dspace(path, s):
    """A ControlDesk recording exported to MAT: X(k) time rasters, Y(i) signals."""
    x = np.zeros((1, 1), dtype=[(f, "O") for f in ("Name", "Type", "Data", "Unit", "Raster")])
    x[0, 0] = ("Time", "Time", s["t"].reshape(1, -1), "s", "Periodic Task 1")
    names = {
        "r": "Model Root/reference/{r}",
        "u": "Model Root/coil/{u_cmd}",
        "y": "Model Root/laser/{y_meas}",
    }
    y = np.zeros((1, 4), dtype=[(f, "O") for f in ("Name", "Type", "Data", "Unit", "Raster")])
    for k, col in enumerate(("r", "u", "y")):
        y[0, k] = (
            names[col],
            "Value",
            s[col].reshape(1, -1),
            "m" if col != "u" else "A",
            "Periodic Task 1",
        )
    y[0, 3] = ("Model Root/laser/{y_raw}", "Value", s["y"].reshape(1, -1), "m", "Periodic Task 1")
    scipy.io.savemat(path, {"rec1": {"X": x, "Y": y, "Description": "recorded"}})
    # by full name, and by a unique suffix (braces ignored)
    return {"r": "Model Root/reference/{r}", "u": "u_cmd", "y": "laser/y_meas"}


def write_v73(path, datasets: dict[str, np.ndarray], groups: dict[str, dict] | None = None):
    """A MAT-file v7.3 as MATLAB writes one: a 512-byte user block holding the MAT header,
    then HDF5, each variable's dims reversed (column-major), ``MATLAB_class`` set."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, v in datasets.items():
            ds = f.create_dataset(name, data=np.asarray(v).reshape(1, -1))
            ds.attrs["MATLAB_class"] = np.bytes_("double")
        for gname, fields in (groups or {}).items():
            g = f.create_group(gname)
            g.attrs["MATLAB_class"] = np.bytes_("struct")
            for name, v in fields.items():
                ds = g.create_dataset(name, data=np.asarray(v).reshape(1, -1))
                ds.attrs["MATLAB_class"] = np.bytes_("double")
    head = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: test HDF5 schema 1.00 ."
    with open(path, "r+b") as fh:
        fh.write(head.ljust(116, b" ") + b"\0" * 8 + struct.pack("<H", 0x0200) + b"IM")


def _v73(path, s):
    write_v73(path, {"t": s["t"], "r": s["r"]}, {"log": {"u": s["u"], "y": s["y"]}})
    return {"u": "log.u", "y": "log.y"}


def _csv(path, s):
    rows = "\n".join(
        ",".join(repr(float(v)) for v in row)
        for row in zip(s["t"], s["r"], s["u"], s["y"], strict=True)
    )
    path.write_text("# logged by a rig\ntime,ref,current,pos\n" + rows + "\n")
    return {"t": "time", "r": "ref", "u": "current", "y": "pos"}


def _hdf5(path, s):
    with h5py.File(path, "w") as f:
        for col, unit in (("t", "s"), ("r", "m"), ("u", "A"), ("y", "m")):
            f.create_dataset(f"log/{col}", data=s[col]).attrs["units"] = unit
    return {c: f"log/{c}" for c in ("t", "r", "u", "y")}


LAYOUTS = {
    "mat-plain.mat": _v5_plain,
    "mat-swt.mat": _struct_with_time,
    "mat-array.mat": _array_columns,
    "mat-tofile.mat": _array_rows,
    "dspace.mat": _dspace,
    "v73.mat": _v73,
    "log.csv": _csv,
    "log.h5": _hdf5,
}


# --------------------------------------------------------------------------- round trip
@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """Table 5.3's sets exported, and each run "elsewhere": simulated, its log kept."""
    tmp = tmp_path_factory.mktemp("t53")
    export_spec(SPEC, SHORT, out=tmp / "t53.mat")
    runs = load_runs(SPEC, SHORT)
    out = []
    for run in runs:
        res = EXPERIMENTS["tracking"](run.spec)
        sig = {k: v for k, (v, _) in res.signals.items()}
        # the rig's position reading: the ideal sensor's is the displacement itself
        log = {"t": sig["t"], "r": sig["r"], "u": sig["u"], "y": sig["x"]}
        out.append((run, res.metrics, log))
    return tmp, scipy.io.loadmat(tmp / "t53.mat", simplify_cells=True), out


def _recorded_spec(config_yaml: str, path, cols: dict[str, str]):
    data = yaml.safe_load(config_yaml)
    data["measurement"] = {"from": str(path), **cols}
    (run,) = load_runs_from_text(yaml.safe_dump(data), "recorded.yaml")
    return run.spec


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_recorded_tracking_metrics_equal_the_simulated_runs(simulated, layout):
    tmp, exported, runs = simulated
    for i, (run, sim_metrics, log) in enumerate(runs):
        struct_ = exported[f"run{i + 1}"]
        assert struct_["config_hash"] == run.config_hash
        path = tmp / f"{run.label}-{layout}"
        cols = LAYOUTS[layout](path, log)
        # the lab's recorded spec: the exported run's own config plus its log
        spec = _recorded_spec(struct_["config"], path, cols)
        assert spec.measurement.sha256 == file_sha256(path)
        res = EXPERIMENTS["tracking"](spec)
        assert res.status == "completed", res.message
        for key in METRICS:
            assert res.metrics[key] == pytest.approx(sim_metrics[key], rel=1e-12, abs=0), key
        assert res.metrics["window_samples"] == sim_metrics["window_samples"]
        assert res.metrics["reference_max_abs_diff_m"] == 0.0
        assert res.metrics["measurement_sha256"] == file_sha256(path)
        assert np.array_equal(res.signals["y_meas"][0], log["y"])


def test_recorded_run_through_the_cli_writes_a_run_file_with_its_source(cli, simulated, tmp_path):
    tmp, exported, runs = simulated
    run, sim_metrics, log = runs[-1]
    path = tmp_path / "rig.mat"
    _v5_plain(path, log)
    data = yaml.safe_load(exported[f"run{len(runs)}"]["config"])
    data["measurement"] = {"from": "rig.mat"}  # relative to the spec's directory
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(data))
    res = cli("run", tmp_path / "rig.yaml", "--out", tmp_path / "out", "--json")
    assert res.exit_code == 0, res.stderr
    import json

    (doc,) = json.loads(res.stdout)["runs"]
    assert doc["metrics"]["measurement_source"] == "mat"
    assert doc["metrics"]["mse_m2"] == pytest.approx(sim_metrics["mse_m2"], rel=1e-12)
    from msmctl.store import read_run

    rec = read_run(doc["file"], load_model=False)
    assert rec.attrs["backend"] == "recorded" and "-recorded-" in Path(doc["file"]).name
    assert rec.metrics["measurement_sha256"] == file_sha256(path)


def test_recorded_hysteresis_loop_is_the_files(tmp_path):
    t = np.arange(400) / 2000.0
    u = 2.5 + 2.5 * np.sin(2 * np.pi * 5 * t)
    y = 1e-4 * np.tanh(u - 2.5)
    scipy.io.savemat(tmp_path / "loop.mat", {"t": t, "u": u, "y": y})
    text = f"""
    schema_version: 1
    name: loop
    kind: hysteresis
    sim: {{fs: 2000.0, duration: 0.2}}
    measurement: {{from: {tmp_path / "loop.mat"}}}
    """
    (run,) = load_runs_from_text(text.replace("\n    ", "\n"), "loop.yaml")
    res = EXPERIMENTS["hysteresis"](run.spec)
    assert res.metrics["y_pp"] == float(y.max() - y.min())
    assert res.metrics["u_max"] == float(u.max())
    assert res.metrics["measurement_source"] == "mat"


def test_identification_reads_mat_logs(tmp_path):
    t = np.arange(100) / 2000.0
    u, y = np.linspace(0, 5, 100), np.linspace(0, 1e-4, 100)
    scipy.io.savemat(tmp_path / "m.mat", {"t": t, "u": u, "y": y})
    rec = read_recorded(
        str(tmp_path / "m.mat"), {"t": "t", "u": "u", "y": "y"}, 2000.0, key="measurement"
    )
    assert rec.source == "mat" and np.array_equal(rec.u, u) and np.array_equal(rec.y, y)


# --------------------------------------------------------------------------- bad logs
def _good(n=200, fs=2000.0):
    t = np.arange(n) / fs
    r = 1e-4 * (1 + np.sin(t))
    return {"t": t, "r": r, "u": np.full(n, 2.0), "y": r.copy()}


def _read(path, cols=None):
    from msmctl.kinds.recorded import read_log

    cols = {"t": "t", "r": "r", "u": "u", "y": "y", **(cols or {})}
    return read_log(
        str(path), cols, 2000.0, key="measurement", max_samples=200, run_kinds=("tracking",)
    )


def _opaque_mat(path):
    """What MATLAB saves for a Simulink.SimulationData.Dataset: an opaque MCOS object
    (loadmat: MatlabOpaque) and the unnamed function workspace."""

    def el(mtype, data):
        return struct.pack("<II", mtype, len(data)) + data + b"\0" * ((-len(data)) % 8)

    def i8(s):
        return el(1, s.encode())

    arr = el(
        14,
        el(6, struct.pack("<II", 13, 0))
        + el(5, struct.pack("<ii", 2, 1))
        + i8("")
        + el(6, np.array([3707764736, 2], "<u4").tobytes()),
    )
    body = (
        el(6, struct.pack("<II", 17, 0))
        + i8("logsout")
        + i8("MCOS")
        + i8("Simulink.SimulationData.Dataset")
        + arr
    )
    fw = el(
        14,
        el(6, struct.pack("<II", 9, 0))
        + el(5, struct.pack("<ii", 1, 8))
        + i8("")
        + el(2, bytes(8)),
    )
    head = (
        b"MATLAB 5.0 MAT-file, Platform: GLNXA64".ljust(116, b" ")
        + b"\0" * 8
        + struct.pack("<H", 0x0100)
        + b"IM"
    )
    path.write_bytes(head + el(14, body) + fw)


def _bad_cases(tmp_path):
    s = _good()
    cases = []
    p = tmp_path / "missing.mat"
    scipy.io.savemat(p, {"t": s["t"], "r": s["r"], "u": s["u"]})
    cases.append((p, {}, "measurement.y", "no variable or signal 'y'"))
    p = tmp_path / "matrix.mat"
    scipy.io.savemat(
        p, {"t": s["t"], "r": s["r"], "u": s["u"], "y": np.column_stack([s["y"], s["y"]])}
    )
    cases.append((p, {}, "measurement.y", "matrix where a vector belongs"))
    p = tmp_path / "struct.mat"
    scipy.io.savemat(p, {"t": s["t"], "r": s["r"], "u": {"a": s["u"], "b": 1.0}, "y": s["y"]})
    cases.append((p, {}, "measurement.u", "is a struct"))
    p = tmp_path / "nonuniform.mat"
    t = s["t"].copy()
    t[50:] += 0.3 / 2000.0
    scipy.io.savemat(p, {**s, "t": t})
    cases.append((p, {}, "measurement.t", "non-uniform time"))
    p = tmp_path / "rate.mat"
    scipy.io.savemat(p, {**s, "t": np.arange(200) / 1000.0})
    cases.append((p, {}, "measurement.t", "sampled at 1000 Hz"))
    p = tmp_path / "nan.mat"
    u = s["u"].copy()
    u[7] = np.nan
    scipy.io.savemat(p, {**s, "u": u})
    cases.append((p, {}, "measurement.u", "non-finite value(s), the first at sample 7"))
    p = tmp_path / "opaque.mat"
    _opaque_mat(p)
    # named, or not: either way the line says what to save instead
    cases.append(
        (
            p,
            {"t": "logsout"},
            "measurement.t",
            "'logsout' is a MATLAB "
            "Simulink.SimulationData.Dataset object, which cannot be read outside "
            'MATLAB; save the signals as "Structure with time"',
        )
    )
    cases.append((p, {}, "measurement.r", 'save the signals as "Structure with time"'))
    p = tmp_path / "claims.mat"  # a header, then a variable claiming 2 GB
    scipy.io.savemat(p, {"t": s["t"]})
    raw = bytearray(p.read_bytes())
    raw[132:136] = struct.pack("<I", 2**31)
    p.write_bytes(bytes(raw))
    cases.append((p, {}, "measurement.from", "claims 2147483648 bytes"))
    p = tmp_path / "huge.mat"  # 1 GB on disk (sparse): refused before a byte is read
    scipy.io.savemat(p, {"t": s["t"]})
    with open(p, "r+b") as fh:
        fh.truncate(2**30)
    cases.append((p, {}, "measurement.from", "the file is 1073741824 bytes"))
    p = tmp_path / "huge.h5"  # a dataset whose header claims 80 GB (nothing stored)
    with h5py.File(p, "w") as f:
        for c in ("t", "r", "u"):
            f[c] = s[c]
        f.create_dataset("y", shape=(10**10,), dtype="f8", chunks=(4096,))
    cases.append((p, {}, "measurement.y", "claims shape (10000000000,)"))
    p = tmp_path / "huge73.mat"
    with h5py.File(p, "w", userblock_size=512) as f:
        f.create_dataset("y", shape=(1, 10**10), dtype="f8", chunks=(1, 4096))
    with open(p, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file".ljust(116) + b"\0" * 8 + struct.pack("<H", 0x0200) + b"IM")
    cases.append((p, {}, "measurement.from", "the datasets claim 80000000000 bytes"))
    return cases


def test_bad_logs_are_refused_with_one_line_naming_file_column_and_problem(tmp_path):
    for path, cols, key, words in _bad_cases(tmp_path):
        with pytest.raises(SpecError) as info:
            _read(path, cols)
        line = info.value.one_line()
        assert "\n" not in line, line
        assert path.name in line and key in line and words in line, line


def test_a_bad_log_exits_2_and_writes_nothing(cli, simulated, tmp_path):
    _, exported, _ = simulated
    s = _good()
    s["u"][3] = np.nan
    scipy.io.savemat(tmp_path / "bad.mat", s)
    data = yaml.safe_load(exported["run1"]["config"])
    data["measurement"] = {"from": "bad.mat"}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data))
    res = cli("run", tmp_path / "bad.yaml", "--out", tmp_path / "out")
    assert res.exit_code == 2
    assert res.stderr.count("\n") == 1 and "bad.mat" in res.stderr
    assert "measurement.u" in res.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
