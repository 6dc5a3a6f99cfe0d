"""HDF5 run files: layout, round trip, model reload, atomic writes."""

from __future__ import annotations

import datetime as dt
import json
import shutil
import socket
import subprocess

import h5py
import numpy as np
import pytest

from msmctl import __version__, resources
from msmctl.blocks.hysteresis import KP, PiecewiseActuator, Preisach
from msmctl.provenance import NO_CHECKOUT, git_commit
from msmctl.store import RunResult, read_model, read_run, write_run


def _result(model=None, status="completed"):
    t = np.arange(100) / 2000.0
    u = 2.5 + 2.5 * np.sin(2 * np.pi * 20 * t)
    y = model.apply(u) if model is not None else u * 2
    return RunResult(
        signals={"t": (t, "s"), "u": (u, "A"), "y": (y, "1")},
        metrics={"y_pp": float(np.ptp(y)), "note": "ok"},
        model=model,
        status=status,
        message="",
    )


def _write(path, result, **kw):
    args = dict(
        config_text="name: x\n",
        config_hash="ab" * 32,
        seed=5,
        schema_version=1,
        kind="hysteresis",
        name="x",
        params={"model.n": 5},
    )
    args.update(kw)
    return write_run(path, result, **args)


def test_layout_attributes_and_round_trip(tmp_path):
    model = Preisach.grid(n=6, density="random", seed=2)
    res = _result(model)
    path = _write(tmp_path / "sub" / "run.h5", res)
    with h5py.File(path, "r") as f:
        a = f.attrs
        for key in (
            "msmctl_version",
            "schema_version",
            "created",
            "git_commit",
            "git_dirty",
            "seed",
            "status",
            "config_hash",
            "numpy_version",
            "numba_version",
            "scipy_version",
            "control_version",
            "cpu",
            "blas",
        ):
            assert key in a, key
        # the platform a rerun must match to be bit for bit (docs/runfile.md: /config)
        assert a["cpu"] and a["cpu"] != "unknown"
        assert a["msmctl_version"] == __version__
        assert a["status"] == "completed" and a["seed"] == 5
        dt.datetime.fromisoformat(a["created"])  # ISO 8601
        assert f["signals/u"].attrs["units"] == "A"
        assert f["signals/y"].dtype == np.float64
        assert set(f["model"]) >= {"alpha", "beta", "weights"}
        assert f["model"].attrs["class"] == "Preisach"
    rec = read_run(path)
    for key, (values, units) in res.signals.items():
        assert np.array_equal(rec.signals[key], values)
        assert rec.units[key] == units
    assert rec.metrics == {"y_pp": res.metrics["y_pp"], "note": "ok"}
    assert rec.config_text == "name: x\n" and rec.config == {"name": "x"}
    assert rec.params == {"model.n": 5}
    assert rec.status == "completed"


@pytest.mark.parametrize(
    "make",
    [
        lambda: Preisach.grid(n=7, density="gaussian"),
        lambda: PiecewiseActuator(),
        lambda: KP.actuator_staircase(),
    ],
    ids=["preisach", "piecewise", "kp"],
)
def test_stored_model_reloads_to_bit_identical_outputs(tmp_path, make):
    model = make()
    path = _write(tmp_path / "run.h5", RunResult(model=model))
    u = np.random.default_rng(0).uniform(0, 5, 3000)
    for loaded in (read_run(path).model, read_model(path)):
        assert type(loaded) is type(model)
        model.reset()
        assert np.array_equal(loaded.apply(u), model.apply(u))


def test_write_is_atomic_no_partial_file_on_error(tmp_path):
    class Broken:
        def to_arrays(self):
            raise RuntimeError("boom")

    res = _result(None)
    res.model = Broken()
    target = tmp_path / "run.h5"
    with pytest.raises(RuntimeError):
        _write(target, res)
    assert list(tmp_path.iterdir()) == []  # neither the run file nor a temporary one


def test_overwrite_replaces_whole_file(tmp_path):
    target = tmp_path / "run.h5"
    _write(target, _result(Preisach.grid(n=4)))
    _write(target, _result(None, status="diverged"))
    rec = read_run(target)
    assert rec.status == "diverged" and rec.model is None
    assert [p.name for p in tmp_path.iterdir()] == ["run.h5"]


def test_bad_status_and_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match="status"):
        _write(tmp_path / "a.h5", _result(None, status="weird"))
    bogus = tmp_path / "bogus.h5"
    bogus.write_text("not hdf5")
    with pytest.raises(ValueError, match="cannot read"):
        read_run(bogus)
    with h5py.File(tmp_path / "empty.h5", "w"):
        pass
    with pytest.raises(ValueError, match="not an msmctl run file"):
        read_run(tmp_path / "empty.h5")
    with pytest.raises(ValueError, match="no model group"):
        read_model(_write(tmp_path / "nomodel.h5", _result(None)))


@pytest.fixture
def fresh_git_commit():
    """:func:`git_commit` with its memo cleared before and after the test."""
    git_commit.cache_clear()
    yield git_commit
    git_commit.cache_clear()


def test_git_commit_of_this_tree(fresh_git_commit):
    # a git checkout, a checkout without git on PATH, or a source tarball (no .git): the
    # suite runs in all three
    sha, dirty = fresh_git_commit()
    if resources.checkout_root() is None:
        assert (sha, dirty) == (NO_CHECKOUT, None)
    elif sha == "unknown":
        assert dirty is None
    else:
        assert len(sha) == 40 and int(sha, 16) >= 0 and dirty in (True, False)


def test_git_commit_outside_a_checkout_is_the_installed_package(fresh_git_commit, monkeypatch):
    monkeypatch.setattr(resources, "checkout_root", lambda: None)
    assert fresh_git_commit() == (NO_CHECKOUT, None)


def test_git_commit_without_git_is_unknown(fresh_git_commit, monkeypatch, tmp_path):
    monkeypatch.setattr(resources, "checkout_root", lambda: tmp_path)
    monkeypatch.setenv("PATH", str(tmp_path / "no-bin"))
    assert fresh_git_commit() == ("unknown", None)


def test_git_commit_reads_sha_and_dirty_of_the_checkout(fresh_git_commit, monkeypatch, tmp_path):
    git = shutil.which("git")
    if git is None:
        pytest.skip("no git on PATH")

    def run(*args):
        return subprocess.run(
            [git, "-C", str(tmp_path), *args], check=True, capture_output=True, text=True
        ).stdout.strip()

    run("init", "-q")
    (tmp_path / "a.txt").write_text("one\n")
    run("add", "a.txt")
    run("-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-q", "-m", "one")
    monkeypatch.setattr(resources, "checkout_root", lambda: tmp_path)
    assert fresh_git_commit() == (run("rev-parse", "HEAD"), False)
    (tmp_path / "a.txt").write_text("two\n")
    git_commit.cache_clear()
    assert fresh_git_commit() == (run("rev-parse", "HEAD"), True)


def test_params_attribute_is_json(tmp_path):
    path = _write(tmp_path / "p.h5", _result(None), params={"input": {"type": "sine"}})
    with h5py.File(path, "r") as f:
        assert json.loads(f.attrs["params"]) == {"input": {"type": "sine"}}


def test_t_is_the_dimension_scale_of_every_signal_of_its_length(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    res = _result(None)
    res.signals["ctrl_t"] = (np.arange(7) / 10.0, "s")  # another length: no scale
    path = _write(tmp_path / "run.h5", res)
    with h5py.File(path, "r") as f:
        sig = f["signals"]
        assert sig["t"].is_scale
        for key in ("u", "y"):
            assert sig[key].dims[0][0] == sig["t"]
        assert len(sig["ctrl_t"].dims[0]) == 0
        assert sig["ctrl_t"].attrs["units"] == "s"
    with xr.open_dataset(path, group="signals", engine="h5netcdf", phony_dims="sort") as ds:
        assert "t" in ds.coords and "t" in ds.indexes
        assert ds["u"].dims == ("t",) and ds["ctrl_t"].dims != ("t",)
        for key, (values, units) in res.signals.items():
            np.testing.assert_array_equal(ds[key].values, values)
            assert ds[key].attrs["units"] == units
    rec = read_run(path)  # the scale's attributes are not signals
    assert set(rec.signals) == {"t", "u", "y", "ctrl_t"}


def test_provenance_attributes(tmp_path, monkeypatch):
    monkeypatch.setattr("sys.argv", ["msmctl", "run", "a b.yaml", "--set", "sim.fs=4000"])
    path = _write(tmp_path / "run.h5", _result(None), overrides=("sim.fs=4000",))
    rec = read_run(path)
    assert rec.attrs["command_line"] == "msmctl run 'a b.yaml' --set sim.fs=4000"
    assert json.loads(rec.attrs["overrides"]) == ["sim.fs=4000"] == rec.overrides
    assert rec.attrs["hostname"] == socket.gethostname()
    given = read_run(_write(tmp_path / "r2.h5", _result(None), command="notebook"))
    assert given.attrs["command_line"] == "notebook" and given.overrides == []
