"""Encode and decode the UDP datagrams of protocol v1 (``docs/protocol.md``).

Layout: a 24-byte header (:data:`backend.protocol.layout.UDP_HEADER_DTYPE`), ``count`` records of
the message type's layout, and a CRC-32 (IEEE, :func:`zlib.crc32`) of everything before it,
little-endian. Decoding is strict: any broken rule raises :class:`backend.protocol.layout.DecodeError`
with a distinct :class:`backend.protocol.layout.Reason`, and nothing else ever escapes.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from backend.protocol.layout import (
    HELLO_DTYPE,
    MAX_NODE_ID,
    NACK_DTYPE,
    SAMPLE_DTYPE,
    STATUS_DTYPE,
    STATUS_KNOWN_BITS,
    UDP_CRC_BYTES,
    UDP_HEADER_BYTES,
    UDP_HEADER_DTYPE,
    UDP_MAGIC,
    UDP_MAX_BYTES,
    UDP_MAX_NACK,
    VERSION,
    DecodeError,
    MsgType,
    NodeConfig,
    Reason,
)

__all__ = [
    "Datagram",
    "encode_samples",
    "encode_hello",
    "encode_status",
    "encode_nack",
    "decode_datagram",
]

_RECORD_DTYPE = {
    MsgType.SAMPLES: SAMPLE_DTYPE,
    MsgType.HELLO: HELLO_DTYPE,
    MsgType.STATUS: STATUS_DTYPE,
    MsgType.NACK: NACK_DTYPE,
}


@dataclass
class Datagram:
    """One decoded datagram.

    ``records`` is a structured array of the type's layout: :data:`SAMPLE_DTYPE` (int16 counts),
    :data:`STATUS_DTYPE`, :data:`NACK_DTYPE` (ranges of sequence numbers), or for a hello
    :data:`HELLO_DTYPE` with ``configs`` filled in.
    """

    type: MsgType
    gateway_id: int
    seq: int
    gateway_time_us: int
    records: np.ndarray
    configs: list[NodeConfig] = field(default_factory=list)


def _encode(mtype: MsgType, gateway_id: int, seq: int, gateway_time_us: int, records: np.ndarray) -> bytes:
    if not 0 <= gateway_id <= 0xFFFF:
        raise ValueError(f"gateway_id must be 0..65535, got {gateway_id}")
    n = len(records)
    size = UDP_HEADER_BYTES + n * records.dtype.itemsize + UDP_CRC_BYTES
    if size > UDP_MAX_BYTES:
        raise ValueError(f"{n} records make a {size}-byte datagram, over {UDP_MAX_BYTES}")
    hdr = np.zeros((), UDP_HEADER_DTYPE)
    hdr["magic"] = UDP_MAGIC
    hdr["version"] = VERSION
    hdr["type"] = int(mtype)
    hdr["gateway_id"] = gateway_id
    hdr["seq"] = seq & 0xFFFFFFFF
    hdr["gateway_time_us"] = int(gateway_time_us) & 0xFFFFFFFFFFFFFFFF
    hdr["count"] = n
    body = hdr.tobytes() + np.ascontiguousarray(records).tobytes()
    return body + (zlib.crc32(body) & 0xFFFFFFFF).to_bytes(4, "little")


def encode_samples(gateway_id: int, seq: int, gateway_time_us: int, samples: np.ndarray) -> bytes:
    """A samples datagram from a :data:`SAMPLE_DTYPE` array (at most 65 records)."""
    samples = np.asarray(samples)
    if samples.dtype != SAMPLE_DTYPE:
        samples = samples.astype(SAMPLE_DTYPE)
    return _encode(MsgType.SAMPLES, gateway_id, seq, gateway_time_us, samples)


def encode_hello(gateway_id: int, seq: int, gateway_time_us: int, configs: list[NodeConfig]) -> bytes:
    """A hello datagram announcing each node's segment, rate and full-scale ranges."""
    rec = np.array([c.to_record() for c in configs], dtype=HELLO_DTYPE)
    return _encode(MsgType.HELLO, gateway_id, seq, gateway_time_us, rec)


def encode_status(gateway_id: int, seq: int, gateway_time_us: int, status: np.ndarray) -> bytes:
    """A status datagram from a :data:`STATUS_DTYPE` array."""
    return _encode(MsgType.STATUS, gateway_id, seq, gateway_time_us, np.asarray(status, STATUS_DTYPE))


def encode_nack(gateway_id: int, seq: int, ranges) -> bytes:
    """A NACK (server to gateway): ``ranges`` of ``(first, count)`` sequence numbers to send again.

    ``seq`` numbers the server's own NACKs; the gateway time field is 0.
    """
    ranges = list(ranges)
    if not 1 <= len(ranges) <= UDP_MAX_NACK:
        raise ValueError(f"a NACK holds 1..{UDP_MAX_NACK} ranges, got {len(ranges)}")
    rec = np.zeros(len(ranges), NACK_DTYPE)
    for i, (first, count) in enumerate(ranges):
        if not 1 <= count <= 0xFFFF:
            raise ValueError(f"a NACK range has 1..65535 sequence numbers, got {count}")
        rec[i] = (int(first) & 0xFFFFFFFF, count, 0)
    return _encode(MsgType.NACK, gateway_id, seq, 0, rec)


def decode_datagram(data: bytes) -> Datagram:
    """Decode one datagram; raises :class:`DecodeError` with a :class:`Reason` on any problem.

    Checks, in order: ``too_short``, ``too_long``, ``bad_magic``, ``bad_version``, ``bad_type``,
    ``bad_length`` (size does not match ``count``), ``bad_checksum``, ``bad_flags``, then per
    record ``bad_node``, ``bad_range`` and ``bad_flags``. The record array returned is a copy.
    """
    n = len(data)
    if n < UDP_HEADER_BYTES + UDP_CRC_BYTES:
        raise DecodeError(Reason.TOO_SHORT, f"{n} bytes")
    if n > UDP_MAX_BYTES:
        raise DecodeError(Reason.TOO_LONG, f"{n} bytes")
    if data[:4] != UDP_MAGIC:
        raise DecodeError(Reason.BAD_MAGIC)
    hdr = np.frombuffer(data, UDP_HEADER_DTYPE, count=1)[0]
    if int(hdr["version"]) != VERSION:
        raise DecodeError(Reason.BAD_VERSION, f"version {int(hdr['version'])}")
    try:
        mtype = MsgType(int(hdr["type"]))
    except ValueError:
        raise DecodeError(Reason.BAD_TYPE, f"type {int(hdr['type'])}") from None
    rec_dtype = _RECORD_DTYPE[mtype]
    count = int(hdr["count"])
    if n != UDP_HEADER_BYTES + count * rec_dtype.itemsize + UDP_CRC_BYTES:
        raise DecodeError(Reason.BAD_LENGTH, f"{n} bytes for {count} {mtype.name.lower()} records")
    crc = int.from_bytes(data[n - UDP_CRC_BYTES :], "little")
    if zlib.crc32(memoryview(data)[: n - UDP_CRC_BYTES]) & 0xFFFFFFFF != crc:
        raise DecodeError(Reason.BAD_CHECKSUM)
    if int(hdr["flags"]) != 0:
        raise DecodeError(Reason.BAD_FLAGS, f"header flags {int(hdr['flags']):#x}")
    records = np.frombuffer(data, rec_dtype, count=count, offset=UDP_HEADER_BYTES).copy()
    if mtype is MsgType.NACK:
        if count == 0 or count > UDP_MAX_NACK or int(records["count"].min()) == 0:
            raise DecodeError(Reason.BAD_LENGTH, f"a NACK needs 1..{UDP_MAX_NACK} non-empty ranges")
        if int(records["reserved"].max()) != 0:
            raise DecodeError(Reason.BAD_FLAGS, "reserved NACK bytes set")
        return Datagram(
            MsgType.NACK, int(hdr["gateway_id"]), int(hdr["seq"]), int(hdr["gateway_time_us"]), records
        )
    if count and int(records["node"].max()) > MAX_NODE_ID:
        raise DecodeError(Reason.BAD_NODE, f"node id {int(records['node'].max())}")
    dg = Datagram(
        type=mtype,
        gateway_id=int(hdr["gateway_id"]),
        seq=int(hdr["seq"]),
        gateway_time_us=int(hdr["gateway_time_us"]),
        records=records,
    )
    if mtype is MsgType.SAMPLES:
        if count and int(np.bitwise_or.reduce(records["status"])) & ~STATUS_KNOWN_BITS:
            raise DecodeError(Reason.BAD_FLAGS, "reserved status bits set")
    elif mtype is MsgType.HELLO:
        if count and int(records["flags"].max()) != 0:
            raise DecodeError(Reason.BAD_FLAGS, "reserved hello flags set")
        if len(np.unique(records["node"])) != count:
            raise DecodeError(Reason.BAD_NODE, "a node id appears twice in one hello")
        dg.configs = [
            NodeConfig.from_codes(
                r["node"], r["segment"], r["gyr_range"], r["acc_range"], r["mag_mode"], r["rate_hz"]
            )
            for r in records
        ]
    return dg
