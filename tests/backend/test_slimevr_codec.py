"""The SlimeVR tracker protocol codec: every packet it encodes decodes to itself; bytes laid
out as the firmware sends them; malformed datagrams fail with their reason, never otherwise."""

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.protocol import slimevr as sv

_PACKETS = [
    sv.Heartbeat(),
    sv.Handshake(board=2, imu=10, mcu=2, build=17, firmware="0.4.0", mac=bytes([1, 2, 3, 4, 5, 6])),
    sv.Rotation(1, (0.5, 0.5, -0.5, 0.5), data_type=1, accuracy=3),
    sv.Acceleration(2, (0.25, -1.5, 9.0)),
    sv.Battery(3.75, 0.5),
    sv.SignalStrength(255, -60),
    sv.Temperature(0, 31.5),
    sv.SensorInfo(1, 1, 10),
    sv.PingPong(12345),
    sv.FeatureFlags(b"\x07"),
    sv.RawImu(0, True, (1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0)),
    sv.RawImu(1, False, (-1.0, 2.0, -3.0), (4.0, -5.0, 6.0), (7.0, 8.0, -9.0)),
    sv.Unused(int(sv.PacketType.TAP), b"\x00\x01"),
]


@pytest.mark.parametrize("pkt", _PACKETS, ids=lambda p: type(p).__name__)
def test_each_packet_round_trips(pkt):
    ptype, number, back = sv.decode_packet(sv.encode_packet(pkt, 77))
    assert number == 77 and back == pkt
    assert ptype == sv.peek_type(sv.encode_packet(pkt, 77))


def test_bundle_round_trips_and_shares_the_packet_number():
    inner = (
        sv.Rotation(0, (1.0, 0.0, 0.0, 0.0)),
        sv.Acceleration(0, (0.0, 0.0, 1.0)),
        sv.Temperature(1, 20.0),
    )
    ptype, number, back = sv.decode_packet(sv.encode_packet(sv.Bundle(inner), 9))
    assert (ptype, number, back) == (sv.PacketType.BUNDLE, 9, sv.Bundle(inner))


def test_rotation_and_acceleration_fixed_point():
    q = (math.cos(0.3), math.sin(0.3), 0.0, 0.0)
    pkt = sv.RotationAcceleration(sv.Rotation(3, q), sv.Acceleration(3, (1.0, -2.0, 0.5)))
    _, _, back = sv.decode_packet(sv.encode_packet(pkt, 1))
    assert back.rotation.sensor == 3 and back.acceleration.acc_m_s2 == (1.0, -2.0, 0.5)
    assert max(abs(a - b) for a, b in zip(back.rotation.q_world_sensor, q)) < 1e-4


def test_wire_layout_is_the_firmwares():
    """Rotation data: i32 17, i64 number, sensor, data type, x y z w big-endian floats, accuracy."""
    data = sv.encode_packet(sv.Rotation(4, (0.5, 0.1, 0.2, math.sqrt(0.7))), 5)
    assert data[:12] == struct.pack(">iq", 17, 5)
    assert data[12:14] == bytes([4, 1])
    x, y, z, w = struct.unpack(">4f", data[14:30])
    assert (x, y, z) == pytest.approx((0.1, 0.2, math.sqrt(0.7))) and w == pytest.approx(0.5)
    assert len(data) == 31
    # the server's answers
    assert sv.HANDSHAKE_REPLY == b"\x03" + b"Hey OVR =D 5"
    assert sv.encode_heartbeat(3) == struct.pack(">iq", 1, 3)
    assert sv.encode_sensor_info_ack(4, 2, 1) == struct.pack(">iqBB", 15, 4, 2, 1)


def test_legacy_rotation_and_short_handshake():
    legacy = struct.pack(">iq4f", 1, 8, 0.0, 0.0, 0.0, 1.0)
    assert sv.decode_packet(legacy)[2] == sv.Rotation(0, (1.0, 0.0, 0.0, 0.0))
    second = struct.pack(">iq4f", 16, 8, 0.0, 0.0, 0.0, 1.0)
    assert sv.decode_packet(second)[2].sensor == 1
    # an owoTrack-style handshake: no firmware string, no MAC
    assert sv.decode_packet(struct.pack(">iq3i", 3, 0, 0, 0, 0))[2] == sv.Handshake()
    # the third-party emulator writes a NUL after the firmware string: the MAC starts one late
    emu = struct.pack(">iq7i", 3, 0, 2, 250, 250, 0, 0, 0, 17) + b"\x050.4.0\x00" + bytes([120] * 6)
    hs = sv.decode_packet(emu)[2]
    assert hs.firmware == "0.4.0" and hs.mac == bytes([0] + [120] * 5)


@pytest.mark.parametrize(
    "data, reason",
    [
        (b"", sv.SlimeReason.TOO_SHORT),
        (b"\x00\x00\x00\x11\x00", sv.SlimeReason.TOO_SHORT),
        (struct.pack(">iq", 17, 1) + b"\x00", sv.SlimeReason.TOO_SHORT),
        (struct.pack(">iq", 9999, 1), sv.SlimeReason.UNKNOWN_TYPE),
        (struct.pack(">iqBB4fB", 17, 1, 0, 1, math.nan, 0, 0, 1, 0), sv.SlimeReason.BAD_QUATERNION),
        (struct.pack(">iqBB4fB", 17, 1, 0, 1, 0, 0, 0, 2.0, 0), sv.SlimeReason.BAD_QUATERNION),
        (struct.pack(">iqBB4fB", 17, 1, 0, 1, 0, 0, 0, 0.0, 0), sv.SlimeReason.BAD_QUATERNION),
        (struct.pack(">iq3fB", 4, 1, math.inf, 0, 0, 0), sv.SlimeReason.BAD_VALUE),
        (struct.pack(">iqH", 100, 1, 40) + b"\x00" * 6, sv.SlimeReason.BAD_BUNDLE),
        (b"\x00" * 1500, sv.SlimeReason.TOO_LONG),
    ],
)
def test_malformed_datagrams_fail_with_their_reason(data, reason):
    with pytest.raises(sv.SlimeDecodeError) as exc:
        sv.decode_packet(data)
    assert exc.value.reason is reason


def test_a_bundle_inside_a_bundle_is_refused():
    inner = sv.encode_packet(sv.Bundle((sv.Heartbeat(),)), 0)[12:]
    data = struct.pack(">iqHi", 100, 1, 4 + len(inner), 100) + inner
    with pytest.raises(sv.SlimeDecodeError) as exc:
        sv.decode_packet(data)
    assert exc.value.reason is sv.SlimeReason.BAD_BUNDLE


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_only_ever_raises_a_decode_error(data):
    try:
        sv.decode_packet(data)
    except sv.SlimeDecodeError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), st.binary(max_size=120))
def test_any_type_with_any_body_only_ever_raises_a_decode_error(ptype, body):
    try:
        sv.decode_packet(struct.pack(">iq", ptype, 1) + body)
    except sv.SlimeDecodeError:
        pass
