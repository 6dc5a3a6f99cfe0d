"""Wire protocol, version 3, between msmctl (the host) and msmtarget (the real-time target).

The loop runs on the target; the host uploads a parameter set, arms and starts the run,
watches the lossy telemetry and fetches the lossless log. ``docs/target.md`` holds the
message table; this module is its Python side.

A datagram::

    offset size  field
         0    4  magic    b"MSMC"
         4    1  version  3 (1 and 2 are refused by name)
         5    1  kind
         6    2  u16 payload length N
         8    4  u32 session id (0 in HELLO and WELCOME)
        12    4  u32 seq, strictly increasing per sender and session
        16    N  payload
      16+N   16  HMAC-SHA256(key, context || bytes 0..16+N), first 16 bytes

``context`` is 16 zero bytes for HELLO and WELCOME, else ``host_nonce || target_nonce``.
:meth:`Codec.decode` never raises: anything that is not an authentic v3 datagram comes
back as a :class:`DecodeError`. Keys are files of hex digits, owner-only
(:func:`load_key`, :func:`create_key`).
"""

from __future__ import annotations

import hmac
import os
import stat
import struct
from enum import IntEnum
from hashlib import sha256
from pathlib import Path
from typing import NamedTuple

MAGIC = b"MSMC"
VERSION = 3
HEADER_SIZE = 16
MAC_SIZE = 16
MAX_PAYLOAD = 8192
KEY_SIZE = 32  #: bytes of a key made by :func:`create_key`

# message kinds (docs/target.md, section 4)
HELLO, WELCOME, UPLOAD, ARM, START, STOP, STATUS, SWAP = 1, 2, 3, 4, 5, 6, 7, 8
FETCH, LOGINFO, DISCARD, HEARTBEAT, BYE = 9, 10, 11, 12, 13
REPLY, TELEMETRY, TELEMETRY_PLAIN = 20, 21, 22
KIND_NAMES = {
    HELLO: "HELLO", WELCOME: "WELCOME", UPLOAD: "UPLOAD", ARM: "ARM", START: "START",
    STOP: "STOP", STATUS: "STATUS", SWAP: "SWAP", FETCH: "FETCH", LOGINFO: "LOGINFO",
    DISCARD: "DISCARD", HEARTBEAT: "HEARTBEAT", BYE: "BYE", REPLY: "REPLY",
    TELEMETRY: "TELEMETRY", TELEMETRY_PLAIN: "TELEMETRY_PLAIN",
}  # fmt: skip

PROFILE_AUTHENTICATED, PROFILE_DEDICATED = 0, 1
PROFILES = {"authenticated": PROFILE_AUTHENTICATED, "dedicated-link": PROFILE_DEDICATED}

OK, REFUSED, BUSY = 0, 1, 2

#: why a request was refused (REPLY / WELCOME reason)
REASON_TEXT = {
    0: "refused",
    1: "protocol version not spoken by the target",
    2: "not a parameter set of a format the target reads",
    3: "the uploaded bytes do not match the set's hash",
    4: "the upload is incomplete (truncated)",
    5: "beyond the target's memory (max_set_bytes or max_samples)",
    6: "sampling rate outside the target's range",
    7: "current limits outside the target's rated range",
    8: "a NaN or infinite value",
    9: "the hysteresis model's arrays are inconsistent",
    10: "a field outside its range",
    11: "not allowed in the target's present state",
    12: "HELLO replayed: its nonce was used before",
    13: "the target holds a log not yet fetched",
    14: "SWAP refused (index range, a non-finite value, or a swap still pending)",
    15: "the simulated plant cannot run this set (its rate or noise length)",
}

#: parameter-set fields, by the index a refusal's ``detail`` names
SET_FIELDS = (
    "fs", "n_samples", "mode", "u_lo", "u_hi", "f_a00", "f_a01", "f_a10", "f_a11",
    "f_b0", "f_b1", "f_c0", "f_c1", "f_d", "fx0", "fx1", "kp", "ki", "integ0", "K",
    "substeps", "mkind", "n_mpf", "n_mpi", "n_msf", "n_msi", "z0", "y0",
    "overrun_ignore", "overrun_max_total", "overrun_max_row", "heartbeat_timeout",
    "ramp_rate", "telemetry_every", "run_id",
)  # fmt: skip
SET_ARRAYS = ("ref", "mpf", "mpi", "msf", "msi")

STATES = ("idle", "staged", "armed", "running", "ended")
ENDS = ("none", "completed", "stopped", "host_lost", "overrun", "diverged", "io_fault")
END_COMPLETED, END_STOPPED, END_HOST_LOST = 1, 2, 3
STOP_USER = 1

#: one log record (docs/target.md, section 3)
RECORD_FIELDS = (
    "k",
    "r",
    "u",
    "u_ff",
    "u_fb",
    "x",
    "h",
    "y_meas",
    "y",
    "y_model",
    "flags",
    "wake_ns",
    "exec_ns",
    "reserved",
)
RECORD_SIZE = 96
FLAG_CLAMPED, FLAG_SWAP, FLAG_OVERRUN, FLAG_RAMP = 1, 2, 4, 8
#: records per FETCH reply at most
FETCH_MAX = 80

_HEAD = struct.Struct("<4sBBHII")
_M64 = 0xFFFFFFFFFFFFFFFF
_ZERO_CONTEXT = bytes(16)


def record_dtype():
    """The numpy dtype of one log record."""
    import numpy as np

    return np.dtype({"names": list(RECORD_FIELDS), "formats": ["<u8"] + ["<f8"] * 9 + ["<u4"] * 4})


def reason_text(code: int, detail: int = 0) -> str:
    """A refusal as words: the reason, and the parameter-set field it concerns."""
    text = REASON_TEXT.get(int(code), f"refused (reason {code})")
    if detail and code in (2, 5, 6, 7, 8, 9, 10):
        if detail >= 100 and detail - 100 < len(SET_ARRAYS):
            text += f" (array {SET_ARRAYS[detail - 100]})"
        elif 0 <= detail < len(SET_FIELDS):
            text += f" (field {SET_FIELDS[detail]})"
    return text


class DecodeError(IntEnum):
    """Why a datagram was dropped."""

    SIZE = 1  #: shorter than a header and a MAC, or its length field disagrees
    MAGIC = 2  #: not an msmctl datagram
    MAC = 3  #: fails authentication: forged, corrupted, or of another session or key
    VERSION = 4  #: another protocol version (see :func:`peek_version`)
    KIND = 5  #: unknown message kind


class Message(NamedTuple):
    """A decoded datagram: its kind, session, seq and raw payload."""

    kind: int
    session: int
    seq: int
    payload: bytes


class Reply(NamedTuple):
    """A decoded REPLY payload."""

    request: int
    status: int
    reason: int
    request_seq: int
    detail: int
    data: bytes


def nonce() -> int:
    """A fresh 64-bit nonce from the operating system's random source."""
    return int.from_bytes(os.urandom(8), "little")


def peek_version(data: bytes | bytearray | memoryview) -> int | None:
    """The protocol version of an msmctl datagram of any version, else None."""
    if len(data) >= 5 and bytes(data[:4]) == MAGIC:
        return data[4]
    return None


class Codec:
    """Encodes and decodes the datagrams of one context: the handshake, or one session.

    Parameters
    ----------
    key : bytes
        The shared secret key (at least 16 bytes).
    host_nonce, target_nonce : int
        The session's nonces; both 0 for the handshake (HELLO and WELCOME).
    """

    def __init__(self, key: bytes, host_nonce: int = 0, target_nonce: int = 0) -> None:
        if not isinstance(key, bytes | bytearray) or len(key) < 16:
            raise ValueError("key: expected at least 16 bytes")
        context = (
            _ZERO_CONTEXT
            if host_nonce == 0 and target_nonce == 0
            else (struct.pack("<QQ", host_nonce & _M64, target_nonce & _M64))
        )
        self._base = hmac.new(bytes(key), context, sha256)

    def _mac(self, body: bytes | memoryview) -> bytes:
        h = self._base.copy()
        h.update(body)
        return h.digest()[:MAC_SIZE]

    def encode(
        self, kind: int, session: int, seq: int, payload: bytes = b"", mac: bool = True
    ) -> bytes:
        """One datagram; ``mac=False`` only for TELEMETRY_PLAIN."""
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
        body = (
            _HEAD.pack(MAGIC, VERSION, kind, len(payload), session & 0xFFFFFFFF, seq & 0xFFFFFFFF)
            + payload
        )
        return body + self._mac(body) if mac else body

    def decode(
        self, data: bytes | bytearray | memoryview, plain_ok: bool = False
    ) -> Message | DecodeError:
        """Authenticate and decode one datagram; never raises.

        ``plain_ok`` accepts TELEMETRY_PLAIN, which carries no MAC (the dedicated-link
        profile: the caller checks its session id and ``seq``).
        """
        if len(data) < HEADER_SIZE:
            return (
                DecodeError.VERSION
                if peek_version(data) not in (None, VERSION)
                else DecodeError.SIZE
            )
        view = memoryview(data)
        magic, version, kind, n, session, seq = _HEAD.unpack_from(view)
        if magic != MAGIC:
            return DecodeError.MAGIC
        if version != VERSION:
            return DecodeError.VERSION
        if kind == TELEMETRY_PLAIN:
            if not plain_ok or len(data) != HEADER_SIZE + n:
                return DecodeError.MAC if len(data) == HEADER_SIZE + n else DecodeError.SIZE
            return Message(kind, session, seq, bytes(view[HEADER_SIZE:]))
        if len(data) != HEADER_SIZE + n + MAC_SIZE:
            return DecodeError.SIZE
        end = HEADER_SIZE + n
        if not hmac.compare_digest(self._mac(view[:end]), bytes(view[end:])):
            return DecodeError.MAC
        if kind not in KIND_NAMES:
            return DecodeError.KIND
        return Message(kind, session, seq, bytes(view[HEADER_SIZE:end]))


# -- payloads ---------------------------------------------------------------------------
def hello(host_nonce: int, profile: int = PROFILE_AUTHENTICATED) -> bytes:
    """HELLO's payload."""
    return struct.pack("<QB7x", host_nonce & _M64, profile)


_WELCOME = struct.Struct("<BBHIQQ")
_TARGET_BLOCK = struct.Struct("<ddddQQddII32sQII")


class Welcome(NamedTuple):
    """A decoded WELCOME: status, reason, session and nonces, and (OK only) the target."""

    status: int
    reason: int
    session: int
    host_nonce: int
    target_nonce: int
    target: dict | None


def decode_welcome(payload: bytes) -> Welcome | None:
    """WELCOME's payload, or None if malformed."""
    if len(payload) < _WELCOME.size:
        return None
    status, _, reason, session, hn, tn = _WELCOME.unpack_from(payload)
    target = None
    if status == OK:
        if len(payload) < _WELCOME.size + _TARGET_BLOCK.size:
            return None
        v = _TARGET_BLOCK.unpack_from(payload, _WELCOME.size)
        target = dict(
            rated_lo=v[0],
            rated_hi=v[1],
            fs_min=v[2],
            fs_max=v[3],
            max_samples=v[4],
            max_set_bytes=v[5],
            heartbeat_min=v[6],
            heartbeat_max=v[7],
            io=("sim", "comedi")[v[8]] if v[8] < 2 else str(v[8]),
            pending=bool(v[9]),
            pending_hash=v[10],
            pending_records=v[11],
            pending_end=v[12],
        )
    return Welcome(status, reason, session, hn, tn, target)


def upload(set_hash: bytes, total: int, offset: int, data: bytes) -> bytes:
    """UPLOAD's payload: one chunk of a parameter set."""
    return set_hash + struct.pack("<QQ", total, offset) + data


def swap(swap_id: int, part: int, parts: int, index: int, at_sample: int, values) -> bytes:
    """SWAP's payload: ``values`` for ``mpf[index:]``, in effect from ``at_sample``."""
    import numpy as np

    v = np.ascontiguousarray(values, dtype="<f8")
    return struct.pack("<IHHIIQ", swap_id, part, parts, index, v.size, at_sample) + v.tobytes()


def fetch(first: int, count: int = FETCH_MAX) -> bytes:
    """FETCH's payload."""
    return struct.pack("<QII", first, count, 0)


def stop(reason: int = STOP_USER) -> bytes:
    """STOP's payload."""
    return struct.pack("<II", reason, 0)


def heartbeat(t_ns: int) -> bytes:
    """HEARTBEAT's payload."""
    return struct.pack("<Q", t_ns & _M64)


_REPLY = struct.Struct("<BBHIII")


def decode_reply(payload: bytes) -> Reply | None:
    """REPLY's payload, or None if malformed."""
    if len(payload) < _REPLY.size:
        return None
    req, status, reason, rseq, detail, _ = _REPLY.unpack_from(payload)
    return Reply(req, status, reason, rseq, detail, payload[_REPLY.size :])


_STATUS = struct.Struct("<IIQQQQQQQIIIIII")
STATUS_FIELDS = (
    "state",
    "end",
    "ticks",
    "records",
    "overruns",
    "overruns_max_row",
    "clamps",
    "swaps",
    "swaps_late",
    "wake_p50_ns",
    "wake_p99_ns",
    "wake_max_ns",
    "exec_p50_ns",
    "exec_p99_ns",
    "exec_max_ns",
)


def decode_status(data: bytes) -> dict | None:
    """STATUS's REPLY data as a dict of :data:`STATUS_FIELDS`, or None if malformed."""
    if len(data) < _STATUS.size:
        return None
    return dict(zip(STATUS_FIELDS, _STATUS.unpack_from(data), strict=True))


_LOGINFO = struct.Struct("<32sQII32sQ")


def decode_loginfo(data: bytes) -> dict | None:
    """LOGINFO's REPLY data, or None if malformed."""
    if len(data) < _LOGINFO.size:
        return None
    h, n, end, _, digest, run_id = _LOGINFO.unpack_from(data)
    return dict(set_hash=h, records=n, end=end, digest=digest, run_id=run_id)


_TELEMETRY = struct.Struct("<IIQQ")


def decode_telemetry(payload: bytes):
    """TELEMETRY's payload: ``(state, ticks, records logged, records array)`` or None."""
    import numpy as np

    if len(payload) < _TELEMETRY.size:
        return None
    state, count, ticks, logged = _TELEMETRY.unpack_from(payload)
    body = payload[_TELEMETRY.size :]
    if len(body) != count * RECORD_SIZE:
        return None
    return state, ticks, logged, np.frombuffer(body, dtype=record_dtype())


_FETCH_REPLY = struct.Struct("<QII")


def decode_fetch(data: bytes):
    """FETCH's REPLY data: ``(first, records array)`` or None."""
    import numpy as np

    if len(data) < _FETCH_REPLY.size:
        return None
    first, count, _ = _FETCH_REPLY.unpack_from(data)
    body = data[_FETCH_REPLY.size :]
    if len(body) != count * RECORD_SIZE:
        return None
    return first, np.frombuffer(body, dtype=record_dtype())


# -- keys ------------------------------------------------------------------------------------
def default_key_file() -> Path:
    """``$MSMCTL_KEY_FILE``, else ``$XDG_CONFIG_HOME/msmctl/target.key`` (``~/.config``)."""
    env = os.environ.get("MSMCTL_KEY_FILE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "msmctl" / "target.key"


def create_key(path: str | os.PathLike) -> bytes:
    """Write a new random key to ``path`` (hex, owner-only permissions); return it.

    Raises ``FileExistsError`` if ``path`` exists: a key is never overwritten.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    key = os.urandom(KEY_SIZE)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def load_key(path: str | os.PathLike) -> bytes:
    """Read a key written by :func:`create_key` (hex text, at least 16 bytes).

    Raises ``ValueError`` with a one-line reason naming the file: missing, readable by
    others than its owner (like ssh, a shared secret others can read is refused), or not
    a hex key.
    """
    path = Path(path)
    try:
        st = path.stat()
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise ValueError(
            f"{path}: no key file (start `msmctl target` once to create one, "
            "and copy it to the host, or pass --key-file)"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the key file ({exc})") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(
            f"{path}: key file is accessible by others than its owner "
            f"(mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it"
        )
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) < 16:
        raise ValueError(f"{path}: expected a key of at least 32 hex digits")
    return key


def load_or_create_key(path: str | os.PathLike) -> tuple[bytes, bool]:
    """The key in ``path``, created first if there is none; ``(key, created)``."""
    try:
        return create_key(path), True
    except FileExistsError:
        return load_key(path), False
