"""Real-time target emulator: the simulated plant and sensor behind a UDP socket.

It stands in for the SpeedGoat target of the thesis (section 3.1). It binds a UDP socket,
waits for a START, then at the requested ``fs`` ticks on a monotonic clock (sleep most of
the period, spin the last :data:`SPIN_NS`); at every tick it

1. drains the received datagrams (malformed, foreign, out-of-order ones are counted and
   dropped) and keeps the newest COMMAND's current,
2. applies its watchdog: no COMMAND for ``watchdog_periods`` periods -> 0 A (counted),
3. clamps the current to the rated range :data:`msmctl.safety.RATED_CURRENT`,
4. steps the plant with that current and sends one SAMPLE with the measured displacement.

A COMMAND answering SAMPLE ``k`` is due before tick ``k + 1``; it is counted late when it
is drained at a later tick. The run ends after ``fs * duration`` ticks (the target sends
STOP) or on a STOP from the host.

Fault injection (:class:`Faults`) for tests: drop a fraction of the outgoing or incoming
datagrams (seeded), delay outgoing samples, reorder, corrupt, send random garbage, or stop
answering after a time.

The plant is any object with ``reset(fs, n)`` and ``step(k, u) -> (x, y_meas)`` (see
:class:`FirstOrderPlant`); :func:`make_plant` builds one from a ``--plant`` string.
"""

from __future__ import annotations

import math
import os
import pickle
import select
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, fields
from typing import Protocol

import numpy as np

from msmctl.backends import protocol as proto
from msmctl.blocks import loop
from msmctl.blocks.hysteresis import PiecewiseActuator
from msmctl.blocks.lti import actuator_coefficients
from msmctl.blocks.sensor import measure
from msmctl.safety import RATED_CURRENT, WATCHDOG_PERIODS
from msmctl.thesis import ACTUATOR_DELAY_S, LASER_NOISE_STD_M

#: the last part of every period is spent spinning on the clock (ns)
SPIN_NS = 100_000
#: accepted sampling rates (Hz) and run durations (s) in a START
FS_RANGE = (1.0, 20_000.0)
MAX_DURATION = 24 * 3600.0


class Plant(Protocol):
    """What the emulator needs of a simulated plant and sensor."""

    def reset(self, fs: float, n: int) -> None:
        """Prepare a run of ``n`` samples at ``fs`` Hz (allocate state, draw noise)."""

    def step(self, k: int, u: float) -> tuple[float, float]:
        """Advance over the last period with ``u`` (A; not at ``k = 0``), then measure.

        Returns ``(x, y_meas)`` (m) at tick ``k``. ``u`` is the host's answer to SAMPLE
        ``k - 1``, so ``x_k`` depends on currents up to ``k - 1`` exactly as in
        :func:`msmctl.blocks.loop.simulate`: the wire adds no sample of delay when on time.
        """


class LoopPlant:
    """The real plant: :class:`msmctl.blocks.loop.Plant` (H -> delay -> G) plus the laser.

    Parameters
    ----------
    plant : msmctl.blocks.loop.Plant
        The actuator blocks; reset at every START.
    noise : float
        Standard deviation of the laser noise (m).
    quantisation : float
        Reading step (m), 0 for none.
    seed : int
        Seed of the noise, drawn in Python at START (kernels draw no random numbers).
    """

    def __init__(self, plant, noise: float = 0.0, quantisation: float = 0.0, seed: int = 0):
        if not (noise >= 0 and quantisation >= 0):
            raise ValueError("plant: noise and quantisation must be >= 0")
        self.plant, self.noise, self.q, self.seed = plant, float(noise), float(quantisation), seed
        self._noise = np.zeros(1)

    def warm_up(self) -> None:
        """One throw-away step, so numba compiles or loads the plant's kernels now."""
        self.plant.reset()
        self._noise = np.zeros(2)
        self.step(1, 0.0)
        self.plant.reset()

    def reset(self, fs: float, n: int) -> None:
        """Fresh plant state and the run's noise."""
        if abs(fs - self.plant.fs) > 1e-9 * fs:
            raise ValueError(f"START fs {fs} Hz differs from the plant's {self.plant.fs} Hz")
        # one throw-away step so numba compiles or loads now, not inside the first period
        self.plant.reset()
        self.step(1, 0.0)
        self.plant.reset()
        rng = np.random.default_rng(self.seed)
        self._noise = rng.normal(0.0, self.noise, n) if self.noise > 0 else np.zeros(n)

    def step(self, k: int, u: float) -> tuple[float, float]:
        """See :meth:`Plant.step`; calls ``msmctl.blocks.loop``'s plant step functions."""

        if k > 0:
            self.plant.advance(u)
        x = self.plant.output()
        return x, measure(x, self._noise[k % self._noise.shape[0]], self.q)


class FirstOrderPlant:
    """STAND-IN plant until ``msmctl.blocks.loop``'s plant step exists: x' = (g u - x) / tau.

    Exact zero-order-hold discretisation; the sensor adds seeded white noise.

    Parameters
    ----------
    gain : float
        Static gain (m/A); the default maps 5 A to the 0.22 mm stroke.
    tau : float
        Time constant (s).
    noise : float
        Standard deviation of the sensor noise (m).
    seed : int
        Seed of the sensor noise.
    """

    def __init__(
        self, gain: float = 0.22e-3 / 5.0, tau: float = 2e-3, noise: float = 0.0, seed: int = 0
    ):
        if not (gain > 0 and tau > 0 and noise >= 0):
            raise ValueError("plant: gain and tau must be > 0 and noise >= 0")
        self.gain, self.tau, self.noise, self.seed = float(gain), float(tau), float(noise), seed
        self.reset(2000.0, 1)

    def reset(self, fs: float, n: int) -> None:
        """Zero the state and draw the noise of an ``n``-sample run at ``fs`` Hz."""
        self._a = math.exp(-1.0 / (fs * self.tau))
        self._x = 0.0
        rng = np.random.default_rng(self.seed)
        self._noise = rng.normal(0.0, self.noise, n) if self.noise > 0 else np.zeros(n)

    def step(self, k: int, u: float) -> tuple[float, float]:
        """Advance with ``u`` (not at ``k = 0``), then measure (noise index ``k``)."""
        if k > 0:
            self._x = self._a * self._x + (1.0 - self._a) * self.gain * u
        return self._x, self._x + self._noise[k % self._noise.shape[0]]


def make_plant(text: str | None) -> Plant:
    """Build a plant from a ``--plant`` argument.

    ``None`` or ``"thesis"`` gives the thesis's actuator at 2 kHz (staircase hysteresis,
    normalised G with its 2 ms delay, 8 um laser noise); ``"first-order"`` gives the
    simple :class:`FirstOrderPlant`
    used by the protocol tests, with options after a colon, e.g.
    ``"first-order:gain=4.4e-5,tau=0.002,noise=8e-6,seed=1"``.
    """
    if text is None or text == "thesis":
        return thesis_plant()
    name, _, opts = text.partition(":")
    if name != "first-order":
        raise ValueError(
            f"--plant: unknown plant {text!r} (available: 'thesis', a tracking or hysteresis "
            "spec file, or 'first-order[:gain=..,tau=..,noise=..,seed=..]')"
        )
    kw = _parse_kv(opts, "--plant", {"gain": float, "tau": float, "noise": float, "seed": int})
    return FirstOrderPlant(**kw)


def thesis_plant(fs: float = 2000.0) -> LoopPlant:
    """The thesis's simulated actuator (section 5.2) with the laser of Table 3.2, at ``fs``."""

    plant = loop.Plant(PiecewiseActuator(), actuator_coefficients(normalised=True),
                       ACTUATOR_DELAY_S, fs)
    return LoopPlant(plant, noise=LASER_NOISE_STD_M)


def _parse_kv(text: str, arg: str, types: dict[str, type]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, eq, val = item.partition("=")
        if not eq or key not in types:
            raise ValueError(f"{arg}: expected key=value with key in {sorted(types)}, got {item!r}")
        try:
            out[key] = types[key](val)
        except ValueError:
            raise ValueError(f"{arg}: {key}={val!r} is not a valid {types[key].__name__}") from None
    return out


@dataclass
class Faults:
    """Fault injection for tests; all probabilities per datagram, all seeded by ``seed``.

    Attributes
    ----------
    drop : float
        Fraction of outgoing SAMPLEs dropped.
    drop_in : float
        Fraction of incoming COMMANDs ignored.
    delay : float
        Extra delay of every outgoing SAMPLE (s), rounded up to whole periods.
    reorder : float
        Probability that a SAMPLE is held back and sent after the next one.
    corrupt : float
        Probability that a SAMPLE gets one byte changed in transit.
    garbage : float
        Probability per period of an extra datagram of random bytes to the host.
    silent_after : float or None
        Time after START (s) after which the target sends nothing more.
    seed : int
        Seed of the fault draws.
    """

    drop: float = 0.0
    drop_in: float = 0.0
    delay: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    garbage: float = 0.0
    silent_after: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "drop_in", "reorder", "corrupt", "garbage"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"--fault {name}: a probability in [0, 1], got {v}")
        if not self.delay >= 0.0:
            raise ValueError(f"--fault delay: must be >= 0 s, got {self.delay}")
        if self.silent_after is not None and not self.silent_after >= 0.0:
            raise ValueError(f"--fault silent_after: must be >= 0 s, got {self.silent_after}")

    @classmethod
    def parse(cls, text: str | None) -> Faults:
        """Parse ``"drop=0.05,delay=0.001,silent_after=1,seed=3"`` (empty: no faults)."""
        types = {f.name: (int if f.name == "seed" else float) for f in fields(cls)}
        return cls(**_parse_kv(text or "", "--fault", types))


@dataclass
class TargetStats:
    """Counters of one run on the target."""

    samples_sent: int = 0
    commands: int = 0
    malformed: int = 0
    foreign: int = 0
    out_of_order: int = 0
    late_commands: int = 0
    clamped: int = 0
    watchdog_trips: int = 0
    watchdog_periods: int = 0
    overruns: int = 0
    injected: dict[str, int] = field(default_factory=dict)


@dataclass
class TargetRun:
    """What the target recorded during one run (arrays have one entry per tick)."""

    run_id: int
    fs: float
    status: str
    stats: TargetStats
    u: np.ndarray  #: current applied to the plant (A)
    x: np.ndarray  #: true displacement (m)
    y_meas: np.ndarray  #: measured displacement sent to the host (m)
    tick_ns: np.ndarray  #: tick time since START (ns)


class TargetEmulator:
    """The emulator; :meth:`serve` runs it in the foreground, :meth:`start` in a thread.

    Parameters
    ----------
    bind : (str, int)
        Address to bind; port 0 picks an ephemeral port, see :attr:`port`.
    plant : Plant, optional
        The simulated plant and sensor (default: the stand-in :class:`FirstOrderPlant`).
    faults : Faults, optional
        Fault injection (default: none).
    watchdog_periods : int
        Periods without a COMMAND after which the current goes to 0 A.
    """

    def __init__(
        self,
        bind: tuple[str, int] = ("127.0.0.1", 0),
        plant: Plant | None = None,
        faults: Faults | None = None,
        watchdog_periods: int = WATCHDOG_PERIODS,
    ):
        if not 1 <= int(watchdog_periods) <= WATCHDOG_PERIODS:
            # the watchdog can be made stricter, never switched off or loosened
            raise ValueError(f"watchdog_periods: must be in [1, {WATCHDOG_PERIODS}]")
        self.plant = plant if plant is not None else FirstOrderPlant()
        warm_up = getattr(self.plant, "warm_up", None)
        if warm_up is not None:
            # compile (or load) the plant's kernels before the port is announced, so a
            # fresh machine answers START within the host's start timeout
            warm_up()
        self.faults = faults if faults is not None else Faults()
        self.watchdog_periods = int(watchdog_periods)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.runs: list[TargetRun] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._buf = bytearray(2048)

    # -- lifecycle ---------------------------------------------------------------------
    def serve(self, max_runs: int | None = None, idle_timeout: float | None = None) -> None:
        """Serve runs until :meth:`stop`, ``max_runs`` runs, or ``idle_timeout`` s idle."""
        idle_since = time.monotonic()
        while not self._stop.is_set():
            if max_runs is not None and len(self.runs) >= max_runs:
                return
            if idle_timeout is not None and time.monotonic() - idle_since > idle_timeout:
                return
            got = self._recv(timeout=0.05)
            if got is None:
                continue
            msg, addr = got
            if isinstance(msg, proto.DecodeError):
                continue
            if msg.kind == proto.HEARTBEAT:
                self._send(proto.encode_ack(msg.run_id, proto.HEARTBEAT), addr)
            elif msg.kind == proto.START:
                fs, duration = msg.a, msg.b
                n = round(fs * duration)
                if not (
                    FS_RANGE[0] <= fs <= FS_RANGE[1] and 0 < duration <= MAX_DURATION and n >= 1
                ):
                    self._send(proto.encode_ack(msg.run_id, proto.START, proto.ACK_REFUSED), addr)
                    continue
                self._send(proto.encode_ack(msg.run_id, proto.START, proto.ACK_OK, n), addr)
                self.runs.append(self._run(msg.run_id, fs, n, addr))
                idle_since = time.monotonic()

    def start(self, max_runs: int | None = None, idle_timeout: float | None = None) -> None:
        """Run :meth:`serve` in a daemon thread (note: it competes with the host for the GIL)."""
        self._thread = threading.Thread(
            target=self.serve, args=(max_runs, idle_timeout), daemon=True, name="msm-target"
        )
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving (the current run ends at its next tick) and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.sock.close()

    # -- io ----------------------------------------------------------------------------
    def _recv(self, timeout: float = 0.0):
        """One datagram as ``(Message | DecodeError, addr)``, or ``None`` if none came."""
        try:
            n, addr = self.sock.recvfrom_into(self._buf)
        except BlockingIOError:
            if timeout <= 0.0:
                return None
            if not select.select([self.sock], [], [], timeout)[0]:
                return None
            try:
                n, addr = self.sock.recvfrom_into(self._buf)
            except (BlockingIOError, ConnectionError):
                return None
        except ConnectionError:  # ICMP from a host that went away
            return None
        return proto.decode(memoryview(self._buf)[:n]), addr

    def _send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except (BlockingIOError, ConnectionError):  # best effort, like the wire
            pass

    # -- one run -----------------------------------------------------------------------
    def _run(self, run_id: int, fs: float, n: int, host) -> TargetRun:
        f = self.faults
        rng = np.random.default_rng(f.seed)
        st = TargetStats(
            injected={
                k: 0
                for k in ("drop", "drop_in", "delay", "reorder", "corrupt", "garbage", "silent")
            }
        )
        u_rec = np.zeros(n)
        x_rec = np.full(n, np.nan)
        y_rec = np.full(n, np.nan)
        tick_rec = np.zeros(n, dtype=np.int64)
        self.plant.reset(fs, n)
        period = 1e9 / fs
        delay_ticks = math.ceil(f.delay * fs - 1e-9) if f.delay > 0 else 0
        silent_ns = None if f.silent_after is None else int(f.silent_after * 1e9)
        # (release tick, reordered?, datagram): outgoing samples held for delay/reorder
        pending: list[tuple[int, int, bytes]] = []
        silent = False
        current = 0.0  # newest commanded current (A)
        last_cmd_seq = -1
        last_cmd_tick = -1  # START counts as heard at tick -1
        last_cmd_ns = time.perf_counter_ns()
        wd_ns = self.watchdog_periods * period
        tripped = False
        status = "done"
        lo, hi = RATED_CURRENT
        t0 = time.perf_counter_ns() + int(period)  # first tick one period after START
        k = 0
        while k < n:
            due = t0 + int(k * period)
            _wait_until(due)
            now = time.perf_counter_ns()
            if now - due > period:
                st.overruns += 1
            # 1. drain what the host sent
            stopped = False
            while True:
                got = self._recv()
                if got is None:
                    break
                msg, addr = got
                if isinstance(msg, proto.DecodeError):
                    st.malformed += 1
                    continue
                if addr != host or msg.run_id != run_id:
                    st.foreign += 1
                    continue
                if msg.kind == proto.COMMAND:
                    if f.drop_in and rng.random() < f.drop_in:
                        st.injected["drop_in"] += 1
                        continue
                    if msg.seq < last_cmd_seq or msg.seq >= k:
                        st.out_of_order += 1  # older than one applied, or answers no sample
                        continue
                    # the same seq again is the host's re-sent (0 A) final word: newest wins
                    st.commands += 1
                    if msg.seq < k - 1:
                        st.late_commands += 1
                    last_cmd_seq, last_cmd_tick, current = msg.seq, k, msg.a
                    last_cmd_ns = now
                elif msg.kind == proto.STOP:
                    stopped = True
                elif msg.kind == proto.HEARTBEAT:
                    self._send(proto.encode_ack(run_id, proto.HEARTBEAT), host)
                elif msg.kind == proto.START:
                    self._send(proto.encode_ack(msg.run_id, proto.START, proto.ACK_BUSY), addr)
            if stopped or self._stop.is_set():
                # a stopped run ends with one recorded tick at 0 A: the coil is off
                x, y = self.plant.step(k, 0.0)
                u_rec[k], x_rec[k], y_rec[k], tick_rec[k] = 0.0, x, y, now - t0
                k += 1
                status = "stopped"
                break
            # 2. watchdog, 3. clamp
            # silent for N ticks *and* N periods of time: the catch-up burst of ticks after
            # a stall of this process (commands queued meanwhile) is no silence of the host
            if k - last_cmd_tick > self.watchdog_periods and now - last_cmd_ns > wd_ns:
                u = 0.0
                st.watchdog_periods += 1
                if not tripped:
                    st.watchdog_trips += 1
                    tripped = True
            else:
                tripped = False
                u = current
                if not lo <= u <= hi:
                    st.clamped += 1
                    u = lo if u < lo else hi
            # 4. plant, sample
            x, y = self.plant.step(k, u)
            u_rec[k], x_rec[k], y_rec[k], tick_rec[k] = u, x, y, now - t0
            silent = silent_ns is not None and now - t0 >= silent_ns
            if silent:
                st.injected["silent"] += 1
            else:
                self._emit(
                    proto.encode_sample(run_id, k, now - t0, y), k, delay_ticks, pending, rng, st
                )
                if pending and pending[0][0] <= k:
                    pending.sort(key=lambda p: p[:2])  # stable: reordered ones go last
                    for p in [p for p in pending if p[0] <= k]:
                        self._send(p[2], host)
                    pending[:] = [p for p in pending if p[0] > k]
                if f.garbage and rng.random() < f.garbage:
                    st.injected["garbage"] += 1
                    self._send(rng.bytes(int(rng.integers(1, 64))), host)
            k += 1
        # the run is over, tell the host (three times, in case of drops)
        if status == "done" and not silent:
            for _ in range(3):
                self._send(proto.encode_stop(run_id, proto.STOP_DONE), host)
        return TargetRun(run_id, fs, status, st, u_rec[:k], x_rec[:k], y_rec[:k], tick_rec[:k])

    def _emit(self, data: bytes, k: int, delay_ticks: int, pending, rng, st: TargetStats) -> None:
        """Queue one SAMPLE through the fault injector."""
        f = self.faults
        if f.drop and rng.random() < f.drop:
            st.injected["drop"] += 1
            return
        st.samples_sent += 1
        if f.corrupt and rng.random() < f.corrupt:
            st.injected["corrupt"] += 1
            b = bytearray(data)
            pos = int(rng.integers(0, len(b)))
            b[pos] ^= int(rng.integers(1, 256))
            data = bytes(b)
        release = k + delay_ticks
        if delay_ticks:
            st.injected["delay"] += 1
        reordered = 0
        if f.reorder and rng.random() < f.reorder:
            st.injected["reorder"] += 1
            release += 1  # goes out after the next tick's sample
            reordered = 1
        pending.append((release, reordered, data))


def _wait_until(due_ns: int) -> None:
    """Sleep most of the way to ``due_ns`` (perf_counter_ns), spin the rest."""
    rest = due_ns - time.perf_counter_ns() - SPIN_NS
    if rest > 0:
        time.sleep(rest * 1e-9)
    while time.perf_counter_ns() < due_ns:
        pass


class TargetProcess:
    """An emulator in its own Python process, as a real target would be (no shared GIL).

    The child (``python -m msmctl.backends.target``) gets its settings and hands back the
    bound port and, at the end, its :class:`TargetRun` records, pickled over its pipes.

    Parameters
    ----------
    plant : Plant or str, optional
        A picklable plant, or a ``--plant`` string for :func:`make_plant`.
    faults : Faults, optional
        Fault injection.
    watchdog_periods : int
        See :class:`TargetEmulator`.
    max_runs, idle_timeout : optional
        Passed to :meth:`TargetEmulator.serve`; the process exits when either is reached.
    start_timeout : float
        Time (s) allowed for the child to start and bind.
    """

    def __init__(
        self,
        plant: Plant | str | None = None,
        faults: Faults | None = None,
        watchdog_periods: int = WATCHDOG_PERIODS,
        max_runs: int | None = None,
        idle_timeout: float | None = None,
        start_timeout: float = 30.0,
    ):
        cfg = (plant, faults, watchdog_periods, max_runs, idle_timeout)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "msmctl.backends.target"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        self._proc.stdin.write(pickle.dumps(cfg))
        self._proc.stdin.flush()
        self.runs: list[TargetRun] | None = None
        got = self._read(start_timeout)
        if not isinstance(got, int):
            self._proc.kill()
            self._proc.wait()
            if isinstance(got, BaseException):
                raise got
            raise RuntimeError("target emulator process did not start")
        self.port: int = got

    def _read(self, timeout: float):
        if not select.select([self._proc.stdout], [], [], timeout)[0]:
            return None
        try:
            return pickle.load(self._proc.stdout)
        except (EOFError, pickle.UnpicklingError):
            return None

    def join(self, timeout: float = 10.0) -> list[TargetRun]:
        """Wait for the child to end by itself (``max_runs``/``idle_timeout``); its runs."""
        if self.runs is None:
            self.runs = self._read(timeout)
        if self.runs is None:
            return self.stop()
        self._proc.wait(timeout)
        return self.runs

    def stop(self, timeout: float = 5.0) -> list[TargetRun]:
        """Ask the child to stop (its current run ends at the next tick); its runs."""
        if self._proc.stdin and not self._proc.stdin.closed:
            try:
                self._proc.stdin.close()  # EOF on the child's stdin means stop
            except OSError:
                pass
        if self.runs is None:
            self.runs = self._read(timeout)
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        return self.runs or []

    def __enter__(self) -> TargetProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _child_main() -> None:
    """Entry point of :class:`TargetProcess`'s child."""
    out = sys.stdout.buffer
    sys.stdout = sys.stderr  # keep the pickle channel clean
    plant, faults, watchdog_periods, max_runs, idle_timeout = pickle.load(sys.stdin.buffer)
    try:
        if isinstance(plant, str):  # None keeps the emulator's first-order default
            plant = make_plant(plant)
        emu = TargetEmulator(plant=plant, faults=faults, watchdog_periods=watchdog_periods)
    except Exception as exc:  # handed to the parent, which raises it
        pickle.dump(exc, out)
        out.flush()
        return

    fd = sys.stdin.fileno()

    def watch_parent() -> None:
        # unbuffered reads until EOF: the parent closed the pipe or died
        while os.read(fd, 4096):
            pass
        emu._stop.set()

    threading.Thread(target=watch_parent, daemon=True).start()
    pickle.dump(emu.port, out)
    out.flush()
    try:
        emu.serve(max_runs=max_runs, idle_timeout=idle_timeout)
    finally:
        pickle.dump(emu.runs, out)
        out.flush()
        emu.sock.close()


if __name__ == "__main__":
    # through the package module, so the pickled records name msmctl.backends.target
    from msmctl.backends.target import _child_main as main

    main()
