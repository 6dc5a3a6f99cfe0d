"""Load does not change a record: the loop runs on msmtarget, so the same tracking run
stores the same record bit for bit on a quiet machine, with two CPU burners, and with the
host process stopped (SIGSTOP) for 300 ms in mid-run (less than the set's 0.5 s heartbeat
timeout: the target runs on and the host catches up from the log)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
from helpers import target_args, write_yaml

from msmctl.store import read_run

SPEC = """\
name: udp-load
kind: tracking
sim: {fs: 2000, duration: 1.5}
plant: {include: plant/thesis_actuator.yaml}
sensor: {include: sensor/laser.yaml}
controller:
  include: controller/thesis_pi.yaml
  feedforward: {K: 1.0e6, model: {include: hysteresis/thesis_mesh35.yaml}}
reference: {type: sine, units: m, amplitude: 5.0e-5, offset: 1.0e-4, frequency: 2}
"""
SIGNALS = ("r", "u", "u_ff", "u_fb", "x", "h", "y_meas", "y", "y_model")


@contextmanager
def burners(n: int):
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _run(spec, tp, out, stop_host_s: float = 0.0):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "msmctl",
            "run",
            str(spec),
            *target_args(tp),
            "--out",
            str(out),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    if stop_host_s:
        starts = tp.stderr().count("run start")
        end = time.monotonic() + 120.0
        while (
            tp.stderr().count("run start") == starts
            and time.monotonic() < end
            and proc.poll() is None
        ):
            time.sleep(0.01)
        time.sleep(0.7)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(stop_host_s)
        proc.send_signal(signal.SIGCONT)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr[-2000:]
    (run,) = json.loads(stdout)["runs"]
    assert run["status"] == "completed", run["message"]
    return read_run(run["file"])


def test_burners_and_a_stopped_host_change_no_sample_of_the_record(tmp_path, local_target):
    spec = write_yaml(tmp_path / "load.yaml", SPEC)
    tp = local_target(spec)
    quiet = _run(spec, tp, tmp_path / "quiet")
    with burners(2):
        loaded = _run(spec, tp, tmp_path / "loaded")
    stopped = _run(spec, tp, tmp_path / "stopped", stop_host_s=0.3)
    for name in SIGNALS:
        a = quiet.signals[name]
        assert a.size == 3000 and np.isfinite(a).all(), name
        assert np.array_equal(a, loaded.signals[name]), f"{name} changed under load"
        assert np.array_equal(a, stopped.signals[name]), f"{name} changed by SIGSTOP"
    assert "HOST_LOST" not in tp.stderr()
    for rec in (quiet, loaded, stopped):
        assert rec.metrics["rmse_m"] == quiet.metrics["rmse_m"]
        assert rec.metrics["energy_A2s"] == quiet.metrics["energy_A2s"]
