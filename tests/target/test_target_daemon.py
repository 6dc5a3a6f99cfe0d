"""msmtarget, the C11 target daemon (``target/``), against a tiny protocol-v3 client of its
own (docs/target.md), built with AddressSanitizer and UBSan (``make -C target asan``).

The client here is deliberately local and minimal (hmac/hashlib/struct/socket): it checks
the daemon against the contract, independently of msmctl's own client. Every receive has
a timeout; every process is stopped in a fixture; an ASan/UBSan report or a nonzero exit
fails the test.
"""

from __future__ import annotations

import fcntl
import hashlib
import hmac
import math
import os
import random
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import pytest
from helpers import ROOT

TARGET = ROOT / "target"
BINARY = TARGET / "build-asan" / "msmtarget"

# protocol v3 kinds
HELLO, WELCOME, UPLOAD, ARM, START, STOP, STATUS, SWAP, FETCH, LOGINFO, DISCARD, HEARTBEAT, BYE = (
    range(1, 14)
)
REPLY, TELEMETRY, TELEMETRY_PLAIN = 20, 21, 22
# reasons, ends, states
R_HASH, R_TRUNCATED, R_SIZE, R_NONFINITE, R_REPLAY, R_PENDING = 3, 4, 5, 8, 12, 13
END_COMPLETED, END_STOPPED, END_HOST_LOST = 1, 2, 3
ST_ARMED, ST_RUNNING, ST_ENDED = 2, 3, 4
FLAG_RAMP = 8
RECORD = struct.Struct("<Q9d4I")
FS = 2000.0


# -- build -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def built():
    if shutil.which("cc") is None:
        pytest.skip("no C compiler (cc)")
    if not Path("/usr/include/openssl/hmac.h").exists():
        pytest.skip("no OpenSSL headers (openssl/hmac.h; Debian: libssl-dev)")
    # a lock: other test processes may build the same tree
    with open(Path(tempfile.gettempdir()) / "msmtarget-asan-build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        r = subprocess.run(
            ["make", "-C", str(TARGET), "asan"], capture_output=True, text=True, timeout=600
        )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return BINARY


# -- formats (docs/target.md sections 1 and 2) ---------------------------------------------------
SET_FIELDS = "dQQdd9d2d4dQq4Q2d3Q2d2Q"  # fields 0..34


def param_set(n=1000, ref=2e-4, heartbeat=2.0, ramp=100.0, every=10, run_id=7, nan_at=None):
    """A feedback-only run (mkind -1: no model arrays) with the identity sensor filter."""
    fields = [
        FS,
        n,
        1,
        0.0,
        5.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,  # F: y = y_meas
        0.0,
        0.0,  # fx0 fx1
        1000.0,
        2e6,
        0.0,  # kp ki integ0
        0.0,
        1,
        -1,
        0,
        0,
        0,
        0,
        0.0,
        0.0,  # K substeps mkind n_m* z0 y0
        0,
        0,
        0,  # overrun policy: never disarm (an ASan build on a shared CPU)
        heartbeat,
        ramp,
        every,
        run_id,
    ]
    body = struct.pack("<" + SET_FIELDS, *fields)
    refs = [ref] * n
    if nan_at is not None:
        refs[nan_at] = math.nan
    total = 512 + 8 * n
    head = struct.pack("<8sIIQ", b"MSMPSET\0", 1, 512, total) + body
    return head.ljust(512, b"\0") + struct.pack(f"<{n}d", *refs)


def plant_file(n_noise=40000):
    """A linear first-order plant at FS: x = 1e-4 m/A in steady state, no noise."""
    fields = struct.pack(
        "<dq4Q6d2d2dQdQ",
        FS,
        -1,
        0,
        0,
        0,
        0,
        0.95,
        0.0,
        0.0,
        0.0,
        0.05,
        0.0,
        1e-4,
        0.0,
        0.0,
        0.0,
        0,
        0.0,
        n_noise,
    )
    head = struct.pack("<8sIIQ", b"MSMPLNT\0", 1, 256, 256 + 8 * n_noise) + fields
    return head.ljust(256, b"\0") + bytes(8 * n_noise)


# -- the daemon --------------------------------------------------------------------------------
class Daemon:
    def __init__(self, binary: Path, tmp: Path, log_dir: Path | None = None):
        self.binary, self.tmp = binary, tmp
        self.key = os.urandom(32)
        self.key_file = tmp / "target.key"
        if not self.key_file.exists():
            fd = os.open(self.key_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(self.key.hex() + "\n")
        else:
            self.key = bytes.fromhex(self.key_file.read_text().strip())
        self.log_dir = log_dir or tmp / "logs"
        self.plant = tmp / "plant.bin"
        if not self.plant.exists():
            self.plant.write_bytes(plant_file())
        self.config = tmp / "target.conf"
        self.config.write_text(
            "# msmtarget test config\nio = sim\nrated_lo = 0\nrated_hi = 5\n"
            "heartbeat_min = 0.05\nheartbeat_max = 10\n"
            "max_set_bytes = 1000000\n"
        )
        self.proc = None
        self.port = None
        self.runs = 0

    def start(self):
        self.runs += 1
        port_file = self.tmp / f"port{self.runs}"
        self.err_path = self.tmp / f"stderr{self.runs}.txt"
        env = dict(
            os.environ,
            ASAN_OPTIONS="detect_leaks=1:abort_on_error=0",
            UBSAN_OPTIONS="print_stacktrace=1",
        )
        self.err = open(self.err_path, "w")
        self.proc = subprocess.Popen(
            [
                str(self.binary),
                "--config",
                str(self.config),
                "--bind",
                "127.0.0.1:0",
                "--port-file",
                str(port_file),
                "--key-file",
                str(self.key_file),
                "--log-dir",
                str(self.log_dir),
                "--plant",
                str(self.plant),
                "--no-rt",
            ],
            stdout=subprocess.DEVNULL,
            stderr=self.err,
            env=env,
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if port_file.exists():
                self.port = int(port_file.read_text())
                return self
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        raise AssertionError(f"msmtarget did not start: {self.stderr()}")

    def stderr(self) -> str:
        self.err.flush()
        return self.err_path.read_text()

    def stop(self, check=True):
        """SIGTERM, then the exit code (0) and stderr (no sanitizer report) are checked."""
        if self.proc is None:
            return
        proc, self.proc = self.proc, None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
                raise AssertionError("msmtarget did not stop on SIGTERM") from None
        self.err.close()
        text = self.err_path.read_text()
        if check:
            assert (
                "runtime error" not in text
                and "AddressSanitizer" not in text
                and "LeakSanitizer" not in text
            ), text
            assert proc.returncode == 0, f"exit {proc.returncode}: {text}"

    def kill9(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=5)
        self.proc = None
        self.err.close()
        text = self.err_path.read_text()
        assert "runtime error" not in text and "AddressSanitizer" not in text, text


@pytest.fixture
def daemon(built, tmp_path):
    d = Daemon(built, tmp_path).start()
    try:
        yield d
    finally:
        d.stop()


# -- a tiny client -------------------------------------------------------------------------------
class Client:
    def __init__(self, daemon: Daemon, key: bytes | None = None):
        self.key = key or daemon.key
        self.addr = ("127.0.0.1", daemon.port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.session, self.seq, self.ctx = 0, 0, bytes(16)
        self.telemetry = []
        self.last_hello = b""
        self.plain = False

    def close(self):
        self.sock.close()

    def mac(self, ctx: bytes, data: bytes) -> bytes:
        return hmac.new(self.key, ctx + data, hashlib.sha256).digest()[:16]

    def encode(self, kind, payload=b"", seq=None, session=None, forge=False):
        head = struct.pack(
            "<4sBBHII",
            b"MSMC",
            3,
            kind,
            len(payload),
            self.session if session is None else session,
            self.seq if seq is None else seq,
        )
        ctx = bytes(16) if kind in (HELLO, WELCOME) else self.ctx
        mac = self.mac(ctx, head + payload)
        if forge:
            mac = bytes(b ^ 0x5A for b in mac)
        return head + payload + mac

    def decode(self, data: bytes):
        """(kind, seq, payload) of an authentic datagram, else None."""
        if len(data) < 16 or data[:5] != b"MSMC\x03":
            return None
        _, _, kind, n, session, seq = struct.unpack_from("<4sBBHII", data)
        if kind == TELEMETRY_PLAIN:
            ok = len(data) == 16 + n and self.plain
            return (kind, seq, data[16 : 16 + n]) if ok else None
        if len(data) != 32 + n:
            return None
        ctx = bytes(16) if kind in (HELLO, WELCOME) else self.ctx
        if not hmac.compare_digest(self.mac(ctx, data[: 16 + n]), data[16 + n :]):
            return None
        return kind, seq, data[16 : 16 + n]

    def recv(self, timeout):
        self.sock.settimeout(timeout)
        try:
            data = self.sock.recv(70000)
        except TimeoutError:
            return None
        return self.decode(data)

    def hello(self, profile=0, raw=None, timeout=2.0):
        nonce = random.getrandbits(64)
        dg = raw or self.encode(HELLO, struct.pack("<QB7x", nonce, profile), seq=0, session=0)
        self.last_hello = dg
        self.plain = profile == 1
        self.sock.sendto(dg, self.addr)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv(deadline - time.monotonic())
            if m and m[0] == WELCOME:
                p = m[2]
                status, reason, session, hn, tn = struct.unpack_from("<BxHIQQ", p)
                w = {"status": status, "reason": reason}
                if status == 0:
                    self.session, self.seq = session, 0
                    self.ctx = struct.pack("<QQ", hn, tn)
                    (
                        w["rated_lo"],
                        w["rated_hi"],
                        w["fs_min"],
                        w["fs_max"],
                        w["max_samples"],
                        w["max_set_bytes"],
                        w["hb_min"],
                        w["hb_max"],
                        w["io"],
                        w["pending"],
                    ) = struct.unpack_from("<4d2Q2d2I", p, 24)
                    w["pending_hash"] = p[24 + 72 : 24 + 104]
                    w["pending_records"], w["pending_end"] = struct.unpack_from("<QI", p, 24 + 104)
                return w
        raise AssertionError("no WELCOME")

    def send(self, kind, payload=b"", forge=False):
        self.seq += 1
        self.sock.sendto(self.encode(kind, payload, forge=forge), self.addr)
        return self.seq

    def request(self, kind, payload=b"", timeout=0.5, tries=6):
        """One request, retransmitted with a new seq until its REPLY comes."""
        for _ in range(tries):
            seq = self.send(kind, payload)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                m = self.recv(max(1e-3, deadline - time.monotonic()))
                if m is None:
                    continue
                if m[0] in (TELEMETRY, TELEMETRY_PLAIN):
                    self.telemetry.append(m[2])
                elif m[0] == REPLY:
                    rk, status, reason, rseq, detail = struct.unpack_from("<BBHII", m[2])
                    if rseq == seq and rk == kind:
                        return status, reason, detail, m[2][16:]
        raise AssertionError(f"no REPLY to kind {kind}")

    # requests
    def status(self):
        st, _, _, d = self.request(STATUS)
        assert st == 0
        v = struct.unpack("<2I7Q6I", d)
        names = [
            "state",
            "end",
            "ticks",
            "records",
            "overruns",
            "row",
            "clamps",
            "swaps",
            "late",
            "wp50",
            "wp99",
            "wmax",
            "ep50",
            "ep99",
            "emax",
        ]
        return dict(zip(names, v, strict=True))

    def upload(self, blob, chunk=4000, skip=None, total=None):
        h = hashlib.sha256(blob).digest()
        total = len(blob) if total is None else total
        off, replies = 0, []
        for i, o in enumerate(range(0, len(blob), chunk)):
            if i == skip:
                continue  # lost on the way: the next reply says where to resume
            st, reason, _, d = self.request(
                UPLOAD, h + struct.pack("<QQ", total, o) + blob[o : o + chunk]
            )
            assert st == 0, reason
            off = struct.unpack("<Q", d)[0]
            replies.append(off)
        while off < len(blob):  # resume from the contiguous count
            st, reason, _, d = self.request(
                UPLOAD, h + struct.pack("<QQ", total, off) + blob[off : off + chunk]
            )
            assert st == 0, reason
            off = struct.unpack("<Q", d)[0]
            replies.append(off)
        return h, replies

    def wait_state(self, state, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.status()
            if s["state"] == state:
                return s
            time.sleep(0.05)
        raise AssertionError(f"state {state} not reached: {s}")

    def fetch_all(self):
        out, first = [], 0
        while True:
            st, _, _, d = self.request(FETCH, struct.pack("<QII", first, 80, 0))
            assert st == 0
            f, count = struct.unpack_from("<QI", d)
            assert f == first and count <= 80 and len(d) == 16 + 96 * count
            if count == 0:
                return out
            out.append(d[16:])
            first += count

    def loginfo(self):
        st, _, _, d = self.request(LOGINFO)
        assert st == 0
        h, n, end = struct.unpack_from("<32sQI", d)
        return {
            "hash": h,
            "records": n,
            "end": end,
            "sha": d[48:80],
            "run_id": struct.unpack_from("<Q", d, 80)[0],
        }


def records(chunks):
    blob = b"".join(chunks)
    return blob, [RECORD.unpack_from(blob, i) for i in range(0, len(blob), 96)]


@pytest.fixture
def client(daemon):
    c = Client(daemon)
    assert c.hello()["status"] == 0
    try:
        yield c
    finally:
        c.close()


# -- tests -------------------------------------------------------------------------------------
def test_session_busy_replay_forged_and_flood(daemon):
    a, b, junk = Client(daemon), Client(daemon), Client(daemon)
    try:
        w = a.hello()
        assert w["status"] == 0 and w["rated_lo"] == 0.0 and w["rated_hi"] == 5.0
        assert w["pending"] == 0 and w["io"] == 0 and w["hb_min"] == 0.05
        first_hello = a.last_hello
        assert b.hello()["status"] == 2  # BUSY: another host holds the session
        # the same HELLO again, from anywhere: REPLAY
        w = b.hello(raw=first_hello)
        assert (w["status"], w["reason"]) == (1, R_REPLAY)
        # a forged MAC: dropped, never answered; the session serves on
        a.send(STATUS, forge=True)
        assert a.recv(0.3) is None
        assert a.status()["state"] == 0
        # a v2 datagram and a v1 one: refused by name (counted), not answered
        for v in (1, 2):
            junk.sock.sendto(b"MSMC" + bytes([v, 1]) + bytes(66), junk.addr)
        assert junk.recv(0.2) is None
        # a datagram with a wrong key
        c = Client(daemon, key=os.urandom(32))
        c.sock.sendto(c.encode(HELLO, struct.pack("<QB7x", 1, 0), seq=0, session=0), c.addr)
        assert c.recv(0.2) is None
        c.close()
        # a flood of 20000 garbage datagrams, some of them MSMC v3-shaped
        rnd = random.Random(5)
        t0 = time.monotonic()
        for i in range(20000):
            n = rnd.randrange(0, 300)
            g = bytes(rnd.getrandbits(8) for _ in range(n)) if i % 4 else b""
            if i % 2 and n >= 32:
                g = (
                    struct.pack(
                        "<4sBBHII",
                        b"MSMC",
                        3,
                        rnd.randrange(1, 23),
                        n - 32,
                        a.session,
                        a.seq + 1 + i,
                    )
                    + g[16:]
                )
            junk.sock.sendto(g, junk.addr)
        assert time.monotonic() - t0 < 20
        s = a.status()  # still answering, the session intact
        assert s["state"] == 0
        assert a.request(BYE)[0] == 0
        assert b.hello()["status"] == 0  # the session is free after BYE
    finally:
        for c in (a, b, junk):
            c.close()
    err = daemon.stderr()
    assert "listening on 127.0.0.1:" in err
    assert "BUSY" in err and "REPLAY" in err and "MAC failure" in err and "VERSION" in err


def test_run_upload_telemetry_fetch_loginfo(daemon, client):
    blob = param_set(n=1000, every=10, run_id=42)
    h, replies = client.upload(blob, chunk=1000, skip=2)
    assert 2000 in replies  # the reply after the skipped chunk stood at the gap
    assert replies[-1] == len(blob)
    assert client.status()["state"] == 1  # STAGED
    st, _, _, d = client.request(ARM, h)
    assert st == 0 and struct.unpack("<Q", d)[0] == 1000
    st, _, _, d = client.request(START, h)
    assert st == 0 and struct.unpack("<Q", d)[0] > 0
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:  # telemetry arrives during the requests
        if client.status()["state"] == ST_ENDED:
            break
        client.send(HEARTBEAT, struct.pack("<Q", time.monotonic_ns()))
        time.sleep(0.02)
    s = client.status()
    assert s["state"] == ST_ENDED and s["end"] == END_COMPLETED
    assert s["ticks"] == 1000 and s["records"] == 1000
    assert 0 < s["wp50"] <= s["wp99"] <= s["wmax"] or s["wmax"] == 0
    assert s["ep50"] <= s["ep99"] <= s["emax"]
    # telemetry: every 10th record, in order, MAC-checked by the client
    tel_k = []
    for p in client.telemetry:
        state, count, ticks, logged = struct.unpack_from("<IIQQ", p)
        assert len(p) == 24 + 96 * count
        tel_k += [RECORD.unpack_from(p, 24 + 96 * i)[0] for i in range(count)]
    assert tel_k and all(k % 10 == 0 for k in tel_k) and tel_k == sorted(set(tel_k))
    blob_r, recs = records(client.fetch_all())
    assert [r[0] for r in recs] == list(range(1000))
    assert all(math.isfinite(r[2]) and 0.0 <= r[2] <= 5.0 for r in recs)
    assert abs(recs[-1][5] - 2e-4) < 2e-5  # the loop tracked the reference (x)
    info = client.loginfo()
    assert info["hash"] == h and info["records"] == 1000 and info["end"] == END_COMPLETED
    assert info["run_id"] == 42
    assert info["sha"] == hashlib.sha256(blob_r).digest()
    # a pending log refuses a new upload and ARM until DISCARDed
    st, reason, _, _ = client.request(UPLOAD, h + struct.pack("<QQ", len(blob), 0) + blob[:100])
    assert (st, reason) == (1, R_PENDING)
    assert client.request(ARM, h)[:2] == (1, R_PENDING)
    assert client.request(DISCARD, h)[0] == 0
    assert client.loginfo()["records"] == 0
    assert not (daemon.log_dir / "run.msmlog").exists()
    assert client.request(ARM, h)[0] == 0  # the staged set is still there


def test_refusals_truncated_nonfinite_hash_size(daemon, client):
    blob = param_set(n=500)
    h = hashlib.sha256(blob).digest()
    # half an upload: ARM says TRUNCATED
    st, _, _, d = client.request(UPLOAD, h + struct.pack("<QQ", len(blob), 0) + blob[:2000])
    assert st == 0 and struct.unpack("<Q", d)[0] == 2000
    assert client.request(ARM, h)[:2] == (1, R_TRUNCATED)
    # bytes that do not hash to the announced value
    wrong = hashlib.sha256(b"other").digest()
    for o in range(0, len(blob), 4000):
        client.request(UPLOAD, wrong + struct.pack("<QQ", len(blob), o) + blob[o : o + 4000])
    assert client.request(ARM, wrong)[:2] == (1, R_HASH)
    # NaN in the reference: NONFINITE, detail = array 0 (100)
    bad = param_set(n=500, nan_at=17)
    hb, _ = client.upload(bad)
    st, reason, detail, _ = client.request(ARM, hb)
    assert (st, reason, detail) == (1, R_NONFINITE, 100)
    # beyond max_set_bytes: SIZE, before anything is allocated
    st, reason, _, _ = client.request(UPLOAD, h + struct.pack("<QQ", 10**9, 0) + b"x" * 8)
    assert (st, reason) == (1, R_SIZE)
    assert "TRUNCATED" in daemon.stderr() and "NONFINITE" in daemon.stderr()


def _start(client, **kw):
    blob = param_set(**kw)
    h, _ = client.upload(blob)
    assert client.request(ARM, h)[0] == 0
    assert client.request(START, h)[0] == 0
    return h


def test_stop_mid_run_ramps_to_zero(daemon, client):
    # the same host says HELLO again, now for the dedicated-link profile: a new session,
    # and TELEMETRY_PLAIN (no MAC)
    assert client.hello(profile=1)["status"] == 0
    h = _start(client, n=20000, ramp=50.0)
    # SWAP: with mkind -1 there are no model parameters, so only an empty swap is in range;
    # it still goes through the staging handshake and flags its tick
    swap = struct.pack("<IHHIIQ", 1, 0, 1, 0, 0, 200)
    st, _, _, d = client.request(SWAP, swap)
    assert st == 0
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        client.send(HEARTBEAT, struct.pack("<Q", time.monotonic_ns()))
        time.sleep(0.03)
    st, _, _, d = client.request(SWAP, swap)  # again: the sample it took effect at
    assert st == 0 and struct.unpack("<Q", d)[0] == 200
    st, reason, _, _ = client.request(SWAP, struct.pack("<IHHIIQd", 2, 0, 1, 0, 1, 300, 1.0))
    assert (st, reason) == (1, 14)  # index beyond n_mpf: REASON_SWAP
    assert client.status()["swaps"] == 1
    assert client.request(STOP, struct.pack("<II", 1, 0))[0] == 0
    s = client.wait_state(ST_ENDED, 5)
    assert s["end"] == END_STOPPED
    _, recs = records(client.fetch_all())
    assert 100 < len(recs) < 20000 and [r[0] for r in recs] == list(range(len(recs)))
    ramp = [r for r in recs if r[10] & FLAG_RAMP]
    assert ramp and recs[-1][10] & FLAG_RAMP and recs[-1][2] == 0.0
    first = recs.index(ramp[0])
    assert all(r[10] & FLAG_RAMP for r in recs[first:])  # the ramp runs to the end
    u0 = recs[first - 1][2]
    assert len(ramp) <= math.ceil(u0 / (50.0 / FS)) + 1  # at the set's ramp rate
    us = [r[2] for r in ramp]
    assert all(a >= b for a, b in zip(us, us[1:], strict=False))
    info = client.loginfo()
    assert info["end"] == END_STOPPED and info["records"] == len(recs) and info["hash"] == h
    assert recs[200][10] & 2 and not any(r[10] & 2 for r in recs[:200] + recs[201:])
    assert client.telemetry  # TELEMETRY_PLAIN, taken by the client without a MAC


def test_host_lost_ramps_to_zero_and_log_kept(daemon, built):
    a = Client(daemon)
    try:
        assert a.hello()["status"] == 0
        h = _start(a, n=20000, heartbeat=0.3, ramp=100.0)
        # silence: no more datagrams from this host
        time.sleep(1.2)
    finally:
        a.close()
    b = Client(daemon)
    try:
        w = b.hello()
        assert w["status"] == 0  # the lost host's session has ended
        assert w["pending"] == 1 and w["pending_hash"] == h and w["pending_end"] == END_HOST_LOST
        s = b.status()
        assert s["state"] == ST_ENDED and s["end"] == END_HOST_LOST
        _, recs = records(b.fetch_all())
        assert len(recs) == w["pending_records"] < 20000
        ramp = [r for r in recs if r[10] & FLAG_RAMP]
        assert ramp and recs[-1][2] == 0.0 and recs[-2][10] & FLAG_RAMP
        first_ramp_k = ramp[0][0]
        assert 0.25 * FS <= first_ramp_k <= 0.3 * FS + 0.5 * FS  # after ~heartbeat_timeout
        assert len(ramp) <= math.ceil(5.0 / (100.0 / FS)) + 1  # at most 5 A at 100 A/s
        assert b.loginfo()["end"] == END_HOST_LOST
    finally:
        b.close()
    assert "HOST_LOST" in daemon.stderr()


def test_kill9_mid_run_then_restart_keeps_log(built, tmp_path):
    d = Daemon(built, tmp_path).start()
    try:
        c = Client(d)
        assert c.hello()["status"] == 0
        h = _start(c, n=20000, run_id=99)
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            c.send(HEARTBEAT, struct.pack("<Q", time.monotonic_ns()))
            time.sleep(0.03)
        c.close()
        d.kill9()
        d.start()  # the same log_dir
        c = Client(d)
        w = c.hello()
        assert w["status"] == 0 and w["pending"] == 1 and w["pending_hash"] == h
        assert w["pending_end"] == 0  # the run never ended: the target was killed
        n = w["pending_records"]
        assert 0.2 * FS < n < 20000
        blob, recs = records(c.fetch_all())
        assert [r[0] for r in recs] == list(range(n))
        info = c.loginfo()
        assert info["run_id"] == 99 and info["records"] == n
        assert info["sha"] == hashlib.sha256(blob).digest()
        assert c.request(UPLOAD, h + struct.pack("<QQ", 1000, 0))[:2] == (1, R_PENDING)
        assert c.request(DISCARD, h)[0] == 0
        assert c.loginfo()["records"] == 0
        c.close()
    finally:
        d.stop()
    d.start()  # nothing pending after DISCARD
    try:
        c = Client(d)
        assert c.hello()["pending"] == 0
        c.close()
    finally:
        d.stop()


def test_sigterm_mid_run_ends_run_and_keeps_log(built, tmp_path):
    d = Daemon(built, tmp_path).start()
    try:
        c = Client(d)
        assert c.hello()["status"] == 0
        h = _start(c, n=20000)
        time.sleep(0.3)
        c.close()
    finally:
        d.stop()  # SIGTERM: 0 A, the run ended, exit 0 (checked)
    assert "signal 15" in d.err_path.read_text()
    d.start()
    try:
        c = Client(d)
        w = c.hello()
        assert w["pending"] == 1 and w["pending_hash"] == h and w["pending_end"] == END_STOPPED
        assert c.loginfo()["records"] == w["pending_records"] > 0
        c.close()
    finally:
        d.stop()
