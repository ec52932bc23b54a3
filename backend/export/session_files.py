"""The files a session is downloaded as (``GET /api/sessions/{id}/download/{fmt}``, ``imucap
export``): one function makes them for both, so the command line writes the same bytes as the
browser gets.

The zip's entries carry the session's creation time (UTC), not the time of the download, so
the same session always zips to the same bytes.
"""

from __future__ import annotations

import dataclasses
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from backend.export.bvh_rig import BvhOptions
from backend.export.rig_files import RIG_FORMATS, RIG_README, rig_entries, write_opensim_zip
from backend.export.session_zip import SessionZip
from backend.export.text_rows import table_bytes
from backend.export.timecode import TakeClock, take_clock
from backend.export.write_behind import WriteBehind
from backend.files import json_text
from backend.sessions.names import safe_filename
from backend.sessions.processed_cache import cached_file, cached_path
from backend.sessions.processing import Processed
from backend.sessions.reprocess import process_session, session_calibrations, session_skipped
from backend.sessions.store import SessionStore

__all__ = [
    "FORMATS",
    "TABLES",
    "SessionFile",
    "SessionDownload",
    "session_file",
    "session_download",
    "write_session_file",
    "make_session_file",
    "file_stem",
    "README",
    "readme",
    "json_clock",
    "frames_clock",
    "take_start_s",
    "markers_on_frames",
    "write_session_zip",
]

FORMATS = ("raw", "csv", "bvh", "json", "zip")
#: formats of this round's rig and biomechanics exports (docs/api.md)
FORMATS += ("glb", "c3d", "opensim")
TABLES = ("frames", "samples")

README = """imucap session export
- *.imucraw: the raw packets as received (format in docs/api.md; replay with imucap)
- *.json: metadata (name, times, nodes, rates, software, fusion settings, markers: t_s s from the
  start and label), the calibration in force (the default) and each actor's own ("calibration_actors",
  by gateway id)
- *.csv: one row per frame at the nodes' rate: t (s from the first frame), t_gateway (s, the gateway
  clock), root position (m, world ENU, z up), per segment q_world_segment (wxyz, world ENU) and its
  proximal joint (m), joint angles (rad; docs/joint_angles.md); with markers, a "marker" column
  holding each marker's label on the frame nearest its time
- *_samples.csv: every node sample as received, in SI units (rad/s, m/s^2, uT), gateway clock (s)
- *.bvh: the skeleton's motion (Y up, X the actor's left, Z forward), opens in Blender
  (File > Import > Motion Capture); its names, rest pose, units and rate are below
- *.glb, *.c3d, *_imu.sto and *_angles.mot: see "Rig and biomechanics files" below
- with several suits (actors) in the session: one *_actor<gateway id>.csv and .bvh per actor
- timecode: the json's "timecode" (the take's wall-clock start, ISO 8601, and its time-of-day
  timecode HH:MM:SS:FF at the take's rate, local time, non-drop), the csv's t_unix_s and timecode
  columns, the glb's asset extras, the c3d's TIMECODE group; a BVH has no place for it (its
  first frame is the take's start below)
"""


def readme(
    ps: list[Processed], bvh: BvhOptions | None = None, markers=(), duration_s=None, meta: dict | None = None
) -> str:
    """The zip's README: the files, the take's start, the frames of each actor, the BVH's options,
    the markers, units, and what was skipped."""
    from backend.export.bvh_rig import frame_times

    bvh = bvh or BvhOptions()
    lines = [README + RIG_README]
    clock = json_clock(meta or {})
    if clock is None:
        lines.append("Start: unknown (the session has no wall-clock start)")
    else:
        lines.append(
            f"Start (first frame of the csv and bvh): {clock.iso()} = timecode {clock.timecode()} "
            f"at {clock.fps} fps"
        )
    lines.append("Frames (csv and bvh from the recording's start; glb, c3d, sto, mot every processed frame):")
    for p in ps:
        n = len(frame_times(len(p.t), p.rate_hz, duration_s, None))
        fps = p.rate_hz if bvh.fps is None else bvh.fps
        n_bvh = len(frame_times(len(p.t), p.rate_hz, duration_s, bvh.fps))
        lead = take_start_s(p, duration_s)
        lines.append(
            f"- actor {p.actor}: csv {n} frames at {p.rate_hz:g} Hz ({n / p.rate_hz:.2f} s); "
            f"bvh {n_bvh} frames at {fps:g} fps; glb, c3d, sto, mot {len(p.t)} frames at {p.rate_hz:g} Hz, "
            f"from {lead:.3f} s before the recording's start (add it to a csv time or marker)"
        )
    fps = "the take's rate" if bvh.fps is None else f"{bvh.fps} fps"
    lines.append(
        f"BVH: joint names {bvh.names}, rest pose {bvh.rest}, offsets and root position in {bvh.units}, "
        f"{fps}, extra joints: {', '.join(bvh.extra) or 'none'}"
    )
    lines.append("Markers (s from the start; also in the json and the csv's marker column):")
    lines += [f"- {float(m['t_s']):.3f} s: {m.get('label') or 'marker'}" for m in markers or []] or ["- none"]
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


def json_clock(meta: dict) -> TakeClock | None:
    """The take's clock from its metadata alone (time 0: the take's start, the first frame of its
    csv and bvh) at the fastest node's rate (the frames' rate of a single suit); None without a
    start or rates."""
    rates = [float(n["rate_hz"]) for n in meta.get("nodes") or [] if isinstance(n, dict) and n.get("rate_hz")]
    return take_clock(meta, max(rates)) if rates else None


def frames_clock(meta: dict, p: Processed) -> TakeClock | None:
    """The wall clock of the processed frames ``p`` (time 0: ``p.t`` = 0), whose exported first
    frame (:func:`~backend.export.bvh_rig.frame_times`) is the recording's start."""
    if not len(p.t):
        return None
    return take_clock(meta, p.rate_hz, first_frame_s=take_start_s(p, meta.get("duration_s")))


def take_start_s(p: Processed, duration_s: float | None) -> float:
    """The recording's start on the processed frames' time (s, ``p.t``): the csv's and bvh's
    first frame (:func:`~backend.export.bvh_rig.frame_times`; ``duration_s``: the session's),
    where the markers' ``t_s`` is 0; the frames before it are the samples of the first
    datagrams, measured before it."""
    from backend.export.bvh_rig import frame_times

    if not len(p.t):
        return 0.0
    first = frame_times(len(p.t), p.rate_hz, duration_s, None)[0]
    return float(p.t[min(len(p.t) - 1, int(round(first * p.rate_hz)))])


def markers_on_frames(markers, start_s: float) -> list[dict]:
    """The session's markers (``t_s``: s from the recording's start) on the processed frames' time
    (``t_s + start_s``, :func:`take_start_s`), for the files that hold every processed frame
    (glb, c3d); a marker without a numeric time is kept as it is (those files leave it out)."""
    out = []
    for m in markers or []:
        try:
            out.append({**m, "t_s": float(m["t_s"]) + start_s})
        except (KeyError, TypeError, ValueError):
            out.append(m)
    return out


def _json_meta(store: SessionStore, sid: str, meta: dict, skipped: dict | None = None) -> str:
    default, own = session_calibrations(store, sid)
    clock = json_clock(meta)
    d = {
        "session": meta,
        "timecode": None if clock is None else clock.to_dict(meta.get("duration_s")),
        "skipped": skipped or {},
        "calibration": None if default is None else default.to_dict(),
        "calibration_actors": {str(a): c.to_dict() for a, c in sorted(own.items())},
    }
    return json_text(d, indent=1, what=f"the JSON export of session {sid}")


def session_file(
    store: SessionStore,
    sid: str,
    meta: dict,
    fmt: str,
    *,
    table: str = "frames",
    actor: int | None = None,
    bvh: BvhOptions | None = None,
) -> SessionFile:
    """:func:`make_session_file`, with the processed formats (everything but raw and json) read
    from the session's cache when its inputs have not changed since they were made
    (:mod:`backend.sessions.processed_cache`); the json export caches only what the raw file
    left out (its ``skipped`` counts), so its metadata is always the current one."""
    if fmt == "json":

        def produce_skipped() -> tuple[bytes, dict]:
            return json.dumps(session_skipped(store, sid)).encode(), {}

        skipped = json.loads(cached_file(store.folder(sid), {"format": "skipped"}, produce_skipped)[0])
        return SessionFile(
            _json_meta(store, sid, meta, skipped).encode(), f"{file_stem(meta)}.json", "application/json"
        )
    if fmt == "raw" or fmt not in FORMATS or table not in TABLES:
        return make_session_file(store, sid, meta, fmt, table=table, actor=actor, bvh=bvh)
    d = session_download(store, sid, meta, fmt, table=table, actor=actor, bvh=bvh)
    return SessionFile(d.path.read_bytes() if d.data is None else d.data, d.filename, d.media_type)


@dataclass(frozen=True)
class SessionDownload:
    """One downloadable file, on disk (``path``: the raw file or the cached one) or, for the small
    ones or when the cache cannot be written, in memory (``data``)."""

    path: Path | None
    data: bytes | None
    filename: str
    media_type: str


def session_download(
    store: SessionStore,
    sid: str,
    meta: dict,
    fmt: str,
    *,
    table: str = "frames",
    actor: int | None = None,
    bvh: BvhOptions | None = None,
) -> SessionDownload:
    """What :func:`session_file` gives, as a file to stream: the raw file itself, a processed
    format from the session's cache (made there first, written a block at a time, when missing);
    the json (and what cannot be cached) in memory. Raises what :func:`make_session_file` raises."""
    if fmt == "raw" and store.raw_path(sid).is_file():
        return SessionDownload(
            store.raw_path(sid), None, f"{file_stem(meta)}.imucraw", "application/octet-stream"
        )
    if fmt in ("raw", "json") or fmt not in FORMATS or table not in TABLES:
        f = session_file(store, sid, meta, fmt, table=table, actor=actor, bvh=bvh)
        return SessionDownload(None, f.data, f.filename, f.media_type)
    what = {
        "format": fmt,
        "table": table if fmt == "csv" else None,
        "actor": actor,
        "method": meta.get("fusion", {}).get("method"),
        "bvh": dataclasses.asdict(bvh or BvhOptions()) if fmt in ("bvh", "zip") else None,
    }

    def write(out: BinaryIO) -> dict:
        filename, media = write_session_file(store, sid, meta, fmt, out, table=table, actor=actor, bvh=bvh)
        return {"filename": filename, "media": media}

    path, info = cached_path(store.folder(sid), what, write)
    if path is None:
        f = make_session_file(store, sid, meta, fmt, table=table, actor=actor, bvh=bvh)
        return SessionDownload(None, f.data, f.filename, f.media_type)
    return SessionDownload(path, None, info["filename"], info["media"])


def write_session_file(
    store: SessionStore,
    sid: str,
    meta: dict,
    fmt: str,
    out: BinaryIO,
    *,
    table: str = "frames",
    actor: int | None = None,
    bvh: BvhOptions | None = None,
) -> tuple[str, str]:
    """:func:`make_session_file` written to the binary stream ``out`` (the csv and bvh tables a
    block of rows at a time, the rig files from blocks of frames, the zip member by member:
    :func:`write_session_zip`); returns ``(file name, media type)``."""
    if fmt == "zip" and table in TABLES:
        write_session_zip(store, sid, meta, out, actor=actor, bvh=bvh)
        return f"{file_stem(meta)}.zip", "application/zip"
    if fmt in RIG_FORMATS and table in TABLES:  # written from blocks of frames, without joints
        from backend.export.c3d import write_c3d
        from backend.export.gltf import write_glb

        p = process_session(store, sid, meta, actor, joints=False)[0]
        clock = frames_clock(meta, p)
        on_frames = markers_on_frames(meta.get("markers") or [], take_start_s(p, meta.get("duration_s")))
        if fmt == "opensim":
            write_opensim_zip(out, p, _actor_stem(file_stem(meta), p), created=meta.get("created"))
            return f"{_actor_stem(file_stem(meta), p)}_opensim.zip", "application/zip"
        if fmt == "glb":
            write_glb(out, p, clock=clock, markers=on_frames)
            return f"{_actor_stem(file_stem(meta), p)}.glb", "model/gltf-binary"
        write_c3d(out, p, on_frames, clock=clock)
        return f"{_actor_stem(file_stem(meta), p)}.c3d", "application/octet-stream"
    if fmt not in ("csv", "bvh") or table not in TABLES:
        f = make_session_file(store, sid, meta, fmt, table=table, actor=actor, bvh=bvh)
        out.write(f.data)
        return f.filename, f.media_type
    from backend.export.bvh import write_bvh
    from backend.export.csv_export import write_frames_csv, write_samples_csv

    p = process_session(store, sid, meta, actor, joints=False)[0]  # the frames a block at a time
    stem = file_stem(meta)
    with WriteBehind(out) as w:  # a block is written while the next is made
        if fmt == "bvh":
            write_bvh(p, w, bvh, duration_s=meta.get("duration_s"))
            return f"{_actor_stem(stem, p)}.bvh", "text/plain"
        if table == "samples":
            write_samples_csv(w, p)
            return f"{stem}_samples.csv", "text/csv"
        clock = frames_clock(meta, p)
        write_frames_csv(w, p, meta.get("markers") or [], duration_s=meta.get("duration_s"), clock=clock)
        return f"{_actor_stem(stem, p)}.csv", "text/csv"


def make_session_file(
    store: SessionStore,
    sid: str,
    meta: dict,
    fmt: str,
    *,
    table: str = "frames",
    actor: int | None = None,
    bvh: BvhOptions | None = None,
) -> SessionFile:
    """Session ``sid`` (its ``meta``, with ``size_bytes``) as ``fmt`` (:data:`FORMATS`), made now.

    ``table`` (csv): ``frames`` or ``samples``; ``actor``: bvh and the csv frames, which actor
    (gateway id; None: the lowest); ``bvh``: the BVH's names, rest pose, units, rate and extra
    joints (also those of the zip's BVH files). Raises ValueError for an unknown format or table, and what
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
    buf = io.BytesIO()
    filename, media = write_session_file(store, sid, meta, fmt, buf, table=table, actor=actor, bvh=bvh)
    return SessionFile(buf.getvalue(), filename, media)


def write_session_zip(
    store: SessionStore,
    sid: str,
    meta: dict,
    out: BinaryIO,
    *,
    actor: int | None = None,
    bvh: BvhOptions | None = None,
) -> None:
    """The zip of every file of session ``sid`` written to the seekable binary stream ``out``,
    one member after the other (:class:`~backend.export.session_zip.SessionZip`): the raw file
    copied, the tables written a block of rows at a time from the take processed without joints
    (the same bytes as processed whole), the rig files of each actor from its frames with joints,
    made one actor at a time. Raises what :func:`make_session_file` raises."""
    from backend.export.bvh import write_bvh
    from backend.export.bvh_rig import frame_times, rig_bones
    from backend.export.csv_export import write_frames_csv, write_samples_csv

    stem = file_stem(meta)
    ps = process_session(store, sid, meta, actor, every_actor=True, joints=False)
    p = ps[0]
    markers = meta.get("markers") or []
    duration = meta.get("duration_s")
    opts = bvh or BvhOptions()
    labels = sum(len(str(m.get("label") or "marker")) + 3 for m in markers)
    with SessionZip(out, stem, meta.get("created")) as z:
        z.copy(f"{stem}.imucraw", store.raw_path(sid))
        z.put(f"{stem}.json", _json_meta(store, sid, meta, p.skipped))
        samples = sum(len(ns.t) for ns in p.nodes)
        with z.member(f"{stem}_samples.csv", table_bytes(samples, 15)) as f:
            write_samples_csv(f, p)
        for pa in ps:
            clock = frames_clock(meta, pa)
            columns = 7 * len(pa.segments) + 3 * len(pa.angle_names) + 7
            with z.member(f"{_actor_stem(stem, pa)}.csv", table_bytes(len(pa.t), columns) + labels) as f:
                write_frames_csv(f, pa, markers, duration_s=duration, clock=clock)
            bones = rig_bones(pa.segments, pa.parents, pa.p_parent_joint, pa.p_segment_end, opts)
            n = len(frame_times(len(pa.t), pa.rate_hz, duration, opts.fps))
            with z.member(
                f"{_actor_stem(stem, pa)}.bvh", table_bytes(n, 3 + 3 * len(bones)) + (1 << 20)
            ) as f:
                write_bvh(pa, f, bvh, duration_s=duration)
            on_frames = markers_on_frames(markers, take_start_s(pa, duration))
            for name, write, size in rig_entries(pa, _actor_stem(stem, pa), on_frames, clock=clock):
                with z.member(name, size) as f:
                    write(f)
        z.put("README.txt", readme(ps, opts, markers, duration, meta))
