"""Wire protocol version 1: constants, numpy record layouts, node configuration, error reasons.

The byte layouts are specified in ``docs/protocol.md``; this module is their single source
in code. All multi-byte fields are little-endian (the STM32 is little-endian).

Raw values on the wire are int16 counts as the MPU9250 gives them; :class:`NodeConfig`
holds what is needed to scale them to SI units on ingest (rad/s, m/s^2, uT).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from fusion.sensor import ACCEL_RANGES_G, GYRO_RANGES_DPS, MAG_UT_PER_LSB, accel_lsb_m_s2, gyro_lsb_rad_s
from fusion.skeleton.segments import ALL_SEGMENTS

__all__ = [
    "VERSION",
    "UDP_MAGIC",
    "UDP_MAX_BYTES",
    "MAX_NODE_ID",
    "NO_SEGMENT",
    "MsgType",
    "Reason",
    "DecodeError",
    "Status",
    "UDP_HEADER_DTYPE",
    "SAMPLE_DTYPE",
    "HELLO_DTYPE",
    "STATUS_DTYPE",
    "UDP_HEADER_BYTES",
    "UDP_CRC_BYTES",
    "UDP_MAX_SAMPLES",
    "UDP_MAX_HELLO",
    "NACK_DTYPE",
    "UDP_MAX_NACK",
    "MAG_MODES_UT_PER_LSB",
    "NodeConfig",
]

#: protocol version carried in every UDP header and in the CAN config frame
VERSION = 1
#: first four bytes of every UDP datagram
UDP_MAGIC = b"IMUC"
#: largest datagram: a 1500-byte Ethernet/WiFi MTU minus IPv4 (20) and UDP (8) headers
UDP_MAX_BYTES = 1472
#: node ids are 6 bits (they sit in the low bits of the 11-bit CAN id)
MAX_NODE_ID = 63
#: segment byte meaning "not assigned"
NO_SEGMENT = 255
#: AK8963 output modes: 0 = 16 bit (0.15 uT/LSB), 1 = 14 bit (0.6 uT/LSB)
MAG_MODES_UT_PER_LSB = (MAG_UT_PER_LSB, 0.6)


class MsgType(enum.IntEnum):
    """UDP message type byte."""

    SAMPLES = 1
    HELLO = 2
    STATUS = 3
    NACK = 4  # server -> gateway: send these sequence numbers again


class Reason(str, enum.Enum):
    """Why a packet was rejected. One value per distinct failure; counted by value."""

    TOO_SHORT = "too_short"  # shorter than the fixed header (or CAN payload shorter than its layout)
    TOO_LONG = "too_long"  # UDP datagram over 1472 bytes
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_TYPE = "bad_type"  # unknown UDP message type or CAN frame kind
    BAD_LENGTH = "bad_length"  # length does not match the record count / CAN DLC wrong for kind
    BAD_CHECKSUM = "bad_checksum"
    BAD_NODE = "bad_node"  # node id above 63, or a node id twice in one hello
    BAD_RANGE = "bad_range"  # a field outside its allowed values (range code, rate, segment)
    BAD_FLAGS = "bad_flags"  # reserved bits set
    NO_CONFIG = "no_config"  # samples from a node whose hello/config has not been received
    BAD_FRAME = "bad_frame"  # CAN: remote/error frame, extended id where 11-bit is expected
    TOO_MANY_GATEWAYS = "too_many_gateways"  # a new gateway id beyond IngestParams.max_gateways
    DECODER_ERROR = "decoder_error"  # an unexpected exception in a decoder (a bug; still dropped)


class DecodeError(ValueError):
    """A packet that does not follow the protocol; ``reason`` says which rule it broke."""

    def __init__(self, reason: Reason, detail: str = ""):
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason
        self.detail = detail


class Status(enum.IntFlag):
    """Per-sample status bits sent by a node (``status`` byte of a sample record)."""

    MAG_VALID = 0x01  # the magnetometer value is a fresh reading (AK8963 runs at 100 Hz max)
    ACC_SATURATED = 0x02  # the node saw a saturated accelerometer axis in this sample
    GYR_SATURATED = 0x04
    MAG_OVERFLOW = 0x08  # AK8963 HOFL bit
    RESET = 0x10  # first sample after a node reset (counter restarted)


STATUS_KNOWN_BITS = int(
    Status.MAG_VALID | Status.ACC_SATURATED | Status.GYR_SATURATED | Status.MAG_OVERFLOW | Status.RESET
)

#: UDP header, 24 bytes
UDP_HEADER_DTYPE = np.dtype(
    [
        ("magic", "S4"),
        ("version", "u1"),
        ("type", "u1"),
        ("gateway_id", "<u2"),
        ("seq", "<u4"),
        ("gateway_time_us", "<u8"),
        ("count", "<u2"),
        ("flags", "<u2"),
    ]
)
UDP_HEADER_BYTES = UDP_HEADER_DTYPE.itemsize  # 24
UDP_CRC_BYTES = 4

#: one sample record, 22 bytes. Axes: the node's accel/gyro axes; the node firmware remaps
#: the AK8963 axes onto them before sending (see docs/protocol.md).
SAMPLE_DTYPE = np.dtype(
    [
        ("node", "u1"),
        ("status", "u1"),
        ("counter", "<u2"),
        ("acc", "<i2", (3,)),
        ("gyr", "<i2", (3,)),
        ("mag", "<i2", (3,)),
    ]
)

#: one hello/config entry, 8 bytes
HELLO_DTYPE = np.dtype(
    [
        ("node", "u1"),
        ("segment", "u1"),
        ("gyr_range", "u1"),  # index into GYRO_RANGES_DPS
        ("acc_range", "u1"),  # index into ACCEL_RANGES_G
        ("mag_mode", "u1"),  # index into MAG_MODES_UT_PER_LSB
        ("flags", "u1"),  # reserved, 0
        ("rate_hz", "<u2"),
    ]
)

#: one status entry, 8 bytes
STATUS_DTYPE = np.dtype(
    [
        ("node", "u1"),
        ("flags", "u1"),
        ("battery_mv", "<u2"),
        ("temperature_cc", "<i2"),  # centi-degrees Celsius
        ("counter", "<u2"),  # the node's sample counter when the status was taken
    ]
)

UDP_MAX_SAMPLES = (UDP_MAX_BYTES - UDP_HEADER_BYTES - UDP_CRC_BYTES) // SAMPLE_DTYPE.itemsize  # 65
#: one range of a NACK, 8 bytes: sequence numbers ``first .. first + count - 1``
NACK_DTYPE = np.dtype([("first", "<u4"), ("count", "<u2"), ("reserved", "<u2")])
#: ranges in one NACK datagram
UDP_MAX_NACK = 64
UDP_MAX_HELLO = min(64, (UDP_MAX_BYTES - UDP_HEADER_BYTES - UDP_CRC_BYTES) // HELLO_DTYPE.itemsize)

MAX_RATE_HZ = 8000  # the MPU9250 gyro's highest output rate


@dataclass(frozen=True)
class NodeConfig:
    """What a node announces about itself (UDP hello entry or CAN config frame).

    Attributes
    ----------
    node : int
        Node id, 0..63.
    segment : str or None
        Body segment the node is strapped to (:data:`fusion.skeleton.segments.ALL_SEGMENTS`), or None.
    rate_hz : int
        Sample rate, Hz (1..8000). Timestamps are reconstructed from it.
    gyr_range_dps : int
        Gyro full scale, deg/s, one of :data:`fusion.sensor.GYRO_RANGES_DPS`. Default 2000.
    acc_range_g : int
        Accelerometer full scale, g, one of :data:`fusion.sensor.ACCEL_RANGES_G`. Default 16.
    mag_ut_per_lsb : float
        Magnetometer resolution, uT per count (0.15 in 16-bit mode, 0.6 in 14-bit mode).
    """

    node: int
    segment: str | None = None
    rate_hz: int = 100
    gyr_range_dps: int = 2000
    acc_range_g: int = 16
    mag_ut_per_lsb: float = MAG_UT_PER_LSB

    def __post_init__(self):
        if not 0 <= int(self.node) <= MAX_NODE_ID:
            raise ValueError(f"node id must be 0..{MAX_NODE_ID}, got {self.node}")
        if self.segment is not None and self.segment not in ALL_SEGMENTS:
            raise ValueError(f"unknown segment {self.segment!r}; see fusion.skeleton.segments.ALL_SEGMENTS")
        if not 1 <= int(self.rate_hz) <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz must be 1..{MAX_RATE_HZ}, got {self.rate_hz}")
        if self.gyr_range_dps not in GYRO_RANGES_DPS:
            raise ValueError(f"gyr_range_dps must be one of {GYRO_RANGES_DPS}, got {self.gyr_range_dps}")
        if self.acc_range_g not in ACCEL_RANGES_G:
            raise ValueError(f"acc_range_g must be one of {ACCEL_RANGES_G}, got {self.acc_range_g}")
        if self.mag_ut_per_lsb not in MAG_MODES_UT_PER_LSB:
            raise ValueError(f"mag_ut_per_lsb must be one of {MAG_MODES_UT_PER_LSB}")

    @property
    def gyr_lsb(self) -> float:
        """rad/s per count."""
        return gyro_lsb_rad_s(self.gyr_range_dps)

    @property
    def acc_lsb(self) -> float:
        """m/s^2 per count."""
        return accel_lsb_m_s2(self.acc_range_g)

    def to_record(self) -> tuple:
        """Field values of a :data:`HELLO_DTYPE` entry."""
        seg = NO_SEGMENT if self.segment is None else ALL_SEGMENTS.index(self.segment)
        return (
            self.node,
            seg,
            GYRO_RANGES_DPS.index(self.gyr_range_dps),
            ACCEL_RANGES_G.index(self.acc_range_g),
            MAG_MODES_UT_PER_LSB.index(self.mag_ut_per_lsb),
            0,
            self.rate_hz,
        )

    @classmethod
    def from_codes(cls, node, segment, gyr_range, acc_range, mag_mode, rate_hz) -> NodeConfig:
        """Build from wire codes; raises :class:`DecodeError` (``bad_range``) on bad codes."""
        node, segment = int(node), int(segment)
        if node > MAX_NODE_ID:
            raise DecodeError(Reason.BAD_NODE, f"node id {node} > {MAX_NODE_ID}")
        if segment != NO_SEGMENT and segment >= len(ALL_SEGMENTS):
            raise DecodeError(Reason.BAD_RANGE, f"segment index {segment}")
        if gyr_range >= len(GYRO_RANGES_DPS) or acc_range >= len(ACCEL_RANGES_G):
            raise DecodeError(Reason.BAD_RANGE, f"range code gyro {gyr_range} accel {acc_range}")
        if mag_mode >= len(MAG_MODES_UT_PER_LSB):
            raise DecodeError(Reason.BAD_RANGE, f"mag mode {mag_mode}")
        if not 1 <= int(rate_hz) <= MAX_RATE_HZ:
            raise DecodeError(Reason.BAD_RANGE, f"rate {rate_hz} Hz")
        return cls(
            node=node,
            segment=None if segment == NO_SEGMENT else ALL_SEGMENTS[segment],
            rate_hz=int(rate_hz),
            gyr_range_dps=GYRO_RANGES_DPS[int(gyr_range)],
            acc_range_g=ACCEL_RANGES_G[int(acc_range)],
            mag_ut_per_lsb=MAG_MODES_UT_PER_LSB[int(mag_mode)],
        )
