import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.protocol.can_codec import (
    ClassicAssembler,
    Kind,
    decode_fd_payloads,
    decode_frame,
    encode_classic_samples,
    encode_config,
    encode_fd_samples,
    encode_status,
    encode_sync,
    split_id,
)
from backend.protocol.layout import DecodeError, NodeConfig, Reason
from tests.backend.codec_helpers import random_samples

_RNG = np.random.default_rng(1)  # one stream for the whole module


def test_classic_round_trip_through_the_assembler():
    s = random_samples(5, _RNG)
    frames = encode_classic_samples(s)
    assert len(frames) == 15 and all(len(f.data) == 8 for f in frames)
    asm = ClassicAssembler()
    out = [r for f in frames if (r := asm.push(decode_frame(f.arbitration_id, f.data))) is not None]
    np.testing.assert_array_equal(np.array(out), s)
    assert asm.incomplete == 0


def test_assembler_drops_an_incomplete_sample():
    s = random_samples(1, _RNG)
    frames = encode_classic_samples(s)
    s2 = s.copy()
    s2["counter"] += 1
    frames2 = encode_classic_samples(s2)
    asm = ClassicAssembler()
    out = [asm.push(decode_frame(f.arbitration_id, f.data)) for f in frames[:2] + frames2]
    assert asm.incomplete == 1
    assert out[-1]["counter"] == s2["counter"][0]


def test_fd_config_status_sync_round_trip():
    s = random_samples(4, _RNG)
    frames = encode_fd_samples(s)
    assert all(len(f.data) == 24 and f.is_fd for f in frames)
    recs = [decode_frame(f.arbitration_id, f.data).value for f in frames]
    np.testing.assert_array_equal(np.array(recs), s)
    np.testing.assert_array_equal(decode_fd_payloads(s["node"], b"".join(f.data for f in frames)), s)
    cfg = NodeConfig(9, "shank_l", 200, 1000, 8)
    f = encode_config(cfg)
    assert decode_frame(f.arbitration_id, f.data).value == cfg
    f = encode_status(3, 3700, -150, 2, 77)
    d = decode_frame(f.arbitration_id, f.data)
    assert (d.kind, d.node, d.counter, d.value) == (Kind.STATUS, 3, 77, (3700, -150, 2))
    f = encode_sync(1, 5, 2**45 + 3)
    d = decode_frame(f.arbitration_id, f.data)
    assert (d.kind, d.counter, d.value) == (Kind.SYNC, 5, 2**45 + 3)
    assert f.arbitration_id < min(x.arbitration_id for x in frames)  # sync wins arbitration


def _reason(*a, **kw):
    with pytest.raises(DecodeError) as e:
        decode_frame(*a, **kw)
    return e.value.reason


def test_each_can_failure_has_its_reason():
    f = encode_config(NodeConfig(2, "pelvis"))
    assert _reason(f.arbitration_id, f.data, is_extended_id=True) is Reason.BAD_FRAME
    assert _reason(f.arbitration_id, f.data, is_remote_frame=True) is Reason.BAD_FRAME
    assert _reason(0x800, f.data) is Reason.BAD_FRAME
    assert _reason(7 << 6 | 1, bytes(8)) is Reason.BAD_TYPE
    assert _reason(f.arbitration_id, f.data[:7]) is Reason.BAD_LENGTH
    assert _reason(f.arbitration_id, bytes([2]) + f.data[1:]) is Reason.BAD_VERSION
    assert _reason(f.arbitration_id, f.data[:2] + bytes([9]) + f.data[3:]) is Reason.BAD_RANGE
    fd = encode_fd_samples(random_samples(1, _RNG))[0]
    assert _reason(fd.arbitration_id, fd.data[:3] + b"\x01" + fd.data[4:]) is Reason.BAD_FLAGS


@settings(max_examples=500, deadline=None)
@given(st.integers(-5, 0x900), st.binary(max_size=64), st.booleans(), st.booleans())
def test_random_frames_never_escape(arb, data, ext, rtr):
    try:
        d = decode_frame(arb, data, is_extended_id=ext, is_remote_frame=rtr)
    except DecodeError as exc:
        assert isinstance(exc.reason, Reason)
    else:
        assert split_id(arb)[0] == int(d.kind)
