"""imucap's own raw files (``*.imucraw``, :mod:`backend.ingest.raw_file`): copied into a new session.

The packets are kept byte for byte (receive times included); the session lists the nodes the
file's hellos announce and the duration between its first and last packet.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from backend.ingest.hub import Ingest
from backend.ingest.raw_file import RAW_MAGIC
from backend.ingest.replay_source import replay_into
from backend.sessions.importers.recording import ImportFailed
from backend.sessions.importers.writer import discard_on_failure
from backend.sessions.store import RAW_NAME, SessionStore, raw_summary

__all__ = ["FORMAT", "SUFFIX", "is_raw_file", "import_raw"]

FORMAT = "raw"
SUFFIX = ".imucraw"


def is_raw_file(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(len(RAW_MAGIC)) == RAW_MAGIC
    except OSError:
        return False


def _nodes_meta(path: Path) -> list[dict]:
    ingest = Ingest()
    replay_into(ingest, path)
    return [
        {
            "gateway_id": gw,
            "node": n,
            "segment": c.segment,
            "rate_hz": c.rate_hz,
            "gyr_range_dps": c.gyr_range_dps,
            "acc_range_g": c.acc_range_g,
            "mag_ut_per_lsb": c.mag_ut_per_lsb,
        }
        for (gw, n), c in sorted(ingest.configs().items())
    ]


def import_raw(store: SessionStore, path: Path, name: str) -> dict:
    """A new session holding a copy of the raw file at ``path``; returns its meta."""
    if not path.is_file():
        raise ImportFailed(f"{path}: no such file; give an imucap raw file (*{SUFFIX})")
    if not is_raw_file(path):
        raise ImportFailed(f"{path}: not an imucap raw file (it does not start with {RAW_MAGIC!r})")
    summary = raw_summary(path)
    if summary["records"] == 0:
        raise ImportFailed(f"{path}: the raw file holds no packets")
    nodes = _nodes_meta(path)
    if not any(n["segment"] for n in nodes):
        raise ImportFailed(
            f"{path}: no node in the file announces a segment (no hello with one); nothing to play"
        )
    imported = {"format": FORMAT, "source": str(path), "truncated": summary["truncated"]}
    meta = store.create(
        "recording", name, nodes=nodes, fusion={"method": "imucap", "height_m": 1.75}, imported=imported
    )
    sid = meta["id"]
    dest = store.folder(sid) / RAW_NAME
    with discard_on_failure(store, sid):
        tmp = dest.with_name(dest.name + ".tmp")
        shutil.copyfile(path, tmp)
        tmp.chmod(0o600)
        tmp.replace(dest)
        return store.update(
            sid,
            started=summary["first_recv_time"],
            stopped=summary["last_recv_time"],
            duration_s=summary["duration_s"],
            packets=summary["records"],
            bytes=dest.stat().st_size,
        )
