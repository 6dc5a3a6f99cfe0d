"""Wire protocol, version 2, between the host (controller) and the real-time target (plant).

One UDP datagram per message, every message the same size (:data:`SIZE` = 72 bytes),
little-endian, authenticated. The host sends START, the target answers ACK and then one
SAMPLE per sampling period; the host answers each SAMPLE with one COMMAND for the same
sample index. Either side may send STOP; HEARTBEAT is a liveness ping that the other side
answers with an ACK.

Datagram layout::

    offset  size  type     field      meaning
    ------  ----  -------  ---------  --------------------------------------------------
         0     4  bytes    magic      b"MSMC"
         4     1  uint8    version    protocol version, 2 (version 1 is refused)
         5     1  uint8    kind       1 START, 2 ACK, 3 SAMPLE, 4 COMMAND, 5 STOP,
                                      6 HEARTBEAT
         6     2  uint16   flags      reserved, 0
         8     4  uint32   run_id     chosen by the host in START; other runs are ignored
        12     4  uint32   seq        the sender's datagram counter in this run: every
                                      datagram's is above the last one accepted from
                                      that sender, so a replayed datagram is dropped
        16    40  5 words  payload    w0..w4, 8 bytes each, see below
        56    16  bytes    mac        HMAC-SHA256(key, context + bytes 0..55), first 16
                                      bytes

    kind       w0                  w1              w2               w3          w4
    ---------  ------------------  --------------  ---------------  ----------  ----------
    START      f64 fs (Hz)         f64 duration    f64 lowest       f64 highest u64 host
                                   (s)             current (A)      current (A) nonce
    ACK        u32 acked kind,     f64 value       u64 host nonce   u64 target  u32 reason,
               u32 status                          (echoed)         nonce       u32 0
    SAMPLE     u64 sample k        u64 target      f64 y_meas (m)   f64 current 0
                                   time (ns)                        applied (A)
    COMMAND    u64 sample k        f64 current     u64 host time    0           0
               answered            (A)             at send (ns)
    STOP       u32 reason, u32 0   0               0                0           0
    HEARTBEAT  u64 sender time     0               0                0           0
               (ns)

**Authentication.** Both sides hold the same secret key (:func:`load_key`; the target
creates one, owner-only, with :func:`create_key`). START and its ACK are authenticated
under the key alone (context: 16 zero bytes); every other datagram of a run under the key
and the run's two nonces (context: host nonce then target nonce, 8 bytes each, little
endian), drawn afresh by the host for START and by the target for its ACK. A datagram of
another run, another target session, or forged without the key fails its MAC; a datagram
of this run sent again fails the ``seq`` check; the target refuses a START whose host
nonce it has seen before. A datagram that fails is dropped and counted, never answered.

**START** carries the spec's current limits: the target applies the tighter of those and
its own rated range, whatever the COMMANDs say. The ACK's status is :data:`ACK_OK` (value:
the number of samples of the run), :data:`ACK_BUSY` (another host's run is on) or
:data:`ACK_REFUSED` with a reason code (:data:`REFUSE_TEXT`) and, as value, the target's
own figure the START contradicted (its plant's ``fs``, its longest run in s, ...).

:meth:`Codec.decode` never raises: garbage, truncated, foreign (bad magic), old-version,
unauthenticated, unknown-kind and non-finite-value datagrams come back as a
:class:`DecodeError` member. A START's values are passed on as they are, for the target to
refuse with a reason. Ordering (``seq``) is checked by the caller.
"""

from __future__ import annotations

import hmac
import math
import os
import stat
import struct
from enum import IntEnum
from hashlib import sha256
from pathlib import Path
from typing import NamedTuple

MAGIC = b"MSMC"
VERSION = 2
SIZE = 72
MAC_SIZE = 16
KEY_SIZE = 32  #: bytes of a key made by :func:`create_key`
_BODY_SIZE = SIZE - MAC_SIZE

START, ACK, SAMPLE, COMMAND, STOP, HEARTBEAT = 1, 2, 3, 4, 5, 6
KIND_NAMES = {
    START: "START",
    ACK: "ACK",
    SAMPLE: "SAMPLE",
    COMMAND: "COMMAND",
    STOP: "STOP",
    HEARTBEAT: "HEARTBEAT",
}

ACK_OK, ACK_REFUSED, ACK_BUSY = 0, 1, 2

# why a START was refused (ACK w4)
REFUSE_NONE, REFUSE_FS, REFUSE_DURATION, REFUSE_LIMITS, REFUSE_REPLAY, REFUSE_VALUE = range(6)
REFUSE_TEXT = {
    REFUSE_NONE: "refused",
    REFUSE_FS: "sampling rate differs from the target plant's (value: its fs, Hz)",
    REFUSE_DURATION: "duration beyond what the target can hold (value: its longest run, s)",
    REFUSE_LIMITS: "current limits leave no range within the rated one (value: 0)",
    REFUSE_REPLAY: "START replayed: its nonce was used before",
    REFUSE_VALUE: "a NaN, infinite or non-positive rate or duration (value: 0)",
}

# STOP reasons
STOP_DONE, STOP_USER, STOP_FAULT, STOP_TIMEOUT = 0, 1, 2, 3

_HEAD = struct.Struct("<4sBBHII")
_WORDS = struct.Struct("<8s8s8s8s8s")
_F64 = struct.Struct("<d")
_U64 = struct.Struct("<Q")
_U32X2 = struct.Struct("<II")
_ZERO8 = bytes(8)
_HANDSHAKE = bytes(16)
_M64 = 0xFFFFFFFFFFFFFFFF


class DecodeError(IntEnum):
    """Why a datagram was dropped."""

    SIZE = 1  #: not exactly :data:`SIZE` bytes
    MAGIC = 2  #: not an msmctl datagram
    MAC = 3  #: fails authentication: forged, corrupted, or of another run or key
    VERSION = 4  #: another protocol version (see :func:`peek_version`)
    KIND = 5  #: unknown message kind
    VALUE = 6  #: NaN or infinite number, or an impossible field value


class Message(NamedTuple):
    """A decoded datagram; the payload fields ``a``..``d`` are typed per kind.

    ======== =================== ============ ======================= ===============
    kind     a                   b            c                       d
    ======== =================== ============ ======================= ===============
    START    fs (Hz)             duration (s) (lo, hi) current (A)    host nonce
    ACK      (acked kind,        value        (host nonce,            reason
             status)                          target nonce)
    SAMPLE   sample k            t_ns         y_meas (m)              applied u (A)
    COMMAND  sample k            current (A)  host_ns                 0
    STOP     reason              0            0                       0
    HEARTBEAT t_ns               0            0                       0
    ======== =================== ============ ======================= ===============
    """

    kind: int
    run_id: int
    seq: int
    a: object
    b: object
    c: object = 0
    d: object = 0


def nonce() -> int:
    """A fresh 64-bit nonce from the operating system's random source."""
    return int.from_bytes(os.urandom(8), "little")


def peek_version(data: bytes | bytearray | memoryview) -> int | None:
    """The protocol version of an msmctl datagram of any version, else None."""
    if len(data) >= 5 and bytes(data[:4]) == MAGIC:
        return data[4]
    return None


class Codec:
    """Encodes and decodes the datagrams of one context: the handshake, or one run.

    Parameters
    ----------
    key : bytes
        The shared secret key (at least 16 bytes).
    host_nonce, target_nonce : int
        The run's nonces; both 0 for the handshake (START and its ACK).
    """

    def __init__(self, key: bytes, host_nonce: int = 0, target_nonce: int = 0):
        if not isinstance(key, bytes | bytearray) or len(key) < 16:
            raise ValueError("key: expected at least 16 bytes")
        context = _HANDSHAKE if host_nonce == 0 and target_nonce == 0 else (
            _U64.pack(host_nonce & _M64) + _U64.pack(target_nonce & _M64))
        # the key and the context are absorbed once; each datagram copies that state
        self._base = hmac.new(bytes(key), context, sha256)

    def _mac(self, body: bytes | memoryview) -> bytes:
        h = self._base.copy()
        h.update(body)
        return h.digest()[:MAC_SIZE]

    def _pack(self, kind: int, run_id: int, seq: int, w0: bytes, w1: bytes = _ZERO8,
              w2: bytes = _ZERO8, w3: bytes = _ZERO8, w4: bytes = _ZERO8) -> bytes:
        body = _HEAD.pack(MAGIC, VERSION, kind, 0, run_id & 0xFFFFFFFF, seq & 0xFFFFFFFF) + \
            w0 + w1 + w2 + w3 + w4
        return body + self._mac(body)

    def start(self, run_id: int, seq: int, fs: float, duration: float,
              limits: tuple[float, float], host_nonce: int) -> bytes:
        """START run ``run_id`` at ``fs`` Hz for ``duration`` s within ``limits`` (A)."""
        return self._pack(START, run_id, seq, _F64.pack(fs), _F64.pack(duration),
                          _F64.pack(limits[0]), _F64.pack(limits[1]),
                          _U64.pack(host_nonce & _M64))

    def ack(self, run_id: int, seq: int, acked_kind: int, status: int = ACK_OK,
            value: float = 0.0, host_nonce: int = 0, target_nonce: int = 0,
            reason: int = REFUSE_NONE) -> bytes:
        """ACK of a START or HEARTBEAT, with ``status``, ``value`` and a refusal ``reason``."""
        return self._pack(ACK, run_id, seq, _U32X2.pack(acked_kind, status), _F64.pack(value),
                          _U64.pack(host_nonce & _M64), _U64.pack(target_nonce & _M64),
                          _U32X2.pack(reason, 0))

    def sample(self, run_id: int, seq: int, k: int, t_ns: int, y_meas: float,
               u_applied: float) -> bytes:
        """SAMPLE ``k``: target time (ns since START), reading (m), current applied (A)."""
        return self._pack(SAMPLE, run_id, seq, _U64.pack(k & _M64), _U64.pack(t_ns & _M64),
                          _F64.pack(y_meas), _F64.pack(u_applied))

    def command(self, run_id: int, seq: int, k: int, current: float, host_ns: int = 0) -> bytes:
        """COMMAND: the coil current (A) answering SAMPLE ``k``."""
        return self._pack(COMMAND, run_id, seq, _U64.pack(k & _M64), _F64.pack(current),
                          _U64.pack(host_ns & _M64))

    def stop(self, run_id: int, seq: int, reason: int = STOP_DONE) -> bytes:
        """STOP run ``run_id`` with a ``STOP_*`` reason code."""
        return self._pack(STOP, run_id, seq, _U32X2.pack(reason, 0))

    def heartbeat(self, run_id: int, seq: int, t_ns: int) -> bytes:
        """HEARTBEAT carrying the sender's clock (ns)."""
        return self._pack(HEARTBEAT, run_id, seq, _U64.pack(t_ns & _M64))

    def decode(self, data: bytes | bytearray | memoryview) -> Message | DecodeError:
        """Authenticate and decode one datagram; never raises.

        Returns
        -------
        Message or DecodeError
            The message, or the reason it must be dropped.
        """
        if len(data) != SIZE:
            return DecodeError.VERSION if peek_version(data) not in (None, VERSION) \
                else DecodeError.SIZE
        view = memoryview(data)
        try:
            magic, version, kind, _flags, run_id, seq = _HEAD.unpack_from(view)
            w = _WORDS.unpack_from(view, _HEAD.size)
        except (struct.error, TypeError):  # pragma: no cover - length already checked
            return DecodeError.SIZE
        if magic != MAGIC:
            return DecodeError.MAGIC
        if version != VERSION:
            return DecodeError.VERSION
        if not hmac.compare_digest(self._mac(view[:_BODY_SIZE]), bytes(view[_BODY_SIZE:])):
            return DecodeError.MAC
        return _fields(kind, run_id, seq, w)


def _fields(kind: int, run_id: int, seq: int, w: tuple[bytes, ...]) -> Message | DecodeError:
    f64, u64 = (lambda b: _F64.unpack(b)[0]), (lambda b: _U64.unpack(b)[0])
    if kind == SAMPLE:
        y, u = f64(w[2]), f64(w[3])
        if not (math.isfinite(y) and math.isfinite(u)):
            return DecodeError.VALUE
        return Message(SAMPLE, run_id, seq, u64(w[0]), u64(w[1]), y, u)
    if kind == COMMAND:
        i = f64(w[1])
        if not math.isfinite(i):
            return DecodeError.VALUE
        return Message(COMMAND, run_id, seq, u64(w[0]), i, u64(w[2]))
    if kind == START:  # its values are the target's to check: it answers with the reason
        return Message(START, run_id, seq, f64(w[0]), f64(w[1]), (f64(w[2]), f64(w[3])),
                       u64(w[4]))
    if kind == ACK:
        value = f64(w[1])
        if not math.isfinite(value):
            return DecodeError.VALUE
        return Message(ACK, run_id, seq, _U32X2.unpack(w[0]), value,
                       (u64(w[2]), u64(w[3])), _U32X2.unpack(w[4])[0])
    if kind == STOP:
        return Message(STOP, run_id, seq, _U32X2.unpack(w[0])[0], 0.0)
    if kind == HEARTBEAT:
        return Message(HEARTBEAT, run_id, seq, u64(w[0]), 0.0)
    return DecodeError.KIND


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
        raise ValueError(f"{path}: no key file (start `msmctl target` once to create one, "
                         "and copy it to the host, or pass --key-file)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the key file ({exc})") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"{path}: key file is accessible by others than its owner "
                         f"(mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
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
