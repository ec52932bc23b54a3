"""A file of raw packets as received: append-only, one checksummed record per packet.

Layout (little-endian): the 8-byte file magic ``IMUCRAW1``, then records of

==========  =====  ==============================================
field       type   meaning
==========  =====  ==============================================
length      u16    payload bytes
kind        u8     1 UDP datagram, 2 CAN classic frame, 3 CAN FD frame, 4 SlimeVR datagram
flags       u8     bit 0: the packet decoded (valid)
recv_time   f64    host wall-clock time of arrival, s
can_id      u32    11-bit CAN id (0 for UDP; SlimeVR: the sender's IPv4 address)
channel     u16    the CAN source's gateway id (0 for UDP; SlimeVR: the sender's port)
payload     bytes  the datagram or the CAN frame's data
crc         u32    CRC-32 of the 18 header bytes and the payload
==========  =====  ==============================================

A crash leaves at most a torn last record; :func:`read_raw` stops there and reports it, so
everything before stays readable. :class:`backend.ingest.replay_source.ReplaySource` plays it.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from backend.ingest.samples import RAW_CAN, RAW_CAN_FD, RAW_UDP, RawPacket, is_slimevr_handshake
from backend.protocol.layout import MsgType

__all__ = ["RAW_MAGIC", "RawWriter", "read_raw", "encode_record", "config_key"]

RAW_MAGIC = b"IMUCRAW1"
_HDR = struct.Struct("<HBBdIH")


def config_key(pkt: RawPacket) -> tuple | None:
    """What a valid node configuration packet configures (a UDP hello: its gateway id bytes; a CAN
    config frame: its id; a SlimeVR handshake: its sender's address), None for any other packet. A recording starts with the newest ones
    (:class:`backend.sessions.manager.CaptureManager`), stamped with its start time."""
    if not pkt.valid:
        return None
    if pkt.kind == RAW_UDP and len(pkt.data) > 8 and pkt.data[5] == int(MsgType.HELLO):
        return ("udp", bytes(pkt.data[6:8]))
    if pkt.kind in (RAW_CAN, RAW_CAN_FD) and 0x140 <= pkt.can_id <= 0x17F:
        return ("can", pkt.can_id)
    if is_slimevr_handshake(pkt):  # by sender address: a board's later packets carry no MAC
        return ("slimevr", pkt.can_id, pkt.channel)
    return None


def encode_record(pkt: RawPacket) -> bytes:
    """The bytes of one record."""
    head = _HDR.pack(len(pkt.data), pkt.kind, 1 if pkt.valid else 0, pkt.recv_time, pkt.can_id, pkt.channel)
    body = head + pkt.data
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


class RawWriter:
    """Append raw packets to a file; usable directly as an ingest raw listener.

    ``flush()`` pushes buffered records to the OS (call it at least every second);
    ``close()`` flushes and closes.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f: BinaryIO = open(self.path, "ab")
        if new:
            self._f.write(RAW_MAGIC)
        self.records = 0

    def __call__(self, pkt: RawPacket) -> None:
        self.write(pkt)

    def write(self, pkt: RawPacket) -> None:
        self._f.write(encode_record(pkt))
        self.records += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()

    def __enter__(self) -> RawWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_raw(path: str | Path, *, stats: dict | None = None) -> Iterator[RawPacket]:
    """Yield the packets of a raw file in order, stopping at the first torn or corrupt record.

    If ``stats`` is given, ``stats["records"]`` and ``stats["truncated"]`` (bool) are filled in.
    Raises ValueError if the file does not start with :data:`RAW_MAGIC`.
    """
    data = Path(path).read_bytes()
    if data[:8] != RAW_MAGIC:
        raise ValueError(f"{path} is not an imucap raw file (no {RAW_MAGIC!r} magic)")
    pos, n, truncated = 8, 0, False
    while pos < len(data):
        if pos + _HDR.size + 4 > len(data):
            truncated = True
            break
        length, kind, flags, recv_time, can_id, channel = _HDR.unpack_from(data, pos)
        end = pos + _HDR.size + length
        if (
            end + 4 > len(data)
            or zlib.crc32(data[pos:end]) & 0xFFFFFFFF != struct.unpack_from("<I", data, end)[0]
        ):
            truncated = True
            break
        yield RawPacket(kind, recv_time, data[pos + _HDR.size : end], can_id, bool(flags & 1), channel)
        n += 1
        pos = end + 4
    if stats is not None:
        stats["records"] = n
        stats["truncated"] = truncated
