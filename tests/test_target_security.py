"""The target serves only its own host: intruders, forgeries, replays, floods, limits and
bad STARTs against the emulator, on loopback only.

Each test starts its own emulator process and a host written here in a few lines
(:class:`Host`), so it can send what a real host never would: forged, replayed and
out-of-limit datagrams, from the host's own address (as a spoofed source would arrive).
Every loop is bounded in count and time.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from msmctl.backends import protocol as p
from msmctl.backends.target import FirstOrderPlant, TargetProcess
from msmctl.backends.udp import PIStandIn, run_udp

FS = 2000.0
GONE = object()  # what a receive gives once the target has exited


class Host:
    """A minimal protocol-2 host on its own socket."""

    def __init__(self, port: int, key: bytes):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.05)
        self.sock.connect(("127.0.0.1", port))
        self.key, self.hs = key, p.Codec(key)
        self.run_id, self.nonce, self.codec, self.seq = 0, 0, None, 0

    def start(self, seconds: float, limits=(0.0, 5.0), fs: float = FS, run_id: int = 1,
              nonce: int | None = None, timeout: float = 5.0) -> p.Message | None:
        """Send START (resent every 0.1 s) until an ACK comes; the ACK, or None."""
        self.run_id, self.nonce = run_id, p.nonce() if nonce is None else nonce
        start = self.hs.start(run_id, 0, fs, seconds, limits, self.nonce)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            self.sock.send(start)
            t_resend = time.monotonic() + 0.1
            while time.monotonic() < t_resend:
                ack = self._recv(self.hs)
                if isinstance(ack, p.Message) and ack.kind == p.ACK and ack.c[0] == self.nonce:
                    if ack.a[1] == p.ACK_OK:
                        self.codec = p.Codec(self.key, self.nonce, ack.c[1])
                    return ack
        return None

    def _recv(self, codec):
        try:
            return codec.decode(self.sock.recv(200))
        except TimeoutError:
            return None
        except ConnectionRefusedError:  # the target has exited: nothing more will come
            return GONE

    def next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def command(self, k: int, current: float) -> bytes:
        return self.codec.command(self.run_id, self.next_seq(), k, current)

    def serve(self, answer, seconds: float):
        """Answer every SAMPLE ``k`` by sending the datagrams ``answer(k)`` returns, until
        STOP or ``seconds`` + 3 s; the number of samples seen."""
        seen = 0
        t_end = time.monotonic() + seconds + 3.0
        while time.monotonic() < t_end:
            msg = self._recv(self.codec)
            if msg is GONE:
                break
            if not isinstance(msg, p.Message):
                continue
            if msg.kind == p.STOP:
                break
            if msg.kind == p.SAMPLE:
                seen += 1
                for data in answer(msg.a):
                    try:
                        self.sock.send(data)
                    except ConnectionRefusedError:  # the target has exited meanwhile
                        return seen
        return seen

    def close(self) -> None:
        self.sock.close()


def _target(**kw) -> TargetProcess:
    kw.setdefault("max_runs", 1)
    return TargetProcess(idle_timeout=20.0, **kw)


def test_a_strangers_start_gets_busy_and_one_without_the_key_no_answer():
    with _target() as tp:
        host = Host(tp.port, tp.key)
        assert host.start(0.4).a[1] == p.ACK_OK
        stranger, keyless = Host(tp.port, tp.key), Host(tp.port, bytes(32))
        nonce = p.nonce()

        def answer(k):
            if k == 100:  # mid-run, both try to take the target over
                for h in (stranger, keyless):
                    h.sock.send(h.hs.start(5, 0, FS, 3600.0, (0.0, 5.0), nonce))
            return [host.command(k, 1.0)]

        seen = host.serve(answer, 0.4)
        (tr,) = tp.join(10.0)
        busy = stranger.hs.decode(stranger.sock.recv(200))
        keyless.sock.settimeout(0.2)
        try:
            keyless_answer = keyless.sock.recv(200)
        except (TimeoutError, ConnectionRefusedError):
            keyless_answer = None
        for h in (host, stranger, keyless):
            h.close()
    assert busy.kind == p.ACK and busy.a == (p.START, p.ACK_BUSY) and busy.c[0] == nonce
    assert keyless_answer is None  # fails the MAC: dropped, never answered
    assert tr.status == "done" and tr.u.size == round(0.4 * FS) and seen > 0.5 * tr.u.size
    assert tr.stats.busy_answers >= 1 and tr.stats.foreign >= 2
    assert any("busy: START" in e for e in tp.events)


def test_forged_and_replayed_commands_and_stops_change_nothing():
    with _target() as tp:
        host = Host(tp.port, tp.key)
        assert host.start(0.4).a[1] == p.ACK_OK
        forger = p.Codec(bytes(32), host.nonce, 0)  # no key, guessed nonces
        sent = {}

        def answer(k):
            out = [host.command(k, 1.0)]
            if k == 50:
                sent["old"] = out[0]  # a valid COMMAND, to be replayed later
            if k >= 60:
                # from the host's own address: a spoofed source arrives exactly like this
                out += [forger.command(host.run_id, host.seq + 1000, k, 4.5),
                        forger.stop(host.run_id, host.seq + 1001)]
            if k == 200:
                out.append(sent["old"])  # right MAC, replayed
                bad = bytearray(host.command(k, 4.0))
                bad[30] ^= 1  # a changed current under the old MAC
                out.append(bytes(bad))
            return out

        seen = host.serve(answer, 0.4)
        (tr,) = tp.join(10.0)
        host.close()
    st = tr.stats
    # no forged STOP ended it
    assert tr.status == "done" and tr.u.size == round(0.4 * FS) and seen > 0.5 * tr.u.size
    assert np.all(tr.u <= 1.0)  # no forged or replayed current reached the coil
    assert st.replayed >= 1
    # two forgeries went with each genuine COMMAND from sample 60 on (the last batch may
    # arrive after the run), and one altered COMMAND
    assert st.mac_failures >= 2 * (st.commands - 60) - 2 + 1
    assert any("fails authentication" in e for e in tp.events)


FLOOD = """
import socket, sys, time
port, n, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
junk = [b"MSMC" + bytes([2, k]) + bytes(66) for k in (1, 3, 4, 5)] + [b"x" * 40]
t0, burst = time.monotonic(), 100  # bursts, so the flooder itself sleeps between them
for i in range(n):
    s.sendto(junk[i % len(junk)], ("127.0.0.1", port))
    if i % burst == burst - 1:
        lag = t0 + (i + 1) * seconds / n - time.monotonic()
        if lag > 0:
            time.sleep(lag)
print(n)
"""


def _run_with_flood(n_flood: int, seconds: float = 1.0):
    with _target() as tp:
        r = np.full(round(FS * seconds), 1e-4)
        flood = subprocess.Popen([sys.executable, "-c", FLOOD, str(tp.port), str(n_flood),
                                  str(0.8 * seconds)], stdout=subprocess.PIPE, text=True)
        res = run_udp(("127.0.0.1", tp.port), r, FS, PIStandIn(fs=FS), key=tp.key,
                      timeout_periods=200)
        out, _ = flood.communicate(timeout=30)
        (tr,) = tp.join(10.0)
    assert out.strip() == str(n_flood)
    return res, tr, tp.events


def test_a_flood_from_another_port_trips_no_watchdog():
    n_flood = 20_000
    for _attempt in range(2):  # a stall of this shared machine can trip it once
        res, tr, events = _run_with_flood(n_flood)
        assert res.status == "ok", res.reason
        st = tr.stats
        # the flood went by on its address alone (what arrived after the run: not counted)
        assert st.foreign > 0.5 * n_flood and st.mac_failures == st.malformed == 0
        # the host's COMMANDs got through it (the last few may come after the last tick)
        got_through = st.commands >= 0.99 * res.metrics["n_received"]
        if st.watchdog_trips == 0 and got_through:
            return
    control_res, control, _ = _run_with_flood(0)
    c = control.stats
    if c.watchdog_trips or c.commands < 0.99 * control_res.metrics["n_received"]:
        # the stalls are this machine's, not the flood's: say so, visibly
        pytest.skip(f"machine too loaded: without a flood {c.watchdog_trips} watchdog trips "
                    f"and {c.commands} commands applied ({st.watchdog_trips} trips and "
                    f"{st.commands} with)")
    if st.watchdog_trips and st.commands >= res.metrics["n_received"] - 2:
        # the target applied every command the host sent, only late: the host stalled
        # (seen: 56.7 ms beside a second test suite), the flood cost no command
        pytest.skip(f"the host stalled: {st.watchdog_trips} watchdog trips with all "
                    f"{st.commands} commands applied; {events[-2:]}")
    assert st.watchdog_trips == 0, [e for e in events if "watchdog" in e]
    assert got_through, f"{st.commands} of {res.metrics['n_received']:g} commands applied"


def test_the_start_limits_bind_the_plant_whatever_the_host_sends():
    with _target() as tp:
        host = Host(tp.port, tp.key)
        ack = host.start(0.3, limits=(0.0, 1.0))
        assert ack.a[1] == p.ACK_OK
        currents = [5.0, 1.5, 0.7, -2.0, 4.99]
        seen = host.serve(lambda k: [host.command(k, currents[k % len(currents)])], 0.3)
        (tr,) = tp.join(10.0)
        host.close()
    assert tr.u.size == round(0.3 * FS) and seen > 0.5 * tr.u.size
    assert tr.limits == (0.0, 1.0)
    assert tr.u.max() <= 1.0 and tr.u.min() >= 0.0
    assert tr.u.max() == 1.0 and np.any(tr.u == 0.7)  # within the limits: applied as sent
    assert tr.stats.clamped > 0.5 * seen
    assert any("current within [0, 1] A" in e for e in tp.events)
    assert any("clamped to [0, 1] A" in e for e in tp.events)


def test_bad_starts_are_refused_with_a_reason_and_the_target_serves_on():
    plant = FirstOrderPlant()
    plant.fs = FS  # this plant runs at 2 kHz only
    with _target(plant=plant, max_runs=1, max_samples=round(60 * FS)) as tp:
        host = Host(tp.port, tp.key)
        refused = {
            "fs": host.start(0.3, fs=1000.0),
            "duration": host.start(24 * 3600.0),
            "limits": host.start(0.3, limits=(6.0, 7.0)),
            "value": host.start(math.inf),
        }
        used = p.nonce()
        ok = host.start(0.3, nonce=used)
        seen = host.serve(lambda k: [host.command(k, 0.5)], 0.3)
        (tr,) = tp.join(10.0)
        replay = Host(tp.port, tp.key)
        host.close()
        replay.close()
    codes = {name: (m.a, m.d) for name, m in refused.items()}
    assert codes == {
        "fs": ((p.START, p.ACK_REFUSED), p.REFUSE_FS),
        "duration": ((p.START, p.ACK_REFUSED), p.REFUSE_DURATION),
        "limits": ((p.START, p.ACK_REFUSED), p.REFUSE_LIMITS),
        "value": ((p.START, p.ACK_REFUSED), p.REFUSE_VALUE),
    }
    assert refused["fs"].b == FS and refused["duration"].b == 60.0
    assert ok.a == (p.START, p.ACK_OK) and seen > 0.5 * tr.u.size == 0.5 * round(0.3 * FS)
    assert tr.status == "done" and np.all(np.isin(tr.u, [0.0, 0.5]))
    assert np.mean(tr.u == 0.5) > 0.9  # the watchdog's 0 A only if this machine stalled
    assert sum("refused START" in e for e in tp.events) == 4


def test_a_replayed_start_is_refused():
    with _target(max_runs=2) as tp:
        host = Host(tp.port, tp.key)
        nonce = p.nonce()
        assert host.start(0.05, nonce=nonce).a[1] == p.ACK_OK
        host.serve(lambda k: [host.command(k, 0.0)], 0.05)
        again = host.start(0.05, nonce=nonce)
        tp.stop()
        host.close()
    assert again.a == (p.START, p.ACK_REFUSED) and again.d == p.REFUSE_REPLAY


def test_version_1_hosts_are_refused_by_name():
    v1_start = b"MSMC" + bytes([1, 1]) + bytes(30)
    with _target() as tp:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(0.3)
        sock.sendto(v1_start, ("127.0.0.1", tp.port))
        try:
            answer = sock.recv(200)
        except TimeoutError:
            answer = None
        sock.close()
        tp.stop()
    assert answer is None
    assert any("protocol version 1" in e for e in tp.events)


def test_a_target_with_another_key_is_reported_as_such():
    with _target() as tp:
        res = run_udp(("127.0.0.1", tp.port), np.zeros(10), FS, PIStandIn(fs=FS),
                      key=bytes(32), start_timeout=0.5)
        tp.stop()
    assert res.status == "failed" and "another key" in res.reason
    assert any("fails authentication" in e for e in tp.events)
