"""``msmctl export`` (issue 23): every thesis tracking spec round-trips through the export
and ``scipy.io.loadmat`` with the documented names, shapes and units, and its numbers are
those of the parameter set msmctl itself would run (and of independent references)."""

from __future__ import annotations

import hashlib
import json
import math
import re

import h5py
import numpy as np
import pytest
import scipy.io
import scipy.signal
from helpers import ROOT

from msmctl.backends.paramset import decode_set, from_controller
from msmctl.build import build_blocks
from msmctl.runner.export import UNITS, VARIABLES, export_spec
from msmctl.signals import generate
from msmctl.spec import load_runs

TRACKING_SPECS = sorted(
    str(p.relative_to(ROOT))
    for p in (ROOT / "experiments" / "thesis").rglob("*.yaml")
    if "kind: tracking" in p.read_text()
)
SHORT = ("sim.duration=0.5", "window=null")
DOC = (ROOT / "docs" / "export.md").read_text()


def _get(node, path: str):
    """``run1.pi.kp`` of loadmat's unsimplified output (structs as 1x1 record arrays)."""
    for part in path.split("."):
        node = node[part]
        if isinstance(node, np.ndarray) and node.dtype.names is not None:
            node = node[0, 0]
    return node


def _has(node, path: str) -> bool:
    for part in path.split("."):
        if node.dtype.names is None or part not in node.dtype.names:
            return False
        node = node[part]
        node = node[0, 0] if node.dtype.names is not None else node
    return True


def _shape(text: str, n: int, value: np.ndarray) -> tuple[int, ...] | None:
    """The documented shape with ``N`` = n; None where it depends on the model's size."""
    m = re.fullmatch(r"\[(\w+|n\+1) x (\w+|n\+1)\]", text)
    if m is None:
        return None
    dims = []
    for d in m.groups():
        if d.isdigit():
            dims.append(int(d))
        elif d == "N":
            dims.append(n)
        else:
            return (value.shape[0], 1) if m.group(2) == "1" else None
    return tuple(dims)


def test_the_documentation_lists_every_variable_with_its_shape_and_unit():
    for path, shape, unit, _ in VARIABLES:
        row = f"| `{path}` | {shape} | {unit or '-'} |"
        assert row in DOC, row


@pytest.mark.parametrize("spec", TRACKING_SPECS)
def test_every_thesis_tracking_spec_round_trips_through_loadmat(spec, tmp_path):
    out = export_spec(spec, SHORT, out=tmp_path / "sets.mat")
    mat = scipy.io.loadmat(out)
    runs = load_runs(spec, SHORT)
    info = mat["export"][0, 0]
    assert str(info["format"][0]) == "msmctl-export" and info["n_runs"][0, 0] == len(runs)
    for i, run in enumerate(runs):
        s = mat[f"run{i + 1}"][0, 0]
        n = run.spec.sim.n_samples
        for path, shape, unit, _ in VARIABLES:
            if path.startswith("excitation") or not _has(s, path):
                # open-loop variables, and the parameters of another model type
                assert path.startswith(("excitation", "model.")), path
                continue
            value = _get(s, path)
            if shape == "char" or shape.startswith("char"):
                assert value.dtype.kind == "U", path
                continue
            want = _shape(shape, n, value)
            if want is not None:
                assert value.shape == want, (path, value.shape, want)
            leaf = path.rsplit(".", 1)
            units = _get(s, f"{leaf[0]}.units") if len(leaf) == 2 else s["units"][0, 0]
            assert str(units[leaf[-1]][0]) == unit == UNITS[path], path
        assert str(s["config_hash"][0]) == run.config_hash
        _check_against_the_set(run, s)


def _check_against_the_set(run, s) -> None:
    """The exported numbers are the parameter set's, bit for bit, and the set is the one
    whose hash the export names; F(z) agrees with an independent ZOH discretisation."""
    spec = run.spec
    fs, n = spec.sim.fs, spec.sim.n_samples
    r = generate(spec.reference, fs, n, seed=spec.seed, stream=1)
    _, c, _ = build_blocks(spec)
    blob = from_controller(c, r)
    assert hashlib.sha256(blob).hexdigest() == str(s["set_sha256"][0])
    d = decode_set(blob)
    assert _get(s, "fs")[0, 0] == d["fs"] and _get(s, "mode_code")[0, 0] == d["mode"]
    assert _get(s, "current_limits").tolist() == [[d["u_lo"], d["u_hi"]]]
    assert _get(s, "pi.kp")[0, 0] == d["kp"] and _get(s, "pi.ki")[0, 0] == d["ki"]
    assert _get(s, "pi.num").tolist() == [[d["kp"], d["ki"] / fs - d["kp"]]]
    A = _get(s, "F.A")
    assert A.tolist() == [[d["f_a00"], d["f_a01"]], [d["f_a10"], d["f_a11"]]]
    assert _get(s, "F.B").ravel().tolist() == [d["f_b0"], d["f_b1"]]
    assert _get(s, "F.C").ravel().tolist() == [d["f_c0"], d["f_c1"]]
    assert _get(s, "F.D")[0, 0] == d["f_d"]
    assert _get(s, "ff.K")[0, 0] == d["K"] and _get(s, "ff.substeps")[0, 0] == d["substeps"]
    assert np.array_equal(_get(s, "model.mpf").ravel(), d["mpf"])
    assert np.array_equal(_get(s, "model.mpi").ravel(), d["mpi"].astype(float))
    assert np.array_equal(_get(s, "ref.r").ravel(), d["ref"])
    t = _get(s, "ref.t").ravel()
    assert np.array_equal(t, np.arange(n) / fs)
    assert np.array_equal(_get(s, "ref.tr"), np.column_stack([t, d["ref"]]))
    assert np.array_equal(_get(s, "ref.sim.signals.values").ravel(), d["ref"])
    assert _get(s, "ref.sim.signals.dimensions")[0, 0] == 1
    if spec.sensor.filter_hz is not None:  # F(s) = wg^2 / (s + wg)^2, ZOH at Ts
        wg = 2 * math.pi * spec.sensor.filter_hz
        num, den, _ = scipy.signal.cont2discrete(
            ([wg * wg], [1, 2 * wg, wg * wg]), 1 / fs, method="zoh"
        )
        np.testing.assert_allclose(_get(s, "F.den").ravel(), den, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(
            _get(s, "F.num").ravel(), np.ravel(num)[-3:], rtol=1e-7, atol=1e-12
        )
    if (
        str(_get(s, "mode")[0]) in ("feedback", "both")
        and spec.controller.pi.__class__.__name__ == "PIDesign"
        and spec.controller.pi.bandwidth == 31.4
    ):
        # eq. 3.3 (kp = 11272.7, ki = 306084 for the thesis's design, as msmctl design-pi gives)
        assert _get(s, "pi.kp")[0, 0] == pytest.approx(11272.7, rel=1e-5)


def test_table5_3_reference_is_the_sine_and_json_h5_hold_the_same_numbers(tmp_path):
    spec = "experiments/thesis/table5_3_tracking.yaml"
    mat = scipy.io.loadmat(export_spec(spec, SHORT, out=tmp_path / "a.mat"), simplify_cells=True)
    doc = json.loads(export_spec(spec, SHORT, out=tmp_path / "a.json").read_text())
    export_spec(spec, SHORT, out=tmp_path / "a.h5")
    t = np.arange(1000) / 2000.0
    with h5py.File(tmp_path / "a.h5", "r") as f:
        for i, js in enumerate(doc["runs"]):
            m, h = mat[f"run{i + 1}"], f[f"run{i + 1}"]
            amp = 1.1e-4 if "0.22" in m["label"] else 0.5e-4
            np.testing.assert_allclose(
                m["ref"]["r"], amp + amp * np.sin(np.pi * t - np.pi / 2), rtol=0, atol=1e-19
            )
            for path in (
                "fs",
                "pi.kp",
                "pi.ki",
                "ff.K",
                "ref.r",
                "F.A",
                "model.mpf",
                "current_limits",
            ):
                mv, jv, hv = m, js, h
                for part in path.split("."):
                    mv, jv, hv = mv[part], jv[part], hv[part]
                assert np.array_equal(np.ravel(mv), np.ravel(jv)), path
                assert np.array_equal(np.ravel(mv), np.ravel(hv[()])), path
                assert hv.attrs["units"] == UNITS[path]
            assert js["set_sha256"] == m["set_sha256"] == h.attrs["set_sha256"]


def test_bad_export_input_is_one_line_exit_2_and_writes_nothing(cli, tmp_path):
    spec = "experiments/thesis/table5_3_tracking.yaml"
    for args in (
        ("--format", "xls", "--out", tmp_path / "a.mat"),
        ("--format", "json", "--out", tmp_path / "a.mat"),
        ("--out", tmp_path / "a.txt"),
        ("--set", "sim.duration=-1", "--out", tmp_path / "a.mat"),
        ("--out", tmp_path / "nodir" / "a.mat"),
    ):
        res = cli("export", spec, *args)
        assert res.exit_code == 2, (args, res.stderr)
        assert res.stderr.count("\n") == 1 and res.stderr.startswith("msmctl: error:")
    assert list(tmp_path.iterdir()) == []
    res = cli(
        "export",
        spec,
        "--set",
        "sim.duration=0.1",
        "--set",
        "window=null",
        "--out",
        tmp_path / "ok.mat",
    )
    assert res.exit_code == 0, res.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["ok.mat"]  # no temporary left
