"""UDP backend against the target emulator, on loopback only.

Every test starts its own emulator process (which exits by itself after one run or when
idle), runs 0.3-0.6 s at 2 kHz, and has every loop bounded in count and time.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from msmctl.backends import protocol as p
from msmctl.backends.target import Faults, FirstOrderPlant, TargetProcess
from msmctl.backends.udp import PIStandIn, parse_target, run_udp
from msmctl.errors import SpecError
from msmctl.safety import RATED_CURRENT, WATCHDOG_PERIODS, check_current_limits, clamp_current

FS = 2000.0
R = 1e-4  # 0.1 mm step reference
# generous host patience where the test is not about it (200 ms): the machine is shared,
# and a second test suite on its 2 cores stalled the target for 68 ms
PATIENT = 400
KEY = bytes(range(32))  # where no target answers


def _target(**kw) -> TargetProcess:
    return TargetProcess(max_runs=1, idle_timeout=10.0, **kw)


def _run(tp: TargetProcess, seconds: float = 0.5, **kw):
    r = np.full(round(FS * seconds), R)
    kw.setdefault("timeout_periods", PATIENT)
    kw.setdefault("key", tp.key)
    res = run_udp(("127.0.0.1", tp.port), r, FS, kw.pop("controller", PIStandIn(fs=FS)), **kw)
    runs = tp.join(10.0)
    assert len(runs) == 1
    return res, runs[0]


def test_clean_run_tracks_and_the_target_applies_the_host_commands():
    with _target() as tp:
        res, tr = _run(tp)
    n = round(FS * 0.5)
    assert res.status == "ok", res.reason
    assert res.metrics["n_received"] == n and res.metrics["lost"] == 0
    assert res.metrics["malformed"] == res.metrics["out_of_order"] == 0
    assert tr.status == "done" and tr.stats.samples_sent == n
    # the stand-in PI loop settles on the reference (closed form: integral action), unless
    # this machine stalled the loop (the currents then differ from the host's: the
    # integrator winds up at the 5 A limit; seen with two test suites on the 2 cores)
    settled = abs(res.signals["y_meas"][-50:].mean() - R) < 0.1 * R
    if not settled and (tr.stats.watchdog_trips or tr.stats.late_commands > 0.05 * n):
        pytest.skip(f"machine too loaded: {tr.stats.watchdog_trips} watchdog trips, "
                    f"{tr.stats.late_commands} late commands")
    assert settled
    # every current on the plant is one the host sent (or the watchdog's 0 A)
    assert np.all(np.isin(tr.u[tr.u != 0], res.signals["u"]))
    assert np.mean(tr.u[1:] == res.signals["u"][:-1]) > 0.5  # mostly on time, even loaded
    assert 0 < res.metrics["latency_p50"] <= res.metrics["latency_p99"]
    assert res.metrics["latency_p99"] <= res.metrics["latency_max"] < 0.1
    assert set(res.signals) >= {"t", "r", "u", "y_meas", "y"}
    assert all(v.shape == (n,) for v in res.signals.values())


def test_five_percent_loss_completes_with_every_loss_counted():
    with _target(faults=Faults(drop=0.05, seed=3)) as tp:
        res, tr = _run(tp)
    dropped = tr.stats.injected["drop"]
    assert res.status == "ok", res.reason
    assert 10 < dropped < 100  # 5 % of 1000, seeded
    assert res.metrics["lost"] == dropped
    assert res.metrics["n_received"] + res.metrics["lost"] == res.metrics["n_samples"]
    lost = ~res.signals["received"]
    assert np.all(np.isnan(res.signals["y_meas"][lost]))
    assert abs(np.nanmean(res.signals["y_meas"][-50:]) - R) < 0.1 * R


def test_garbage_and_corruption_towards_the_host_are_counted_and_ignored():
    with _target(faults=Faults(garbage=0.1, corrupt=0.05, seed=5)) as tp:
        res, tr = _run(tp)
    inj = tr.stats.injected
    assert res.status == "ok", res.reason
    assert inj["garbage"] > 10 and inj["corrupt"] > 5
    # the MAC catches every one-byte change (a changed magic or version is malformed)
    assert res.metrics["malformed"] + res.metrics["mac_failures"] == \
        inj["garbage"] + inj["corrupt"]
    assert res.metrics["mac_failures"] > 0
    assert res.metrics["lost"] == inj["corrupt"]


def test_garbage_towards_the_target_is_counted_and_ignored():
    rng = np.random.default_rng(11)
    junk = [rng.bytes(int(rng.integers(0, 80))) for _ in range(150)]
    junk += [p.Codec(bytes(32)).command(12345, 3, 3, 4.0)] * 10  # well formed, other key
    with _target() as tp:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def spray() -> None:
            time.sleep(0.05)
            for d in junk:
                sock.sendto(d, ("127.0.0.1", tp.port))
                time.sleep(0.001)

        th = threading.Thread(target=spray)
        th.start()
        res, tr = _run(tp, run_id=7)
        th.join(5.0)
        sock.close()
    assert res.status == "ok", res.reason
    # one host per run: everything from another address is dropped on the address alone
    assert tr.stats.foreign == 160 and tr.stats.malformed == tr.stats.mac_failures == 0
    assert abs(res.signals["y_meas"][-50:].mean() - R) < 0.1 * R


def test_reordered_and_delayed_samples_are_counted():
    with _target(faults=Faults(reorder=0.05, seed=2)) as tp:
        res, tr = _run(tp, seconds=0.3)
    assert res.status == "ok", res.reason
    assert 0 < res.metrics["out_of_order"] <= tr.stats.injected["reorder"]
    with _target(faults=Faults(delay=1e-3)) as tp:  # two periods late
        res, tr = _run(tp, seconds=0.3)
    assert res.status == "ok", res.reason
    assert tr.stats.late_commands > 0.9 * tr.stats.commands


def test_silent_target_makes_the_host_command_zero_and_fail_quickly():
    with _target(faults=Faults(silent_after=0.25)) as tp:
        r = np.full(round(FS * 1.0), R)
        t0 = time.perf_counter()
        # 10 ms, not the default 2.5 ms: a loaded machine can stall the target that long
        res = run_udp(("127.0.0.1", tp.port), r, FS, PIStandIn(fs=FS), timeout_periods=20,
                      key=tp.key)
        elapsed = time.perf_counter() - t0
        runs = tp.join(10.0)
    assert res.status == "failed" and "no sample from the target" in res.reason
    # it failed within 0.2 s of the silence, not at the end of the 1 s run
    assert 0.01 <= res.metrics["silent_for"] < 0.2
    assert elapsed < 0.25 + 0.2 + 0.4  # START handshake and the first period included
    last_t = res.signals["t_target"][res.signals["received"]][-1]
    assert last_t <= 0.25 + 1 / FS
    m = res.signals["t"].size
    # partial signals, up to the silence; a loaded machine can stall the paced target, so
    # fewer than 0.25 s of samples may have been sent before it went silent (seen: 312)
    assert 0.05 * FS < m <= 0.25 * FS + 2
    assert np.all(np.isfinite(res.signals["y_meas"][res.signals["received"]]))
    # the target ended the run on the host's STOP with the coil at 0 A
    (tr,) = runs
    assert tr.status == "stopped" and tr.u[-1] == 0.0
    assert tr.u.size < 0.25 * FS + 0.2 * FS


def _fake_host(port: int, key: bytes, run_id: int, seconds: float, current: float,
               answer_for: float):
    """START a run and answer SAMPLEs with ``current`` for ``answer_for`` s, then go silent."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.05)
    sock.connect(("127.0.0.1", port))
    hs, host_nonce = p.Codec(key), p.nonce()
    sock.send(hs.start(run_id, 0, FS, seconds, RATED_CURRENT, host_nonce))
    codec = None
    t_end = time.monotonic() + seconds + 2.0
    t_quiet = None
    answered = 0
    while time.monotonic() < t_end:
        try:
            data = sock.recv(100)
        except TimeoutError:
            continue
        if codec is None:
            ack = hs.decode(data)
            if isinstance(ack, p.Message) and ack.kind == p.ACK:
                codec = p.Codec(key, host_nonce, ack.c[1])
            continue
        msg = codec.decode(data)
        if not isinstance(msg, p.Message):
            continue
        if msg.kind == p.STOP:
            break
        if msg.kind == p.SAMPLE:
            if t_quiet is None:
                t_quiet = time.monotonic() + answer_for
            if time.monotonic() < t_quiet:
                answered += 1
                sock.send(codec.command(run_id, answered, msg.a, current))
    sock.close()
    return answered


def test_silent_host_makes_the_target_current_zero_within_its_watchdog():
    with _target() as tp:
        answered = _fake_host(tp.port, tp.key, 9, seconds=0.4, current=7.0, answer_for=0.15)
        (tr,) = tp.join(10.0)
    assert answered > 100
    assert tr.status == "done" and tr.stats.commands == answered
    active = np.flatnonzero(tr.u > 0)
    last_cmd = active[-1]  # the last tick that applied a host command
    # clamped to the rated 5 A while commanded, 0 A within the watchdog afterwards
    assert np.all(tr.u[active] == RATED_CURRENT[1]) and tr.stats.clamped == active.size
    assert np.all(tr.u[last_cmd + WATCHDOG_PERIODS + 1 :] == 0.0)
    assert tr.stats.watchdog_trips >= 1  # more than one if this loaded process stalled
    assert tr.stats.watchdog_periods >= tr.u.size - last_cmd - WATCHDOG_PERIODS - 2


class _InterruptAt(PIStandIn):
    def __init__(self, k_stop: int, u: float = 1.0):
        super().__init__(fs=FS)
        self.k_stop, self.u = k_stop, u

    def step(self, k, r, y_meas):
        if k == self.k_stop:
            raise KeyboardInterrupt
        return self.u, y_meas


def test_ctrl_c_commands_zero_and_returns_interrupted():
    with _target() as tp:
        res, tr = _run(tp, controller=_InterruptAt(200))
    assert res.status == "interrupted"
    assert res.signals["t"].size == 200 and np.all(res.signals["u"] == 1.0)
    assert tr.status == "stopped" and tr.u.size < 400 and tr.u[-1] == 0.0


class _StallAt(PIStandIn):
    """A host that freezes once for ``seconds`` inside its step (as a VM pause does)."""

    def __init__(self, k_stall: int, seconds: float):
        super().__init__(fs=FS)
        self.k_stall, self.seconds = k_stall, seconds

    def step(self, k, r, y_meas):
        if k == self.k_stall:
            time.sleep(self.seconds)
        return super().step(k, r, y_meas)


def test_a_stall_of_the_host_itself_is_not_taken_for_a_silent_target():
    # patience 40 periods (20 ms), a 60 ms freeze of the host: the target kept sending, its
    # samples wait in the socket, so the host must read them, not fail the run
    with _target() as tp:
        res, tr = _run(tp, controller=_StallAt(300, 0.06), timeout_periods=40)
    assert res.status == "ok", res.reason
    assert res.metrics["n_received"] + res.metrics["lost"] == res.metrics["n_samples"]
    assert res.metrics["latency_max"] >= 0.06  # the freeze is in the figures, not hidden
    assert tr.stats.watchdog_trips >= 1  # the coil went to 0 A meanwhile, as it must


def test_host_clamps_the_controller_to_the_spec_limits():
    with _target() as tp:
        res, tr = _run(tp, seconds=0.2, controller=_InterruptAt(-1, u=math.nan), limits=(0.5, 3))
    assert res.status == "ok"
    assert np.all(res.signals["u"] == 0.5) and res.metrics["clamped"] == res.signals["u"].size
    with _target() as tp:
        res, tr = _run(tp, seconds=0.2, controller=_InterruptAt(-1, u=9.0), limits=(0, 3))
    assert np.all(res.signals["u"] == 3.0) and tr.u.max() == 3.0


def test_spec_limits_outside_the_rated_range_are_refused_before_any_traffic():
    with pytest.raises(SpecError, match="rated range"):
        run_udp("127.0.0.1:9", np.zeros(10), FS, PIStandIn(), limits=(0.0, 6.0), key=KEY)
    with pytest.raises(SpecError, match="controller.limits"):
        check_current_limits(-0.1, 2.0)
    with pytest.raises(SpecError, match="above"):
        check_current_limits(3.0, 2.0)
    with pytest.raises(SpecError, match="finite"):
        check_current_limits(0.0, math.nan)
    assert check_current_limits(0, 5) == (0.0, 5.0)
    assert [clamp_current(u, 0.0, 5.0) for u in (-1.0, 2.5, 7.0, math.nan)] == [0, 2.5, 5, 0]


def test_no_target_fails_cleanly_after_the_start_timeout():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens here now
    res = run_udp(("127.0.0.1", port), np.zeros(10), FS, PIStandIn(), start_timeout=0.3,
                  key=KEY)
    assert res.status == "failed" and "START" in res.reason
    assert res.signals["t"].size == 0


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="--target"):
        parse_target("localhost")
    with pytest.raises(ValueError, match="fs"):
        run_udp("127.0.0.1:9", np.zeros(10), -1.0, PIStandIn(), key=KEY)
    with pytest.raises(ValueError, match="r:"):
        run_udp("127.0.0.1:9", np.array([np.nan]), FS, PIStandIn(), key=KEY)
    with pytest.raises(ValueError, match="key"):
        run_udp("127.0.0.1:9", np.zeros(10), FS, PIStandIn(), key=b"short")
    with pytest.raises(ValueError, match="drop"):
        Faults.parse("drop=1.5")
    with pytest.raises(ValueError, match="--fault"):
        Faults.parse("nonsense=1")
    with pytest.raises(ValueError, match="plant"):
        FirstOrderPlant(tau=0.0)


def test_target_command_reports_bad_input_on_one_line():
    from msmctl.cli.app import app

    for args in (["--fault", "drop=2"], ["--bind", "nowhere"], ["--plant", "magic"]):
        out = CliRunner().invoke(app, ["target", *args])
        assert out.exit_code == 2, (args, out.output)
        assert "Traceback" not in out.output


@pytest.mark.skipif(not hasattr(os, "getpid"), reason="needs processes")
def test_a_refused_start_fails_with_the_reason():
    with _target() as tp:
        res = run_udp(("127.0.0.1", tp.port), np.zeros(10), 1e6, PIStandIn(fs=1e6), key=tp.key)
        tp.stop()
    assert res.status == "failed" and "refused" in res.reason


def test_thesis_loop_over_udp_tracks_like_the_simulation():
    """The real step functions on both sides; RMSE within 1.5x of the simulation backend."""
    from msmctl.backends.target import LoopPlant
    from msmctl.backends.udp import LoopController
    from msmctl.blocks.loop import Controller, Plant, run_closed_loop
    from msmctl.blocks.lti import actuator_tf
    from msmctl.blocks.pi import DiscretePI
    from msmctl.blocks.sensor import Sensor

    n = round(FS * 1.0)
    t = np.arange(n) / FS
    r = 5e-5 + 3e-5 * np.sin(2 * np.pi * 2.0 * t)

    def blocks():
        plant = Plant(None, actuator_tf(), 0.002, FS)
        ctrl = Controller("feedback", Sensor(FS), DiscretePI(11279.0, 306138.0, FS), None, FS)
        return plant, ctrl

    plant, ctrl = blocks()
    sim, done = run_closed_loop(plant, ctrl, r, np.zeros(n))
    assert done == n
    plant, ctrl = blocks()
    host = LoopController(ctrl)
    host.reset()  # compile the controller's step first: the idle target would not wait
    with _target(plant=LoopPlant(plant)) as tp:
        res = run_udp(("127.0.0.1", tp.port), r, FS, host, timeout_periods=PATIENT, key=tp.key)
        (tr,) = tp.join(10.0)
    assert res.status == "ok", res.reason
    half = slice(n // 2, n)  # after the start-up transient
    rmse_sim = np.sqrt(np.mean((r[half] - sim["x"][half]) ** 2))
    rmse_udp = np.sqrt(np.mean((r[half] - tr.x[half]) ** 2))
    assert rmse_sim > 0
    st = tr.stats
    if rmse_udp >= 1.5 * rmse_sim and (st.watchdog_trips or st.overruns > 0.01 * n):
        # a real-time comparison needs a machine that keeps real time; say so, visibly
        pytest.skip(
            f"machine too loaded: {st.overruns} target overruns, "
            f"{st.watchdog_trips} watchdog trips (RMSE {rmse_udp:.3g} vs {rmse_sim:.3g})"
        )
    assert rmse_udp < 1.5 * rmse_sim
    # on-time commands reproduce the simulation sample for sample
    if tr.stats.late_commands == 0 and res.metrics["lost"] == 0:
        np.testing.assert_allclose(tr.x, sim["x"], rtol=0, atol=1e-12)
