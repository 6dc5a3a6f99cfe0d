"""Faults never lose or misreport a run: a full disk, Ctrl-C during a file write, kill -9,
two commands into one directory, and model files reused by path."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_SPEC, write_yaml

from msmctl import store
from msmctl.store import read_run


def _msmctl(*args, cwd=None, timeout=180):
    return subprocess.run(
        [sys.executable, "-m", "msmctl", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _hidden(directory: Path) -> list[str]:
    return sorted(
        p.name for p in directory.iterdir() if p.name.startswith(".") and p.name != ".msmctl.lock"
    )


def _grid_spec(tmp_path: Path, seeds: int, duration: float = 0.2) -> Path:
    spec = {
        **TINY_SPEC,
        "sim": {"fs": 2000.0, "duration": duration},
        "grid": {"seed": list(range(seeds))},
    }
    return write_yaml(tmp_path / "grid.yaml", spec)


# --------------------------------------------------------------------------- full disk
def _mount_tmpfs(path: Path, size: str) -> bool:
    if shutil.which("mount") is None:
        return False
    path.mkdir()
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        check=False,
    )
    return res.returncode == 0


def test_full_disk_stops_with_one_line_and_no_temporary(tmp_path):
    """A real 2 MB tmpfs where the machine allows mounting one (root), else skipped; the
    fault-injection test below always runs."""
    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, "2m"):
        pytest.skip("cannot mount a tmpfs here (not root?): the injected fault test covers it")
    try:
        # ten runs of about 300 kB each: the disk fills at the seventh
        spec = _grid_spec(tmp_path, seeds=10, duration=6.25)
        res = _msmctl("run", spec, "--out", disk / "out")
        assert res.returncode == 1, (res.returncode, res.stderr[-2000:])
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert lines[-1].startswith("msmctl: error: cannot write the run file"), lines[-3:]
        assert "No space left on device" in lines[-1]
        assert "Traceback" not in res.stderr
        out = disk / "out"
        assert not _hidden(out), "a temporary was left behind"
        files = sorted(out.glob("*.h5"))
        assert 0 < len(files) < 10
        for f in files:  # whatever is there is whole
            assert read_run(f).status == "completed"
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_injected_write_fault_stops_with_one_line_and_no_temporary(cli, tmp_path, monkeypatch):
    """A filesystem fault injected under h5py (ENOSPC from the third file's write on)."""
    original = store._attach_time_scale
    calls = {"n": 0}

    def failing(sig):
        calls["n"] += 1
        if calls["n"] >= 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(sig)

    monkeypatch.setattr(store, "_attach_time_scale", failing)
    out = tmp_path / "out"
    res = cli("run", _grid_spec(tmp_path, seeds=5), "--out", out)
    assert res.exit_code == 1, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("msmctl: error: cannot write the run file")
    assert "No space left on device" in lines[-1]
    assert not _hidden(out)
    assert len(list(out.glob("*.h5"))) == 2


# --------------------------------------------------------------------------- Ctrl-C
def test_ctrl_c_during_the_write_finishes_the_file_and_is_never_swallowed(
    cli, tmp_path, monkeypatch
):
    original = store._attach_time_scale

    def interrupting(sig):
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C in the middle of the HDF5 write
        return original(sig)

    monkeypatch.setattr(store, "_attach_time_scale", interrupting)
    spec = _grid_spec(tmp_path, seeds=2)
    for attempt in range(20):
        out = tmp_path / f"out{attempt}"
        res = cli("run", spec, "--out", out, "--json")
        assert res.exit_code == 130, (attempt, res.exit_code, res.stderr)
        (run,) = json.loads(res.stdout)["runs"]  # the second grid point never started
        assert run["status"] == "completed" and "Ctrl-C came" in run["message"]
        assert Path(run["file"]).is_file(), "reported completed without a file"
        assert read_run(run["file"]).status == "completed"
        assert [p.name for p in out.glob("*.h5")] == [Path(run["file"]).name]
        assert not _hidden(out)


# --------------------------------------------------------------------------- kill -9
def test_kill_9_leaves_nothing_the_next_run_does_not_remove(tmp_path):
    spec = _grid_spec(tmp_path, seeds=6, duration=20.0)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "msmctl", "run", str(spec), "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and not list(out.glob("*.h5")):
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # what a process killed in the middle of a write leaves: its temporary
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = store._host_tag()
    left = out / f".seed=9-00000000.h5.{host}-{dead.pid}.tmp"
    left.write_bytes(b"half a file")
    res = _msmctl("run", _grid_spec(tmp_path, seeds=1), "--out", out)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not _hidden(out), "the next run left a dead process's temporary"


def test_a_live_writers_temporary_is_kept(tmp_path):
    mine = tmp_path / f".x.h5.{store._host_tag()}-{os.getpid()}.tmp"
    mine.write_bytes(b"being written")
    assert store.remove_stale_temporaries(tmp_path) == []
    assert mine.exists()


# --------------------------------------------------------------------------- two at once
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_two_commands_into_one_directory_compute_each_run_once(tmp_path, command):
    spec = _grid_spec(tmp_path, seeds=4, duration=2.0)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "msmctl", command, str(spec), "--out", str(out), "--json"]
    if command == "sweep":
        cmd += ["--workers", "1"]
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outputs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [e[-1000:] for _, e in outputs]
    runs = [r for stdout, _ in outputs for r in json.loads(stdout)["runs"]]
    assert len(runs) == 8
    assert sum(not r["cached"] for r in runs) == 4, "a run was computed twice"
    assert len(list(out.glob("*.h5"))) == 4


def test_force_recomputes_a_stored_run(cli, tiny_spec, tmp_path):
    out = tmp_path / "out"
    first = json.loads(cli("run", tiny_spec, "--out", out, "--json").stdout)["runs"][0]
    again = json.loads(cli("run", tiny_spec, "--out", out, "--json").stdout)["runs"][0]
    forced = json.loads(cli("run", tiny_spec, "--out", out, "--json", "--force").stdout)
    assert again["cached"] and not first["cached"]
    assert not forced["runs"][0]["cached"]


# --------------------------------------------------------------------------- model reuse
@pytest.mark.slow
def test_stored_config_with_a_model_file_reruns_bit_for_bit_elsewhere(tmp_path):
    a, b, elsewhere = tmp_path / "a", tmp_path / "b", tmp_path / "elsewhere"
    for d in (a, b, elsewhere):
        d.mkdir()
    first = _msmctl("run", write_yaml(a / "model.yaml", TINY_SPEC), "--out", a / "out", "--json")
    model_file = Path(json.loads(first.stdout)["runs"][0]["file"])
    shutil.copy(model_file, b / "model.h5")
    # the path is relative to the spec's own directory, not the working directory
    spec = write_yaml(
        b / "reuse.yaml", {**TINY_SPEC, "name": "reuse", "model": {"from": "model.h5"}}
    )
    res = _msmctl("run", spec, "--out", b / "out", "--json", cwd=elsewhere)
    assert res.returncode == 0, res.stderr
    run = json.loads(res.stdout)["runs"][0]
    rec = read_run(run["file"])
    assert rec.config["model"]["from"] == str((b / "model.h5").resolve())
    assert len(rec.config["model"]["sha256"]) == 64
    # the stored /config, as a spec in yet another place, run from yet another directory
    stored = elsewhere / "stored.yaml"
    stored.write_text(rec.config_text)
    again = _msmctl("run", stored, "--out", elsewhere / "out", "--json", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    rerun = read_run(json.loads(again.stdout)["runs"][0]["file"])
    assert rerun.attrs["config_hash"] == rec.attrs["config_hash"]
    for name, values in rec.signals.items():
        assert np.array_equal(rerun.signals[name], values), name
    # another model under the same name: another run, and the stored config refuses it
    other = _msmctl(
        "run",
        write_yaml(a / "other.yaml", {**TINY_SPEC, "seed": 99}),
        "--out",
        a / "out2",
        "--json",
    )
    shutil.copy(json.loads(other.stdout)["runs"][0]["file"], b / "model.h5")
    check = _msmctl("validate", spec, "--json")
    assert json.loads(check.stdout)["runs"][0]["config_hash"] != rec.attrs["config_hash"]
    refused = _msmctl("run", stored, "--out", elsewhere / "out3")
    assert refused.returncode == 2
    assert "has changed since this config was stored" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1


def test_report_into_an_unwritable_place_fails_in_one_line_and_leaves_no_temporary(cli, tmp_path):
    (tmp_path / "tables").write_text("a file where the tables directory should be")
    res = cli("report", tmp_path)
    assert res.exit_code == 1
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("msmctl: error: ") and "tables" in lines[-1]
    assert "Traceback" not in res.stderr
    assert not [p for p in tmp_path.rglob(".*") if p.name.endswith(".tmp")]


@pytest.mark.slow  # compiles from a cold cache
def test_no_writable_home_compiles_in_memory_with_one_note(tmp_path):
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "MSMCTL_NUMBA_CACHE", "MPLCONFIGDIR")
    }
    env["HOME"] = "/proc/msmctl-no-home"  # nothing can be created under /proc
    spec = write_yaml(tmp_path / "t.yaml", TINY_SPEC)
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "msmctl",
            "run",
            str(spec),
            "--out",
            str(tmp_path / "out"),
            "--json",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    notes = [line for line in res.stderr.splitlines() if "numba cache" in line]
    assert len(notes) == 1 and "compiling in memory" in notes[0]
    assert "Traceback" not in res.stderr
    assert json.loads(res.stdout)["runs"][0]["status"] == "completed"


def test_report_removes_what_a_killed_report_left(cli, tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "figures").mkdir()
    left = tmp_path / "figures" / f".x.png.{store._host_tag()}-{dead.pid}.tmp"
    left.write_bytes(b"half a figure")
    res = cli("report", tmp_path)
    assert res.exit_code == 0, res.stderr
    assert not left.exists()
