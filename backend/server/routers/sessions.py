"""Sessions: create (start a recording), stop, list, get, delete, download, reprocess, play back."""

from __future__ import annotations

import io
import json
import os
import shutil
import unicodedata
import zipfile
from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Response
from pydantic import BaseModel, Field

from backend.server.deps import Ctx
from backend.sessions.calibrations import write_calibrations
from backend.sessions.names import safe_filename
from backend.sessions.store import RAW_NAME, SessionNotFound

router = APIRouter(prefix="/api", tags=["sessions"])

FORMATS = ("raw", "csv", "bvh", "json", "zip")


class SessionCreate(BaseModel):
    kind: Literal["recording"] = Field(
        "recording",
        description="only recordings are created here; calibration sessions come from /api/calibration/start",
    )
    name: str = Field(..., max_length=1000, description="any text; never used as a file name")


class Reprocess(BaseModel):
    method: str = Field("imucap", description="orientation method")
    name: str | None = Field(None, max_length=1000)
    calibration_session: str | None = Field(
        None, description="take the calibration of this calibration session (for the actor it calibrated)"
    )


class Marker(BaseModel):
    label: str = Field("", max_length=200)
    t_s: float | None = Field(None, ge=0.0, description="s from the start; default: now (while recording)")


class PlaybackStart(BaseModel):
    speed: float = Field(1.0, ge=0.25, le=4.0)
    position_s: float = Field(0.0, ge=0.0)
    loop: bool = False


def _meta(ctx, sid: str) -> dict:
    try:
        meta = ctx.store.get(sid)
    except (SessionNotFound, FileNotFoundError):
        raise HTTPException(404, f"no session {sid!r}; GET /api/sessions lists them") from None
    meta["size_bytes"] = ctx.store.size(sid)
    if ctx.capture.session_id == sid and ctx.capture.recorder is not None:
        meta["duration_s"] = ctx.capture.recorder.duration_s
        meta["packets"] = ctx.capture.recorder.packets
    return meta


def _calibrations(ctx, sid: str) -> tuple:
    """``(default or None, {gateway id: own calibration})`` saved with session ``sid``; an
    unreadable one is a 409 that names the file."""
    from backend.sessions.calibrations import read_calibrations

    try:
        return read_calibrations(ctx.store.folder(sid))
    except ValueError as exc:
        raise HTTPException(
            409, f"{exc}: fix or delete the file, or reprocess the session with another calibration"
        ) from None


@router.post("/sessions", status_code=201)
async def create_session(body: SessionCreate, ctx: Ctx) -> dict:
    return await start_capture(ctx, "recording", body.name)


async def start_capture(ctx, kind: str, name: str, extra: dict | None = None) -> dict:
    """``ctx.capture.start`` with its refusals as HTTP errors: 409 busy, 422 bad name, 507 the
    folder cannot be written (also used by the calibration router)."""
    from backend.sessions.manager import CaptureBusy
    from backend.sessions.recorder import RecorderError

    try:
        return await ctx.capture.start(kind, name, extra)
    except CaptureBusy as exc:
        raise HTTPException(409, str(exc)) from None
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    except RecorderError as exc:
        raise HTTPException(507, f"cannot record: {exc.strerror or exc}") from None


@router.post("/sessions/{sid}/stop")
async def stop_session(sid: str, ctx: Ctx) -> dict:
    from backend.sessions.recorder import RecorderError

    meta = _meta(ctx, sid)
    if ctx.capture.session_id != sid:
        raise HTTPException(409, f"session {sid} is not running (state {meta['state']})")
    try:
        return await ctx.capture.stop(sid)
    except RecorderError as exc:
        raise HTTPException(507, exc.strerror or str(exc)) from None


@router.get("/sessions")
def list_sessions(ctx: Ctx) -> list[dict]:
    return ctx.store.list()


@router.get("/sessions/{sid}")
def get_session(sid: str, ctx: Ctx) -> dict:
    return _meta(ctx, sid)


@router.delete("/sessions/{sid}", status_code=204)
async def delete_session(sid: str, ctx: Ctx) -> Response:
    _meta(ctx, sid)
    if ctx.capture.session_id == sid:
        raise HTTPException(409, "this session is running: stop it before deleting it")
    if ctx.playback is not None and ctx.playback.session_id == sid:
        await ctx.playback.stop()
        ctx.playback = None
    ctx.store.delete(sid)
    return Response(status_code=204)


def _filter_state(ctx, sid: str) -> dict | None:
    """The live filters' state saved when the session started (None if absent or unreadable)."""
    import numpy as np

    p = ctx.store.folder(sid) / "filter_state.npz"
    if not p.is_file():
        return None
    try:
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None


def _checkpoints(ctx, sid: str) -> list:
    """``[(position_s, filter state)]`` saved while recording (position: s from the start)."""
    import numpy as np

    d = ctx.store.folder(sid) / "checkpoints"
    out = []
    for f in sorted(d.glob("*.npz")) if d.is_dir() else []:
        try:
            with np.load(f) as z:
                st = {k: z[k] for k in z.files}
            out.append((float(st.pop("position_s")), st))
        except (OSError, ValueError, KeyError):
            continue
    return out


def _processed(ctx, sid: str, meta: dict, actor: int | None, *, every_actor: bool = False) -> list:
    """The session processed for ``actor`` (None: its first), or for every actor, first first."""
    from backend.sessions.processing import UnknownActor, process_nodes, read_samples

    raw = ctx.store.raw_path(sid)
    if not raw.is_file():
        raise HTTPException(409, "this session has no raw data")
    fusion = meta.get("fusion", {})
    default, own = _calibrations(ctx, sid)
    settings = {
        "method": fusion.get("method", "imucap"),
        "calibration": default,
        "actor_calibrations": own,
        "height_m": float(fusion.get("height_m", 1.75)),
        "filter_state": _filter_state(ctx, sid),
    }
    nodes, _ = read_samples(raw)
    try:
        first = process_nodes(nodes, actor=actor, **settings)
        others = (
            [process_nodes(nodes, actor=a, **settings) for a in first.actors if a != first.actor]
            if every_actor
            else []
        )
    except UnknownActor as exc:
        raise HTTPException(404, str(exc)) from None
    except ValueError as exc:
        raise HTTPException(409, f"nothing to export: {exc}") from None
    return [first, *others]


def _actor_stem(stem: str, p) -> str:
    """File names of one actor's frames: ``<stem>_actor<id>`` when the session has several."""
    return f"{stem}_actor{p.actor}" if len(p.actors) > 1 else stem


def _download(data: bytes | str, filename: str, media: str) -> Response:
    body = data.encode() if isinstance(data, str) else data
    return Response(
        body, media_type=media, headers={"Content-Disposition": f'attachment; filename="{filename}"'}
    )


@router.get("/sessions/{sid}/download/{fmt}")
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
    if ctx.capture.session_id == sid:
        raise HTTPException(409, "the session is still recording: stop it first")
    stem = safe_filename(meta["name"]) + "_" + sid
    if fmt == "raw":
        return _download(ctx.store.raw_path(sid).read_bytes(), f"{stem}.imucraw", "application/octet-stream")
    if fmt == "json":
        return _download(_json_meta(ctx, sid, meta), f"{stem}.json", "application/json")
    from backend.export.bvh import bvh_text
    from backend.export.csv_export import frames_csv, samples_csv

    ps = _processed(ctx, sid, meta, actor, every_actor=fmt == "zip")
    p = ps[0]
    if fmt == "csv":
        if table == "samples":
            return _download(samples_csv(p), f"{stem}_samples.csv", "text/csv")
        return _download(frames_csv(p), f"{_actor_stem(stem, p)}.csv", "text/csv")
    if fmt == "bvh":
        return _download(bvh_text(p), f"{_actor_stem(stem, p)}.bvh", "text/plain")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(f"{stem}/{stem}.imucraw", ctx.store.raw_path(sid).read_bytes())
        z.writestr(f"{stem}/{stem}.json", _json_meta(ctx, sid, meta))
        z.writestr(f"{stem}/{stem}_samples.csv", samples_csv(p))
        for pa in ps:
            z.writestr(f"{stem}/{_actor_stem(stem, pa)}.csv", frames_csv(pa))
            z.writestr(f"{stem}/{_actor_stem(stem, pa)}.bvh", bvh_text(pa))
        z.writestr(f"{stem}/README.txt", _README)
    return _download(buf.getvalue(), f"{stem}.zip", "application/zip")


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


def _json_meta(ctx, sid: str, meta: dict) -> str:
    default, own = _calibrations(ctx, sid)
    d = {
        "session": meta,
        "calibration": None if default is None else default.to_dict(),
        "calibration_actors": {str(a): c.to_dict() for a, c in sorted(own.items())},
    }
    return json.dumps(d, indent=1)


@router.post("/sessions/{sid}/markers", status_code=201)
async def add_marker(sid: str, body: Marker, ctx: Ctx) -> dict:
    """A marker in the session (``t_s`` s from its start; while recording, default now)."""
    meta = _meta(ctx, sid)
    t = body.t_s
    if t is None:
        if ctx.capture.session_id != sid:
            raise HTTPException(422, "give t_s (s from the start): the session is not recording")
        t = ctx.capture.recorder.duration_s
    if any(unicodedata.category(c).startswith("C") for c in body.label):
        raise HTTPException(422, "the label contains control characters")
    marker = {"t_s": round(float(t), 3), "label": body.label.strip()}
    markers = sorted([*meta.get("markers", []), marker], key=lambda m: m["t_s"])
    ctx.store.update(sid, markers=markers)
    return marker


@router.get("/sessions/{sid}/joint_angles")
def session_joint_angles(
    sid: str,
    ctx: Ctx,
    max_points: int = Query(2000, ge=10, le=100_000),
    actor: int | None = Query(None, description="which actor (gateway id); default the lowest"),
) -> dict:
    """Joint angles of one actor over time (rad) for plots, decimated to at most ``max_points`` frames."""
    meta = _meta(ctx, sid)
    if ctx.capture.session_id == sid:
        raise HTTPException(409, "the session is still recording: stop it first")
    p = _processed(ctx, sid, meta, actor)[0]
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


@router.post("/sessions/{sid}/reprocess", status_code=201)
def reprocess(sid: str, body: Reprocess, ctx: Ctx) -> dict:
    """A new derived session: the same raw data with another method and/or calibration. The original is untouched."""
    from fusion.orientation import METHODS

    meta = _meta(ctx, sid)
    if body.method not in METHODS:
        raise HTTPException(422, f"unknown method {body.method!r}; choose one of {', '.join(METHODS)}")
    if ctx.capture.session_id == sid:
        raise HTTPException(409, "the session is still recording: stop it first")
    cal_src = sid
    default, own = _calibrations(ctx, sid)
    if body.calibration_session is not None:
        cmeta = _meta(ctx, body.calibration_session)
        result, _ = _calibrations(ctx, body.calibration_session)
        if result is None:
            raise HTTPException(
                409,
                f"session {body.calibration_session} holds no calibration "
                f"(kind {cmeta['kind']}); accept a calibration first",
            )
        cal_src = body.calibration_session
        # the result is the calibrated actor's own (a calibration session from before calibrations
        # were per actor names none: the default); the default too if the session has none, as accept
        if cmeta.get("actor") is not None:
            own[int(cmeta["actor"])] = result
        if cmeta.get("actor") is None or default is None:
            default = result
    fusion = {**meta.get("fusion", {}), "method": body.method}
    new = ctx.store.create(
        "derived",
        body.name or f"{meta['name']} ({body.method})",
        parent=sid,
        nodes=meta.get("nodes", []),
        fusion=fusion,
        duration_s=meta.get("duration_s"),
        calibration_from=cal_src,
        started=meta.get("started"),
        stopped=meta.get("stopped"),
        calibration_in_force=default is not None,
        calibration_actors=sorted(own),
    )
    dst = ctx.store.folder(new["id"])
    src_raw = ctx.store.raw_path(sid)
    try:
        os.link(src_raw, dst / RAW_NAME)
    except OSError:
        shutil.copyfile(src_raw, dst / RAW_NAME)
    write_calibrations(dst, default, own)
    ctx.store.refresh_index(new["id"])
    return _meta(ctx, new["id"])


@router.post("/sessions/{sid}/playback")
async def start_playback(sid: str, body: PlaybackStart, ctx: Ctx) -> dict:
    from backend.sessions.playback import Playback

    meta = _meta(ctx, sid)
    if ctx.capture.session_id == sid:
        raise HTTPException(409, "the session is still recording: stop it first")
    raw = ctx.store.raw_path(sid)
    if not raw.is_file():
        raise HTTPException(409, "this session has no raw data to play")
    if ctx.playback is not None:
        await ctx.playback.stop()
        ctx.playback = None
    fusion = meta.get("fusion", {})
    filter_state = _filter_state(ctx, sid)
    default, own = _calibrations(ctx, sid)
    try:
        pb = Playback(
            ctx.poses,
            sid,
            raw,
            method=fusion.get("method", "imucap"),
            calibration=default,
            actor_calibrations=own,
            height_m=float(fusion.get("height_m", 1.75)),
            speed=body.speed,
            position_s=body.position_s,
            loop=body.loop,
            filter_state=filter_state,
            checkpoints=_checkpoints(ctx, sid),
        )
    except ValueError as exc:
        raise HTTPException(409, str(exc)) from None
    await pb.start()
    ctx.playback = pb
    return pb.status()
