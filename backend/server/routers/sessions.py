"""Sessions: create (start a recording), stop, list, get, delete, download, reprocess, play back."""

from __future__ import annotations

import io
import json
import unicodedata
import zipfile
from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Response
from pydantic import Field

from backend.files import json_text
from backend.server.context import ServerContext
from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.live import PlaybackStatus
from backend.server.schemas.requests import RequestBody
from backend.server.schemas.sessions import JointAngles, SessionMarker, SessionMeta
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.errors import Conflict, Invalid, StorageError
from backend.sessions.names import safe_filename
from backend.sessions.processed_cache import cached_file
from backend.sessions.replay import open_playback, playable_raw
from backend.sessions.reprocess import derive_session, process_session, session_calibrations, session_skipped
from backend.sessions.store import SessionNotFound

router = APIRouter(prefix="/api", tags=["sessions"], route_class=StrictJsonRoute)

FORMATS = ("raw", "csv", "bvh", "json", "zip")


class SessionCreate(RequestBody):
    kind: Literal["recording"] = Field(
        "recording",
        description="only recordings are created here; calibration sessions come from /api/calibration/start",
    )
    name: str = Field(..., max_length=1000, description="any text; never used as a file name")


class Reprocess(RequestBody):
    method: str = Field("imucap", description="orientation method")
    name: str | None = Field(None, max_length=1000)
    calibration_session: str | None = Field(
        None, description="take the calibration of this calibration session (for the actor it calibrated)"
    )


class Marker(RequestBody):
    label: str = Field("", max_length=200)
    t_s: float | None = Field(None, ge=0.0, description="s from the start; default: now (while recording)")


class PlaybackStart(RequestBody):
    speed: float = Field(1.0, ge=0.25, le=4.0)
    position_s: float = Field(0.0, ge=0.0)
    loop: bool = False


def _meta(ctx: ServerContext, sid: str) -> dict:
    """Session ``sid``'s meta with ``size_bytes``, and the live duration and packets while it
    records; SessionNotFound (404) if there is none."""
    try:
        meta = ctx.store.get(sid)
    except FileNotFoundError:
        raise SessionNotFound(sid) from None
    meta["size_bytes"] = ctx.store.size(sid)
    if ctx.capture.session_id == sid and ctx.capture.recorder is not None:
        meta["duration_s"] = ctx.capture.recorder.duration_s
        meta["packets"] = ctx.capture.recorder.packets
    return meta


def _not_recording(ctx: ServerContext, sid: str) -> None:
    if ctx.capture.session_id == sid:
        raise Conflict("the session is still recording: stop it first")


def _no_storage_error(sid: str, meta: dict) -> None:
    """StorageError (507) with the reason if session ``sid`` stopped on a storage error: it
    takes no more changes (it can still be read, downloaded, played back, reprocessed, deleted)."""
    if meta.get("storage_error"):
        raise StorageError(
            None,
            f"session {sid} stopped on a storage error: {meta.get('error')}; it takes no more changes "
            "(download, play back, reprocess or delete it)",
        )


@router.post("/sessions", status_code=201, response_model=SessionMeta, **MODEL_ROUTE)
async def create_session(body: SessionCreate, ctx: Ctx) -> dict:
    return await ctx.capture.start("recording", body.name)


@router.post("/sessions/{sid}/stop", response_model=SessionMeta, **MODEL_ROUTE)
async def stop_session(sid: str, ctx: Ctx) -> dict:
    meta = _meta(ctx, sid)
    if ctx.capture.session_id != sid:
        _no_storage_error(sid, meta)
        raise Conflict(f"session {sid} is not running (state {meta['state']})")
    return await ctx.capture.stop(sid)


@router.get("/sessions", response_model=list[SessionMeta], **MODEL_ROUTE)
def list_sessions(ctx: Ctx) -> list[dict]:
    return ctx.store.list()


@router.get("/sessions/{sid}", response_model=SessionMeta, **MODEL_ROUTE)
def get_session(sid: str, ctx: Ctx) -> dict:
    return _meta(ctx, sid)


@router.delete("/sessions/{sid}", status_code=204, response_class=Response)
async def delete_session(sid: str, ctx: Ctx) -> Response:
    _meta(ctx, sid)
    if ctx.capture.session_id == sid:
        raise Conflict("this session is running: stop it before deleting it")
    if ctx.playback is not None and ctx.playback.session_id == sid:
        await ctx.playback.stop()
        ctx.playback = None
    ctx.store.delete(sid)
    return Response(status_code=204)


def _actor_stem(stem: str, p) -> str:
    """File names of one actor's frames: ``<stem>_actor<id>`` when the session has several."""
    return f"{stem}_actor{p.actor}" if len(p.actors) > 1 else stem


def _download(data: bytes | str, filename: str, media: str) -> Response:
    body = data.encode() if isinstance(data, str) else data
    return Response(
        body, media_type=media, headers={"Content-Disposition": f'attachment; filename="{filename}"'}
    )


@router.get(
    "/sessions/{sid}/download/{fmt}",
    response_class=Response,
    responses={
        200: {
            "description": "the file, as an attachment (``Content-Disposition`` names it)",
            "content": {
                "application/octet-stream": {},
                "text/csv": {},
                "text/plain": {},
                "application/json": {},
                "application/zip": {},
            },
        }
    },
)
def download(
    sid: str,
    fmt: str,
    ctx: Ctx,
    table: Literal["frames", "samples"] = Query("frames", description="csv only: which table"),
    actor: int | None = Query(
        None, description="bvh and the csv frames: which actor (its suit's gateway id); default the lowest"
    ),
) -> Response:
    """raw (re-playable ``imucap`` raw file), csv (frames or samples table), bvh, json (metadata), zip (all,
    with the frames and BVH of every actor)."""
    if fmt not in FORMATS:
        raise HTTPException(400, f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    meta = _meta(ctx, sid)
    _not_recording(ctx, sid)
    return _download(*session_file(ctx.store, sid, meta, fmt, table=table, actor=actor))


def session_file(
    store, sid: str, meta: dict, fmt: str, *, table: str = "frames", actor: int | None = None
) -> tuple[bytes, str, str]:
    """``(data, file name, media type)`` of session ``sid``'s download in format ``fmt`` (one of
    :data:`FORMATS`): what ``GET /api/sessions/{sid}/download/{fmt}`` answers. The processed
    formats (csv, bvh, zip) come from the session's cache when its inputs have not changed
    (:mod:`backend.sessions.processed_cache`)."""
    stem = safe_filename(meta["name"]) + "_" + sid
    if fmt == "raw":
        return store.raw_path(sid).read_bytes(), f"{stem}.imucraw", "application/octet-stream"
    if fmt == "json":  # the meta as it is now, what the raw file left out from the cache

        def produce_skipped() -> tuple[bytes, dict]:
            return json.dumps(session_skipped(store, sid)).encode(), {}

        skipped = json.loads(cached_file(store.folder(sid), {"format": "skipped"}, produce_skipped)[0])
        return _json_meta(store, sid, meta, skipped).encode(), f"{stem}.json", "application/json"
    what = {
        "format": fmt,
        "table": table if fmt == "csv" else None,
        "actor": actor,
        "method": meta.get("fusion", {}).get("method"),
    }

    def produce() -> tuple[bytes, dict]:
        data, filename, media = processed_file(store, sid, meta, fmt, table=table, actor=actor, stem=stem)
        return data, {"filename": filename, "media": media}

    data, info = cached_file(store.folder(sid), what, produce)
    return data, info["filename"], info["media"]


def processed_file(
    store, sid: str, meta: dict, fmt: str, *, table: str, actor: int | None, stem: str
) -> tuple[bytes, str, str]:
    """``(data, file name, media type)`` of a processed format (csv, bvh, zip), computed now."""
    from backend.export.bvh import bvh_text
    from backend.export.csv_export import frames_csv, samples_csv

    ps = process_session(store, sid, meta, actor, every_actor=fmt == "zip")
    p = ps[0]
    if fmt == "csv":
        if table == "samples":
            return samples_csv(p).encode(), f"{stem}_samples.csv", "text/csv"
        return frames_csv(p).encode(), f"{_actor_stem(stem, p)}.csv", "text/csv"
    if fmt == "bvh":
        return bvh_text(p).encode(), f"{_actor_stem(stem, p)}.bvh", "text/plain"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(f"{stem}/{stem}.imucraw", store.raw_path(sid).read_bytes())
        z.writestr(f"{stem}/{stem}.json", _json_meta(store, sid, meta, p.skipped))
        z.writestr(f"{stem}/{stem}_samples.csv", samples_csv(p))
        for pa in ps:
            z.writestr(f"{stem}/{_actor_stem(stem, pa)}.csv", frames_csv(pa))
            z.writestr(f"{stem}/{_actor_stem(stem, pa)}.bvh", bvh_text(pa))
        z.writestr(f"{stem}/README.txt", _readme(ps))
    return buf.getvalue(), f"{stem}.zip", "application/zip"


_README = """imucap session export
- *.imucraw: the raw packets as received (format in docs/api.md; replay with imucap)
- *.json: metadata (name, times, nodes, rates, software, fusion settings), the calibration in force
  (the default) and each actor's own ("calibration_actors", by gateway id)
- *.csv: one row per frame: t (s), root position (m, ENU z up), per segment q_world_segment (wxyz),
  joint angles (rad; docs/joint_angles.md)
- *_samples.csv: every node sample as received, in SI units (rad/s, m/s^2, uT)
- *.bvh: the skeleton's motion (Y up, metres), opens in Blender (File > Import > Motion Capture)
- with several suits (actors) in the session: one *_actor<gateway id>.csv and .bvh per actor
"""


def _readme(ps) -> str:
    """The zip's README: the files, the frames of each actor, units, and what was skipped."""
    lines = [_README, "Frames:"]
    lines += [
        f"- actor {p.actor}: {len(p.t)} frames at {p.rate_hz:g} Hz ({len(p.t) / p.rate_hz:.2f} s)" for p in ps
    ]
    skipped = {k: v for p in ps for k, v in p.skipped.items()}
    lines.append("Skipped (left out of the exports, the raw file keeps everything):")
    lines += [f"- {k}: {v}" for k, v in sorted(skipped.items())] or ["- nothing"]
    return "\n".join(lines) + "\n"


def _json_meta(store, sid: str, meta: dict, skipped: dict | None = None) -> str:
    default, own = session_calibrations(store, sid)
    d = {
        "session": meta,
        "skipped": skipped or {},
        "calibration": None if default is None else default.to_dict(),
        "calibration_actors": {str(a): c.to_dict() for a, c in sorted(own.items())},
    }
    return json_text(d, indent=1, what=f"the JSON export of session {sid}")


@router.post("/sessions/{sid}/markers", status_code=201, response_model=SessionMarker, **MODEL_ROUTE)
async def add_marker(sid: str, body: Marker, ctx: Ctx) -> dict:
    """A marker in the session (``t_s`` s from its start; while recording, default now)."""
    meta = _meta(ctx, sid)
    _no_storage_error(sid, meta)
    t = body.t_s
    if t is None:
        if ctx.capture.session_id != sid:
            raise Invalid("give t_s (s from the start): the session is not recording")
        t = ctx.capture.recorder.duration_s
    if any(unicodedata.category(c).startswith("C") for c in body.label):
        raise Invalid("the label contains control characters")
    marker = {"t_s": round(float(t), 3), "label": body.label.strip()}
    markers = sorted([*meta.get("markers", []), marker], key=lambda m: m["t_s"])
    ctx.store.update(sid, markers=markers)
    return marker


@router.get("/sessions/{sid}/joint_angles", response_model=JointAngles, **MODEL_ROUTE)
def session_joint_angles(
    sid: str,
    ctx: Ctx,
    max_points: int = Query(2000, ge=10, le=100_000),
    actor: int | None = Query(None, description="which actor (gateway id); default the lowest"),
) -> dict:
    """Joint angles of one actor over time (rad) for plots, decimated to at most ``max_points`` frames."""
    meta = _meta(ctx, sid)
    _not_recording(ctx, sid)
    p = process_session(ctx.store, sid, meta, actor)[0]
    step = max(1, -(-len(p.t) // max_points))
    return {
        "actor": p.actor,
        "actors": list(p.actors),
        "t": [round(float(x), 4) for x in p.t[::step]],
        "rate_hz": p.rate_hz / step,
        "joints": {
            j: {n: [round(float(x), 5) for x in a[::step, k]] for k, n in enumerate(p.angle_names[j])}
            for j, a in p.angles.items()
        },
        "markers": meta.get("markers", []),
    }


@router.post("/sessions/{sid}/reprocess", status_code=201, response_model=SessionMeta, **MODEL_ROUTE)
def reprocess(sid: str, body: Reprocess, ctx: Ctx) -> dict:
    """A new derived session: the same raw data with another method and/or calibration. The original is untouched."""
    meta = _meta(ctx, sid)
    new = derive_session(
        ctx.store,
        sid,
        meta,
        method=body.method,
        name=body.name,
        calibration_session=body.calibration_session,
        recording=ctx.capture.session_id == sid,
    )
    return _meta(ctx, new["id"])


@router.post("/sessions/{sid}/playback", response_model=PlaybackStatus, **MODEL_ROUTE)
async def start_playback(sid: str, body: PlaybackStart, ctx: Ctx) -> dict:
    meta = _meta(ctx, sid)
    _not_recording(ctx, sid)
    raw = playable_raw(ctx.store, sid)
    if ctx.playback is not None:
        await ctx.playback.stop()
        ctx.playback = None
    pb = open_playback(
        ctx.poses, ctx.store, sid, meta, raw, speed=body.speed, position_s=body.position_s, loop=body.loop
    )
    await pb.start()
    ctx.playback = pb
    return pb.status()
