"""The host side of protocol v3: one session with msmtarget, and one run on it.

The host is never in the per-sample path. :func:`run_set` says HELLO, uploads the run's
parameter set (chunked, resumable), ARMs and STARTs it, then only listens: telemetry
(lossy) gives progress and, for adaptive runs, the samples the identifier needs; a
HEARTBEAT goes out every :data:`HEARTBEAT_S`. When the target reports the run ended it
FETCHes the whole log (lossless: retransmitted until complete, checked against the
target's SHA-256) and hands it back. The log stays on the target until the caller has
stored it and calls :meth:`TargetRun.discard`: a host that dies, is interrupted or cannot
write its file loses nothing that was measured.
"""

from __future__ import annotations

import hashlib
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from msmctl.backends import protocol as proto

#: the host's heartbeat period (s); the set's heartbeat_timeout is several of these
HEARTBEAT_S = 0.1
#: a run's target is taken as gone when it leaves a STATUS unanswered this long (s)
TARGET_SILENT_S = 2.0
#: seconds to wait for one REPLY before sending the request again
REPLY_TIMEOUT_S = 0.1
#: FETCH requests in flight at once
FETCH_WINDOW = 16


class TargetError(ValueError):
    """The target refused a request, or cannot be reached: a one-line reason."""


class TargetBusy(TargetError):
    """Another host holds the target's session."""


class TargetLost(TargetError):
    """The target stopped answering."""


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` into ``(host, port)``; raises ``ValueError`` naming ``--target``."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--target: expected HOST:PORT, got {text!r}")
    return host, int(port)


class Session:
    """One authenticated session with a target: HELLO, requests with retransmission, BYE.

    Parameters
    ----------
    address : (str, int)
        The target's UDP address.
    key : bytes
        The shared key.
    profile : str
        ``"authenticated"`` (every datagram carries a MAC) or ``"dedicated-link"``
        (telemetry without MAC; the control plane stays authenticated).
    on_telemetry : callable, optional
        ``on_telemetry(state, ticks, logged, records)`` for every telemetry datagram.
    """

    def __init__(
        self,
        address: tuple[str, int],
        key: bytes,
        *,
        profile: str = "authenticated",
        on_telemetry: Callable | None = None,
    ) -> None:
        if profile not in proto.PROFILES:
            raise ValueError(f"--link: expected one of {sorted(proto.PROFILES)}, got {profile!r}")
        self.address, self.key, self.profile = address, key, profile
        self.on_telemetry = on_telemetry
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            self.sock.connect(address)  # datagrams from any other address are not ours
        except OSError as exc:
            self.sock.close()
            raise TargetError(
                f"--target {address[0]}:{address[1]}: {exc.strerror or exc}"
            ) from None
        self.sock.setblocking(False)
        self.session = 0
        self.codec: proto.Codec | None = None
        self.target: dict = {}
        self._seq = 0
        self._peer_seq = -1
        self.last_heard = time.monotonic()
        self.dropped = 0
        self._replies: dict[int, proto.Reply] = {}

    # -- plumbing ---------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except (BlockingIOError, ConnectionRefusedError):
            pass  # a full buffer or an ICMP refusal: the retransmission covers it

    def _recv_all(self, timeout: float) -> None:
        """Take every datagram waiting (waiting up to ``timeout`` s for the first)."""
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        except InterruptedError:  # pragma: no cover - PEP 475 retries
            return
        if not ready:
            return
        while True:
            try:
                data = self.sock.recv(proto.HEADER_SIZE + proto.MAX_PAYLOAD + proto.MAC_SIZE)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # the target's port is closed: it is gone
                return
            self._take(data)

    def _take(self, data: bytes) -> None:
        if self.codec is None:
            return
        plain = self.profile == "dedicated-link"
        msg = self.codec.decode(data, plain_ok=plain)
        if (
            isinstance(msg, proto.DecodeError)
            or msg.session != self.session
            or msg.seq <= self._peer_seq
        ):
            self.dropped += 1
            return
        self._peer_seq = msg.seq
        self.last_heard = time.monotonic()
        if msg.kind == proto.REPLY:
            rep = proto.decode_reply(msg.payload)
            if rep is not None:
                self._replies[rep.request_seq] = rep
        elif msg.kind in (proto.TELEMETRY, proto.TELEMETRY_PLAIN):
            tel = proto.decode_telemetry(msg.payload)
            if tel is not None and self.on_telemetry is not None:
                self.on_telemetry(*tel)

    # -- the session ------------------------------------------------------------------
    def hello(self, timeout: float = 5.0) -> dict:
        """Open the session; returns the target's block (rated range, pending log, ...).

        A BUSY answer is retried until ``timeout`` (a host that was killed holds the
        session until the target's heartbeat timeout). Raises :class:`TargetBusy`,
        :class:`TargetError` (refused) or :class:`TargetLost`.
        """
        hs = proto.Codec(self.key)
        where = f"{self.address[0]}:{self.address[1]}"
        deadline = time.monotonic() + timeout
        busy = False
        while time.monotonic() < deadline:
            hn = proto.nonce()  # fresh each try: the target refuses a nonce it has seen
            self._send(
                hs.encode(
                    proto.HELLO, 0, self._next_seq(), proto.hello(hn, proto.PROFILES[self.profile])
                )
            )
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                try:
                    ready, _, _ = select.select([self.sock], [], [], 0.05)
                    data = self.sock.recv(65536) if ready else None
                except (BlockingIOError, ConnectionRefusedError):
                    data = None
                if data is None:
                    continue
                msg = hs.decode(data)
                if isinstance(msg, proto.DecodeError) or msg.kind != proto.WELCOME:
                    continue
                w = proto.decode_welcome(msg.payload)
                if w is None or w.host_nonce != hn:
                    continue
                if w.status == proto.BUSY:  # a host that just died still holds it: wait
                    busy = True
                    time.sleep(0.1)
                    break
                if w.status != proto.OK:
                    raise TargetError(
                        f"--target {where}: HELLO refused: {proto.reason_text(w.reason)}"
                    )
                self.session, self.target = w.session, w.target or {}
                self.codec = proto.Codec(self.key, hn, w.target_nonce)
                self.last_heard = time.monotonic()
                return self.target
        if busy:
            raise TargetBusy(f"--target {where}: busy: another host holds its session")
        raise TargetLost(
            f"--target {where}: no answer to HELLO within {timeout:g} s "
            "(is msmtarget running there, with this key?)"
        )

    def request(
        self, kind: int, payload: bytes = b"", *, timeout: float = 5.0, check: bool = True
    ) -> proto.Reply:
        """Send a request until its REPLY comes; raises :class:`TargetError` if refused
        (``check``) and :class:`TargetLost` after ``timeout`` s without one."""
        assert self.codec is not None, "hello() first"
        sent: list[int] = []
        deadline = time.monotonic() + timeout
        while True:
            s = self._next_seq()
            sent.append(s)
            self._send(self.codec.encode(kind, self.session, s, payload))
            end = min(deadline, time.monotonic() + REPLY_TIMEOUT_S)
            while time.monotonic() < end:
                self._recv_all(end - time.monotonic())
                for q in sent:
                    rep = self._replies.pop(q, None)
                    if rep is not None:
                        self._replies.clear()
                        if check and rep.status != proto.OK:
                            what = proto.KIND_NAMES.get(kind, str(kind))
                            cls = TargetBusy if rep.status == proto.BUSY else TargetError
                            raise cls(
                                f"target refused {what}: "
                                f"{proto.reason_text(rep.reason, rep.detail)}"
                            )
                        return rep
            if time.monotonic() >= deadline:
                raise TargetLost(
                    f"target at {self.address[0]}:{self.address[1]} did not "
                    f"answer {proto.KIND_NAMES.get(kind, kind)} within "
                    f"{timeout:g} s"
                )

    def heartbeat(self) -> None:
        """One HEARTBEAT (not answered)."""
        if self.codec is not None:
            self._send(
                self.codec.encode(
                    proto.HEARTBEAT,
                    self.session,
                    self._next_seq(),
                    proto.heartbeat(time.monotonic_ns()),
                )
            )

    def poll(self, timeout: float) -> None:
        """Receive (telemetry, late replies) for up to ``timeout`` s."""
        self._recv_all(timeout)

    def upload(self, blob: bytes, set_hash: bytes) -> None:
        """Upload a parameter set, resuming from what the target already holds."""
        total = len(blob)
        rep = self.request(proto.UPLOAD, proto.upload(set_hash, total, 0, b""))
        have = int(np.frombuffer(rep.data[:8], "<u8")[0]) if len(rep.data) >= 8 else 0
        chunk = proto.MAX_PAYLOAD - 48
        offset = min(have, total)
        while offset < total:
            part = blob[offset : offset + chunk]
            rep = self.request(proto.UPLOAD, proto.upload(set_hash, total, offset, part))
            got = int(np.frombuffer(rep.data[:8], "<u8")[0]) if len(rep.data) >= 8 else 0
            offset = got if got > offset else offset + len(part)

    def status(self, timeout: float = 5.0) -> dict:
        """STATUS as a dict (see :data:`msmctl.backends.protocol.STATUS_FIELDS`)."""
        rep = self.request(proto.STATUS, timeout=timeout)
        st = proto.decode_status(rep.data)
        if st is None:
            raise TargetError("target sent a malformed STATUS reply")
        return st

    def loginfo(self) -> dict:
        """LOGINFO: the kept log's set hash, record count, end and SHA-256."""
        rep = self.request(proto.LOGINFO)
        info = proto.decode_loginfo(rep.data)
        if info is None:
            raise TargetError("target sent a malformed LOGINFO reply")
        return info

    def fetch(self, n: int, timeout: float = 30.0, first: int = 0) -> np.ndarray:
        """Records ``first .. first + n - 1`` of the log (all of a kept log by default),
        by offset, several requests in flight; a record the target has not logged yet is
        asked for again until ``timeout``."""
        assert self.codec is not None
        out = np.zeros(n, dtype=proto.record_dtype())
        base = int(first)
        missing = set(range(0, n, proto.FETCH_MAX))
        inflight: dict[int, tuple[int, float]] = {}  # seq -> (first, sent at)
        deadline = time.monotonic() + timeout
        while missing:
            now = time.monotonic()
            if now > deadline:
                raise TargetLost(
                    f"FETCH: {len(missing)} blocks of the log still missing after {timeout:g} s"
                )
            for s, (_first, at) in list(inflight.items()):
                if now - at > REPLY_TIMEOUT_S * 3:
                    del inflight[s]
            busy = {first for first, _ in inflight.values()}
            for first in sorted(missing - busy):
                if len(inflight) >= FETCH_WINDOW:
                    break
                s = self._next_seq()
                inflight[s] = (first, now)
                self._send(
                    self.codec.encode(
                        proto.FETCH,
                        self.session,
                        s,
                        proto.fetch(base + first, min(proto.FETCH_MAX, n - first)),
                    )
                )
            self._recv_all(0.02)
            for s in list(inflight):
                rep = self._replies.pop(s, None)
                if rep is None:
                    continue
                first, _ = inflight.pop(s)
                got = proto.decode_fetch(rep.data) if rep.status == proto.OK else None
                if got is not None and got[0] == base + first and got[1].size:
                    recs = got[1][: n - first]
                    out[first : first + recs.size] = recs
                    if recs.size == min(proto.FETCH_MAX, n - first):
                        missing.discard(first)
        return out

    def close(self, bye: bool = True) -> None:
        """BYE (best effort) and close the socket."""
        try:
            if bye and self.codec is not None:
                self.request(proto.BYE, timeout=0.5, check=False)
        except TargetError:
            pass
        finally:
            self.sock.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class TargetRun:
    """What one run on the target gave.

    Attributes
    ----------
    status : str
        ``completed``, ``interrupted`` (Ctrl-C: STOP sent), ``failed`` (the target was
        lost, or ended the run on a fault) or ``diverged``.
    message : str
        Why, with the sample count, when not completed.
    records : numpy.ndarray
        The log (structured, :func:`msmctl.backends.protocol.record_dtype`): the whole
        log when it was fetched, else what telemetry brought (``lossless`` False).
    lossless : bool
        Whether ``records`` is the target's log, checked against its SHA-256.
    stats : dict
        The target's STATUS at the end: overruns, clamps, swaps, wake-up and execution
        time percentiles (ns).
    discard : callable
        Tell the target to forget the log: call it only once the run is stored.
    """

    status: str
    message: str
    records: np.ndarray
    lossless: bool
    stats: dict = field(default_factory=dict)
    discard: Callable[[], None] = lambda: None
    set_hash: bytes = b""


#: a run's status from how the target ended it: stopped by the host (Ctrl-C) or ended
#: because the host fell silent (killed) is interrupted; a fault of the target is failed
_END_STATUS = {
    1: "completed",
    2: "interrupted",
    3: "interrupted",
    4: "failed",
    5: "diverged",
    6: "failed",
}
_END_TEXT = {
    2: "stopped by the host",
    3: "the target lost the host's heartbeat",
    4: "the target's overrun policy disarmed the run",
    5: "the loop diverged (non-finite or runaway state)",
    6: "the target's I/O failed",
}


def fetch_kept(sess: Session, expect_hash: bytes | None = None) -> TargetRun | None:
    """The log the target keeps (a run ended earlier), fetched whole; None if none (or,
    with ``expect_hash``, if it belongs to another set)."""
    info = sess.loginfo()
    if not info["records"] and info["set_hash"] == bytes(32):
        return None
    if expect_hash is not None and info["set_hash"] != expect_hash:
        return None
    return _fetch_log(sess, info)


def _fetch_log(sess: Session, info: dict) -> TargetRun:
    n = int(info["records"])
    recs = sess.fetch(n) if n else np.zeros(0, dtype=proto.record_dtype())
    digest = hashlib.sha256(recs.tobytes()).digest()
    if info["digest"] != bytes(32) and digest != info["digest"]:
        raise TargetError("the fetched log does not match the target's SHA-256 of it")
    end = int(info["end"])
    status = _END_STATUS.get(end, "failed")
    message = "" if end == 1 else f"{_END_TEXT.get(end, f'ended (code {end})')} after {n} samples"
    set_hash = info["set_hash"]

    def discard() -> None:
        sess.request(proto.DISCARD, set_hash)

    return TargetRun(status, message, recs, True, discard=discard, set_hash=set_hash)


def run_set(
    sess: Session,
    blob: bytes,
    *,
    progress: Callable[[int, int], None] | None = None,
    on_records: Callable[[np.ndarray], None] | None = None,
    work: Callable[[Session], None] | None = None,
) -> TargetRun:
    """Run one parameter set on an open session and fetch its log.

    ``on_records(records)`` sees every telemetry batch as it arrives; ``work(session)`` is
    called between receptions while the run is on (an adaptive run's identifier learns
    there and sends its SWAPs: :func:`send_swap`). Ctrl-C sends STOP
    and still fetches the log (status ``interrupted``); a target that falls silent gives
    status ``failed`` with the samples telemetry brought. The log stays on the target
    until :meth:`TargetRun.discard`.
    """
    set_hash = hashlib.sha256(blob).digest()
    n_total = int(np.frombuffer(blob[32:40], "<u8")[0])
    live: list[np.ndarray] = []
    seen = [0]

    def telemetry(state, ticks, logged, recs) -> None:
        if recs.size:
            live.append(recs.copy())
            if on_records is not None:
                on_records(recs)
        seen[0] = max(seen[0], int(ticks))

    sess.on_telemetry = telemetry
    sess.upload(blob, set_hash)
    sess.request(proto.ARM, set_hash)
    sess.request(proto.START, set_hash)
    interrupted = False
    last_beat = last_status = time.monotonic()
    try:
        while True:
            try:
                now = time.monotonic()
                if now - last_beat >= HEARTBEAT_S:
                    sess.heartbeat()
                    last_beat = now
                sess.poll(0.001 if work is not None else 0.02)
                if work is not None:
                    work(sess)
                if progress is not None:
                    progress(min(seen[0], n_total), n_total)
                if time.monotonic() - last_status >= 0.25:
                    last_status = time.monotonic()
                    if sess.status(timeout=TARGET_SILENT_S)["state"] == 4:  # ENDED
                        break
            except KeyboardInterrupt:
                interrupted = True
                sess.request(proto.STOP, proto.stop(), timeout=2.0, check=False)
    except TargetLost as exc:
        recs = _telemetry_records(live)
        return TargetRun(
            "failed",
            f"{exc}; stored the {recs.size} samples the telemetry brought",
            recs,
            False,
            set_hash=set_hash,
        )
    stats = sess.status()
    try:
        run = _fetch_log(sess, sess.loginfo())
    except KeyboardInterrupt:
        interrupted = True
        run = _fetch_log(sess, sess.loginfo())
    run.stats = stats
    if interrupted and run.status == "completed":
        run.status = "interrupted"
    if interrupted:
        run.message = f"interrupted (Ctrl-C) after {run.records.size} samples"
    return run


def _telemetry_records(parts: list[np.ndarray]) -> np.ndarray:
    """The samples telemetry brought, one record per sample up to the last one heard; a
    sample lost on the wire is a record of NaNs (``k`` kept), not a shift."""
    if not parts:
        return np.zeros(0, dtype=proto.record_dtype())
    recs = np.concatenate(parts)
    n = int(recs["k"].max()) + 1
    out = np.zeros(n, dtype=proto.record_dtype())
    for name in proto.RECORD_FIELDS[1:10]:
        out[name] = np.nan
    out["k"] = np.arange(n)
    out[recs["k"].astype(np.int64)] = recs
    return out


def send_swap(
    sess: Session, swap_id: int, at_sample: int, ranges: list[tuple[int, np.ndarray]]
) -> int:
    """Stage new feedforward parameters, ``mpf[index:index+len(values)]`` for each
    ``(index, values)`` of ``ranges``, all in effect from sample ``at_sample`` (one swap,
    in as many parts as the datagrams need); returns the sample at which the target
    applied them once all parts were in (0 if not yet known)."""
    per = (proto.MAX_PAYLOAD - 24) // 8
    parts: list[tuple[int, np.ndarray]] = []
    for index, values in ranges:
        v = np.ascontiguousarray(values, dtype="<f8")
        parts.extend((index + a, v[a : a + per]) for a in range(0, max(v.size, 1), per))
    taken = 0
    for p, (index, chunk) in enumerate(parts):
        rep = sess.request(proto.SWAP, proto.swap(swap_id, p, len(parts), index, at_sample, chunk))
        if len(rep.data) >= 8:
            taken = int(np.frombuffer(rep.data[:8], "<u8")[0])
    return taken


@dataclass(frozen=True)
class Link:
    """How the host reaches a target: what ``--backend udp`` gives every kind.

    Attributes
    ----------
    target : str
        ``HOST:PORT`` of msmtarget.
    key_file : str, optional
        The shared key's file (default: :func:`msmctl.backends.protocol.default_key_file`).
    profile : str
        ``authenticated`` or ``dedicated-link`` (see :class:`Session`).
    heartbeat_timeout : float
        The set's heartbeat timeout (s): the target ramps to 0 A after this long without
        a datagram from the host (it heartbeats every :data:`HEARTBEAT_S`).
    overrun_ignore_s, overrun_max_total, overrun_max_row_s : float, int, float
        The set's overrun policy: overruns in the first ``overrun_ignore_s`` are counted
        only; the run is disarmed after ``overrun_max_total`` missed deadlines in all (0:
        never) or ``overrun_max_row_s`` worth of them in a row (0: never; default 0.05 s,
        or ``$MSMCTL_OVERRUN_ROW_S``).
    ramp_rate : float
        A/s of the ramp to 0 A after a STOP or a lost host.
    hello_timeout : float
        Seconds to wait for the target's WELCOME (a BUSY one included).
    run_tag : int
        The ``run_id`` every parameter set of one run carries (the runner sets it from the
        run's config hash), so a log the target kept is known as this run's.
    on_recovered : callable, optional
        ``on_recovered(result)`` stores a run the target had kept from an earlier,
        unfinished attempt (the runner sets it); without it such a log makes the run fail.
    on_phase : callable, optional
        ``on_phase(result, phase)`` stores one phase of a run of several target runs (an
        identification's excitation, validation or control phase) before the target
        forgets its log; the runner removes it once the whole run is stored.
    """

    target: str
    key_file: str | None = None
    profile: str = "authenticated"
    heartbeat_timeout: float = 0.5
    overrun_ignore_s: float = 0.1
    overrun_max_total: int = 0
    overrun_max_row_s: float = field(
        default_factory=lambda: float(os.environ.get("MSMCTL_OVERRUN_ROW_S", "0.05"))
    )
    ramp_rate: float = 50.0
    hello_timeout: float = 10.0
    run_tag: int = field(default=0, compare=False)
    on_recovered: Callable | None = field(default=None, compare=False)
    on_phase: Callable | None = field(default=None, compare=False)

    def key(self) -> bytes:
        """The shared key (``ValueError`` with a one-line reason if it cannot be read)."""
        return proto.load_key(self.key_file or proto.default_key_file())

    def open(self, timeout: float | None = None) -> Session:
        """A session with the target, HELLO done within ``timeout`` s (default
        :attr:`hello_timeout`); raises :class:`TargetError`."""
        sess = Session(parse_address(self.target), self.key(), profile=self.profile)
        try:
            sess.hello(self.hello_timeout if timeout is None else timeout)
        except BaseException:
            sess.close(bye=False)
            raise
        return sess

    def policy(self, fs: float) -> dict:
        """The set's run-time policy fields at ``fs`` (for :mod:`msmctl.backends.paramset`)."""
        return {
            "overrun": (
                round(self.overrun_ignore_s * fs),
                int(self.overrun_max_total),
                round(self.overrun_max_row_s * fs),
            ),
            "heartbeat_timeout": float(self.heartbeat_timeout),
            "ramp_rate": float(self.ramp_rate),
            "run_id": int(self.run_tag),
        }
