"""An imported recording written as a session folder exactly like a recorded one.

The nodes' signals become the packets a gateway would have sent, in imucap's own protocol
(``docs/protocol.md``): a hello every second with each node's segment, rate and full-scale
ranges, samples as int16 counts (8 per datagram, one node per datagram), and status datagrams
with the battery and temperature. They are written as ``raw.imucraw`` with receive times on the
session's clock, so playback, reprocessing and every export read an imported session as they
read a recorded one.

Rates and counters: a node's rate is the inverse of its median sample step, rounded to a whole
Hz (the protocol's rate field); each sample's counter is ``round(t * rate)``, so a dropped sample
is a gap and the jitter of the source's clock is taken out. Two samples that land on the same
counter keep the first (counted as ``merged``). Ranges: the smallest full scale that holds the
largest value (with 2 % headroom); values beyond the largest (2000 deg/s, 16 g) are clipped and
flagged saturated (counted as ``clipped``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from pathlib import Path

import numpy as np

from backend.files import FILE_MODE
from backend.ingest.raw_file import RawWriter
from backend.ingest.samples import RAW_UDP, RawPacket
from backend.protocol.layout import NodeConfig
from backend.protocol.si_records import counters, full_scale, hold_mag, sample_records, status_record
from backend.protocol.udp_codec import encode_hello, encode_samples, encode_status
from backend.sessions.errors import StorageError, describe_storage_error, is_storage_error
from backend.sessions.importers.recording import ImportedNode, ImportedRecording, ImportFailed
from backend.sessions.store import RAW_NAME, SessionStore
from fusion.sensor import ACCEL_RANGES_G, GRAVITY, GYRO_RANGES_DPS, MAG_UT_PER_LSB

__all__ = ["GATEWAY_ID", "SAMPLES_PER_DATAGRAM", "encode_recording", "write_session"]

#: the gateway id of an imported recording's nodes (one actor)
GATEWAY_ID = 1
SAMPLES_PER_DATAGRAM = 8
HELLO_EVERY_S = 1.0


def _node_config(node_id: int, n: ImportedNode) -> NodeConfig:
    steps = np.diff(n.t)
    rate = int(round(1.0 / float(np.median(steps))))
    if not 1 <= rate <= 8000:
        raise ImportFailed(f"{n.label}: a sample rate of {rate} Hz is outside 1..8000 Hz")
    gyr_peak = float(np.abs(n.gyr).max(initial=0.0))
    acc_peak = float(np.abs(n.acc).max(initial=0.0))
    return NodeConfig(
        node=node_id,
        segment=n.segment,
        rate_hz=rate,
        gyr_range_dps=full_scale(gyr_peak, GYRO_RANGES_DPS, np.pi / 180.0),
        acc_range_g=full_scale(acc_peak, ACCEL_RANGES_G, GRAVITY),
        mag_ut_per_lsb=MAG_UT_PER_LSB,
    )


def _node_records(
    node_id: int, n: ImportedNode, cfg: NodeConfig, counts: dict
) -> tuple[np.ndarray, np.ndarray]:
    """``(unwrapped counters (K,), SAMPLE_DTYPE records (K,))`` of one node."""
    u = counters(n.t, cfg.rate_hz)
    keep = np.r_[True, np.diff(u) > 0]
    counts["merged"] += int((~keep).sum())
    u, t, gyr, acc = u[keep], n.t[keep], n.gyr[keep], n.acc[keep]
    mag = fresh = None
    if n.mag is not None and len(n.mag):
        mag, _, fresh = hold_mag(t, n.t_mag, n.mag)
    rec, clipped = sample_records(cfg, u, gyr, acc, mag, fresh)
    counts["clipped"] += clipped
    return u, rec


def encode_recording(
    rec: ImportedRecording, *, wall_start: float
) -> tuple[list[RawPacket], list[dict], dict]:
    """The raw packets of ``rec`` (receive times from ``wall_start``, s since the epoch), the
    nodes' meta (as a recording lists them) and the counts (``merged``, ``clipped``)."""
    counts = {"merged": 0, "clipped": 0}
    configs = [_node_config(i, n) for i, n in enumerate(rec.nodes)]
    timed: list[tuple[float, int, bytes]] = []  # (s on the session clock, order, datagram)
    seq = 0
    t_end = 0.0
    for cfg, n in zip(configs, rec.nodes):
        u, recs = _node_records(cfg.node, n, cfg, counts)
        for a in range(0, len(u), SAMPLES_PER_DATAGRAM):
            b = min(a + SAMPLES_PER_DATAGRAM, len(u))
            t_pkt = u[b - 1] / cfg.rate_hz
            timed.append((t_pkt, 1, recs[a:b]))
        t_last = u[-1] / cfg.rate_hz
        t_end = max(t_end, t_last)
        for rows, key in ((n.battery, "battery_v"), (n.temperature, "temperature_c")):
            for t_s, value in rows if rows is not None else ():
                if not 0.0 <= t_s <= t_last:  # the session spans the node's samples
                    continue
                st = status_record(cfg.node, int(round(t_s * cfg.rate_hz)), **{key: value})
                timed.append((float(t_s), 2, st))
    for k in range(int(t_end // HELLO_EVERY_S) + 1):
        timed.append((k * HELLO_EVERY_S, 0, None))
    timed.sort(key=lambda x: (x[0], x[1]))
    packets = []
    for t_s, kind, body in timed:
        us = int(round(max(t_s, 0.0) * 1e6))
        if kind == 0:
            data = encode_hello(GATEWAY_ID, seq, us, configs)
        elif kind == 1:
            data = encode_samples(GATEWAY_ID, seq, us, body)
        else:
            data = encode_status(GATEWAY_ID, seq, us, body)
        seq += 1
        packets.append(RawPacket(RAW_UDP, wall_start + t_s, data, 0, True, 0))
    nodes_meta = [
        {
            "gateway_id": GATEWAY_ID,
            "node": c.node,
            "segment": c.segment,
            "rate_hz": c.rate_hz,
            "gyr_range_dps": c.gyr_range_dps,
            "acc_range_g": c.acc_range_g,
            "mag_ut_per_lsb": c.mag_ut_per_lsb,
            "label": n.label,
        }
        for c, n in zip(configs, rec.nodes)
    ]
    return packets, nodes_meta, counts


def _write_raw(path: Path, packets: list[RawPacket]) -> int:
    tmp = path.with_name(path.name + ".tmp")
    with RawWriter(tmp) as w:
        for p in packets:
            w.write(p)
    os.chmod(tmp, FILE_MODE)
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    return path.stat().st_size


def write_session(store: SessionStore, rec: ImportedRecording, name: str) -> dict:
    """Session folder of ``rec`` named ``name`` in ``store``; returns its meta.

    Raises :class:`ImportFailed` if the recording has nothing to import, StorageError if the
    folder cannot be written (then no session is left behind).
    """
    segs = [n.segment for n in rec.nodes]
    dup = sorted({s for s in segs if segs.count(s) > 1})
    if dup:
        raise ImportFailed(
            f"{rec.source}: two sensors on segment(s) {', '.join(dup)}; give each sensor its own segment "
            "(--map SEGMENTS.json)"
        )
    wall_start = time.time()
    packets, nodes_meta, counts = encode_recording(rec, wall_start=wall_start)
    duration = round(packets[-1].recv_time - packets[0].recv_time, 3)
    imported = {"format": rec.format, "source": rec.source, **counts, **rec.notes}
    meta = store.create(
        "recording",
        name,
        nodes=nodes_meta,
        fusion={"method": "imucap", "height_m": 1.75},
        imported=imported,
    )
    sid = meta["id"]
    with discard_on_failure(store, sid):
        size = _write_raw(store.folder(sid) / RAW_NAME, packets)
        return store.update(
            sid,
            started=wall_start,
            stopped=wall_start + duration,
            duration_s=duration,
            packets=len(packets),
            bytes=size,
        )


@contextlib.contextmanager
def discard_on_failure(store: SessionStore, sid: str):
    """Remove session ``sid`` (folder and index entry) if the block fails, so a failed import
    leaves nothing behind; a storage error (disk full, read-only) becomes a StorageError."""
    try:
        yield
    except BaseException as exc:
        shutil.rmtree(store.folder(sid), ignore_errors=True)
        store.discard(sid)
        if isinstance(exc, OSError) and is_storage_error(exc):
            raise StorageError(exc.errno, describe_storage_error(exc)) from exc
        raise
