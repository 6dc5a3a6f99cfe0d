"""Wire protocol version 2: round trips, fixed size and layout, authentication, keys, and
garbage that never raises."""

import hashlib
import hmac
import math
import os
import stat
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msmctl.backends import protocol as p

KEY = bytes(range(32))
HN, TN = 0x1122334455667788, 0x99AABBCCDDEEFF00
RUN = p.Codec(KEY, HN, TN)
HS = p.Codec(KEY)

finite = st.floats(allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)


@given(run_id=u32, seq=u32, k=u64, t_ns=u64, y=finite, u=finite)
def test_sample_round_trip(run_id, seq, k, t_ns, y, u):
    m = RUN.decode(RUN.sample(run_id, seq, k, t_ns, y, u))
    assert m == p.Message(p.SAMPLE, run_id, seq, k, t_ns, y, u)


@given(run_id=u32, seq=u32, k=u64, i=finite, host_ns=u64)
def test_command_round_trip(run_id, seq, k, i, host_ns):
    m = RUN.decode(RUN.command(run_id, seq, k, i, host_ns))
    assert m == p.Message(p.COMMAND, run_id, seq, k, i, host_ns)


def test_start_ack_stop_heartbeat_round_trip():
    assert HS.decode(HS.start(7, 0, 2000.0, 1.5, (0.0, 2.0), HN)) == p.Message(
        p.START, 7, 0, 2000.0, 1.5, (0.0, 2.0), HN)
    assert HS.decode(HS.ack(7, 0, p.START, p.ACK_REFUSED, 2000.0, HN, TN, p.REFUSE_FS)) == \
        p.Message(p.ACK, 7, 0, (p.START, p.ACK_REFUSED), 2000.0, (HN, TN), p.REFUSE_FS)
    assert RUN.decode(RUN.stop(7, 9, p.STOP_TIMEOUT)) == p.Message(
        p.STOP, 7, 9, p.STOP_TIMEOUT, 0.0)
    assert RUN.decode(RUN.heartbeat(7, 3, 123)) == p.Message(p.HEARTBEAT, 7, 3, 123, 0.0)


def test_every_message_has_the_fixed_size_and_documented_layout():
    msgs = [
        HS.start(1, 0, 2000.0, 1.0, (0, 5), HN),
        HS.ack(1, 0, p.START),
        RUN.sample(1, 2, 3, 4, 5.0, 6.0),
        RUN.command(1, 2, 3, 4.0, 5),
        RUN.stop(1, 2),
        RUN.heartbeat(1, 2, 3),
    ]
    assert {len(m) for m in msgs} == {p.SIZE} == {72}
    raw = RUN.sample(0x01020304, 0x0A0B0C0D, 5, 6, 1.25e-4, 2.5)
    # field by field from the module docstring's table, little-endian
    assert raw[0:4] == b"MSMC"
    assert raw[4] == 2 and raw[5] == p.SAMPLE
    assert raw[8:12] == bytes([4, 3, 2, 1])
    assert raw[12:16] == bytes([0x0D, 0x0C, 0x0B, 0x0A])
    assert struct.unpack("<QQdd", raw[16:48]) == (5, 6, 1.25e-4, 2.5)
    assert raw[48:56] == bytes(8)
    # the MAC, computed independently: HMAC-SHA256 over the nonces then bytes 0..55
    context = struct.pack("<QQ", HN, TN)
    assert raw[56:72] == hmac.new(KEY, context + raw[:56], hashlib.sha256).digest()[:16]
    start = HS.start(1, 0, 2000.0, 1.0, (0, 5), HN)
    assert start[56:] == hmac.new(KEY, bytes(16) + start[:56], hashlib.sha256).digest()[:16]


def _remac(codec: p.Codec, body: bytes) -> bytes:
    return body[:56] + codec._mac(body[:56])


def test_each_kind_of_bad_datagram_is_classified():
    good = RUN.command(1, 2, 3, 3.0)
    assert RUN.decode(good[:-1]) is p.DecodeError.SIZE
    assert RUN.decode(good + b"\0") is p.DecodeError.SIZE
    assert RUN.decode(b"XSMC" + good[4:]) is p.DecodeError.MAGIC
    flipped = bytearray(good)
    flipped[20] ^= 0x40
    assert RUN.decode(bytes(flipped)) is p.DecodeError.MAC
    assert RUN.decode(_remac(RUN, good[:4] + bytes([3]) + good[5:])) is p.DecodeError.VERSION
    assert RUN.decode(_remac(RUN, good[:5] + bytes([99]) + good[6:])) is p.DecodeError.KIND
    assert RUN.decode(RUN.command(1, 2, 3, math.nan)) is p.DecodeError.VALUE
    assert RUN.decode(RUN.sample(1, 2, 0, 0, math.inf, 0.0)) is p.DecodeError.VALUE
    # a START's values go to the target as they are: it refuses them with a reason
    assert HS.decode(HS.start(1, 0, -2000.0, 1.0, (0, math.nan), HN)).a == -2000.0


def test_version_1_datagrams_are_told_apart():
    v1 = b"MSMC" + bytes([1, p.START]) + bytes(30)  # a version-1 START is 36 bytes
    assert p.peek_version(v1) == 1
    assert RUN.decode(v1) is p.DecodeError.VERSION
    assert p.peek_version(b"junk") is None


def test_another_key_or_another_run_fails_the_mac():
    cmd = RUN.command(1, 2, 3, 4.0)
    assert RUN.decode(cmd).kind == p.COMMAND
    assert p.Codec(bytes(32), HN, TN).decode(cmd) is p.DecodeError.MAC  # another key
    assert p.Codec(KEY, HN, TN + 1).decode(cmd) is p.DecodeError.MAC  # another run
    assert HS.decode(cmd) is p.DecodeError.MAC  # a run datagram is no handshake one
    assert RUN.decode(HS.start(1, 0, 2000.0, 1.0, (0, 5), HN)) is p.DecodeError.MAC


@settings(max_examples=300)
@given(data=st.binary(max_size=100))
def test_random_bytes_never_raise(data):
    out = RUN.decode(data)
    assert isinstance(out, p.DecodeError)  # nothing random passes a 128-bit MAC


@settings(max_examples=300)
@given(
    pos=st.integers(0, p.SIZE - 1),
    val=st.integers(0, 255),
    kind=st.sampled_from([p.SAMPLE, p.COMMAND, p.START]),
)
def test_single_byte_corruption_is_never_accepted_silently(pos, val, kind):
    codec = HS if kind == p.START else RUN
    good = {
        p.SAMPLE: RUN.sample(3, 4, 5, 6, 1e-4, 1.0),
        p.COMMAND: RUN.command(3, 4, 5, 2.5),
        p.START: HS.start(3, 0, 2000.0, 1.0, (0, 5), HN),
    }[kind]
    bad = bytearray(good)
    bad[pos] = val
    out = codec.decode(bytes(bad))
    if bytes(bad) == good:
        assert out == codec.decode(good)
    else:
        assert isinstance(out, p.DecodeError)


@pytest.mark.parametrize("view", [bytes, bytearray, memoryview])
def test_decode_accepts_any_bytes_like(view):
    raw = RUN.sample(1, 2, 3, 4, 5.0, 6.0)
    assert RUN.decode(view(raw)) == p.Message(p.SAMPLE, 1, 2, 3, 4, 5.0, 6.0)


def test_a_created_key_is_owner_only_and_loads_back(tmp_path):
    path = tmp_path / "sub" / "target.key"
    key, created = p.load_or_create_key(path)
    assert created and len(key) == p.KEY_SIZE
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert p.load_or_create_key(path) == (key, False)  # never overwritten
    assert p.load_key(path) == key
    with pytest.raises(FileExistsError):
        p.create_key(path)


def test_bad_key_files_are_refused_with_the_reason(tmp_path):
    with pytest.raises(ValueError, match="no key file"):
        p.load_key(tmp_path / "missing")
    shared = tmp_path / "shared"
    shared.write_text(KEY.hex())
    os.chmod(shared, 0o644)
    with pytest.raises(ValueError, match="chmod 600"):
        p.load_key(shared)
    short = tmp_path / "short"
    short.write_text("abcd")
    os.chmod(short, 0o600)
    with pytest.raises(ValueError, match="32 hex digits"):
        p.load_key(short)
    with pytest.raises(ValueError, match="16 bytes"):
        p.Codec(b"short")


def test_default_key_file_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("MSMCTL_KEY_FILE", str(tmp_path / "k"))
    assert p.default_key_file() == tmp_path / "k"
    monkeypatch.delenv("MSMCTL_KEY_FILE")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert p.default_key_file() == tmp_path / "msmctl" / "target.key"
