"""The files a session is downloaded as (``GET /api/sessions/{id}/download/{fmt}``, ``imucap
export``): one function makes them for both, so the command line writes the same bytes as the
browser gets.

The zip's entries carry the session's creation time (UTC), not the time of the download, so
the same session always zips to the same bytes.
"""

from __future__ import annotations

import io
import time
import zipfile
from dataclasses import dataclass

from backend.export.rig_files import RIG_FORMATS, RIG_README, rig_entries, rig_file
from backend.files import json_text
from backend.sessions.names import safe_filename
from backend.sessions.processing import Processed
from backend.sessions.reprocess import process_session, session_calibrations, session_skipped
from backend.sessions.store import SessionStore

__all__ = ["FORMATS", "TABLES", "SessionFile", "session_file", "file_stem", "README", "readme"]

FORMATS = ("raw", "csv", "bvh", "json", "zip")
#: formats of this round's rig and biomechanics exports (docs/api.md)
FORMATS += ("glb", "c3d", "opensim")
TABLES = ("frames", "samples")

README = """imucap session export
- *.imucraw: the raw packets as received (format in docs/api.md; replay with imucap)
- *.json: metadata (name, times, nodes, rates, software, fusion settings), the calibration in force
  (the default) and each actor's own ("calibration_actors", by gateway id)
- *.csv: one row per frame: t (s), root position (m, ENU z up), per segment q_world_segment (wxyz),
  joint angles (rad; docs/joint_angles.md)
- *_samples.csv: every node sample as received, in SI units (rad/s, m/s^2, uT)
- *.bvh: the skeleton's motion (Y up, metres), opens in Blender (File > Import > Motion Capture)
- *.glb, *.c3d, *_imu.sto and *_angles.mot: see "Rig and biomechanics files" below
- with several suits (actors) in the session: one *_actor<gateway id>.csv and .bvh per actor
"""


def readme(ps: list[Processed]) -> str:
    """The zip's README: the files, the frames of each actor, units, and what was skipped."""
    lines = [README + RIG_README, "Frames:"]
    lines += [
        f"- actor {p.actor}: {len(p.t)} frames at {p.rate_hz:g} Hz ({len(p.t) / p.rate_hz:.2f} s)" for p in ps
    ]
    skipped = {k: v for p in ps for k, v in p.skipped.items()}
    lines.append("Skipped (left out of the exports, the raw file keeps everything):")
    lines += [f"- {k}: {v}" for k, v in sorted(skipped.items())] or ["- nothing"]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class SessionFile:
    """One downloadable file: its bytes, its file name and its media type."""

    data: bytes
    filename: str
    media_type: str


def file_stem(meta: dict) -> str:
    """``<safe name>_<id>``: the stem of every file of the session."""
    return safe_filename(meta["name"]) + "_" + meta["id"]


def _actor_stem(stem: str, p: Processed) -> str:
    """File names of one actor's frames: ``<stem>_actor<id>`` when the session has several."""
    return f"{stem}_actor{p.actor}" if len(p.actors) > 1 else stem


def _json_meta(store: SessionStore, sid: str, meta: dict, skipped: dict | None = None) -> str:
    default, own = session_calibrations(store, sid)
    d = {
        "session": meta,
        "skipped": skipped or {},
        "calibration": None if default is None else default.to_dict(),
        "calibration_actors": {str(a): c.to_dict() for a, c in sorted(own.items())},
    }
    return json_text(d, indent=1, what=f"the JSON export of session {sid}")


def session_file(
    store: SessionStore, sid: str, meta: dict, fmt: str, *, table: str = "frames", actor: int | None = None
) -> SessionFile:
    """Session ``sid`` (its ``meta``, with ``size_bytes``) as ``fmt`` (:data:`FORMATS`).

    ``table`` (csv): ``frames`` or ``samples``; ``actor``: bvh and the csv frames, which actor
    (gateway id; None: the lowest). Raises ValueError for an unknown format or table, and what
    :func:`~backend.sessions.reprocess.process_session` raises (Conflict: nothing to export,
    UnknownActor).
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}; choose one of {', '.join(TABLES)}")
    stem = file_stem(meta)
    if fmt == "raw":
        return SessionFile(store.raw_path(sid).read_bytes(), f"{stem}.imucraw", "application/octet-stream")
    if fmt == "json":
        skipped = session_skipped(store, sid)
        return SessionFile(_json_meta(store, sid, meta, skipped).encode(), f"{stem}.json", "application/json")
    from backend.export.bvh import bvh_text
    from backend.export.csv_export import frames_csv, samples_csv

    ps = process_session(store, sid, meta, actor, every_actor=fmt == "zip")
    p = ps[0]
    if fmt == "csv":
        if table == "samples":
            return SessionFile(samples_csv(p).encode(), f"{stem}_samples.csv", "text/csv")
        return SessionFile(frames_csv(p).encode(), f"{_actor_stem(stem, p)}.csv", "text/csv")
    if fmt == "bvh":
        return SessionFile(bvh_text(p).encode(), f"{_actor_stem(stem, p)}.bvh", "text/plain")
    if fmt in RIG_FORMATS:
        return SessionFile(
            *rig_file(p, fmt, _actor_stem(stem, p), meta.get("markers", []), created=meta.get("created"))
        )
    stamp = time.gmtime(float(meta.get("created") or 0.0))[:6]
    stamp = max(stamp, (1980, 1, 1, 0, 0, 0))  # the earliest time a zip can hold
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:

        def put(name: str, data: str | bytes) -> None:
            info = zipfile.ZipInfo(f"{stem}/{name}", date_time=stamp)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o600 << 16
            z.writestr(info, data)

        put(f"{stem}.imucraw", store.raw_path(sid).read_bytes())
        put(f"{stem}.json", _json_meta(store, sid, meta, p.skipped))
        put(f"{stem}_samples.csv", samples_csv(p))
        for pa in ps:
            put(f"{_actor_stem(stem, pa)}.csv", frames_csv(pa))
            put(f"{_actor_stem(stem, pa)}.bvh", bvh_text(pa))
            for name, data in rig_entries(pa, _actor_stem(stem, pa), meta.get("markers", [])):
                put(name, data)
        put("README.txt", readme(ps))
    return SessionFile(buf.getvalue(), f"{stem}.zip", "application/zip")
