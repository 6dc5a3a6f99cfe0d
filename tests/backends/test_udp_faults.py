"""Faults on the hardware path never lose a measured sample: the host killed, the target
killed, Ctrl-C and a full disk on the host, each against msmtarget (sanitizer build) on
loopback. The target's own refusals (floods, replays, forged MACs, a second host, invalid
parameter sets) are in tests/target/test_target_daemon.py and tests/target/test_loop_c.py."""

from __future__ import annotations

import errno
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import target_args, write_yaml
from typer.testing import CliRunner

from msmctl import store
from msmctl.backends.protocol import FLAG_RAMP
from msmctl.cli.app import app
from msmctl.store import read_run

FS = 2000
SPEC = f"""\
name: udp-faults
kind: tracking
sim: {{fs: {FS}, duration: 3.0}}
plant: {{include: plant/thesis_actuator.yaml}}
sensor: {{include: sensor/laser.yaml}}
controller: {{include: controller/thesis_pi.yaml}}
reference: {{type: sine, units: m, amplitude: 5.0e-5, offset: 1.0e-4, frequency: 2}}
"""
N = 3 * FS


@pytest.fixture
def spec(tmp_path):
    return write_yaml(tmp_path / "faults.yaml", SPEC)


def _run_in_child(spec, tp, out) -> subprocess.Popen:
    return subprocess.Popen(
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


def _wait_for(tp, text: str, count: int = 1, timeout: float = 120.0) -> None:
    """Until the target's log has ``text`` ``count`` times (a fresh machine compiles the
    loop's kernels first)."""
    end = time.monotonic() + timeout
    while tp.stderr().count(text) < count:
        assert time.monotonic() < end, tp.stderr()[-2000:]
        assert tp.proc.poll() is None, tp.stderr()[-2000:]
        time.sleep(0.02)


def _main_file(out):
    (path,) = out.glob("*-udp-*.h5")
    return read_run(path)


def test_a_killed_host_leaves_0_a_and_the_next_run_stores_its_samples_first(
    spec, tmp_path, local_target
):
    tp = local_target(spec)
    out = tmp_path / "out"
    host = _run_in_child(spec, tp, out)
    _wait_for(tp, "run start")
    started = time.monotonic()
    time.sleep(0.5)
    host.kill()  # kill -9: no STOP, no BYE, no more heartbeats
    killed = time.monotonic() - started
    host.wait(10)
    _wait_for(tp, "run end", timeout=5.0)  # heartbeat timeout 0.5 s, then the ramp
    assert "HOST_LOST" in tp.stderr()
    res = CliRunner().invoke(app, ["run", str(spec), *target_args(tp), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert "stored the target's kept log" in res.stderr
    (kept,) = (out / "recovered").glob("*.h5")
    rec = read_run(kept)
    assert rec.status == "interrupted" and "heartbeat" in rec.attrs["message"]
    u, flags = rec.signals["u"], rec.signals["target_flags"].astype(int)
    n = u.size
    assert 0.5 * FS < n < N  # the samples up to the ramp's end, every one of them
    assert np.array_equal(rec.signals["t"], np.arange(n) / FS)
    ramp = np.flatnonzero(flags & FLAG_RAMP)
    assert ramp.size and ramp[-1] == n - 1 and u[-1] == 0.0
    assert ramp.size <= 5.0 / 50.0 * FS + 1  # 0 A within max current / ramp rate
    assert np.all(np.diff(u[ramp]) <= 0.0)
    # the ramp began within the heartbeat timeout (0.5 s) of the kill (the last heartbeat
    # was up to 0.1 s before it; 0.05 s for seeing "run start" late)
    assert ramp[0] / FS <= killed + 0.5 + 0.05, (ramp[0] / FS, killed)
    assert ramp[0] / FS >= killed - 0.1 + 0.5 - 0.05, (ramp[0] / FS, killed)
    fresh = _main_file(out)
    assert fresh.status == "completed" and fresh.signals["u"].size == N


def test_a_killed_target_leaves_the_samples_telemetry_brought_as_failed(
    spec, tmp_path, local_target
):
    tp = local_target(spec)
    out = tmp_path / "out"
    host = _run_in_child(spec, tp, out)
    _wait_for(tp, "run start")
    time.sleep(0.6)
    tp.kill()
    stdout, stderr = host.communicate(timeout=60)
    assert host.returncode == 1, stderr[-2000:]
    (run,) = json.loads(stdout)["runs"]
    assert run["status"] == "failed"
    rec = _main_file(out)
    n = rec.signals["u"].size
    assert 0.3 * FS < n < N
    assert f"stored the {n} samples the telemetry brought" in rec.attrs["message"]
    assert np.isfinite(rec.signals["u"]).sum() >= 0.95 * n  # a lost datagram is NaN, no shift
    assert rec.metrics["target_log_lossless"] == 0


def test_ctrl_c_stops_the_run_at_0_a_and_stores_every_sample_as_interrupted(
    spec, tmp_path, local_target
):
    tp = local_target(spec)
    out = tmp_path / "out"
    host = _run_in_child(spec, tp, out)
    _wait_for(tp, "run start")
    time.sleep(0.5)
    host.send_signal(signal.SIGINT)
    stdout, stderr = host.communicate(timeout=60)
    assert host.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr
    rec = _main_file(out)
    assert rec.status == "interrupted"
    u, flags = rec.signals["u"], rec.signals["target_flags"].astype(int)
    assert 0.3 * FS < u.size < N and u[-1] == 0.0
    assert (flags[-1] & FLAG_RAMP) and rec.metrics["target_log_lossless"] == 1
    assert "STOPPED" in tp.stderr()


def test_a_full_disk_keeps_the_log_on_the_target_until_there_is_space(
    spec, tmp_path, local_target, monkeypatch
):
    tp = local_target(spec, sets=["sim.duration=1.0"])
    out = tmp_path / "out"
    args = ["run", str(spec), "--set", "sim.duration=1.0", *target_args(tp), "--out", str(out)]

    def no_space(sig):
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(store, "_attach_time_scale", no_space)
        res = CliRunner().invoke(app, args)
    assert res.exit_code == 1, res.output
    assert "No space left on device" in res.stderr and "Traceback" not in res.stderr
    assert not list(out.glob("*.h5"))
    res = CliRunner().invoke(app, [*args, "--json"])  # space again
    assert res.exit_code == 0, res.output
    (kept,) = (out / "recovered").glob("*.h5")
    first, fresh = read_run(kept), _main_file(out)
    # the measured run was whole: it is stored as it was measured (completed, every sample)
    assert first.signals["u"].size == fresh.signals["u"].size == FS
    assert np.array_equal(first.signals["x"], fresh.signals["x"])


def _sets(spec):
    """A valid parameter set of ``spec`` (feedback + feedforward on the 630-relay model) and
    the invalid ones of the issue, each with the reason the target must give."""
    import struct

    from msmctl.backends.paramset import decode_set, encode_set, from_controller
    from msmctl.backends.udp import Link
    from msmctl.build import build_blocks
    from msmctl.spec import load_runs

    (run,) = load_runs(
        spec,
        [
            "controller.mode=both",
            "sim.duration=0.2",
            "controller.feedforward.model={type: preisach, n: 35, lo: 0.001, "
            "hi: 4.99, density: random}",
        ],
    )
    _, controller, _ = build_blocks(run.spec)
    controller.reset()
    good = from_controller(controller, np.full(400, 1e-4), **Link("x:1").policy(FS))
    d = decode_set(good)
    fields = {
        k: d[k] for k in d if k not in ("version", "total_bytes", "ref", "mpf", "mpi", "msf", "msi")
    }
    arrays = [d[k].copy() for k in ("ref", "mpf", "mpi", "msf", "msi")]

    def with_(**change):
        f, a = {**fields}, [x.copy() for x in arrays]
        nan_weight = change.pop("nan_weight", False)
        f.update(change)
        if nan_weight:  # a cell of the model's weight table
            a[1][a[1].size // 2] = np.nan
        return encode_set(f, *a)

    huge = bytearray(good)  # a header that claims 10^9 relays (and nothing behind it)
    struct.pack_into("<Q", huge, 24 + 8 * 22, 2 + 3 * 10**9)
    struct.pack_into("<Q", huge, 16, 512 + 8 * (400 + 2 + 3 * 10**9 + 1 + 10**9))
    return good, {
        "a NaN weight": (with_(nan_weight=True), "NaN or infinite"),
        "10^9 relays": (bytes(huge), "beyond the target's memory"),
        "a negative fs": (with_(fs=-2000.0), "sampling rate"),
        "limits outside the rated range": (with_(u_hi=6.0), "rated range"),
    }


def test_invalid_parameter_sets_are_refused_with_a_reason_and_the_target_serves_on(
    spec, local_target
):
    import hashlib

    from msmctl.backends import protocol as proto
    from msmctl.backends.udp import Link, TargetError, run_set

    tp = local_target(spec)
    link = Link(tp.address, str(tp.key_file))
    good, bad = _sets(spec)
    for what, (blob, reason) in bad.items():
        with link.open() as sess, pytest.raises(TargetError, match=reason):
            run_set(sess, blob)
        assert tp.proc.poll() is None, what
    # a truncated upload: half the set, then ARM
    with link.open() as sess:
        h = hashlib.sha256(good).digest()
        sess.request(proto.UPLOAD, proto.upload(h, len(good), 0, good[:1024]))
        with pytest.raises(TargetError, match="incomplete"):
            sess.request(proto.ARM, h)
    with link.open() as sess:  # and the target serves on: the valid set runs
        run = run_set(sess, good)
        run.discard()
    assert run.status == "completed" and run.records.size == 400
    err = tp.stderr()
    assert "runtime error" not in err and "AddressSanitizer" not in err


IDENT = """\
name: udp-ident-kill
kind: identification
seed: 4
sim: {fs: 2000.0, duration: 1.0}
model: {include: hysteresis/actuator_piecewise.yaml}
plant:
  dynamics: {num: [45.57], den: [1.0, 737.9, 5.439e5], delay: 0.002, normalise: true}
sensor: {include: sensor/laser.yaml}
identifier: {method: nnls, mesh: {n: 12}}
excitation:
  - {type: triangle, amplitude: 2.5, offset: 2.5, frequency: 1.0,
     phase: -1.5707963267948966, units: A}
validation: {duration: 2.0, seed: 11}
"""


def test_a_host_killed_between_phases_leaves_the_measured_phase_on_disk(tmp_path, local_target):
    spec = write_yaml(tmp_path / "ident.yaml", IDENT)
    tp = local_target(spec)
    out = tmp_path / "out"
    host = _run_in_child(spec, tp, out)
    _wait_for(tp, "run start", count=2)  # the validation run: the excitation is fetched
    time.sleep(0.3)
    host.kill()
    host.wait(10)
    (kept,) = (out / "recovered").glob("*-excitation-*.h5")
    rec = read_run(kept)
    assert rec.status == "completed" and rec.signals["u"].size == FS
    assert "the excitation phase" in rec.attrs["message"]
    assert not list(out.glob("*.h5"))
    _wait_for(tp, "run end", count=2, timeout=5.0)
    # the next run stores the killed validation run first, then measures anew; the
    # phases of a run stored whole are not left behind
    res = CliRunner().invoke(app, ["run", str(spec), *target_args(tp), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert _main_file(out).status == "completed"
    left = sorted(p.name for p in (out / "recovered").glob("*.h5"))
    assert len(left) == 2 and sum("-excitation-" in n for n in left) == 1, left


def test_the_overrun_policy_disarms_a_stalled_target_at_0_a_and_keeps_every_sample(
    spec, tmp_path, local_target
):
    """A target stalled for 150 ms (SIGSTOP) has missed 300 deadlines in a row; 50 ms of
    them (the default policy) disarm the run: 0 A at once, the log kept, the run failed."""
    import os

    from msmctl.backends.paramset import open_loop
    from msmctl.backends.udp import Link, run_set

    tp = local_target(spec)
    # the rig's default policy: overruns in the first 0.1 s ignored, then 50 ms in a row
    link = Link(tp.address, str(tp.key_file), overrun_max_row_s=0.05)
    u = np.full(N, 2.0)
    with link.open() as sess:
        import threading

        def stall():
            _wait_for(tp, "run start")
            time.sleep(0.5)
            os.kill(tp.proc.pid, signal.SIGSTOP)
            time.sleep(0.15)
            os.kill(tp.proc.pid, signal.SIGCONT)

        staller = threading.Thread(target=stall)
        staller.start()
        run = run_set(sess, open_loop(u, fs=FS, u_lo=0.0, u_hi=5.0, **link.policy(FS)))
        staller.join()
        run.discard()
    assert run.status == "failed" and "overrun policy" in run.message, run.message
    n = run.records.size
    assert 0.5 * FS < n < N and run.lossless
    flags = run.records["flags"].astype(int)
    assert flags[-1] & 4 and run.records["u"][-1] == 2.0  # the tick after the stall
    assert run.stats["overruns"] >= 0.05 * FS  # each missed deadline counted
    assert run.stats["overruns_max_row"] >= 0.05 * FS
    assert "OVERRUN" in tp.stderr()
