"""Encode and decode the CAN frames of protocol v1 (``docs/protocol.md``).

11-bit identifiers: ``id = kind << 6 | node`` (``kind`` 5 bits, ``node`` 6 bits), so a lower
kind wins arbitration: sync first, then samples, then status and config.

Classic CAN 2.0A carries one sample in three 8-byte frames (accel, gyro, mag: three int16 and
the 16-bit sample counter each); :class:`ClassicAssembler` joins them by counter. CAN FD carries
the whole sample (nine int16, counter, status) in one 24-byte frame. Decoded samples use the
same record layout as UDP (:data:`backend.protocol.layout.SAMPLE_DTYPE`), so ingest has one path.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import numpy as np

from backend.protocol.layout import (
    MAX_NODE_ID,
    SAMPLE_DTYPE,
    STATUS_KNOWN_BITS,
    VERSION,
    DecodeError,
    NodeConfig,
    Reason,
    Status,
)

__all__ = [
    "Kind",
    "CanFrame",
    "FD_SAMPLE_DTYPE",
    "FD_SAMPLE_BYTES",
    "can_id",
    "split_id",
    "encode_classic_samples",
    "encode_fd_samples",
    "encode_config",
    "encode_status",
    "encode_sync",
    "decode_frame",
    "decode_fd_payloads",
    "Decoded",
    "ClassicAssembler",
]


class Kind(enum.IntEnum):
    """The 5-bit frame kind in the top of the 11-bit id."""

    SYNC = 0  # gathering node -> bus: time base (node field = gateway id & 63)
    ACC = 1
    GYR = 2
    MAG = 3
    STATUS = 4
    CONFIG = 5
    FD_SAMPLE = 8


_AXES = {Kind.ACC: "acc", Kind.GYR: "gyr", Kind.MAG: "mag"}
_TRIPLE = struct.Struct("<hhhH")  # x, y, z counts, counter
_STATUS = struct.Struct("<HhBxH")  # battery mV, temperature cC, flags, counter
_CONFIG = struct.Struct("<BBBBBBH")  # version, segment, gyr_range, acc_range, mag_mode, flags, rate
_SYNC = struct.Struct("<HHI")  # sync seq, gateway time us bits 32..47, bits 0..31

#: CAN FD sample payload, 22 bytes used, sent in a 24-byte frame (an FD DLC size)
FD_SAMPLE_DTYPE = np.dtype(
    [
        ("counter", "<u2"),
        ("status", "u1"),
        ("reserved", "u1"),
        ("acc", "<i2", (3,)),
        ("gyr", "<i2", (3,)),
        ("mag", "<i2", (3,)),
        ("pad", "<u2"),
    ]
)
FD_SAMPLE_BYTES = FD_SAMPLE_DTYPE.itemsize  # 24


def can_id(kind: Kind, node: int) -> int:
    """The 11-bit identifier of a frame."""
    if not 0 <= node <= MAX_NODE_ID:
        raise ValueError(f"node id must be 0..{MAX_NODE_ID}, got {node}")
    return int(kind) << 6 | node


def split_id(arbitration_id: int) -> tuple[int, int]:
    """``(kind, node)`` of an 11-bit id."""
    return arbitration_id >> 6, arbitration_id & 0x3F


@dataclass(frozen=True)
class CanFrame:
    """A frame to send: what :class:`can.Message` needs (``is_fd`` frames use bit-rate switch)."""

    arbitration_id: int
    data: bytes
    is_fd: bool = False


def encode_classic_samples(samples: np.ndarray) -> list[CanFrame]:
    """Three classic frames per record of a :data:`SAMPLE_DTYPE` array, sample by sample."""
    samples = np.asarray(samples, SAMPLE_DTYPE)
    out = []
    for kind in (Kind.ACC, Kind.GYR, Kind.MAG):
        payload = np.zeros((len(samples), 4), "<i2")
        payload[:, :3] = samples[_AXES[kind]]
        payload[:, 3] = samples["counter"].astype("<u2").view("<i2")
        out.append([CanFrame(can_id(kind, int(n)), p.tobytes()) for n, p in zip(samples["node"], payload)])
    return [f for triple in zip(*out) for f in triple]


def encode_fd_samples(samples: np.ndarray) -> list[CanFrame]:
    """One 24-byte CAN FD frame per record of a :data:`SAMPLE_DTYPE` array."""
    samples = np.asarray(samples, SAMPLE_DTYPE)
    p = np.zeros(len(samples), FD_SAMPLE_DTYPE)
    for f in ("counter", "status", "acc", "gyr", "mag"):
        p[f] = samples[f]
    raw = p.tobytes()
    return [
        CanFrame(can_id(Kind.FD_SAMPLE, int(n)), raw[i * FD_SAMPLE_BYTES : (i + 1) * FD_SAMPLE_BYTES], True)
        for i, n in enumerate(samples["node"])
    ]


def encode_config(cfg: NodeConfig) -> CanFrame:
    """The config frame a node sends at start-up and every second."""
    node, seg, g, a, m, flags, rate = cfg.to_record()
    return CanFrame(can_id(Kind.CONFIG, node), _CONFIG.pack(VERSION, seg, g, a, m, flags, rate))


def encode_status(node: int, battery_mv: int, temperature_cc: int, flags: int, counter: int) -> CanFrame:
    """A node status frame (battery, temperature, flags)."""
    return CanFrame(
        can_id(Kind.STATUS, node), _STATUS.pack(battery_mv, temperature_cc, flags, counter & 0xFFFF)
    )


def encode_sync(gateway_id: int, seq: int, gateway_time_us: int) -> CanFrame:
    """The gathering node's sync frame: its 48-bit microsecond clock and a sync counter."""
    t = int(gateway_time_us) & 0xFFFFFFFFFFFF
    return CanFrame(can_id(Kind.SYNC, gateway_id & 0x3F), _SYNC.pack(seq & 0xFFFF, t >> 32, t & 0xFFFFFFFF))


@dataclass(frozen=True)
class Decoded:
    """One decoded frame. ``value`` depends on ``kind``:

    ACC/GYR/MAG: ``(x, y, z)`` int16 counts; FD_SAMPLE: one :data:`SAMPLE_DTYPE` record;
    CONFIG: :class:`NodeConfig`; STATUS: ``(battery_mv, temperature_cc, flags)``;
    SYNC: gateway time in microseconds (48 bits).
    """

    kind: Kind
    node: int
    counter: int
    value: object


_EXPECTED_LEN = {
    Kind.SYNC: 8,
    Kind.ACC: 8,
    Kind.GYR: 8,
    Kind.MAG: 8,
    Kind.STATUS: 8,
    Kind.CONFIG: 8,
    Kind.FD_SAMPLE: FD_SAMPLE_BYTES,
}


def decode_frame(
    arbitration_id: int,
    data: bytes,
    *,
    is_extended_id: bool = False,
    is_remote_frame: bool = False,
    is_error_frame: bool = False,
) -> Decoded:
    """Decode one frame; raises :class:`DecodeError` (never anything else) on a bad frame.

    Reasons: ``bad_frame`` (error/remote frame, 29-bit id or id over 0x7FF), ``bad_type`` (unknown
    kind), ``bad_length`` (payload size wrong for the kind), ``bad_version``, ``bad_range``,
    ``bad_flags`` (reserved bits or bytes set).
    """
    if is_error_frame or is_remote_frame or is_extended_id or not 0 <= arbitration_id <= 0x7FF:
        raise DecodeError(Reason.BAD_FRAME, f"id {arbitration_id:#x}")
    k, node = split_id(arbitration_id)
    try:
        kind = Kind(k)
    except ValueError:
        raise DecodeError(Reason.BAD_TYPE, f"frame kind {k}") from None
    data = bytes(data)
    if len(data) != _EXPECTED_LEN[kind]:
        raise DecodeError(Reason.BAD_LENGTH, f"{len(data)} bytes for {kind.name}")
    if kind in _AXES:
        x, y, z, counter = _TRIPLE.unpack(data)
        return Decoded(kind, node, counter, (x, y, z))
    if kind is Kind.FD_SAMPLE:
        rec = decode_fd_payloads(np.array([node]), data)[0]
        return Decoded(kind, node, int(rec["counter"]), rec)
    if kind is Kind.STATUS:
        mv, cc, flags, counter = _STATUS.unpack(data)
        if data[5] != 0:
            raise DecodeError(Reason.BAD_FLAGS, "reserved status byte set")
        return Decoded(kind, node, counter, (mv, cc, flags))
    if kind is Kind.CONFIG:
        version, seg, g, a, m, flags, rate = _CONFIG.unpack(data)
        if version != VERSION:
            raise DecodeError(Reason.BAD_VERSION, f"version {version}")
        if flags:
            raise DecodeError(Reason.BAD_FLAGS, "reserved config flags set")
        return Decoded(kind, node, 0, NodeConfig.from_codes(node, seg, g, a, m, rate))
    seq, hi, lo = _SYNC.unpack(data)  # SYNC
    return Decoded(kind, node, seq, hi << 32 | lo)


def decode_fd_payloads(nodes: np.ndarray, payloads: bytes) -> np.ndarray:
    """Vectorised: K concatenated 24-byte FD sample payloads -> K :data:`SAMPLE_DTYPE` records."""
    nodes = np.asarray(nodes)
    if len(payloads) != len(nodes) * FD_SAMPLE_BYTES:
        raise DecodeError(Reason.BAD_LENGTH, f"{len(payloads)} bytes for {len(nodes)} FD samples")
    p = np.frombuffer(payloads, FD_SAMPLE_DTYPE)
    if len(p) and (int(p["reserved"].max()) or int(p["pad"].max())):
        raise DecodeError(Reason.BAD_FLAGS, "reserved FD sample bytes set")
    if len(p) and int(np.bitwise_or.reduce(p["status"])) & ~STATUS_KNOWN_BITS:
        raise DecodeError(Reason.BAD_FLAGS, "reserved status bits set")
    out = np.zeros(len(p), SAMPLE_DTYPE)
    out["node"] = nodes
    for f in ("counter", "status", "acc", "gyr", "mag"):
        out[f] = p[f]
    return out


class ClassicAssembler:
    """Joins the accel, gyro and mag frames of one sample (same node and counter).

    Frames of a node arrive in order on a CAN bus. A sample is complete when its three frames
    are in; a frame with a new counter while the previous sample is incomplete drops the old one
    (counted in ``incomplete``). ``push`` returns the completed record or None.
    """

    def __init__(self):
        self._pending: dict[int, tuple[int, dict[str, tuple[int, int, int]]]] = {}
        self.incomplete = 0

    def push(self, d: Decoded) -> np.ndarray | None:
        axis = _AXES[d.kind]
        cur = self._pending.get(d.node)
        if cur is None or cur[0] != d.counter:
            if cur is not None:
                self.incomplete += 1
            cur = (d.counter, {})
            self._pending[d.node] = cur
        cur[1][axis] = d.value
        if len(cur[1]) < 3:
            return None
        del self._pending[d.node]
        rec = np.zeros((), SAMPLE_DTYPE)
        rec["node"] = d.node
        rec["counter"] = d.counter
        rec["status"] = int(Status.MAG_VALID)
        for a, v in cur[1].items():
            rec[a] = v
        return rec
