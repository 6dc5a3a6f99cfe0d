"""Host backend over UDP: the controller runs here, paced by the target's samples.

:func:`run_udp` sends START, then for each SAMPLE ``k`` it calls the controller step once and
answers with COMMAND ``k``, clamped to the spec's current limits (themselves checked against
the rated range). It ends when the target sends STOP or the last sample arrived, on silence
from the target (0 A, STOP, status ``failed``) and on Ctrl-C (0 A, STOP, status
``interrupted``); in every case it returns the signals recorded so far and the metrics.

Metrics: loop latency (SAMPLE received -> COMMAND sent, host clock) p50/p99/max; deadline
misses (latency above ``deadline``, default half a period so the two transits fit in the
other half); lost samples (gaps in ``seq``); late samples (one-way delay more than one period
above the smallest seen, the clocks' offset being unknown); out-of-order (``seq`` not above
the last one) and malformed datagrams, dropped.

The controller is any object with ``reset()`` and ``step(k, r, y_meas) -> (u, y)``: ``u`` the
current (A) before clamping, ``y`` the filtered measurement it fed back (m). One with an
``applied(u)`` method is told, before each step, the current the target applied at that
sample (the one that produced ``y_meas``; protocol 2 reports it). One with a ``prepare(k,
r_k)`` method (not None) is called after each command is out, and once before the first
sample, for the sample expected next: the work that needs no reading (the feedforward, an
identifier's bookkeeping) is done there, off the latency between a sample and its command.
"""

from __future__ import annotations

import gc
import math
import os
import socket
import time
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from msmctl.backends import protocol as proto
from msmctl.backends.realtime import realtime_priority
from msmctl.safety import HOST_TIMEOUT_PERIODS, check_current_limits


class Controller(Protocol):
    """What :func:`run_udp` needs of a controller."""

    def reset(self) -> None:
        """Return to the initial state."""

    def step(self, k: int, r: float, y_meas: float) -> tuple[float, float]:
        """Return ``(u, y)``: the current (A) for sample ``k`` and the filtered output (m)."""


class OpenLoop:
    """No controller: the command is the run's input current itself (an open-loop response,
    as the thesis measured the actuator's hysteresis loop, section 4.3); ``r`` is in A."""

    def reset(self) -> None:
        """Nothing to reset."""

    def step(self, k: int, r: float, y_meas: float) -> tuple[float, float]:
        """Command ``r`` (A); the output is the reading itself."""
        return r, y_meas


class PIStandIn:
    """A minimal PI for protocol and fault tests, independent of :mod:`msmctl.blocks.loop`.

    Discrete PI on the raw measurement (no filter, no feedforward):
    ``u = u0 + kp e + ki Ts sum(e)``.

    Parameters
    ----------
    kp : float
        Proportional gain (A/m).
    ki : float
        Integral gain (A/(m s)).
    fs : float
        Sampling rate (Hz).
    u0 : float
        Offset current (A).
    """

    def __init__(self, kp: float = 5e3, ki: float = 3e6, fs: float = 2000.0, u0: float = 0.0):
        if not fs > 0:
            raise ValueError(f"fs: must be > 0 Hz, got {fs}")
        self.kp, self.ki, self.ts, self.u0 = float(kp), float(ki), 1.0 / float(fs), float(u0)
        self.reset()

    def reset(self) -> None:
        """Zero the integrator."""
        self._integral = 0.0

    def step(self, k: int, r: float, y_meas: float) -> tuple[float, float]:
        """One PI step on the error ``r - y_meas``."""
        e = r - y_meas
        self._integral += self.ki * self.ts * e
        return self.u0 + self.kp * e + self._integral, y_meas


class LoopController:
    """The real controller: :class:`msmctl.blocks.loop.Controller` (F, PI, feedforward, limiter).

    Its :meth:`step` calls ``msmctl.blocks.loop.controller_step`` -- the same numba step function
    as the simulation kernel -- and returns the filtered measurement beside the current.
    """

    def __init__(self, controller) -> None:
        self.controller = controller

    def reset(self) -> None:
        """Fresh filter, integrator and feedforward state (after a warm-up step)."""
        self.controller.warm_up()

    def prepare(self, k: int, r: float) -> None:
        """Sample ``k``'s feedforward share, before its reading arrives. Should sample ``k``
        be lost, the next sample received uses it: the feedforward steps once per command
        sent, as it does without losses."""
        self.controller.prepare(r)

    def step(self, k: int, r: float, y_meas: float) -> tuple[float, float]:
        """One controller sample: ``(u, y)`` (the prepared one, if :meth:`prepare` ran)."""
        c = self.controller
        u = c.finish(r, y_meas) if c.prepared else c.step(r, y_meas)
        return u, c.out[0]


@dataclass
class UdpRun:
    """The outcome of :func:`run_udp`.

    Attributes
    ----------
    status : str
        ``"ok"``, ``"failed"`` or ``"interrupted"``.
    reason : str
        Why the run ended (empty when ``ok``).
    signals : dict of str to ndarray
        One entry per sample up to the last one received: ``t`` (s), ``r``, ``y_meas``,
        ``y`` (m; NaN where the sample was lost), ``u`` (A, held over lost samples),
        ``u_applied`` (A, the current the target applied at that sample, NaN where lost),
        ``received`` (bool), ``latency`` (s, NaN where lost), ``t_target`` (s).
    units : dict of str to str
        Units of each signal.
    metrics : dict of str to float
        Latency percentiles (s), counters, the run's sizes, and ``silent_for`` (s): how
        long the target had been silent when the host gave up (0 unless it did).
    """

    status: str
    reason: str
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    metrics: dict[str, float]


UNITS = {
    "t": "s",
    "r": "m",
    "y_meas": "m",
    "y": "m",
    "u": "A",
    "u_applied": "A",
    "received": "1",
    "latency": "s",
    "t_target": "s",
}


@dataclass(frozen=True)
class Link:
    """How the host reaches a real-time target: what ``--backend udp`` gives every kind.

    Attributes
    ----------
    target : str
        ``HOST:PORT`` of the target.
    key_file : str, optional
        The shared key's file (default: :func:`msmctl.backends.protocol.default_key_file`).
    timeout_periods : float
        The host's patience: silence from the target for longer than this many sampling
        periods fails the run (the target's own watchdog is separate, and fixed).
    start_timeout : float
        Seconds to wait for the target's answer to START.
    """

    target: str
    key_file: str | None = None
    timeout_periods: float = HOST_TIMEOUT_PERIODS
    start_timeout: float = 10.0

    def key(self) -> bytes:
        """The shared key (``ValueError`` with a one-line reason if it cannot be read)."""
        return proto.load_key(self.key_file or proto.default_key_file())

    def run(self, r: np.ndarray, fs: float, controller: Controller,
            limits: tuple[float, float]) -> UdpRun:
        """:func:`run_udp` on this link, with the given current ``limits`` (A)."""
        return run_udp(self.target, r, fs, controller, key=self.key(), limits=limits,
                       timeout_periods=self.timeout_periods, start_timeout=self.start_timeout)


def parse_target(text: str) -> tuple[str, int]:
    """Parse ``HOST:PORT`` into ``(host, port)``; raises ``ValueError`` naming ``--target``."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--target: expected HOST:PORT, got {text!r}")
    return host, int(port)


def run_udp(
    target: str | tuple[str, int],
    r: np.ndarray,
    fs: float,
    controller: Controller,
    *,
    key: bytes,
    limits: tuple[float, float] = (0.0, 5.0),
    timeout_periods: float = HOST_TIMEOUT_PERIODS,
    start_timeout: float = 10.0,
    deadline: float | None = None,
    run_id: int | None = None,
) -> UdpRun:
    """Run one closed-loop experiment against a target over UDP (protocol version 2).

    Parameters
    ----------
    target : str or (str, int)
        The target's address, ``"HOST:PORT"`` or a tuple.
    r : ndarray
        Reference (m, or A for :class:`OpenLoop`), one sample per period; the run lasts
        ``len(r) / fs``.
    fs : float
        Sampling rate (Hz).
    controller : Controller
        Called once per received sample.
    key : bytes
        The key shared with the target (:func:`msmctl.backends.protocol.load_key`).
    limits : (float, float)
        Current limits (A); must lie within the rated range. Every command is clamped to
        them here, and they go to the target in START, which enforces them too.
    timeout_periods : float
        The host's patience: silence from the target longer than this many periods fails
        the run (the coil is safe meanwhile: the target's watchdog is its own).
    start_timeout : float
        Time (s) to wait for the target's ACK of START and first sample.
    deadline : float, optional
        Latency budget (s) per sample; default ``0.5 / fs``.
    run_id : int, optional
        Identifier sent in START (default: random).

    Returns
    -------
    UdpRun
        Status, reason, signals and metrics.
    """
    addr = parse_target(target) if isinstance(target, str) else (str(target[0]), int(target[1]))
    lo, hi = check_current_limits(*limits, key="limits")
    r = np.ascontiguousarray(r, dtype=np.float64)
    if r.ndim != 1 or r.size == 0 or not np.all(np.isfinite(r)):
        raise ValueError("r: expected a non-empty 1-D array of finite values")
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"fs: must be a positive number of Hz, got {fs}")
    if not timeout_periods > 0:
        raise ValueError(f"timeout_periods: must be > 0, got {timeout_periods}")
    hs = proto.Codec(key)  # raises ValueError for a bad key
    n = r.size
    ts = 1.0 / fs
    deadline_ns = int((0.5 * ts if deadline is None else deadline) * 1e9)
    silence_ns = int(timeout_periods * ts * 1e9)
    if run_id is None:
        run_id = int.from_bytes(os.urandom(4), "little")

    sig_u = np.zeros(n)
    sig_ua = np.full(n, np.nan)
    sig_y = np.full(n, np.nan)
    sig_ym = np.full(n, np.nan)
    sig_lat = np.full(n, np.nan)
    sig_tt = np.full(n, np.nan)
    got = np.zeros(n, dtype=bool)
    c = dict(
        lost=0,
        late=0,
        out_of_order=0,
        malformed=0,
        mac_failures=0,
        foreign=0,
        deadline_misses=0,
        clamped=0,
        unreachable=0,
    )

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(addr)  # the kernel drops datagrams from anyone else
    buf = bytearray(2048)
    view = memoryview(buf)
    status, reason = "ok", ""
    last = -1  # newest sample handled
    last_seq = 0  # the target's newest datagram counter accepted
    tx = [0]  # this side's datagram counter
    u_last = 0.0
    min_offset = None
    silent_for = 0.0  # s from the last sample to the decision to fail
    codec: proto.Codec | None = None
    controller.reset()
    # a controller that learns from the plant is told the current that produced each reading
    applied = getattr(controller, "applied", None)
    # and one that can, does what needs no reading after the command, not before it
    prepare = getattr(controller, "prepare", None)
    if prepare is not None:
        prepare(0, r[0])

    def seq() -> int:
        tx[0] += 1
        return tx[0]

    def send(data: bytes) -> None:
        try:
            sock.send(data)
        except OSError:
            c["unreachable"] += 1

    def safe_stop(code: int) -> None:
        # coil off first, then end the run on the target
        if codec is None:
            return
        send(codec.command(run_id, seq(), max(last, 0), 0.0, time.perf_counter_ns()))
        send(codec.stop(run_id, seq(), code))

    gc_was = gc.isenabled()
    gc.disable()  # no collector pauses inside the real-time loop
    rt = ExitStack()  # closed in the finally below, with the socket
    rt.enter_context(realtime_priority())  # the paced loop at real-time priority if allowed
    try:
        host_nonce = proto.nonce()
        status, reason, target_nonce = _start(sock, buf, hs, run_id, fs, n * ts, (lo, hi),
                                              host_nonce, start_timeout, send)
        if status == "ok":
            codec = proto.Codec(key, host_nonce, target_nonce)
            last_heard = time.perf_counter_ns()
            first = True
            while True:
                wait = (start_timeout * 1e9 if first else silence_ns) - (
                    time.perf_counter_ns() - last_heard
                )
                # past the patience: one last look at what is already queued, so a stall
                # of this process (seen here: the whole VM frozen for 106 ms) is not taken
                # for the target's silence while its samples wait in the socket
                sock.settimeout(max(wait, 0) * 1e-9)
                try:
                    nb = sock.recv_into(buf)
                except (TimeoutError, BlockingIOError, ConnectionError) as exc:
                    if isinstance(exc, ConnectionError):  # ICMP: nobody at the port (yet)
                        c["unreachable"] += 1
                    if wait > 0:
                        if isinstance(exc, ConnectionError):
                            time.sleep(min(wait * 1e-9, ts))
                        continue
                    if last >= n - 1 - timeout_periods:
                        c["lost"] += n - 1 - last  # trailing samples lost, STOP lost too
                        break
                    waited = (time.perf_counter_ns() - last_heard) * 1e-6
                    silent_for = waited * 1e-3
                    status = "failed"
                    reason = (
                        f"no sample from the target for {waited:.1f} ms (timeout "
                        f"{silence_ns * 1e-6:.1f} ms) after sample {last} of {n}"
                    )
                    safe_stop(proto.STOP_TIMEOUT)
                    break
                t_recv = time.perf_counter_ns()
                msg = codec.decode(view[:nb])
                if isinstance(msg, proto.DecodeError):
                    c["mac_failures" if msg is proto.DecodeError.MAC else "malformed"] += 1
                    continue
                if msg.run_id != run_id:
                    c["foreign"] += 1
                    continue
                if msg.seq <= last_seq:  # replayed, or overtaken on the wire
                    c["out_of_order"] += 1
                    continue
                last_seq = msg.seq
                if msg.kind == proto.STOP:
                    if last < n - 1:
                        c["lost"] += n - 1 - last
                        if last < n - 1 - timeout_periods:
                            status, reason = "failed", f"target stopped the run at sample {last}"
                    break
                if msg.kind != proto.SAMPLE:
                    continue
                k = msg.a
                if k <= last or k >= n:
                    c["out_of_order"] += 1
                    continue
                # the controller and the command: the time-critical part
                if applied is not None:
                    applied(msg.d)
                uc, y = controller.step(k, r[k], msg.c)
                u = lo if not uc >= lo else hi if uc > hi else uc  # NaN -> lo
                send(codec.command(run_id, seq(), k, u, t_recv))
                t_sent = time.perf_counter_ns()
                # bookkeeping, after the command is out
                if u != uc:
                    c["clamped"] += 1
                if k > last + 1:
                    c["lost"] += k - last - 1
                    sig_u[last + 1 : k] = u_last
                lat = t_sent - t_recv
                if lat > deadline_ns:
                    c["deadline_misses"] += 1
                offset = t_recv - msg.b
                if min_offset is None or offset < min_offset:
                    min_offset = offset
                elif offset - min_offset > ts * 1e9:
                    c["late"] += 1
                sig_u[k], sig_y[k], sig_ym[k], sig_ua[k] = u, y, msg.c, msg.d
                sig_lat[k], sig_tt[k], got[k] = lat * 1e-9, msg.b * 1e-9, True
                last, u_last, last_heard, first = k, u, t_recv, False
                if k == n - 1:
                    break
                if prepare is not None:
                    prepare(k + 1, r[k + 1])
            if status == "ok":
                send(codec.command(run_id, seq(), max(last, 0), 0.0, time.perf_counter_ns()))
                send(codec.stop(run_id, seq(), proto.STOP_DONE))
    except KeyboardInterrupt:
        status, reason = "interrupted", f"interrupted by the user after sample {last}"
        safe_stop(proto.STOP_USER)
    except BaseException:
        safe_stop(proto.STOP_FAULT)
        raise
    finally:
        rt.close()
        if gc_was:
            gc.enable()
        sock.close()

    m = last + 1
    lat = sig_lat[:m][got[:m]]
    metrics = {
        "n_samples": float(n),
        "n_received": float(got[:m].sum()),
        "latency_p50": float(np.percentile(lat, 50)) if lat.size else math.nan,
        "latency_p99": float(np.percentile(lat, 99)) if lat.size else math.nan,
        "latency_max": float(lat.max()) if lat.size else math.nan,
        "deadline": deadline_ns * 1e-9,
        "silent_for": silent_for,
        "timeout": silence_ns * 1e-9,
        "deadline_miss_ratio": c["deadline_misses"] / lat.size if lat.size else math.nan,
        **{k: float(v) for k, v in c.items()},
    }
    signals = {
        "t": np.arange(m) * ts,
        "r": r[:m].copy(),
        "y_meas": sig_ym[:m],
        "y": sig_y[:m],
        "u": sig_u[:m],
        "u_applied": sig_ua[:m],
        "received": got[:m],
        "latency": sig_lat[:m],
        "t_target": sig_tt[:m],
    }
    return UdpRun(status, reason, signals, dict(UNITS), metrics)


def _start(sock, buf, hs: proto.Codec, run_id: int, fs: float, duration: float,
           limits: tuple[float, float], host_nonce: int, start_timeout: float, send
           ) -> tuple[str, str, int]:
    """Send START until the target ACKs it (resent every 0.1 s, up to ``start_timeout``);
    ``(status, reason, target nonce)``."""
    t_end = time.monotonic() + start_timeout
    start = hs.start(run_id, 0, fs, duration, limits, host_nonce)
    old_version = None
    while True:
        left = t_end - time.monotonic()
        if left <= 0:
            if old_version is not None:
                return "failed", (f"the target speaks protocol version {old_version}, this "
                                  f"host version {proto.VERSION}: run the same msmctl "
                                  "version on both"), 0
            return "failed", (f"no answer to START from the target within {start_timeout} s "
                              "(not running, or another key: check --key-file on both "
                              "sides)"), 0
        send(start)
        t_resend = time.monotonic() + min(0.1, left)
        while (wait := t_resend - time.monotonic()) > 0:
            sock.settimeout(wait)
            try:
                nb = sock.recv_into(buf)
            except TimeoutError:
                break
            except ConnectionError:
                time.sleep(min(wait, 0.01))
                break
            msg = hs.decode(memoryview(buf)[:nb])
            if msg is proto.DecodeError.VERSION:
                old_version = proto.peek_version(memoryview(buf)[:nb])
            if not (isinstance(msg, proto.Message) and msg.kind == proto.ACK
                    and msg.run_id == run_id and msg.a[0] == proto.START
                    and msg.c[0] == host_nonce):
                continue
            status = msg.a[1]
            if status == proto.ACK_OK:
                return "ok", "", msg.c[1]
            if status == proto.ACK_BUSY:
                return "failed", "target busy with another host's run", 0
            why = proto.REFUSE_TEXT.get(msg.d, "refused")
            return "failed", (f"target refused START(fs={fs:g} Hz, duration={duration:g} s, "
                              f"limits [{limits[0]:g}, {limits[1]:g}] A): {why}: "
                              f"{msg.b:g}"), 0
