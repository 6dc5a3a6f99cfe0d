"""Wire protocol version 3 (host side): the datagram layout of docs/target.md, round trips,
authentication, other versions refused by name, keys, and garbage that never raises. The
target's C codec is tested against the same layout in target/tests/test_proto.c and over
the wire in tests/target/test_target_daemon.py."""

import hashlib
import hmac
import os
import stat
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from msmctl.backends import protocol as p

KEY = bytes(range(32))
HN, TN = 0x1122334455667788, 0x99AABBCCDDEEFF00
SESSION = p.Codec(KEY, HN, TN)
HS = p.Codec(KEY)

u32 = st.integers(0, 2**32 - 1)


@given(
    kind=st.sampled_from(sorted(p.KIND_NAMES)),
    session=u32,
    seq=u32,
    payload=st.binary(max_size=300),
)
def test_round_trip_of_every_kind(kind, session, seq, payload):
    plain = kind == p.TELEMETRY_PLAIN
    msg = SESSION.decode(SESSION.encode(kind, session, seq, payload, mac=not plain), plain_ok=plain)
    assert msg == p.Message(kind, session, seq, payload)


def test_the_datagram_has_the_documented_layout_and_mac():
    raw = SESSION.encode(p.STATUS, 0x01020304, 0x0A0B0C0D, b"xyz")
    assert raw[:4] == b"MSMC" and raw[4] == 3 and raw[5] == p.STATUS
    assert struct.unpack_from("<HII", raw, 6) == (3, 0x01020304, 0x0A0B0C0D)
    assert raw[16:19] == b"xyz" and len(raw) == 16 + 3 + 16
    context = struct.pack("<QQ", HN, TN)
    mac = hmac.new(KEY, context + raw[:19], hashlib.sha256).digest()[:16]
    assert raw[19:] == mac
    hello = HS.encode(p.HELLO, 0, 1, p.hello(HN))
    assert hello[-16:] == hmac.new(KEY, bytes(16) + hello[:-16], hashlib.sha256).digest()[:16]


def test_each_kind_of_bad_datagram_is_classified():
    good = SESSION.encode(p.STATUS, 1, 2, b"")
    assert SESSION.decode(good[:10]) == p.DecodeError.SIZE
    assert SESSION.decode(good[:-1]) == p.DecodeError.SIZE
    assert SESSION.decode(b"XXXX" + good[4:]) == p.DecodeError.MAGIC
    assert SESSION.decode(bytes([*good[:4], 2, *good[5:]])) == p.DecodeError.VERSION
    assert SESSION.decode(good[:-1] + bytes([good[-1] ^ 1])) == p.DecodeError.MAC
    assert HS.decode(good) == p.DecodeError.MAC  # another context
    assert p.Codec(bytes(32), HN, TN).decode(good) == p.DecodeError.MAC  # another key
    unknown = SESSION.encode(99, 1, 2, b"")
    assert SESSION.decode(unknown) == p.DecodeError.KIND
    plain = SESSION.encode(p.TELEMETRY_PLAIN, 1, 2, b"ab", mac=False)
    assert SESSION.decode(plain) == p.DecodeError.MAC  # only with the dedicated-link profile
    assert SESSION.decode(plain, plain_ok=True).payload == b"ab"


@pytest.mark.parametrize("version", [1, 2])
def test_older_versions_are_told_apart(version):
    old = b"MSMC" + bytes([version, 1]) + bytes(66)  # a v1/v2-sized START
    assert p.peek_version(old) == version
    assert SESSION.decode(old) == p.DecodeError.VERSION
    assert SESSION.decode(old[:6]) == p.DecodeError.VERSION


@given(st.binary(max_size=200))
def test_random_bytes_never_raise(data):
    assert isinstance(SESSION.decode(data), p.DecodeError)


@given(pos=st.integers(0, 16 + 8 + 16 - 1), val=st.integers(0, 255))
def test_single_byte_corruption_is_never_accepted_silently(pos, val):
    good = SESSION.encode(p.FETCH, 5, 6, p.fetch(10, 20))
    bad = bytearray(good)
    bad[pos] = val
    out = SESSION.decode(bytes(bad))
    if bytes(bad) == good:
        assert out == SESSION.decode(good)
    else:
        assert isinstance(out, p.DecodeError)


@pytest.mark.parametrize("view", [bytes, bytearray, memoryview])
def test_decode_accepts_any_bytes_like(view):
    raw = SESSION.encode(p.STATUS, 1, 2, b"q")
    assert SESSION.decode(view(raw)) == p.Message(p.STATUS, 1, 2, b"q")


def test_payloads_decode_as_documented():
    welcome = struct.pack("<BBHIQQ", p.OK, 0, 0, 7, HN, TN) + struct.pack(
        "<ddddQQddII32sQII", 0.0, 5.0, 1.0, 2e4, 100, 1 << 20, 0.05, 10.0, 0, 1, b"h" * 32, 42, 3, 0
    )
    w = p.decode_welcome(welcome)
    assert (w.session, w.host_nonce, w.target_nonce) == (7, HN, TN)
    assert w.target["rated_hi"] == 5.0 and w.target["pending"]
    assert w.target["pending_records"] == 42 and w.target["io"] == "sim"
    assert p.decode_welcome(welcome[:10]) is None
    rec = np.zeros(2, dtype=p.record_dtype())
    rec["k"] = [5, 6]
    rec["u"] = [1.5, 2.5]
    assert p.record_dtype().itemsize == p.RECORD_SIZE
    data = struct.pack("<QII", 5, 2, 0) + rec.tobytes()
    first, got = p.decode_fetch(data)
    assert first == 5 and list(got["u"]) == [1.5, 2.5]
    assert p.decode_fetch(data[:-1]) is None
    sw = p.swap(3, 0, 1, 7, 123, [1.0, 2.0])
    assert struct.unpack_from("<IHHIIQ", sw) == (3, 0, 1, 7, 2, 123) and len(sw) == 24 + 16
    assert "field fs" in p.reason_text(6, 0) or p.reason_text(6, 0).startswith("sampling")
    assert p.reason_text(8, 101).endswith("(array mpf)")
    assert p.reason_text(7, 4).endswith("(field u_hi)")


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
