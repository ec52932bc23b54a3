"""A recorded session of the virtual suit, written as fast as it can be computed.

:func:`write_session` plays a :class:`~backend.suit.virtual_suit.VirtualSuit` into a sessions
folder without the network and without waiting: the datagrams (or, ``transport="can"``, the
classic or FD CAN frames) :meth:`VirtualSuit.packets` makes are stored as the recorder stores
what ingest receives (:func:`backend.ingest.raw_file.encode_record`, one checksummed record per
packet, receive time = the start plus the packet's send time; a CAN frame as a
:class:`~backend.ingest.can_source.CanSource` hands it over: its id, its bus's gateway id as the
record's channel, 256 by default as ``imucap serve --can``), and
the session gets what a live recording of the same suit on a fresh ``imucap serve`` gets: its
``meta.json`` (nodes, fusion settings, times, packets), the calibrations in force
(:func:`backend.sessions.calibrations.write_calibrations`; none unless given) and its entry in the
SQLite index (:class:`backend.sessions.store.SessionStore`). Exports of it match a recording of
the same suit sent over UDP within what receive-time jitter explains.

About 2.6 MB of raw file per minute for 17 nodes at 100 Hz over UDP (CAN: 9 MB classic, 4.8 MB
FD); memory stays bounded (the packets are
generated one second at a time and written in chunks).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path

from backend.files import FILE_MODE
from backend.ingest.raw_file import RAW_MAGIC, encode_record
from backend.ingest.samples import RAW_CAN, RAW_CAN_FD, RAW_UDP, RawPacket
from backend.sessions.calibrations import write_calibrations
from backend.sessions.store import RAW_NAME, SessionStore
from backend.suit.virtual_suit import VirtualSuit
from fusion.calibration.result import CalibrationResult
from fusion.orientation import method_module
from fusion.sensor import MAG_UT_PER_LSB

__all__ = ["write_session", "suit_nodes_meta", "CHUNK_BYTES", "CAN_GATEWAY_ID"]

#: the raw file is written in chunks of about this many bytes
CHUNK_BYTES = 4 * 1024 * 1024
#: the gateway id a CAN bus has in the sample stream (:class:`backend.ingest.can_source.CanSource`'s default)
CAN_GATEWAY_ID = 256


def suit_nodes_meta(suit: VirtualSuit, gateway_id: int | None = None) -> list[dict]:
    """The ``nodes`` of a session's meta for ``suit``, as the capture manager lists them;
    ``gateway_id``: the gateway they are on (default the suit's UDP gateway id)."""
    gw = suit.params.gateway_id if gateway_id is None else gateway_id
    return [
        {
            "gateway_id": gw,
            "node": c.node,
            "segment": c.segment,
            "rate_hz": c.rate_hz,
            "gyr_range_dps": c.gyr_range_dps,
            "acc_range_g": c.acc_range_g,
            "mag_ut_per_lsb": MAG_UT_PER_LSB,
        }
        for c in suit.configs
    ]


def _fusion_meta(method: str, height_m: float) -> dict:
    params = method_module(method).Params()
    return {
        "method": method,
        "params": dataclasses.asdict(params) if dataclasses.is_dataclass(params) else {},
        "height_m": float(height_m),
    }


def write_session(
    sessions: str | Path,
    suit: VirtualSuit,
    *,
    seconds: float | None = None,
    name: str = "virtual take",
    method: str = "imucap",
    height_m: float = 1.75,
    calibration: CalibrationResult | None = None,
    start_time: float | None = None,
    progress: Callable[[float, float | None], None] | None = None,
    progress_every_s: float = 2.0,
    transport: str = "udp",
    fd: bool = False,
    can_gateway_id: int = CAN_GATEWAY_ID,
) -> dict:
    """Write a complete recorded session of ``suit`` into the sessions folder ``sessions``.

    Parameters
    ----------
    sessions : path
        A sessions folder (made if missing, as ``imucap serve --sessions`` makes it).
    suit : VirtualSuit
        The suit; it is played from its next tick on.
    seconds : float or None
        Length of the take, s; None: the whole motion (the suit must not loop forever).
    name : str
        The session's name.
    method, height_m : str, float
        The fusion settings stored with the session (a live server's defaults: imucap, 1.75 m).
    calibration : CalibrationResult or None
        The default calibration in force, saved with the session (None: none, as on a fresh server).
    start_time : float or None
        Receive time of the first packet, s since the epoch (None: now).
    progress : callable or None
        ``progress(done_s, total_s)`` about every ``progress_every_s`` s of wall time and at the end.
    transport : str
        ``"udp"`` (the gathering node's datagrams, default) or ``"can"`` (the nodes' frames, as
        ``imucap serve --can`` records them).
    fd : bool
        ``transport="can"``: CAN FD, one 24-byte frame a sample, instead of three classic frames.
    can_gateway_id : int
        ``transport="can"``: the bus's gateway id, stored as each record's channel (default 256,
        a ``CanSource``'s; 0..65535).

    Returns
    -------
    dict
        The session's meta (state ``complete``).

    Raises
    ------
    ValueError
        If the take would never end (a looping suit and no ``seconds``), or ``transport`` is
        neither ``"udp"`` nor ``"can"`` (or ``fd`` without CAN).
    backend.sessions.errors.StorageError
        If the folder cannot be written (the message says what to do).
    """
    if seconds is None and suit.duration_s is None:
        raise ValueError("the suit loops forever: give the take a length (seconds)")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"the take must last more than 0 s, got {seconds}")
    if transport not in ("udp", "can"):
        raise ValueError(f"transport must be 'udp' or 'can', got {transport!r}")
    if fd and transport != "can":
        raise ValueError("fd=True is CAN FD: give transport='can' too")
    if not 0 <= can_gateway_id <= 0xFFFF:
        raise ValueError(f"can_gateway_id must be 0..65535, got {can_gateway_id}")
    gateway = can_gateway_id if transport == "can" else None
    total = seconds if seconds is not None else suit.duration_s
    store = SessionStore(sessions)
    store.open()
    try:
        meta = store.create(
            "recording",
            name,
            nodes=suit_nodes_meta(suit, gateway),
            fusion=_fusion_meta(method, height_m),
            virtual=True,
        )
        sid = meta["id"]
        folder = store.folder(sid)
        write_calibrations(folder, calibration, {})
        t0 = time.time() if start_time is None else float(start_time)
        packets, nbytes, last = _write_raw(
            folder / RAW_NAME, suit, seconds, t0, total, progress, progress_every_s, (transport, fd, gateway)
        )
        return store.update(
            sid,
            state="complete",
            started=t0,
            stopped=last if last is not None else t0,
            duration_s=round(last - t0, 3) if last is not None else 0.0,
            packets=packets,
            bytes=nbytes,
            calibration_in_force=calibration is not None,
            calibration_actors=[],
        )
    finally:
        store.close()


def _record(pkt, recv_time: float, gateway: int | None) -> bytes:
    """The record of one packet of the suit: a datagram, or a CAN frame on bus ``gateway``."""
    if gateway is None:
        return encode_record(RawPacket(RAW_UDP, recv_time, pkt.payload, 0, True, 0))
    f = pkt.payload
    return encode_record(
        RawPacket(RAW_CAN_FD if f.is_fd else RAW_CAN, recv_time, f.data, f.arbitration_id, True, gateway)
    )


def _write_raw(path: Path, suit, seconds, t0, total, progress, every_s, how) -> tuple[int, int, float | None]:
    """The raw file: ``(packets, bytes, last receive time)``; ``how``: ``(transport, fd, CAN gateway id)``."""
    transport, can_fd, gateway = how
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
    os.fchmod(fd, FILE_MODE)
    packets, nbytes, last = 0, 0, None
    buf = bytearray(RAW_MAGIC)
    next_report = time.monotonic() + every_s
    with open(fd, "wb") as f:
        for pkt in suit.packets(transport, fd=can_fd, duration_s=seconds):
            last = t0 + pkt.send_time
            buf += _record(pkt, last, gateway)
            packets += 1
            if len(buf) >= CHUNK_BYTES:
                f.write(buf)
                nbytes += len(buf)
                buf = bytearray()
                if progress is not None and time.monotonic() >= next_report:
                    next_report = time.monotonic() + every_s
                    progress(pkt.send_time, total)
        f.write(buf)
        nbytes += len(buf)
        f.flush()
        os.fsync(f.fileno())
    if progress is not None:
        progress(total if last is None else min(total, last - t0), total)
    return packets, nbytes, last
