"""Wire protocol: round trips, fixed size, and garbage that never raises."""

import math
import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msmctl.backends import protocol as p

finite = st.floats(allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)


@given(run_id=u32, seq=u32, t_ns=u64, y=finite)
def test_sample_round_trip(run_id, seq, t_ns, y):
    m = p.decode(p.encode_sample(run_id, seq, t_ns, y))
    assert m == p.Message(p.SAMPLE, run_id, seq, t_ns, y)


@given(run_id=u32, seq=u32, i=finite, host_ns=u64)
def test_command_round_trip(run_id, seq, i, host_ns):
    m = p.decode(p.encode_command(run_id, seq, i, host_ns))
    assert m == p.Message(p.COMMAND, run_id, seq, i, host_ns)


def test_start_ack_stop_heartbeat_round_trip():
    assert p.decode(p.encode_start(7, 2000.0, 1.5)) == p.Message(p.START, 7, 0, 2000.0, 1.5)
    assert p.decode(p.encode_ack(7, p.START, p.ACK_BUSY, 3000.0)) == p.Message(
        p.ACK, 7, 0, (p.START, p.ACK_BUSY), 3000.0
    )
    assert p.decode(p.encode_stop(7, p.STOP_TIMEOUT)) == p.Message(
        p.STOP, 7, 0, p.STOP_TIMEOUT, 0.0
    )
    assert p.decode(p.encode_heartbeat(7, 3, 123)) == p.Message(p.HEARTBEAT, 7, 3, 123, 0.0)


def test_every_message_has_the_fixed_size_and_documented_layout():
    msgs = [
        p.encode_start(1, 2000.0, 1.0),
        p.encode_ack(1, p.START),
        p.encode_sample(1, 2, 3, 4.0),
        p.encode_command(1, 2, 3.0, 4),
        p.encode_stop(1),
        p.encode_heartbeat(1, 2, 3),
    ]
    assert {len(m) for m in msgs} == {p.SIZE} == {36}
    raw = p.encode_sample(0x01020304, 0x0A0B0C0D, 5, 1.25e-4)
    # field by field from the module docstring's table, little-endian
    assert raw[0:4] == b"MSMC"
    assert raw[4] == 1 and raw[5] == p.SAMPLE
    assert raw[8:12] == bytes([4, 3, 2, 1])
    assert raw[12:16] == bytes([0x0D, 0x0C, 0x0B, 0x0A])
    assert struct.unpack("<Q", raw[16:24])[0] == 5
    assert struct.unpack("<d", raw[24:32])[0] == 1.25e-4
    assert struct.unpack("<I", raw[32:36])[0] == zlib.crc32(raw[:32])


def _recrc(body: bytes) -> bytes:
    return body[:32] + struct.pack("<I", zlib.crc32(body[:32]))


def test_each_kind_of_bad_datagram_is_classified():
    good = p.encode_command(1, 2, 3.0)
    assert p.decode(good[:-1]) is p.DecodeError.SIZE
    assert p.decode(good + b"\0") is p.DecodeError.SIZE
    assert p.decode(b"XSMC" + good[4:]) is p.DecodeError.MAGIC
    flipped = bytearray(good)
    flipped[20] ^= 0x40
    assert p.decode(bytes(flipped)) is p.DecodeError.CHECKSUM
    assert p.decode(_recrc(good[:4] + bytes([2]) + good[5:])) is p.DecodeError.VERSION
    assert p.decode(_recrc(good[:5] + bytes([99]) + good[6:])) is p.DecodeError.KIND
    assert p.decode(p.encode_command(1, 2, math.nan)) is p.DecodeError.VALUE
    assert p.decode(p.encode_sample(1, 2, 0, math.inf)) is p.DecodeError.VALUE
    assert p.decode(p.encode_start(1, -2000.0, 1.0)) is p.DecodeError.VALUE


@settings(max_examples=300)
@given(data=st.binary(max_size=80))
def test_random_bytes_never_raise(data):
    out = p.decode(data)
    assert isinstance(out, (p.Message, p.DecodeError))


@settings(max_examples=300)
@given(
    pos=st.integers(0, p.SIZE - 1),
    val=st.integers(0, 255),
    kind=st.sampled_from([p.SAMPLE, p.COMMAND, p.START]),
)
def test_single_byte_corruption_is_never_accepted_silently(pos, val, kind):
    good = {
        p.SAMPLE: p.encode_sample(3, 4, 5, 1e-4),
        p.COMMAND: p.encode_command(3, 4, 2.5),
        p.START: p.encode_start(3, 2000.0, 1.0),
    }[kind]
    bad = bytearray(good)
    bad[pos] = val
    out = p.decode(bytes(bad))
    if bytes(bad) == good:
        assert out == p.decode(good)
    else:
        # CRC32 detects every single-byte error
        assert isinstance(out, p.DecodeError)


@pytest.mark.parametrize("view", [bytes, bytearray, memoryview])
def test_decode_accepts_any_bytes_like(view):
    raw = p.encode_sample(1, 2, 3, 4.0)
    assert p.decode(view(raw)) == p.Message(p.SAMPLE, 1, 2, 3, 4.0)
