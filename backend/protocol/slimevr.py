"""The SlimeVR tracker protocol: what SlimeVR trackers (and owoTrack phones) send over UDP.

Every datagram is big-endian: an ``i32`` packet type, an ``i64`` packet number (the board's
counter over all its packets; 0 in the handshake), then the type's body
(:class:`PacketType`). A bundle carries several packets as ``u16`` length + ``i32`` type +
body each, sharing the bundle's packet number. The server's answers have the same layout,
except the handshake reply: the byte 3, then ``"Hey OVR =D 5"``.

Field layouts follow the SlimeVR-Tracker-ESP firmware (``src/network/packets.h``,
``connection.cpp``) and what SlimeVR-Server accepts from older firmware and owoTrack (fields
missing at the end of a handshake or sensor info are optional; extra ones are ignored).
``docs/hardware.md`` ("SlimeVR and owoTrack") lists them with their units.

Quaternions travel as ``x, y, z, w``; :class:`Rotation` holds ``q_world_sensor`` scalar-first
(``wxyz``) in the tracker's own world, which is z-up and right-handed (SlimeVR-Server turns it
-90 deg about x into its y-up world; imucap's world is z-up, so it is taken as it is, the
heading being wherever the tracker's fusion started). Only decoding and encoding live here;
:mod:`backend.ingest.slimevr_feed` turns packets into samples.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

__all__ = [
    "DEFAULT_SLIMEVR_PORT",
    "HANDSHAKE_REPLY",
    "PacketType",
    "ServerPacketType",
    "SlimeReason",
    "SlimeDecodeError",
    "Handshake",
    "Heartbeat",
    "PingPong",
    "SensorInfo",
    "Rotation",
    "Acceleration",
    "RotationAcceleration",
    "Battery",
    "SignalStrength",
    "Temperature",
    "FeatureFlags",
    "RawImu",
    "Unused",
    "Bundle",
    "Packet",
    "decode_packet",
    "encode_packet",
    "encode_heartbeat",
    "encode_sensor_info_ack",
    "encode_feature_flags",
    "peek_type",
    "mac_text",
]

DEFAULT_SLIMEVR_PORT = 6969
#: what the server answers a handshake with (the firmware checks these 13 bytes)
HANDSHAKE_REPLY = b"\x03Hey OVR =D 5"
#: a quaternion whose norm is further than this from 1 is refused (not normalised)
QUAT_NORM_TOLERANCE = 0.05
#: largest datagram taken (the firmware's buffer is 128 bytes; a bundle is under one MTU)
MAX_BYTES = 1472


class PacketType(enum.IntEnum):
    """Packet types a tracker sends (the firmware's ``SendPacketType`` and older ones)."""

    HEARTBEAT = 0
    ROTATION = 1  # legacy: sensor 0's quaternion, 4 floats
    GYRO = 2  # legacy
    HANDSHAKE = 3
    ACCEL = 4
    MAG = 5  # legacy
    RAW_CALIBRATION_DATA = 6  # legacy
    CALIBRATION_FINISHED = 7  # legacy
    CONFIG = 8
    RAW_MAGNETOMETER = 9  # legacy
    PING_PONG = 10
    SERIAL = 11
    BATTERY_LEVEL = 12
    TAP = 13
    ERROR = 14
    SENSOR_INFO = 15
    ROTATION_2 = 16  # legacy: sensor 1's quaternion, 4 floats
    ROTATION_DATA = 17
    MAGNETOMETER_ACCURACY = 18
    SIGNAL_STRENGTH = 19
    TEMPERATURE = 20
    USER_ACTION = 21
    FEATURE_FLAGS = 22
    ROTATION_AND_ACCELERATION = 23  # int16 fixed point: quaternion / 2^15, acceleration / 2^7
    ACK_CONFIG_CHANGE = 24
    SET_CONFIG_FLAG = 25
    FLEX_DATA = 26
    BUNDLE = 100
    INSPECTION = 105  # debug builds: raw IMU data (``ENABLE_INSPECTION``)


class ServerPacketType(enum.IntEnum):
    """Packet types the server sends to a tracker (the firmware's ``ReceivePacketType``)."""

    HEARTBEAT = 1
    VIBRATE = 2
    HANDSHAKE = 3
    COMMAND = 4
    CONFIG = 8
    PING_PONG = 10
    SENSOR_INFO = 15
    FEATURE_FLAGS = 22
    SET_CONFIG_FLAG = 25


class SlimeReason(str, enum.Enum):
    """Why a SlimeVR datagram (or part of one) was dropped; counted by value in ``/api/health``
    (``ingest.bad_by_reason``), all prefixed ``slimevr_``."""

    TOO_SHORT = "slimevr_too_short"  # shorter than its type's fields
    TOO_LONG = "slimevr_too_long"
    UNKNOWN_TYPE = "slimevr_unknown_type"
    BAD_QUATERNION = "slimevr_bad_quaternion"  # not finite, or its norm far from 1
    BAD_VALUE = "slimevr_bad_value"  # a non-finite acceleration, battery or temperature
    BAD_SENSOR = "slimevr_bad_sensor"  # sensor id above 63 (imucap node ids are 6 bits)
    BAD_BUNDLE = "slimevr_bad_bundle"  # an inner length past the end, or a bundle in a bundle
    NO_HANDSHAKE = "slimevr_no_handshake"  # data from an address that never sent a handshake
    HANDSHAKE_FLOOD = "slimevr_handshake_flood"  # handshakes beyond the rate accepted
    STALE_PACKET = "slimevr_stale_packet"  # packet number not above the board's last one


class SlimeDecodeError(ValueError):
    """A datagram that does not follow the SlimeVR protocol; ``reason`` says which rule it broke."""

    def __init__(self, reason: SlimeReason, detail: str = ""):
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason


@dataclass(frozen=True)
class Handshake:
    """A board's introduction. ``board``, ``imu``, ``mcu``: the firmware's type codes;
    ``build``: its protocol/firmware build number; ``mac``: 6 bytes, or None (very old
    firmware: the server then keys the board by its address)."""

    board: int = 0
    imu: int = 0
    mcu: int = 0
    build: int = 0
    firmware: str = ""
    mac: bytes | None = None


@dataclass(frozen=True)
class Heartbeat:
    pass


@dataclass(frozen=True)
class PingPong:
    ping_id: int


@dataclass(frozen=True)
class SensorInfo:
    """A sensor's state (0 offline, 1 ok, 2 error) and IMU type code."""

    sensor: int
    state: int
    imu: int = 0


@dataclass(frozen=True)
class Rotation:
    """``q_world_sensor`` (``wxyz``, the tracker's z-up world); ``data_type`` 1 normal,
    2 correction; ``accuracy``: the firmware's accuracy byte."""

    sensor: int
    q_world_sensor: tuple[float, float, float, float]
    data_type: int = 1
    accuracy: int = 0


@dataclass(frozen=True)
class Acceleration:
    """Linear acceleration (gravity removed), m/s^2, sensor frame."""

    sensor: int
    acc_m_s2: tuple[float, float, float]


@dataclass(frozen=True)
class RotationAcceleration:
    rotation: Rotation
    acceleration: Acceleration


@dataclass(frozen=True)
class Battery:
    """Battery voltage, V, and level, 0..1 (the firmware sends a fraction)."""

    voltage_v: float
    level: float


@dataclass(frozen=True)
class SignalStrength:
    """WiFi RSSI, dBm (int8); ``sensor`` 255: the whole board."""

    sensor: int
    rssi_dbm: int


@dataclass(frozen=True)
class Temperature:
    sensor: int
    celsius: float


@dataclass(frozen=True)
class FeatureFlags:
    flags: bytes


@dataclass(frozen=True)
class RawImu:
    """Raw IMU data of a debug build (inspection packet): gyro, accelerometer, magnetometer in the
    IMU's own units (``is_float`` False: integer counts), each with an accuracy byte. Counted
    and shown, not fused: the firmware does not say the scale."""

    sensor: int
    is_float: bool
    gyr: tuple[float, float, float]
    acc: tuple[float, float, float]
    mag: tuple[float, float, float]


@dataclass(frozen=True)
class Unused:
    """A known packet type imucap has no use for (tap, error, config acknowledgements, ...)."""

    type: int
    body: bytes


@dataclass(frozen=True)
class Bundle:
    packets: tuple


Packet = (
    Handshake | Heartbeat | PingPong | SensorInfo | Rotation | Acceleration | RotationAcceleration
    | Battery | SignalStrength | Temperature | FeatureFlags | RawImu | Unused | Bundle
)  # fmt: skip

_HEAD = struct.Struct(">iq")
_F4 = struct.Struct(">4f")
_F3 = struct.Struct(">3f")


def peek_type(data: bytes) -> int | None:
    """The packet type of a datagram (None if shorter than 4 bytes)."""
    return struct.unpack_from(">i", data)[0] if len(data) >= 4 else None


def mac_text(mac: bytes) -> str:
    """``aa:bb:cc:dd:ee:ff``."""
    return ":".join(f"{b:02x}" for b in mac)


def _need(body: bytes, n: int, what: str) -> None:
    if len(body) < n:
        raise SlimeDecodeError(SlimeReason.TOO_SHORT, f"{what}: {len(body)} of {n} bytes")


def _quaternion(sensor: int, x: float, y: float, z: float, w: float, data_type=1, accuracy=0) -> Rotation:
    q = (w, x, y, z)
    if not all(math.isfinite(v) for v in q):
        raise SlimeDecodeError(SlimeReason.BAD_QUATERNION, f"sensor {sensor}: not finite")
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise SlimeDecodeError(SlimeReason.BAD_QUATERNION, f"sensor {sensor}: norm {norm:.3g}")
    return Rotation(sensor, tuple(v / norm for v in q), data_type, accuracy)


def _finite(values, what: str):
    if not all(math.isfinite(v) for v in values):
        raise SlimeDecodeError(SlimeReason.BAD_VALUE, f"{what} not finite")
    return values


def _short_string(body: bytes, pos: int) -> tuple[str, int]:
    n = body[pos]
    _need(body, pos + 1 + n, "string")
    return body[pos + 1 : pos + 1 + n].decode("ascii", "replace"), pos + 1 + n


def _handshake(body: bytes) -> Handshake:
    ints = [struct.unpack_from(">i", body, 4 * k)[0] for k in range(min(7, len(body) // 4))]
    board, imu, mcu = (ints + [0, 0, 0])[:3]
    build = ints[6] if len(ints) == 7 else 0
    firmware, mac, pos = "", None, 28
    if len(body) > pos:
        firmware, pos = _short_string(body, pos)
    if len(body) >= pos + 6:
        mac = bytes(body[pos : pos + 6])
    return Handshake(board, imu, mcu, build, firmware, mac)


def _raw_imu(body: bytes) -> RawImu | Unused:
    if len(body) < 3 or body[0] != 1:  # only raw IMU data; fused and correction data are unused
        return Unused(int(PacketType.INSPECTION), bytes(body))
    _need(body, 3 + 3 * 13, "raw IMU data")
    is_float = body[2] == 2
    fmt = ">3fB" if is_float else ">3iB"
    vals = [struct.unpack_from(fmt, body, 3 + 13 * k)[:3] for k in range(3)]
    return RawImu(body[1], is_float, *(tuple(float(v) for v in t) for t in vals))


def _body(ptype: int, body: bytes, in_bundle: bool) -> Packet:
    """The packet of type ``ptype`` with ``body`` (the bytes after the packet number)."""
    T = PacketType
    if ptype == T.HEARTBEAT:
        return Heartbeat()
    if ptype == T.HANDSHAKE:
        return _handshake(body)
    if ptype in (T.ROTATION, T.ROTATION_2):
        _need(body, 16, "rotation")
        return _quaternion(int(ptype == T.ROTATION_2), *_F4.unpack_from(body))
    if ptype == T.ROTATION_DATA:
        _need(body, 18, "rotation data")
        x, y, z, w = _F4.unpack_from(body, 2)
        return _quaternion(body[0], x, y, z, w, body[1], body[18] if len(body) > 18 else 0)
    if ptype == T.ACCEL:
        _need(body, 12, "acceleration")
        acc = _finite(_F3.unpack_from(body), "acceleration")
        return Acceleration(body[12] if len(body) > 12 else 0, acc)
    if ptype == T.ROTATION_AND_ACCELERATION:
        _need(body, 15, "rotation and acceleration")
        v = struct.unpack_from(">7h", body, 1)
        rot = _quaternion(body[0], *(c / 32768.0 for c in v[:4]))
        return RotationAcceleration(rot, Acceleration(body[0], tuple(c / 128.0 for c in v[4:])))
    if ptype == T.BATTERY_LEVEL:
        _need(body, 4, "battery")
        if len(body) >= 8:
            return Battery(*_finite(struct.unpack_from(">2f", body), "battery"))
        return Battery(float("nan"), *_finite(struct.unpack_from(">f", body), "battery"))
    if ptype == T.SIGNAL_STRENGTH:
        _need(body, 2, "signal strength")
        return SignalStrength(body[0], struct.unpack_from(">b", body, 1)[0])
    if ptype == T.TEMPERATURE:
        _need(body, 5, "temperature")
        return Temperature(body[0], *_finite(struct.unpack_from(">f", body, 1), "temperature"))
    if ptype == T.SENSOR_INFO:
        _need(body, 2, "sensor info")
        return SensorInfo(body[0], body[1], body[2] if len(body) > 2 else 0)
    if ptype == T.PING_PONG:
        _need(body, 4, "ping")
        return PingPong(struct.unpack_from(">i", body)[0])
    if ptype == T.FEATURE_FLAGS:
        return FeatureFlags(bytes(body))
    if ptype == T.INSPECTION:
        return _raw_imu(body)
    if ptype == T.BUNDLE:
        if in_bundle:
            raise SlimeDecodeError(SlimeReason.BAD_BUNDLE, "a bundle inside a bundle")
        return Bundle(tuple(_bundle_items(body)))
    if ptype in T.__members__.values():
        return Unused(int(ptype), bytes(body))
    raise SlimeDecodeError(SlimeReason.UNKNOWN_TYPE, f"packet type {ptype}")


def _bundle_items(body: bytes):
    pos = 0
    while pos < len(body):
        if pos + 2 > len(body):
            raise SlimeDecodeError(SlimeReason.BAD_BUNDLE, "a length cut off")
        n = struct.unpack_from(">H", body, pos)[0]
        if n < 4 or pos + 2 + n > len(body):
            raise SlimeDecodeError(SlimeReason.BAD_BUNDLE, f"inner packet of {n} bytes at {pos}")
        inner = body[pos + 2 : pos + 2 + n]
        yield _body(struct.unpack_from(">i", inner)[0], inner[4:], True)
        pos += 2 + n


def decode_packet(data: bytes) -> tuple[int, int, Packet]:
    """``(packet type, packet number, packet)`` of one datagram from a tracker.

    Raises :class:`SlimeDecodeError` (with its :class:`SlimeReason`) for anything malformed: a
    bundle fails as a whole if one of its packets does.
    """
    if len(data) > MAX_BYTES:
        raise SlimeDecodeError(SlimeReason.TOO_LONG, f"{len(data)} bytes")
    if len(data) < _HEAD.size:
        if len(data) >= 4 and peek_type(data) == PacketType.HEARTBEAT:  # owoTrack: type only
            return 0, 0, Heartbeat()
        raise SlimeDecodeError(SlimeReason.TOO_SHORT, f"{len(data)} bytes, the header is {_HEAD.size}")
    ptype, number = _HEAD.unpack_from(data)
    return ptype, number, _body(ptype, memoryview(data)[_HEAD.size :].tobytes(), False)


# ---- encoding: the server's answers, and trackers' packets (tests, the test sender) -----------
def _encode_body(pkt: Packet) -> tuple[int, bytes]:
    T = PacketType
    if isinstance(pkt, Heartbeat):
        return T.HEARTBEAT, b""
    if isinstance(pkt, Handshake):
        fw = pkt.firmware.encode("ascii")
        body = struct.pack(">7i", pkt.board, pkt.imu, pkt.mcu, 0, 0, 0, pkt.build)
        return T.HANDSHAKE, body + bytes([len(fw)]) + fw + (pkt.mac or b"")
    if isinstance(pkt, Rotation):
        w, x, y, z = pkt.q_world_sensor
        return T.ROTATION_DATA, bytes([pkt.sensor, pkt.data_type]) + _F4.pack(x, y, z, w) + bytes(
            [pkt.accuracy]
        )
    if isinstance(pkt, Acceleration):
        return T.ACCEL, _F3.pack(*pkt.acc_m_s2) + bytes([pkt.sensor])
    if isinstance(pkt, RotationAcceleration):
        w, x, y, z = pkt.rotation.q_world_sensor
        q = [max(-32768, min(32767, round(c * 32768))) for c in (x, y, z, w)]
        a = [max(-32768, min(32767, round(c * 128))) for c in pkt.acceleration.acc_m_s2]
        return T.ROTATION_AND_ACCELERATION, bytes([pkt.rotation.sensor]) + struct.pack(">7h", *q, *a)
    if isinstance(pkt, Battery):
        return T.BATTERY_LEVEL, struct.pack(">2f", pkt.voltage_v, pkt.level)
    if isinstance(pkt, SignalStrength):
        return T.SIGNAL_STRENGTH, struct.pack(">Bb", pkt.sensor, pkt.rssi_dbm)
    if isinstance(pkt, Temperature):
        return T.TEMPERATURE, struct.pack(">Bf", pkt.sensor, pkt.celsius)
    if isinstance(pkt, SensorInfo):
        return T.SENSOR_INFO, bytes([pkt.sensor, pkt.state, pkt.imu])
    if isinstance(pkt, PingPong):
        return T.PING_PONG, struct.pack(">i", pkt.ping_id)
    if isinstance(pkt, FeatureFlags):
        return T.FEATURE_FLAGS, pkt.flags
    if isinstance(pkt, RawImu):
        fmt = ">3fB" if pkt.is_float else ">3iB"
        conv = float if pkt.is_float else int
        parts = b"".join(struct.pack(fmt, *map(conv, v), 0) for v in (pkt.gyr, pkt.acc, pkt.mag))
        return T.INSPECTION, bytes([1, pkt.sensor, 2 if pkt.is_float else 1]) + parts
    if isinstance(pkt, Unused):
        return pkt.type, pkt.body
    if isinstance(pkt, Bundle):
        inner = []
        for p in pkt.packets:
            t, b = _encode_body(p)
            inner.append(struct.pack(">Hi", 4 + len(b), t) + b)
        return T.BUNDLE, b"".join(inner)
    raise TypeError(f"cannot encode {pkt!r}")


def encode_packet(pkt: Packet, number: int) -> bytes:
    """The datagram a tracker sends for ``pkt`` with packet number ``number``."""
    ptype, body = _encode_body(pkt)
    return _HEAD.pack(int(ptype), number) + body


def encode_heartbeat(number: int) -> bytes:
    """The server's heartbeat (the firmware drops the connection after 3 s without a packet)."""
    return _HEAD.pack(int(ServerPacketType.HEARTBEAT), number)


def encode_sensor_info_ack(number: int, sensor: int, state: int) -> bytes:
    """The server's acknowledgement of a sensor info (the firmware re-sends it until acked)."""
    return _HEAD.pack(int(ServerPacketType.SENSOR_INFO), number) + bytes([sensor, state])


def encode_feature_flags(number: int, flags: bytes = b"\x01") -> bytes:
    """The server's feature flags (bit 0: it takes bundles)."""
    return _HEAD.pack(int(ServerPacketType.FEATURE_FLAGS), number) + flags
