import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.protocol.layout import (
    STATUS_DTYPE,
    UDP_MAX_SAMPLES,
    DecodeError,
    MsgType,
    NodeConfig,
    Reason,
)
from backend.protocol.udp_codec import decode_datagram, encode_hello, encode_samples, encode_status
from tests.backend.codec_helpers import random_samples

_RNG = np.random.default_rng(0)  # one stream for the whole module


def _recrc(b: bytearray) -> bytes:
    b[-4:] = (zlib.crc32(bytes(b[:-4])) & 0xFFFFFFFF).to_bytes(4, "little")
    return bytes(b)


def test_samples_round_trip_and_size_limit():
    s = random_samples(UDP_MAX_SAMPLES, _RNG)
    data = encode_samples(7, 123456, 2**40 + 5, s)
    assert len(data) <= 1472
    dg = decode_datagram(data)
    assert (dg.type, dg.gateway_id, dg.seq, dg.gateway_time_us) == (MsgType.SAMPLES, 7, 123456, 2**40 + 5)
    np.testing.assert_array_equal(dg.records, s)
    with pytest.raises(ValueError):
        encode_samples(7, 0, 0, random_samples(UDP_MAX_SAMPLES + 1, _RNG))


def test_hello_and_status_round_trip():
    cfgs = [
        NodeConfig(0, "pelvis", 100),
        NodeConfig(5, "index2_r", 200, 500, 4, 0.6),
        NodeConfig(63, None, 60),
    ]
    dg = decode_datagram(encode_hello(1, 2, 3, cfgs))
    assert dg.type is MsgType.HELLO and dg.configs == cfgs
    st_ = np.zeros(2, STATUS_DTYPE)
    st_["node"] = [1, 2]
    st_["battery_mv"] = [3700, 3650]
    st_["temperature_cc"] = [2512, -300]
    dg = decode_datagram(encode_status(1, 2, 3, st_))
    np.testing.assert_array_equal(dg.records, st_)


def _reason(data) -> Reason:
    with pytest.raises(DecodeError) as e:
        decode_datagram(data)
    return e.value.reason


def test_each_failure_has_its_reason():
    good = bytearray(encode_samples(1, 1, 1, random_samples(3, _RNG)))
    assert _reason(good[:20]) is Reason.TOO_SHORT
    assert _reason(bytes(1500)) is Reason.TOO_LONG
    b = bytearray(good)
    b[0] = ord("X")
    assert _reason(b) is Reason.BAD_MAGIC
    b = bytearray(good)
    b[4] = 2
    assert _reason(_recrc(b)) is Reason.BAD_VERSION
    b = bytearray(good)
    b[5] = 9
    assert _reason(_recrc(b)) is Reason.BAD_TYPE
    assert _reason(_recrc(bytearray(good[:-5]) + bytearray(4))) is Reason.BAD_LENGTH
    b = bytearray(good)
    b[30] ^= 0x40
    assert _reason(b) is Reason.BAD_CHECKSUM
    b = bytearray(good)
    b[22] = 1  # header flags
    assert _reason(_recrc(b)) is Reason.BAD_FLAGS
    b = bytearray(good)
    b[24] = 64  # first record's node id
    assert _reason(_recrc(b)) is Reason.BAD_NODE
    b = bytearray(good)
    b[25] = 0x80  # reserved status bit
    assert _reason(_recrc(b)) is Reason.BAD_FLAGS
    hello = bytearray(encode_hello(1, 1, 1, [NodeConfig(0, "pelvis")]))
    h = bytearray(hello)
    h[26] = 4  # gyro range code
    assert _reason(_recrc(h)) is Reason.BAD_RANGE
    h = bytearray(hello)
    h[30:32] = (0).to_bytes(2, "little")  # rate 0 Hz
    assert _reason(_recrc(h)) is Reason.BAD_RANGE
    dup = encode_hello(1, 1, 1, [NodeConfig(0), NodeConfig(0)])
    assert _reason(dup) is Reason.BAD_NODE


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=1600))
def test_random_bytes_never_escape_the_decoder(data):
    try:
        decode_datagram(data)
    except DecodeError as exc:
        assert isinstance(exc.reason, Reason)


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_mutated_datagrams_are_rejected_or_decoded(data):
    good = bytearray(encode_samples(3, 9, 99, random_samples(10, _RNG)))
    n_mut = data.draw(st.integers(1, 8))
    for _ in range(n_mut):
        i = data.draw(st.integers(0, len(good) - 1))
        good[i] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        good = good[: data.draw(st.integers(0, len(good)))]
    fix_crc = data.draw(st.booleans()) and len(good) >= 28
    buf = _recrc(good) if fix_crc else bytes(good)
    try:
        decode_datagram(buf)
    except DecodeError as exc:
        assert isinstance(exc.reason, Reason)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 245), st.integers(1, 255))
def test_a_corrupted_byte_is_always_caught(i, x):
    good = bytearray(encode_samples(3, 9, 99, random_samples(10, _RNG)))
    good[i] ^= x
    with pytest.raises(DecodeError):
        decode_datagram(bytes(good))
