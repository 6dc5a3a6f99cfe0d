"""The Python API: msmctl.run_spec / load_spec / read_run, to_xarray, provenance."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pytest
from helpers import TINY_SPEC, write_yaml

import msmctl
from msmctl.blocks.hysteresis import Preisach
from msmctl.errors import SpecError
from msmctl.provenance import NO_CHECKOUT
from msmctl.store import RunRecord


def test_import_is_light_and_the_api_is_lazy():
    code = (
        "import sys, msmctl; heavy = [m for m in ('numba', 'h5py', 'matplotlib', "
        "'xarray', 'msmctl.api') if m in sys.modules]; print(heavy); "
        "msmctl.run_spec; import msmctl._numba as n; print(n._CACHE['enabled'] or "
        "n._CACHE['warned'])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    ).stdout.split()
    assert out == ["[]", "True"]  # nothing heavy at import; the cache is on once used
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        msmctl.nope  # noqa: B018
    assert {"run_spec", "load_spec", "read_run"} <= set(dir(msmctl))


def test_run_spec_from_a_dict_returns_the_records_in_grid_order(tmp_path):
    spec = {**TINY_SPEC, "grid": {"model.n": [4, 5]}}
    recs = msmctl.run_spec(spec, sets=["sim.duration=0.1"], out=tmp_path / "out")
    assert [type(r) for r in recs] == [RunRecord, RunRecord]
    assert [r.params for r in recs] == [{"model.n": 4}, {"model.n": 5}]
    for rec, n in zip(recs, (4, 5), strict=True):
        assert rec.status == "completed"
        t, u, y = (rec.signals[k] for k in ("t", "u", "y"))
        assert rec.units["t"] == "s" and rec.units["u"] == "A"
        assert t.size == u.size == y.size == 200  # 0.1 s at 2 kHz: the override applied
        model = Preisach.grid(n=n, density="random", seed=3)
        assert np.array_equal(y, model.apply(u))
        assert isinstance(rec.model, Preisach)
        assert np.array_equal(rec.model.weights, model.weights)
        assert rec.metrics["n_relays"] == n * (n + 1) // 2
        assert rec.config["model"]["n"] == n and rec.config["sim"]["duration"] == 0.1
        assert "grid" not in rec.config and rec.config_text.startswith("schema_version: 1")
        # provenance
        assert json.loads(rec.attrs["overrides"]) == ["sim.duration=0.1"]
        assert rec.overrides == ["sim.duration=0.1"]
        assert rec.attrs["hostname"] == socket.gethostname()
        assert isinstance(rec.attrs["command_line"], str)
        assert rec.path.parent == tmp_path / "out"


def test_run_spec_from_a_path_equals_the_dict_and_resumes(tiny_spec, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (from_path,) = msmctl.run_spec(tiny_spec)  # default out: results/<name>
    assert from_path.path.parent == tmp_path / "results" / "tiny"
    (from_dict,) = msmctl.run_spec(dict(TINY_SPEC), out=tmp_path / "d")
    assert from_path.attrs["config_hash"] == from_dict.attrs["config_hash"]
    assert from_path.overrides == []
    for key, values in from_path.signals.items():
        assert np.array_equal(from_dict.signals[key], values), key
    # the same config again: read from its file (resume), same record
    (again,) = msmctl.run_spec(tiny_spec)
    assert again.path == from_path.path and again.attrs["created"] == from_path.attrs["created"]


def test_a_shipped_spec_loads_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runs = msmctl.load_spec("experiments/thesis/fig2_9_hysteresis.yaml", sets=["sim.duration=0.1"])
    assert len(runs) == 4 and all(r.spec.name == "fig2_9_hysteresis" for r in runs)


def test_overrides_are_not_part_of_the_config_hash(tmp_path):
    (by_set,) = msmctl.load_spec(TINY_SPEC, sets="sim.duration=0.1")  # a lone string
    (by_value,) = msmctl.load_spec({**TINY_SPEC, "sim": {"fs": 2000.0, "duration": 0.1}})
    assert by_set.overrides == ("sim.duration=0.1",) and by_value.overrides == ()
    assert by_set.config_hash == by_value.config_hash
    assert "overrides" not in by_set.resolved


def test_a_dict_includes_relative_to_the_current_directory(tmp_path, monkeypatch):
    write_yaml(tmp_path / "mesh.yaml", {"model": {"type": "preisach", "n": 4, "density": "random"}})
    monkeypatch.chdir(tmp_path)
    spec = {k: v for k, v in TINY_SPEC.items() if k != "model"}
    (run,) = msmctl.load_spec({**spec, "include": "mesh.yaml"})
    assert run.spec.model.n == 4


@pytest.mark.parametrize(
    "bad, match",
    [
        ({**TINY_SPEC, "kind": "nope"}, "kind"),
        ({**TINY_SPEC, "sim": {"fs": -1.0, "duration": 0.2}}, "sim.fs"),
        ({**TINY_SPEC, "include": "missing.yaml"}, "missing.yaml"),
        (["not", "a", "mapping"], "mapping"),
    ],
    ids=["kind", "fs", "include", "list"],
)
def test_bad_input_raises_spec_error_before_any_file(bad, match, tmp_path):
    with pytest.raises(SpecError, match=match) as info:
        msmctl.run_spec(bad, out=tmp_path / "out")
    assert isinstance(info.value, ValueError)
    assert not (tmp_path / "out").exists()


def test_bad_override_and_missing_file(tmp_path):
    with pytest.raises(SpecError, match="--set"):
        msmctl.run_spec(TINY_SPEC, sets=["no_equals_sign"], out=tmp_path)
    with pytest.raises(SpecError):
        msmctl.load_spec(tmp_path / "absent.yaml")


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    out = tmp_path_factory.mktemp("api")
    (rec,) = msmctl.run_spec(TINY_SPEC, sets=["seed=4"], out=out)
    return rec


def test_read_run_round_trip(record):
    again = msmctl.read_run(record.path)
    assert again.attrs == record.attrs and again.metrics == record.metrics
    assert again.config == record.config and again.config_text == record.config_text
    assert again.units == record.units
    for key, values in record.signals.items():
        assert again.signals[key].dtype == np.float64
        assert np.array_equal(again.signals[key], values), key
    assert np.array_equal(again.model.weights, record.model.weights)
    assert msmctl.read_run(record.path, load_model=False).model is None


def test_to_xarray_has_t_as_coordinate_units_metrics_and_provenance(record, tmp_path):
    xr = pytest.importorskip("xarray")
    ds = record.to_xarray()
    assert list(ds.coords) == ["t"] and "t" in ds.indexes
    assert set(ds.data_vars) == set(record.signals) - {"t"}
    np.testing.assert_array_equal(ds["t"].values, record.signals["t"])
    for key, values in record.signals.items():
        np.testing.assert_array_equal(ds[key].values, values)
        assert ds[key].attrs["units"] == record.units[key]
        assert ds[key].dims == ("t",)
    assert ds.attrs["n_relays"] == record.metrics["n_relays"]
    assert ds.attrs["config_hash"] == record.attrs["config_hash"]
    assert json.loads(ds.attrs["overrides"]) == ["seed=4"]
    assert ds.attrs["hostname"] == socket.gethostname()
    assert ds.attrs["config"] == record.config_text
    # every attribute is netCDF-safe
    pytest.importorskip("h5netcdf")
    ds.to_netcdf(tmp_path / "run.nc", engine="h5netcdf")
    with xr.open_dataset(tmp_path / "run.nc", engine="h5netcdf") as back:
        np.testing.assert_array_equal(back["y"].values, record.signals["y"])


def test_run_file_opens_as_netcdf_with_t_as_coordinate(record):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xr.open_dataset(record.path, group="signals", engine="h5netcdf") as ds:
        assert "t" in ds.coords and "t" in ds.indexes
        assert set(ds.data_vars) == set(record.signals) - {"t"}
        for key, values in record.signals.items():
            np.testing.assert_array_equal(ds[key].values, values)
            assert ds[key].attrs["units"] == record.units[key]
        assert ds["y"].dims == ("t",)


def test_git_commit_is_recorded_from_a_checkout_only(record, monkeypatch, tmp_path):
    from msmctl import resources, store

    if resources.checkout_root() is not None:
        sha = record.attrs["git_commit"].removesuffix("+dirty")
        assert sha == "unknown" or len(sha) == 40
    monkeypatch.setattr(resources, "checkout_root", lambda: None)
    store.git_commit.cache_clear()
    try:
        (rec,) = msmctl.run_spec(TINY_SPEC, out=tmp_path)
    finally:
        store.git_commit.cache_clear()
    assert rec.attrs["git_commit"] == NO_CHECKOUT and rec.attrs["git_dirty"] == "unknown"
    assert rec.attrs["msmctl_version"] == msmctl.__version__
