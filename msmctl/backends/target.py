"""Real-time target emulator: the simulated plant and sensor behind a UDP socket.

It stands in for the SpeedGoat target of the thesis (section 3.1) and speaks protocol
version 2 (:mod:`msmctl.backends.protocol`). It binds a UDP socket, waits for an
authenticated START, checks it (sampling rate against its plant's, duration against what
it can hold, current limits against the rated range; a bad START gets an ACK with the
reason and the emulator serves on), then at the requested ``fs`` ticks on a monotonic
clock (sleep most of the period, spin the last :data:`SPIN_NS`); at every tick it

1. drains the received datagrams: those from any address but the run's host are dropped on
   their address alone (their STARTs answered BUSY), the host's must pass the MAC and carry
   a newer ``seq``; it keeps the newest COMMAND's current,
2. applies its watchdog: no COMMAND for ``watchdog_periods`` periods -> 0 A (counted,
   logged); no COMMAND for :data:`HOST_LOST_S` ends the run (the host is gone),
3. clamps the current to the tighter of the START's limits and
   :data:`msmctl.safety.RATED_CURRENT` (counted),
4. steps the plant with that current and sends one SAMPLE with the measured displacement
   and the current applied.

A COMMAND answering SAMPLE ``k`` is due before tick ``k + 1``; it is counted late when it
is drained at a later tick. The run ends after ``fs * duration`` ticks (the target sends
STOP) or on a STOP from the host. Records grow chunk by chunk as the run goes. Between
runs no current is applied (a real target's output stage holds 0 A while no run is on).

Every event (START with its sender, refusal, BUSY, first MAC failure per sender, watchdog
trip, end of run with its counters) is one line in :attr:`TargetEmulator.events` and is
passed to the ``log`` callable (``msmctl target`` prints them).

Fault injection (:class:`Faults`) for tests: drop a fraction of the outgoing or incoming
datagrams (seeded), delay outgoing samples, reorder, corrupt, send random garbage, or stop
answering after a time.

The plant is any object with ``reset(fs, n)``, ``step(k, u) -> (x, y_meas)`` and ``fs``
(its sampling rate, or None for any; see :class:`FirstOrderPlant`); :func:`make_plant`
builds one from a ``--plant`` string.
"""

from __future__ import annotations

import gc
import math
import os
import pickle
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Protocol

import numpy as np

from msmctl.backends import protocol as proto
from msmctl.backends.realtime import realtime_priority
from msmctl.blocks import loop
from msmctl.blocks.hysteresis import PiecewiseActuator
from msmctl.blocks.lti import actuator_coefficients
from msmctl.blocks.sensor import measure
from msmctl.safety import RATED_CURRENT, WATCHDOG_PERIODS
from msmctl.thesis import ACTUATOR_DELAY_S, LASER_NOISE_STD_M

#: the last part of every period is spent spinning on the clock (ns)
SPIN_NS = 100_000
#: accepted sampling rates (Hz) in a START
FS_RANGE = (1.0, 20_000.0)
#: longest run the emulator holds in memory, in samples (32 bytes each: 230 MB; 1 h at 2 kHz)
MAX_SAMPLES = 7_200_000
#: a run whose host sent no COMMAND for this long (s) ends: the host is gone
HOST_LOST_S = 1.0
#: samples of sensor noise drawn at a time (the run's noise is drawn as it goes)
NOISE_CHUNK = 65_536


class Plant(Protocol):
    """What the emulator needs of a simulated plant and sensor."""

    #: the plant's sampling rate (Hz); a START at another rate is refused (None: any)
    fs: float | None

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
        self._noise = _Noise(self.noise, seed)

    @property
    def fs(self) -> float:
        """The plant's sampling rate (Hz)."""
        return float(self.plant.fs)

    def warm_up(self) -> None:
        """One throw-away step, so numba compiles or loads the plant's kernels now."""
        self.plant.reset()
        self.step(1, 0.0)
        self.plant.reset()
        self._noise = _Noise(self.noise, self.seed)

    def reset(self, fs: float, n: int) -> None:
        """Fresh plant state and the run's noise."""
        if abs(fs - self.plant.fs) > 1e-9 * fs:
            raise ValueError(f"START fs {fs} Hz differs from the plant's {self.plant.fs} Hz")
        # one throw-away step so numba compiles or loads now, not inside the first period
        self.warm_up()

    def step(self, k: int, u: float) -> tuple[float, float]:
        """See :meth:`Plant.step`; calls ``msmctl.blocks.loop``'s plant step functions."""

        if k > 0:
            self.plant.advance(u)
        x = self.plant.output()
        return x, measure(x, self._noise.at(k), self.q)


class _Noise:
    """Seeded white sensor noise, drawn :data:`NOISE_CHUNK` samples at a time (the same
    values as one draw of the whole run: the generator's stream is sequential)."""

    def __init__(self, std: float, seed: int) -> None:
        self.std = float(std)
        self._rng = np.random.default_rng(seed)
        self._start, self._values = 0, self._draw()

    def _draw(self) -> np.ndarray:
        if self.std > 0:
            return self._rng.normal(0.0, self.std, NOISE_CHUNK)
        return np.zeros(NOISE_CHUNK)

    def at(self, k: int) -> float:
        """The noise of sample ``k`` (samples are asked for in order)."""
        while k >= self._start + NOISE_CHUNK:
            self._start, self._values = self._start + NOISE_CHUNK, self._draw()
        return float(self._values[k - self._start]) if k >= self._start else 0.0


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
        self.fs = None  # any sampling rate
        self.reset(2000.0, 1)

    def reset(self, fs: float, n: int) -> None:
        """Zero the state and start the noise of a run at ``fs`` Hz."""
        self._a = math.exp(-1.0 / (fs * self.tau))
        self._x = 0.0
        self._noise = _Noise(self.noise, self.seed)

    def step(self, k: int, u: float) -> tuple[float, float]:
        """Advance with ``u`` (not at ``k = 0``), then measure (noise index ``k``)."""
        if k > 0:
            self._x = self._a * self._x + (1.0 - self._a) * self.gain * u
        return self._x, self._x + self._noise.at(k)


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
    """Counters of one run on the target (datagrams dropped are counted by cause)."""

    samples_sent: int = 0
    commands: int = 0
    malformed: int = 0  #: wrong size, magic, kind or value
    mac_failures: int = 0  #: from the run's host, failing authentication
    replayed: int = 0  #: from the run's host, authentic but not newer (``seq``)
    foreign: int = 0  #: from any other address, dropped on the address alone
    busy_answers: int = 0  #: STARTs of other hosts answered BUSY
    old_version: int = 0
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
    host: tuple[str, int] = ("", 0)  #: the address that started the run
    limits: tuple[float, float] = RATED_CURRENT  #: current range applied (A)
    started: float = 0.0  #: wall-clock time of the first tick (s since the epoch)


class _Record:
    """The run's signals, grown chunk by chunk (a long run allocates as it goes)."""

    CHUNK = 65_536

    def __init__(self) -> None:
        self._done: list[np.ndarray] = []
        self._new()

    def _new(self) -> None:
        self._cur = np.zeros((4, self.CHUNK))
        self._i = 0

    def add(self, u: float, x: float, y: float, t_ns: int) -> None:
        c, i = self._cur, self._i
        c[0, i], c[1, i], c[2, i], c[3, i] = u, x, y, t_ns
        self._i = i + 1
        if self._i == self.CHUNK:
            self._done.append(c)
            self._new()

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(u, x, y_meas, tick_ns)`` of every tick recorded."""
        a = np.concatenate([*self._done, self._cur[:, : self._i]], axis=1)
        return a[0], a[1], a[2], a[3].astype(np.int64)


class TargetEmulator:
    """The emulator; :meth:`serve` runs it in the foreground, :meth:`start` in a thread.

    It speaks protocol version 2 (:mod:`msmctl.backends.protocol`): every datagram is
    authenticated under ``key``; a run, once started, is served to the address that started
    it only (other senders' datagrams are dropped on their address, their STARTs answered
    BUSY); the current applied is clamped to the tighter of the START's limits and
    :data:`msmctl.safety.RATED_CURRENT`; bad STARTs are refused with a reason and the
    emulator goes on serving.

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
    key : bytes
        The key shared with the host (:func:`msmctl.backends.protocol.load_key`).
    max_samples : int
        Longest run accepted, in samples (what the target holds in memory: 32 bytes each).
    log : callable, optional
        Called with each event line (also kept in :attr:`events`).
    """

    def __init__(
        self,
        bind: tuple[str, int] = ("127.0.0.1", 0),
        plant: Plant | None = None,
        faults: Faults | None = None,
        watchdog_periods: int = WATCHDOG_PERIODS,
        *,
        key: bytes,
        max_samples: int = MAX_SAMPLES,
        log: Callable[[str], None] | None = None,
    ):
        if not 1 <= int(watchdog_periods) <= WATCHDOG_PERIODS:
            # the watchdog can be made stricter, never switched off or loosened
            raise ValueError(f"watchdog_periods: must be in [1, {WATCHDOG_PERIODS}]")
        if not 1 <= int(max_samples) <= MAX_SAMPLES:
            raise ValueError(f"max_samples: must be in [1, {MAX_SAMPLES}]")
        self.plant = plant if plant is not None else FirstOrderPlant()
        warm_up = getattr(self.plant, "warm_up", None)
        if warm_up is not None:
            # compile (or load) the plant's kernels before the port is announced, so a
            # fresh machine answers START within the host's start timeout
            warm_up()
        self.faults = faults if faults is not None else Faults()
        self.watchdog_periods = int(watchdog_periods)
        self.max_samples = int(max_samples)
        self._key = bytes(key)
        self._hs = proto.Codec(self._key)  # START and its ACK
        self._nonces: OrderedDict[int, None] = OrderedDict()  # host nonces seen
        self._logged: set[tuple[str, object]] = set()  # (event, sender) logged once
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # room for a flood between two ticks, so the host's COMMAND is not dropped with it
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.runs: list[TargetRun] = []
        self.events: list[str] = []
        self._log = log
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._buf = bytearray(2048)
        self._seq = 0  # this side's datagram counter in the current context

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
            data, addr = got
            msg = self._hs.decode(data)
            if isinstance(msg, proto.DecodeError):
                self._dropped(msg, addr, data)
                continue
            if msg.kind == proto.HEARTBEAT:
                self._send(self._hs.ack(msg.run_id, 0, proto.HEARTBEAT), addr)
            elif msg.kind == proto.START:
                run = self._start(msg, addr)
                if run is not None:
                    self.runs.append(run)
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

    # -- events ------------------------------------------------------------------------
    def event(self, line: str) -> None:
        """Record one log line (and pass it to ``log``)."""
        self.events.append(line)
        if len(self.events) > 10_000:  # a long-lived target keeps its recent history
            del self.events[:5_000]
        if self._log is not None:
            self._log(line)

    def _once(self, what: str, sender, line: str) -> None:
        """Log ``line`` the first time ``what`` comes from ``sender`` (floods log once)."""
        if (what, sender) not in self._logged and len(self._logged) < 4096:
            self._logged.add((what, sender))
            self.event(line)

    def _dropped(self, err: proto.DecodeError, addr, data, st: TargetStats | None = None
                 ) -> None:
        who = _addr(addr)
        if err is proto.DecodeError.VERSION:
            v = proto.peek_version(data)
            self._once("version", addr, f"refused: protocol version {v} datagram from {who} "
                       f"(this target speaks version {proto.VERSION})")
            if st is not None:
                st.old_version += 1
        elif err is proto.DecodeError.MAC:
            self._once("mac", addr, f"dropped: datagram from {who} fails authentication "
                       "(wrong key, forged, or of another run); further ones counted")
            if st is not None:
                st.mac_failures += 1
        elif st is not None:
            st.malformed += 1

    # -- io ----------------------------------------------------------------------------
    def _recv(self, timeout: float = 0.0):
        """One datagram as ``(memoryview, addr)``, or ``None`` if none came."""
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
        return memoryview(self._buf)[:n], addr

    def _send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except (BlockingIOError, ConnectionError):  # best effort, like the wire
            pass

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    # -- START ---------------------------------------------------------------------------
    def _start(self, msg: proto.Message, addr) -> TargetRun | None:
        """Check a START; refuse it (ACK with the reason) or run it."""
        fs, duration, (lo, hi), host_nonce = msg.a, msg.b, msg.c, msg.d
        plant_fs = getattr(self.plant, "fs", None)
        r_lo, r_hi = RATED_CURRENT
        finite = all(map(math.isfinite, (fs, duration, lo, hi))) and fs > 0 and duration > 0
        n = min(round(fs * duration), self.max_samples + 1) if finite else 0
        eff = (max(lo, r_lo), min(hi, r_hi))
        refusal = None
        if not finite:
            refusal = (proto.REFUSE_VALUE, 0.0)
        elif host_nonce in self._nonces:
            refusal = (proto.REFUSE_REPLAY, 0.0)
        elif not FS_RANGE[0] <= fs <= FS_RANGE[1] or (
                plant_fs is not None and abs(fs - plant_fs) > 1e-9 * plant_fs):
            refusal = (proto.REFUSE_FS, float(plant_fs or 0.0))
        elif not 1 <= n <= self.max_samples:
            refusal = (proto.REFUSE_DURATION, self.max_samples / fs)
        elif not eff[0] <= eff[1]:
            refusal = (proto.REFUSE_LIMITS, 0.0)
        if refusal is not None:
            code, value = refusal
            self.event(f"refused START of run {msg.run_id} from {_addr(addr)}: "
                       f"{proto.REFUSE_TEXT[code]} (asked fs {fs:g} Hz, {duration:g} s, "
                       f"limits [{lo:g}, {hi:g}] A; value {value:g})")
            self._send(self._hs.ack(msg.run_id, 0, proto.START, proto.ACK_REFUSED, value,
                                    host_nonce, 0, code), addr)
            return None
        self._nonces[host_nonce] = None
        if len(self._nonces) > 65_536:
            self._nonces.popitem(last=False)
        target_nonce = proto.nonce()
        ack = self._hs.ack(msg.run_id, 0, proto.START, proto.ACK_OK, n, host_nonce,
                           target_nonce)
        self.event(f"run {msg.run_id}: START from {_addr(addr)}: {n} samples at {fs:g} Hz, "
                   f"current within [{eff[0]:g}, {eff[1]:g}] A (asked [{lo:g}, {hi:g}], "
                   f"rated [{r_lo:g}, {r_hi:g}])")
        self._send(ack, addr)
        codec = proto.Codec(self._key, host_nonce, target_nonce)
        gc_was = gc.isenabled()
        gc.disable()  # no collector pause inside the ticks (seen: a 147 ms silence)
        try:
            with realtime_priority():
                run = self._run(msg.run_id, fs, n, addr, codec, ack, host_nonce, eff)
        finally:
            if gc_was:
                gc.enable()
        s = run.stats
        self.event(f"run {run.run_id}: {run.status} after {run.u.size} of {n} samples: "
                   f"{s.commands} commands ({s.late_commands} late), {s.clamped} clamped to "
                   f"[{eff[0]:g}, {eff[1]:g}] A, {s.mac_failures} MAC failures, "
                   f"{s.replayed} replayed, {s.foreign} from other senders "
                   f"({s.busy_answers} BUSY), {s.watchdog_trips} watchdog trips, "
                   f"{s.overruns} overruns")
        return run

    # -- one run -----------------------------------------------------------------------
    def _drain(self, run_id: int, host, codec: proto.Codec, ack: bytes, host_nonce: int,
               st: TargetStats, last_seq: int) -> tuple[list[proto.Message], int]:
        """Every datagram received since the last tick: the run's host's authentic, newer
        ones decoded, the rest counted and dropped (other senders' on their address)."""
        out: list[proto.Message] = []
        busy_budget = 4  # BUSY answers per tick: a START flood gets no amplification
        while True:
            got = self._recv()
            if got is None:
                return out, last_seq
            data, addr = got
            is_start = len(data) == proto.SIZE and data[5] == proto.START
            if addr != host:
                st.foreign += 1
                if is_start and busy_budget:
                    busy_budget -= 1
                    self._busy(data, addr, run_id, host, st)
                continue
            if is_start:  # our host again: its ACK was lost, or it wants a new run
                m = self._hs.decode(data)
                if isinstance(m, proto.Message) and m.run_id == run_id and m.d == host_nonce:
                    self._send(ack, host)
                elif isinstance(m, proto.Message):
                    self._busy(data, addr, run_id, host, st)
                else:
                    self._dropped(m, addr, data, st)
                continue
            msg = codec.decode(data)
            if isinstance(msg, proto.DecodeError):
                self._dropped(msg, addr, data, st)
                continue
            if msg.run_id != run_id:
                st.foreign += 1
                continue
            if msg.seq <= last_seq:
                st.replayed += 1
                continue
            last_seq = msg.seq
            out.append(msg)

    def _busy(self, data, addr, run_id: int, host, st: TargetStats) -> None:
        m = self._hs.decode(data)
        if not isinstance(m, proto.Message):
            self._dropped(m, addr, data)  # logged once; counted as foreign, not as the host's
            return
        st.busy_answers += 1
        self._once("busy", addr, f"busy: START of run {m.run_id} from {_addr(addr)} while "
                   f"run {run_id} of {_addr(host)} is on")
        self._send(self._hs.ack(m.run_id, 0, proto.START, proto.ACK_BUSY, 0.0, m.d), addr)

    def _run(self, run_id: int, fs: float, n: int, host, codec: proto.Codec, ack: bytes,
             host_nonce: int, limits: tuple[float, float]) -> TargetRun:
        f = self.faults
        rng = np.random.default_rng(f.seed)
        st = TargetStats(
            injected={
                k: 0
                for k in ("drop", "drop_in", "delay", "reorder", "corrupt", "garbage", "silent")
            }
        )
        rec = _Record()
        self._seq = 0
        self.plant.reset(fs, n)
        period = 1e9 / fs
        delay_ticks = math.ceil(f.delay * fs - 1e-9) if f.delay > 0 else 0
        silent_ns = None if f.silent_after is None else int(f.silent_after * 1e9)
        # (release tick, reordered?, datagram): outgoing samples held for delay/reorder
        pending: list[tuple[int, int, bytes]] = []
        silent = False
        current = 0.0  # newest commanded current (A)
        last_cmd_k = -1
        last_cmd_tick = -1  # START counts as heard at tick -1
        last_cmd_ns = time.perf_counter_ns()
        last_seq = 0  # the host's newest datagram counter accepted
        wd_ns = self.watchdog_periods * period
        lost_ns = max(HOST_LOST_S * 1e9, 10 * wd_ns)
        tripped = False
        status = "done"
        lo, hi = limits
        t0 = time.perf_counter_ns() + int(period)  # first tick one period after START
        started = time.time() + period * 1e-9
        k = 0
        while k < n:
            due = t0 + int(k * period)
            _wait_until(due)
            now = time.perf_counter_ns()
            if now - due > period:
                st.overruns += 1
            # 1. drain what the host sent
            stopped = False
            msgs, last_seq = self._drain(run_id, host, codec, ack, host_nonce, st, last_seq)
            for msg in msgs:
                if msg.kind == proto.COMMAND:
                    if f.drop_in and rng.random() < f.drop_in:
                        st.injected["drop_in"] += 1
                        continue
                    if msg.a < last_cmd_k or msg.a >= k:
                        st.out_of_order += 1  # older than one applied, or answers no sample
                        continue
                    # the same sample again is the host's final word (0 A): newest wins
                    st.commands += 1
                    if msg.a < k - 1:
                        st.late_commands += 1
                    last_cmd_k, last_cmd_tick, current = msg.a, k, msg.b
                    last_cmd_ns = now
                elif msg.kind == proto.STOP:
                    stopped = True
                elif msg.kind == proto.HEARTBEAT:
                    self._send(codec.ack(run_id, self._next_seq(), proto.HEARTBEAT), host)
            host_lost = now - last_cmd_ns > lost_ns
            if stopped or host_lost or self._stop.is_set():
                # a stopped run ends with one recorded tick at 0 A: the coil is off
                x, y = self.plant.step(k, 0.0)
                rec.add(0.0, x, y, now - t0)
                k += 1
                status = "host lost" if host_lost and not stopped else "stopped"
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
                    self.event(f"run {run_id}: watchdog trip at sample {k}: no COMMAND for "
                               f"{(now - last_cmd_ns) * 1e-6:.1f} ms, coil at 0 A")
            else:
                tripped = False
                u = current
                if not lo <= u <= hi:
                    st.clamped += 1
                    u = lo if u < lo else hi
            # 4. plant, sample
            x, y = self.plant.step(k, u)
            rec.add(u, x, y, now - t0)
            silent = silent_ns is not None and now - t0 >= silent_ns
            if silent:
                st.injected["silent"] += 1
            else:
                data = codec.sample(run_id, self._next_seq(), k, now - t0, y, u)
                self._emit(data, k, delay_ticks, pending, rng, st)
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
                self._send(codec.stop(run_id, self._next_seq(), proto.STOP_DONE), host)
        u_rec, x_rec, y_rec, tick_rec = rec.arrays()
        return TargetRun(run_id, fs, status, st, u_rec, x_rec, y_rec, tick_rec,
                         host=host, limits=limits, started=started)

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


def _addr(addr) -> str:
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) and len(addr) >= 2 else str(addr)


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
    bound port and, at the end, its :class:`TargetRun` records and event lines, pickled
    over its pipes.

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
    key_file : path-like, optional
        The shared key's file, created if missing; default: a new key in a temporary
        directory removed with this object (see :attr:`key_file`, :attr:`key`).
    max_samples : int
        See :class:`TargetEmulator`.
    """

    def __init__(
        self,
        plant: Plant | str | None = None,
        faults: Faults | None = None,
        watchdog_periods: int = WATCHDOG_PERIODS,
        max_runs: int | None = None,
        idle_timeout: float | None = None,
        start_timeout: float = 30.0,
        key_file: str | os.PathLike | None = None,
        max_samples: int = MAX_SAMPLES,
    ):
        self._tmp = None
        if key_file is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="msmctl-key-")
            key_file = Path(self._tmp.name) / "target.key"
        self.key_file = Path(key_file)
        self.key, _ = proto.load_or_create_key(self.key_file)
        cfg = (plant, faults, watchdog_periods, max_runs, idle_timeout, self.key, max_samples)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "msmctl.backends.target"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        self._proc.stdin.write(pickle.dumps(cfg))
        self._proc.stdin.flush()
        self.runs: list[TargetRun] | None = None
        self.events: list[str] = []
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

    def _read_runs(self, timeout: float) -> None:
        got = self._read(timeout)
        if got is not None:
            self.runs, self.events = got

    def join(self, timeout: float = 10.0) -> list[TargetRun]:
        """Wait for the child to end by itself (``max_runs``/``idle_timeout``); its runs."""
        if self.runs is None:
            self._read_runs(timeout)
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
            self._read_runs(timeout)
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return self.runs or []

    def __enter__(self) -> TargetProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _child_main() -> None:
    """Entry point of :class:`TargetProcess`'s child."""
    out = sys.stdout.buffer
    sys.stdout = sys.stderr  # keep the pickle channel clean
    plant, faults, watchdog_periods, max_runs, idle_timeout, key, max_samples = pickle.load(
        sys.stdin.buffer)
    try:
        if isinstance(plant, str):  # None keeps the emulator's first-order default
            plant = make_plant(plant)
        emu = TargetEmulator(plant=plant, faults=faults, watchdog_periods=watchdog_periods,
                             key=key, max_samples=max_samples)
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
        pickle.dump((emu.runs, emu.events), out)
        out.flush()
        emu.sock.close()


if __name__ == "__main__":
    # through the package module, so the pickled records name msmctl.backends.target
    from msmctl.backends.target import _child_main as main

    main()
