"""The calibration wizard's steps (server side: capture windows, progress, checks, result).

Refusals come back as 409 with ``detail`` = an instruction a person can follow
(``{"message", "step", "node"}`` for refused calibration input; :mod:`backend.server.errors`).
"""

from __future__ import annotations

import asyncio
import time
from typing import Literal

from fastapi import APIRouter, HTTPException
from pydantic import Field

from backend.live.wizard import STEPS
from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.calibration import (
    AcceptedCalibration,
    ComputedCalibration,
    ResetResult,
    StepStatus,
    WizardStatus,
)
from backend.server.schemas.live import CalibrationSummary
from backend.server.schemas.requests import RequestBody
from backend.server.services.calibration import calibration_summary
from backend.server.services.demo_steps import back_to_motion, stand_in_npose, start_step
from backend.server.services.resets import run_reset
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.calibrations import json_ready, save_accepted_calibration
from backend.sessions.errors import Conflict, NotFound

#: how long a step asked for before the suit's first samples since the start waits for them, s
FIRST_SAMPLES_WAIT_S = 2.0

router = APIRouter(prefix="/api/calibration", tags=["calibration"], route_class=StrictJsonRoute)


class CalibrationStart(RequestBody):
    name: str = Field("calibration", max_length=1000)
    facing_deg: float | None = Field(
        None,
        ge=-360,
        le=360,
        description="direction the actor faces (heading of forward, ENU, deg), if known",
    )
    actor: int | None = Field(
        None,
        ge=0,
        le=65535,
        description="the actor to calibrate (its suit's gateway id); default the first suit that sends",
    )


class ResetRequest(RequestBody):
    kind: Literal["heading", "full", "mounting"] = Field(
        description="heading: re-zero yaw, standing facing forward; full: also re-level, standing in the "
        "N-pose; mounting: each node's mounting from standing, then one squat (and a bend)"
    )
    actor: int | None = Field(
        None, ge=0, le=65535, description="the actor to reset (its suit's gateway id); default the first suit"
    )
    duration_s: float | None = Field(
        None,
        ge=0.2,
        le=20,
        description="capture, s (default 0.5 for heading and full, 3.5 for mounting: 0.5 standing, then the squat)",
    )
    facing_deg: float | None = Field(
        None,
        ge=-360,
        le=360,
        description="the forward direction (heading, ENU, deg); default the one the calibration was made with",
    )


class StepRequest(RequestBody):
    duration_s: float | None = Field(None, ge=0.5, le=120)


@router.get("", response_model=WizardStatus, **MODEL_ROUTE)
async def calibration_state(ctx: Ctx) -> dict:
    ctx.wizard.set_configs(ctx.ingest.configs())
    return ctx.wizard.status()


@router.post("/start", status_code=201, response_model=WizardStatus, **MODEL_ROUTE)
async def start(body: CalibrationStart, ctx: Ctx) -> dict:
    if ctx.wizard.state in ("capturing", "result") and ctx.capture.session_id == ctx.wizard.session_id:
        raise Conflict("a calibration is already running: finish it (accept) or cancel it first")
    meta = await ctx.capture.start(
        "calibration", body.name, {"facing_deg": body.facing_deg, "actor": body.actor}
    )
    ctx.wizard.begin(meta["id"], body.facing_deg, body.actor)
    ctx.wizard.set_configs(ctx.ingest.configs())
    return ctx.wizard.status()


@router.post("/step/{step}", status_code=202, response_model=StepStatus, **MODEL_ROUTE)
async def step(step: str, body: StepRequest, ctx: Ctx) -> dict:
    """Start a step's capture window. With ``--demo`` the virtual actor performs the step."""
    if step not in STEPS:
        raise HTTPException(404, f"unknown step {step!r}; the steps are {', '.join(STEPS)}")
    # a step asked for right after the start: the suit's first samples since may still be on
    # their way (a loaded host); wait for them a moment rather than refuse
    t_end = time.monotonic() + FIRST_SAMPLES_WAIT_S
    while ctx.wizard.state == "capturing" and ctx.wizard.t_latest is None and time.monotonic() < t_end:
        await asyncio.sleep(0.05)
    return start_step(ctx, step, body.duration_s)


@router.get("/step/{step}", response_model=StepStatus, **MODEL_ROUTE)
async def step_state(step: str, ctx: Ctx) -> dict:
    if step not in ctx.wizard.steps:
        raise HTTPException(404, f"step {step!r} has not been started")
    return ctx.wizard.public_step(step)


@router.post("/result", response_model=ComputedCalibration, **MODEL_ROUTE)
async def result(ctx: Ctx) -> dict:
    try:
        w = ctx.wizard  # without the rotate step, the magnetometer calibration in force is kept
        in_force = ctx.pipeline.calibration if w.actor is None else ctx.pipeline.calibration_of(w.actor)
        res = await asyncio.get_running_loop().run_in_executor(None, w.compute, in_force)
    finally:  # demo: the virtual actor stands in the N-pose while the result is looked at (and after)
        stand_in_npose(ctx)
    d = res.to_dict()
    return {"state": ctx.wizard.state, "nodes": d["segments"], "quality": d["quality"], "calibration": d}


@router.post("/accept", response_model=AcceptedCalibration, **MODEL_ROUTE)
async def accept(ctx: Ctx) -> dict:
    """Apply the result to the wizard's actor and save it (with the session, and as in force).

    It also becomes the default (every actor without a calibration of its own) when there is no
    default yet or no other actor is on the server, so a single suit, and the demo, calibrate the
    server as a whole. ``default`` in the answer says whether it did.
    """
    w = ctx.wizard
    if w.result is None:
        raise Conflict("there is no result to accept: compute it first (POST /api/calibration/result)")
    cal, sid, actor = w.result, w.session_id, w.actor  # actor: given at start, else the first suit that sent
    source = f"calibration session {sid}"
    as_default = actor is None or ctx.pipeline.calibration is None or not set(ctx.pipeline.actors) - {actor}
    if actor is not None:
        ctx.pipeline.set_calibration(cal, actor=actor)
        ctx.actor_calibration_sources[actor] = source
    if as_default:
        ctx.pipeline.set_calibration(cal)
        ctx.calibration_source = source
    if ctx.capture.session_id == sid:
        await ctx.capture.stop(sid)
    save_accepted_calibration(
        ctx.store, sid, cal, actor=actor, as_default=as_default, steps=w.status()["steps"]
    )
    ctx.save_current_calibration(
        changed=((actor,) if actor is not None else ()) + ((None,) if as_default else ())
    )
    w.state = "accepted"
    back_to_motion(ctx)  # demo: the virtual actor walks on after a while
    return {**w.status(), "default": as_default}


@router.delete("/actors/{actor}", response_model=CalibrationSummary, **MODEL_ROUTE)
async def drop_actor_calibration(actor: int, ctx: Ctx) -> dict:
    """Drop an actor's own calibration: its nodes fall back to the default from the next sample on."""
    own = ctx.pipeline.actor_calibrations
    if actor not in own:
        have = ", ".join(map(str, sorted(own))) or "none"
        raise NotFound(
            f"actor {actor} has no calibration of its own (actors with one: {have}); "
            f"GET /api/health -> calibration.actors lists them"
        )
    ctx.pipeline.set_calibration(None, actor=actor)
    ctx.actor_calibration_sources.pop(actor, None)
    ctx.save_current_calibration()
    return calibration_summary(ctx)


@router.post("/reset", response_model=ResetResult, **MODEL_ROUTE)
async def reset(body: ResetRequest, ctx: Ctx) -> dict:
    """A quick reset of one actor's calibration (as SlimeVR's): capture ``duration_s`` of its nodes,
    compute, apply from the next sample on and save it as in force (recordings started later carry
    it). The request returns when it is applied. With ``--demo`` the virtual actor stands (or
    squats) for it. 409 if the actor has no calibration or stops sending, 404 for an actor not
    sending, 422 with an instruction if the actor moved when it should stand."""
    return await run_reset(ctx, body.kind, body.actor, body.duration_s, body.facing_deg)


@router.post("/redo", response_model=WizardStatus, **MODEL_ROUTE)
async def redo(ctx: Ctx, step: str | None = None) -> dict:
    if ctx.wizard.state not in ("capturing", "result"):
        raise Conflict("no calibration is running: start one (POST /api/calibration/start)")
    if step is not None and step not in STEPS:
        raise HTTPException(404, f"unknown step {step!r}; the steps are {', '.join(STEPS)}")
    ctx.wizard.redo(step)
    return ctx.wizard.status()


@router.post("/cancel", response_model=WizardStatus, **MODEL_ROUTE)
async def cancel(ctx: Ctx) -> dict:
    sid, running = ctx.wizard.session_id, ctx.wizard.state in ("capturing", "result")
    if sid is not None and ctx.capture.session_id == sid:
        await ctx.capture.stop(sid)
        ctx.store.update(sid, accepted=False, steps=json_ready(ctx.wizard.status()["steps"]))
    ctx.wizard.reset()
    if running:
        back_to_motion(ctx)  # demo: the virtual actor walks on after a while
    return ctx.wizard.status()
