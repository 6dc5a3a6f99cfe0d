"""Wire protocol between the host (controller) and the real-time target (plant + sensor).

One UDP datagram per message, every message the same size (36 bytes), little-endian.
The host sends START, the target answers ACK and then one SAMPLE per sampling period; the
host answers each SAMPLE with one COMMAND carrying the same sequence number. Either side
may send STOP; HEARTBEAT is a liveness ping that the other side echoes as an ACK.

Datagram layout (all fields little-endian)::

    offset  size  type     field      meaning
    ------  ----  -------  ---------  --------------------------------------------------
         0     4  bytes    magic      b"MSMC"
         4     1  uint8    version    protocol version, currently 1
         5     1  uint8    kind       1 START, 2 ACK, 3 SAMPLE, 4 COMMAND, 5 STOP,
                                      6 HEARTBEAT
         6     2  uint16   flags      reserved, 0
         8     4  uint32   run_id     chosen by the host in START; other runs are ignored
        12     4  uint32   seq        sequence number (SAMPLE k and its COMMAND share k)
        16     8  (a)      payload a  see below
        24     8  (b)      payload b  see below
        32     4  uint32   crc32      zlib.crc32 of bytes 0..31

    kind       payload a                         payload b
    ---------  --------------------------------  -----------------------------------------
    START      float64 fs, sampling rate (Hz)    float64 duration (s)
    ACK        uint32 acked kind, uint32 status  float64 value (START: number of samples)
    SAMPLE     uint64 target time (ns)           float64 measured displacement y_meas (m)
    COMMAND    float64 coil current (A)          uint64 host time at send (ns)
    STOP       uint32 reason, uint32 0           float64 0
    HEARTBEAT  uint64 sender time (ns)           float64 0

The target time of a SAMPLE is counted from the START of the run on the target's
monotonic clock. ACK status is 0 (ok) or one of :data:`ACK_REFUSED`, :data:`ACK_BUSY`.

:func:`decode` never raises: garbage, truncated, corrupted (bad CRC), foreign (bad magic),
wrong-version, unknown-kind and non-finite-value datagrams come back as a
:class:`DecodeError` member, so either side counts them and drops them. Ordering is
checked by the caller from ``seq``.
"""

from __future__ import annotations

import math
import struct
import zlib
from enum import IntEnum
from typing import NamedTuple

MAGIC = b"MSMC"
VERSION = 1
SIZE = 36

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

# STOP reasons
STOP_DONE, STOP_USER, STOP_FAULT, STOP_TIMEOUT = 0, 1, 2, 3

# Header + two 8-byte payload words as raw bytes; the payload is reinterpreted per kind.
_BODY = struct.Struct("<4sBBHII8s8s")
_CRC = struct.Struct("<I")
_F64 = struct.Struct("<d")
_U64 = struct.Struct("<Q")
_U32X2 = struct.Struct("<II")
_ZERO8 = bytes(8)


class DecodeError(IntEnum):
    """Why a datagram was dropped."""

    SIZE = 1  #: not exactly :data:`SIZE` bytes
    MAGIC = 2  #: not an msmctl datagram
    CHECKSUM = 3  #: corrupted in transit
    VERSION = 4  #: another protocol version
    KIND = 5  #: unknown message kind
    VALUE = 6  #: NaN or infinite number, or an impossible field value


class Message(NamedTuple):
    """A decoded datagram.

    ``a`` and ``b`` are the payload fields, already typed per kind: START ``(fs, duration)``,
    ACK ``((acked_kind, status), value)``, SAMPLE ``(t_ns, y_meas)``, COMMAND
    ``(current, host_ns)``, STOP ``(reason, 0.0)``, HEARTBEAT ``(t_ns, 0.0)``.
    """

    kind: int
    run_id: int
    seq: int
    a: object
    b: object


def _pack(kind: int, run_id: int, seq: int, a: bytes, b: bytes) -> bytes:
    body = _BODY.pack(MAGIC, VERSION, kind, 0, run_id & 0xFFFFFFFF, seq & 0xFFFFFFFF, a, b)
    return body + _CRC.pack(zlib.crc32(body))


def encode_start(run_id: int, fs: float, duration: float) -> bytes:
    """START: begin run ``run_id`` sampling at ``fs`` Hz for ``duration`` s."""
    return _pack(START, run_id, 0, _F64.pack(fs), _F64.pack(duration))


def encode_ack(run_id: int, acked_kind: int, status: int = ACK_OK, value: float = 0.0) -> bytes:
    """ACK of a START or HEARTBEAT, with ``status`` and a numeric ``value``."""
    return _pack(ACK, run_id, 0, _U32X2.pack(acked_kind, status), _F64.pack(value))


def encode_sample(run_id: int, seq: int, t_ns: int, y_meas: float) -> bytes:
    """SAMPLE ``seq``: the target's time (ns since START) and measured displacement (m)."""
    return _pack(SAMPLE, run_id, seq, _U64.pack(t_ns & 0xFFFFFFFFFFFFFFFF), _F64.pack(y_meas))


def encode_command(run_id: int, seq: int, current: float, host_ns: int = 0) -> bytes:
    """COMMAND ``seq``: the coil current (A) answering SAMPLE ``seq``."""
    return _pack(COMMAND, run_id, seq, _F64.pack(current), _U64.pack(host_ns & 0xFFFFFFFFFFFFFFFF))


def encode_stop(run_id: int, reason: int = STOP_DONE) -> bytes:
    """STOP run ``run_id``, with a ``STOP_*`` reason code."""
    return _pack(STOP, run_id, 0, _U32X2.pack(reason, 0), _ZERO8)


def encode_heartbeat(run_id: int, seq: int, t_ns: int) -> bytes:
    """HEARTBEAT: a liveness ping carrying the sender's clock (ns)."""
    return _pack(HEARTBEAT, run_id, seq, _U64.pack(t_ns & 0xFFFFFFFFFFFFFFFF), _ZERO8)


def decode(data: bytes | bytearray | memoryview) -> Message | DecodeError:
    """Decode one datagram; never raises.

    Parameters
    ----------
    data : bytes-like
        The received datagram.

    Returns
    -------
    Message or DecodeError
        The message, or the reason it must be dropped.
    """
    if len(data) != SIZE:
        return DecodeError.SIZE
    try:
        magic, version, kind, _flags, run_id, seq, ra, rb = _BODY.unpack_from(data)
        (crc,) = _CRC.unpack_from(data, 32)
    except (struct.error, TypeError):  # pragma: no cover - length already checked
        return DecodeError.SIZE
    if magic != MAGIC:
        return DecodeError.MAGIC
    if zlib.crc32(memoryview(data)[:32]) != crc:
        return DecodeError.CHECKSUM
    if version != VERSION:
        return DecodeError.VERSION
    if kind == SAMPLE:
        a, b = _U64.unpack(ra)[0], _F64.unpack(rb)[0]
        if not math.isfinite(b):
            return DecodeError.VALUE
    elif kind == COMMAND:
        a, b = _F64.unpack(ra)[0], _U64.unpack(rb)[0]
        if not math.isfinite(a):
            return DecodeError.VALUE
    elif kind == START:
        a, b = _F64.unpack(ra)[0], _F64.unpack(rb)[0]
        if not (math.isfinite(a) and math.isfinite(b) and a > 0.0 and b > 0.0):
            return DecodeError.VALUE
    elif kind == ACK:
        a, b = _U32X2.unpack(ra), _F64.unpack(rb)[0]
        if not math.isfinite(b):
            return DecodeError.VALUE
    elif kind == STOP:
        a, b = _U32X2.unpack(ra)[0], 0.0
    elif kind == HEARTBEAT:
        a, b = _U64.unpack(ra)[0], 0.0
    else:
        return DecodeError.KIND
    return Message(kind, run_id, seq, a, b)
