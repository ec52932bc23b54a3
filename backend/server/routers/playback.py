"""The running playback: state, speed / seek / pause, stop."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import Field

from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.live import PlaybackStatus
from backend.server.schemas.requests import RequestBody
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.errors import Conflict

router = APIRouter(prefix="/api/playback", tags=["playback"], route_class=StrictJsonRoute)


class PlaybackChange(RequestBody):
    speed: float | None = Field(None, ge=0.25, le=4.0)
    position_s: float | None = Field(None, ge=0.0, description="seek to this position, s")
    paused: bool | None = None


@router.get("", response_model=PlaybackStatus, **MODEL_ROUTE)
async def playback_state(ctx: Ctx) -> dict:
    return {"active": False} if ctx.playback is None else ctx.playback.status()


@router.patch("", response_model=PlaybackStatus, **MODEL_ROUTE)
async def change_playback(body: PlaybackChange, ctx: Ctx) -> dict:
    pb = ctx.playback
    if pb is None:
        raise Conflict("no playback is running: start one with POST /api/sessions/{id}/playback")
    if body.speed is not None:
        pb.set_speed(body.speed)
    if body.position_s is not None:
        await pb.seek_async(body.position_s)
    if body.paused is not None:
        pb.set_paused(body.paused)
    return pb.status()


@router.post("/stop", response_model=PlaybackStatus, **MODEL_ROUTE)
async def stop_playback(ctx: Ctx) -> dict:
    if ctx.playback is None:
        return {"active": False}
    pb, ctx.playback = ctx.playback, None
    await pb.stop()
    return {**pb.status(), "active": False}
