"""Sessions: create (start a recording), stop, list, get, edit (rename, markers), trim, delete,
download, reprocess, play back."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Response
from fastapi.responses import FileResponse
from pydantic import Field

from backend.export.bvh_rig import BvhOptions
from backend.export.session_files import FORMATS, session_download
from backend.server.context import ServerContext
from backend.server.deps import Ctx
from backend.server.schemas.actors import Proportions
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.live import PlaybackStatus
from backend.server.schemas.requests import RequestBody
from backend.server.schemas.sessions import JointAngles, SessionMarker, SessionMeta
from backend.server.services.actors import bodies_from_request
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.errors import Conflict, Invalid, StorageError
from backend.sessions.replay import open_playback, playable_raw
from backend.sessions.reprocess import derive_session, process_session, with_method
from backend.sessions.store import SessionNotFound
from backend.sessions.takes import check_label, edit_take, trim_session

router = APIRouter(prefix="/api", tags=["sessions"], route_class=StrictJsonRoute)


class SessionCreate(RequestBody):
    kind: Literal["recording"] = Field(
        "recording",
        description="only recordings are created here; calibration sessions come from /api/calibration/start",
    )
    name: str = Field(..., max_length=1000, description="any text; never used as a file name")


class SessionImport(RequestBody):
    zip_base64: str = Field(
        ...,
        description="the recording as a zip (x-IMU3 device folders, per-node IMU CSV files, or a .imucraw), base64",
    )
    name: str | None = Field(None, max_length=1000, description="default: the zipped folder's name")
    format: Literal["ximu3-csv", "imu-csv", "raw"] | None = Field(None, description="default: detected")


class Reprocess(RequestBody):
    method: str = Field(
        "imucap", description="orientation method (offline: imucap HD, the whole take smoothed)"
    )
    name: str | None = Field(None, max_length=1000)
    calibration_session: str | None = Field(
        None, description="take the calibration of this calibration session (for the actor it calibrated)"
    )
    proportions: dict[str, Proportions] | None = Field(
        None, description="gateway id -> new proportions of that actor (the others keep those recorded)"
    )


class Marker(RequestBody):
    label: str = Field("", max_length=200)
    t_s: float | None = Field(None, ge=0.0, description="s from the start; default: now (while recording)")


class MarkerEdit(RequestBody):
    t_s: float = Field(..., ge=0.0, description="s from the start of the take")
    label: str = Field("", max_length=200)


class SessionEdit(RequestBody):
    name: str | None = Field(None, max_length=1000, description="the new name (default: kept)")
    markers: list[MarkerEdit] | None = Field(
        None,
        max_length=10_000,
        description="every marker of the take, replacing the ones it has (add, move, delete); default: kept",
    )


class Trim(RequestBody):
    start_s: float = Field(..., ge=0.0, description="take time the new session starts at, s")
    end_s: float = Field(..., gt=0.0, description="take time it ends at, s (after start_s)")
    name: str | None = Field(None, max_length=1000, description="default: the take's name and the span")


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


@router.post("/sessions/import", status_code=201, response_model=SessionMeta, **MODEL_ROUTE)
def import_session(body: SessionImport, ctx: Ctx) -> dict:
    """A new session from a recording made elsewhere (``docs/hardware.md``); 422 naming the file
    and line for bad input (no session is created then). Bodies are at most ``max_body_bytes``:
    import larger recordings with ``imucap import``."""
    import base64
    import binascii

    from backend.sessions.importers import ImportFailed
    from backend.sessions.importers.upload import import_zip

    ctx.store.check_writable()
    try:
        data = base64.b64decode(body.zip_base64, validate=True)
    except (binascii.Error, ValueError):
        raise Invalid("zip_base64 is not base64; send the zip's bytes base64-encoded") from None
    try:
        meta = import_zip(ctx.store, data, fmt=body.format, name=body.name)
    except ImportFailed as exc:
        raise Invalid(str(exc)) from None
    return _meta(ctx, meta["id"])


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
                "model/gltf-binary": {},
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
    names: Literal["imucap", "humanoid", "mixamo", "unreal"] = Query(
        "imucap", description="bvh (also in the zip): joint naming scheme"
    ),
    rest: Literal["npose", "tpose"] = Query("npose", description="bvh: rest pose"),
    units: Literal["m", "cm"] = Query("m", description="bvh: units of the offsets and the root position"),
    fps: int | None = Query(
        None,
        description="bvh: frames per second, 24, 25, 30, 50, 60, 100 or 120 (resampled); default the take's",
    ),
    extra: str = Query(
        "", max_length=100, description="bvh: coupled joints to add, any of neck,clavicle,toe"
    ),
    method: str | None = Query(
        None,
        max_length=40,
        description="orientation method to process with (default: the session's own); offline: imucap HD, "
        "the whole take smoothed",
    ),
) -> Response:
    """raw (re-playable ``imucap`` raw file), csv (frames or samples table), bvh, json (metadata), zip (all,
    with the frames and BVH of every actor); glb (glTF 2.0), c3d, opensim (a zip of the .sto and .mot)."""
    if fmt not in FORMATS:
        raise HTTPException(400, f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    try:
        bvh = BvhOptions(names=names, rest=rest, units=units, fps=fps, extra=BvhOptions.parse_extra(extra))
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    meta = with_method(_meta(ctx, sid), method)
    _not_recording(ctx, sid)
    d = session_download(ctx.store, sid, meta, fmt, table=table, actor=actor, bvh=bvh)
    if d.path is None:
        return _download(d.data, d.filename, d.media_type)
    # streamed from the file (the raw file, or the processed cache), its Content-Length known
    return FileResponse(
        d.path,
        media_type=d.media_type,
        headers={"Content-Disposition": f'attachment; filename="{d.filename}"'},
    )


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
    try:
        label = check_label(body.label)
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    marker = {"t_s": round(float(t), 3), "label": label}
    markers = sorted([*meta.get("markers", []), marker], key=lambda m: m["t_s"])
    ctx.store.update(sid, markers=markers)
    return marker


@router.patch("/sessions/{sid}", response_model=SessionMeta, **MODEL_ROUTE)
def edit_session(sid: str, body: SessionEdit, ctx: Ctx) -> dict:
    """Rename the take and/or replace its markers (the whole list: add, move, delete); 422 naming
    the field for a refused name or a marker outside the take."""
    meta = _meta(ctx, sid)
    _not_recording(ctx, sid)
    _no_storage_error(sid, meta)
    markers = None if body.markers is None else [m.model_dump() for m in body.markers]
    edit_take(ctx.store, sid, meta, name=body.name, markers=markers)
    return _meta(ctx, sid)


@router.post("/sessions/{sid}/trim", status_code=201, response_model=SessionMeta, **MODEL_ROUTE)
def trim(sid: str, body: Trim, ctx: Ctx) -> dict:
    """A new derived session holding the raw data between take times ``start_s`` and ``end_s``
    (its markers in the span shifted to its start). The original is untouched."""
    meta = _meta(ctx, sid)
    _not_recording(ctx, sid)
    new = trim_session(ctx.store, sid, meta, start_s=body.start_s, end_s=body.end_s, name=body.name)
    return _meta(ctx, new["id"])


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
    """A new derived session: the same raw data with another method, calibration and/or actors'
    proportions. The original is untouched."""
    meta = _meta(ctx, sid)
    new = derive_session(
        ctx.store,
        sid,
        meta,
        method=body.method,
        name=body.name,
        calibration_session=body.calibration_session,
        recording=ctx.capture.session_id == sid,
        proportions=bodies_from_request(body.proportions or {}, ("body", "proportions")),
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
