"""Sweeps: local pool and Dask give the same bits as a serial run, resume by config hash,
a killed sweep computes only what is missing, sweep-k's best K and its bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_SPEC, write_yaml

from msmctl import store
from msmctl.runner import ksweep
from msmctl.runner import pool as sw
from msmctl.runner.execute import execute, prepare
from msmctl.store import read_run

GRID_SPEC = {**TINY_SPEC, "name": "grid", "grid": {"model.n": [3, 4, 5, 6], "seed": [1, 2]}}

#: closed-loop runs long enough (~0.3 s each) to kill a sweep between two of them
SLOW_TRACKING = {
    "schema_version": 1,
    "name": "slow",
    "kind": "tracking",
    "seed": 1,
    "sim": {"fs": 2000.0, "duration": 10.0},
    "reference": {
        "type": "sine",
        "amplitude": 1e-4,
        "offset": 1.1e-4,
        "frequency": 1.0,
        "units": "m",
    },
    "controller": {"mode": "both", "feedforward": {"substeps": 20}},
    "grid": {"seed": list(range(1, 13))},
}

SMALL_TRACKING = {
    "schema_version": 1,
    "name": "ksweep",
    "kind": "tracking",
    "seed": 1,
    "sim": {"fs": 2000.0, "duration": 1.0},
    "reference": {
        "type": "sine",
        "amplitude": 1e-4,
        "offset": 1.1e-4,
        "frequency": 2.0,
        "units": "m",
    },
    "window": [0.5, 1.0],
    "grid": {"controller.mode": ["feedforward", "both"]},
}


def signals_of(path: Path) -> dict[str, np.ndarray]:
    return read_run(path, load_model=False).signals


def run_files(out: Path) -> list[Path]:
    return sorted(p for p in out.glob("*.h5") if not p.name.startswith("."))


def assert_same_bits(a: Path, b: Path) -> None:
    sa, sb = signals_of(a), signals_of(b)
    assert sorted(sa) == sorted(sb)
    for key in sa:
        assert sa[key].dtype == sb[key].dtype and sa[key].shape == sb[key].shape
        assert sa[key].tobytes() == sb[key].tobytes(), f"{a.name}: signal {key} differs"


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """The grid spec swept on a 2-process local pool (shared by several tests)."""
    root = tmp_path_factory.mktemp("local")
    spec = write_yaml(root / "grid.yaml", GRID_SPEC)
    out = root / "out"
    result = sw.run_sweep(prepare(spec), out, workers=2)
    return spec, out, result


# --------------------------------------------------------------------------- parsing, tasks
@pytest.mark.parametrize(
    "text, expected",
    [
        ("1e5,1e6,1e7", [1e5, 1e6, 1e7]),
        (" 3e6 ", [3e6]),
        ("1e2:1e7:6", [1e2, 1e3, 1e4, 1e5, 1e6, 1e7]),
        ("1e2:1e7:11", list(np.logspace(2, 7, 11))),
        ("5:5:1", [5.0]),
    ],
)
def test_parse_k(text, expected):
    got = ksweep.parse_k(text)
    np.testing.assert_allclose(got, expected, rtol=1e-11)
    assert got[0] == expected[0] and got[-1] == expected[-1]  # exact end points


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("", "comma-separated"),
        ("1e5,abc", "comma-separated"),
        ("1e5,-1", "positive"),
        ("1e5,1e5", "twice"),
        ("1e2:1e7", "START:STOP:COUNT"),
        ("0:1e7:5", "positive"),
        ("1e2:1e7:0", "COUNT"),
        ("1e2:1e7:x", "START:STOP:COUNT"),
    ],
)
def test_parse_k_bad(text, fragment):
    with pytest.raises(ValueError, match="--k") as info:
        ksweep.parse_k(text)
    assert fragment in str(info.value)


def test_chunks_are_coarse_for_short_runs_and_balanced(tiny_spec):
    runs = prepare(tiny_spec) * 60  # 400 samples each: group many per task
    chunks = sw.chunk_runs(runs, workers=2)
    assert [r for c in chunks for r in c] == runs  # all, in order
    assert len(chunks) >= 2 * sw.TASKS_PER_WORKER
    assert max(len(c) for c in chunks) > 1
    long_runs = [
        r.__class__(
            spec=r.spec.model_copy(
                update={"sim": r.spec.sim.model_copy(update={"duration": 1000.0})}
            ),
            params=r.params,
            label=r.label,
        )
        for r in runs[:8]
    ]
    assert [len(c) for c in sw.chunk_runs(long_runs, workers=2)] == [1] * 8


# --------------------------------------------------------------------------- execution
def test_local_pool_matches_serial_run(local_sweep, tmp_path):
    spec, out, result = local_sweep
    assert [r.status for r in result.runs] == ["completed"] * 8
    assert not any(r.cached for r in result.runs)
    serial = execute(spec, out=tmp_path / "serial")
    assert [Path(r.file).name for r in serial.runs] == [Path(r.file).name for r in result.runs]
    for r in serial.runs:
        assert_same_bits(Path(r.file), out / Path(r.file).name)
    assert [p.name for p in out.glob(".*")] == [".msmctl.lock"]  # no temporaries left


@pytest.mark.slow  # starts a dask cluster
def test_dask_cluster_matches_local_pool(local_sweep, tmp_path, cli):
    distributed = pytest.importorskip("distributed")
    spec, out, _ = local_sweep
    with distributed.LocalCluster(
        processes=True,
        host="127.0.0.1",
        n_workers=2,
        threads_per_worker=1,
        dashboard_address=None,
        death_timeout=30,
    ) as cluster:
        result = cli(
            "sweep",
            spec,
            "--scheduler",
            cluster.scheduler_address,
            "--out",
            tmp_path / "dask",
            "--json",
        )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert len(doc["runs"]) == 8 and not any(r["cached"] for r in doc["runs"])
    names = sorted(p.name for p in run_files(tmp_path / "dask"))
    assert names == sorted(p.name for p in run_files(out))
    for name in names:
        assert_same_bits(tmp_path / "dask" / name, out / name)


def test_repeated_sweep_is_all_cached_and_runs_nothing(local_sweep, cli, monkeypatch):
    spec, out, _ = local_sweep
    before = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in run_files(out)}

    def boom(*args, **kwargs):
        raise AssertionError("a simulation was started")

    monkeypatch.setattr(sw, "_run_local", boom)
    monkeypatch.setattr(sw, "_run_dask", boom)
    monkeypatch.setitem(sw.__dict__, "run_task", boom)
    result = cli("sweep", spec, "--out", out, "--workers", "2", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert [r["cached"] for r in doc["runs"]] == [True] * 8
    assert {r["config_hash"] for r in doc["runs"]} == {
        read_run(p, load_model=False).attrs["config_hash"] for p in run_files(out)
    }
    after = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in run_files(out)}
    assert after == before


def test_changed_value_reruns_only_the_runs_it_changes(local_sweep, tmp_path):
    spec, out, _ = local_sweep
    data = {**GRID_SPEC, "grid": {"model.n": [3, 4, 7], "seed": [1, 2]}}
    changed = write_yaml(tmp_path / "changed.yaml", data)
    result = sw.run_sweep(prepare(changed), out, workers=1)
    computed = sorted(r.label for r in result.runs if not r.cached)
    assert computed == ["n=7_seed=1", "n=7_seed=2"]
    assert sum(r.cached for r in result.runs) == 4


def test_stale_temporaries_are_removed_fresh_ones_kept(tmp_path):
    old = tmp_path / ".run-0123abcd.h5.999.tmp"
    new = tmp_path / ".run-4567abcd.h5.998.tmp"
    old.write_bytes(b"half")
    new.write_bytes(b"half")
    os.utime(old, (time.time() - 600, time.time() - 600))
    assert store.remove_stale_temporaries(tmp_path) == [old]
    assert new.exists() and not old.exists()


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_killed_sweep_resumes_with_only_the_missing_runs(tmp_path, sig, cli):
    # compiled here first: the sweep's two fresh workers would otherwise both compile this
    # variant (20 sub-steps) while the test waits; with the suite's numba cache (make test)
    # they load it
    warm = {**SLOW_TRACKING, "sim": {"fs": 2000.0, "duration": 0.01}, "grid": {"seed": [1]}}
    assert (
        cli("run", write_yaml(tmp_path / "warm.yaml", warm), "--out", tmp_path / "warm").exit_code
        == 0
    )
    spec = write_yaml(tmp_path / "slow.yaml", SLOW_TRACKING)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "msmctl",
            "sweep",
            str(spec),
            "--out",
            str(out),
            "--workers",
            "2",
            "--json",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while not run_files(out) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert run_files(out), "no run file appeared"
        kids = _children(proc.pid)
        proc.send_signal(sig)
        proc.wait(timeout=60)
        ended = time.monotonic()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    files_at_end = set(run_files(out))
    # the pool's workers stop by themselves, also when their parent was SIGKILLed: within
    # 0.5 s by design (a 50 ms watchdog); 15 s here for a loaded shared machine
    deadline = time.monotonic() + 45
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not any(_alive(k) for k in kids), "a worker outlived the killed sweep"
    if sig == signal.SIGKILL:
        assert time.monotonic() - ended < 15.0, "workers took long to stop"
        time.sleep(0.3)
        assert set(run_files(out)) == files_at_end, "a worker wrote after its parent died"
    if sig == signal.SIGINT:
        assert proc.returncode == 130

    def hidden():
        return [
            p.name for p in out.iterdir() if p.name.startswith(".") and p.name != ".msmctl.lock"
        ]

    if sig == signal.SIGINT:  # an orderly stop cleans up after itself
        assert not hidden(), "temporary left"
    done = {
        read_run(p, load_model=False).attrs["config_hash"]
        for p in run_files(out)
        if read_run(p, load_model=False).status == "completed"
    }
    assert 0 < len(done) < 12, "the sweep was not stopped midway"
    again = sw.run_sweep(prepare(spec), out, workers=1)
    assert {r.config_hash for r in again.runs if r.cached} == done
    assert sum(not r.cached for r in again.runs) == 12 - len(done)
    assert all(r.status == "completed" for r in again.runs)
    assert len(run_files(out)) == 12
    assert not hidden(), "the next sweep left a dead process's temporary behind"


# --------------------------------------------------------------------------- sweep-k
def test_sweep_k_best_k_per_mode_equals_the_run_files(tmp_path, cli):
    spec = write_yaml(tmp_path / "k.yaml", SMALL_TRACKING)
    out = tmp_path / "out"
    # one worker: the pool is tested above; two fresh workers compiled the loop again
    # (86 s of a cold suite)
    result = cli("sweep-k", spec, "--k", "1e5:1e7:3", "--out", out, "--workers", "1", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert len(doc["runs"]) == 6
    assert {r["params"]["controller.feedforward.K"] for r in doc["runs"]} == {1e5, 1e6, 1e7}
    stored = json.loads((out / "best_k.json").read_text())
    assert stored["units"] == {"K": "A/(m s)", "mse_m2": "m^2"}
    by_mode: dict[str, list[tuple[float, float]]] = {}
    for p in run_files(out):
        rec = read_run(p, load_model=False)
        by_mode.setdefault(rec.params["controller.mode"], []).append(
            (rec.metrics["mse_m2"], rec.params["controller.feedforward.K"])
        )
    assert len(stored["best"]) == 2
    for b in stored["best"]:
        mse, k = min(by_mode[b["group"]["controller.mode"]])
        assert b["K"] == k and b["mse_m2"] == mse
    header = (out / "best_k.csv").read_text().splitlines()[0]
    assert "K [A/(m s)]" in header and "mse_m2 [m^2]" in header
    assert (out / "mse_vs_k.png").stat().st_size > 1000


def test_sweep_k_refuses_a_kind_without_feedforward(tmp_path, cli):
    spec = write_yaml(tmp_path / "h.yaml", GRID_SPEC)
    result = cli("sweep-k", spec, "--k", "1e5,1e6", "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert "no controller.feedforward.K" in result.output and "hysteresis" in result.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--k", "1e5,x"], "--k"),
        (["--k", "1e5", "--scheduler", "localhost:8786"], "--scheduler"),
        (["--k", "1e5", "--workers", "0"], "--workers"),
        (["--k", "1e5", "--set", "controller.feedforward.K=-3"], "controller.feedforward.K"),
    ],
)
def test_sweep_k_bad_input_is_one_line(tmp_path, cli, args, fragment):
    spec = write_yaml(tmp_path / "k.yaml", SMALL_TRACKING)
    result = cli("sweep-k", spec, *args, "--out", tmp_path / "o")
    assert result.exit_code == 2, result.output
    assert fragment in result.output
    assert "Traceback" not in result.output


def test_msmctl_run_into_a_sweep_directory_recomputes_nothing(local_sweep, cli, monkeypatch):
    from msmctl import kinds as experiments

    spec, out, _ = local_sweep

    def boom(*args, **kwargs):
        raise AssertionError("a simulation was started")

    monkeypatch.setitem(experiments.EXPERIMENTS, "hysteresis", boom)
    result = cli("run", spec, "--out", out, "--json")
    assert result.exit_code == 0, result.output
    assert [r["cached"] for r in json.loads(result.stdout)["runs"]] == [True] * 8
