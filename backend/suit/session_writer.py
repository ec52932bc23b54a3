"""A recorded session of the virtual suit, written as fast as it can be computed.

:func:`write_session` plays a :class:`~backend.suit.virtual_suit.VirtualSuit` into a sessions
folder without the network and without waiting: the datagrams :meth:`VirtualSuit.packets`
makes are stored as the recorder stores what ingest receives (:func:`backend.ingest.raw_file.encode_record`,
one checksummed record per packet, receive time = the start plus the packet's send time), and
the session gets what a live recording of the same suit on a fresh ``imucap serve`` gets: its
``meta.json`` (nodes, fusion settings, times, packets), the calibrations in force
(:func:`backend.sessions.calibrations.write_calibrations`; none unless given) and its entry in the
SQLite index (:class:`backend.sessions.store.SessionStore`). Exports of it match a recording of
the same suit sent over UDP within what receive-time jitter explains.

About 2.6 MB of raw file per minute for 17 nodes at 100 Hz; memory stays bounded (the packets are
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
from backend.ingest.samples import RAW_UDP, RawPacket
from backend.sessions.calibrations import write_calibrations
from backend.sessions.store import RAW_NAME, SessionStore
from backend.suit.virtual_suit import VirtualSuit
from fusion.calibration.result import CalibrationResult
from fusion.orientation import method_module
from fusion.sensor import MAG_UT_PER_LSB

__all__ = ["write_session", "suit_nodes_meta", "CHUNK_BYTES"]

#: the raw file is written in chunks of about this many bytes
CHUNK_BYTES = 4 * 1024 * 1024


def suit_nodes_meta(suit: VirtualSuit) -> list[dict]:
    """The ``nodes`` of a session's meta for ``suit``, as the capture manager lists them."""
    gw = suit.params.gateway_id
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
) -> dict:
    """Write a complete recorded session of ``suit`` into the sessions folder ``sessions``.

    Parameters
    ----------
    sessions : path
        A sessions folder (made if missing, as ``imucap serve --sessions`` makes it).
    suit : VirtualSuit
        The suit; it is played from its next tick on (UDP datagrams).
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

    Returns
    -------
    dict
        The session's meta (state ``complete``).

    Raises
    ------
    ValueError
        If the take would never end (a looping suit and no ``seconds``).
    backend.sessions.errors.StorageError
        If the folder cannot be written (the message says what to do).
    """
    if seconds is None and suit.duration_s is None:
        raise ValueError("the suit loops forever: give the take a length (seconds)")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"the take must last more than 0 s, got {seconds}")
    total = seconds if seconds is not None else suit.duration_s
    store = SessionStore(sessions)
    store.open()
    try:
        meta = store.create(
            "recording",
            name,
            nodes=suit_nodes_meta(suit),
            fusion=_fusion_meta(method, height_m),
            virtual=True,
        )
        sid = meta["id"]
        folder = store.folder(sid)
        write_calibrations(folder, calibration, {})
        t0 = time.time() if start_time is None else float(start_time)
        packets, nbytes, last = _write_raw(
            folder / RAW_NAME, suit, seconds, t0, total, progress, progress_every_s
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


def _write_raw(path: Path, suit, seconds, t0, total, progress, every_s) -> tuple[int, int, float | None]:
    """The raw file: ``(packets, bytes, last receive time)``."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
    os.fchmod(fd, FILE_MODE)
    packets, nbytes, last = 0, 0, None
    buf = bytearray(RAW_MAGIC)
    next_report = time.monotonic() + every_s
    with open(fd, "wb") as f:
        for pkt in suit.packets("udp", duration_s=seconds):
            last = t0 + pkt.send_time
            buf += encode_record(RawPacket(RAW_UDP, last, pkt.payload, 0, True, 0))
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
