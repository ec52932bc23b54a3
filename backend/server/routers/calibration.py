"""The calibration wizard's steps (server side: capture windows, progress, checks, result).

Refusals come back as 409 with ``detail`` = an instruction a person can follow
(``{"message", "step", "node"}`` for refused calibration input).
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, Field

from backend.live.wizard import STEPS, WizardError
from backend.server.deps import Ctx

router = APIRouter(prefix="/api/calibration", tags=["calibration"])


def _jsonable(x):
    import json

    import numpy as np

    return json.loads(json.dumps(x, default=lambda v: v.tolist() if isinstance(v, np.ndarray) else float(v)))


class CalibrationStart(BaseModel):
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


class StepRequest(BaseModel):
    duration_s: float | None = Field(None, ge=0.5, le=120)


@router.get("")
async def calibration_state(ctx: Ctx) -> dict:
    ctx.wizard.set_configs(ctx.ingest.configs())
    return ctx.wizard.status()


@router.post("/start", status_code=201)
async def start(body: CalibrationStart, ctx: Ctx) -> dict:
    from backend.server.routers.sessions import start_capture

    if ctx.wizard.state in ("capturing", "result") and ctx.capture.session_id == ctx.wizard.session_id:
        raise HTTPException(409, "a calibration is already running: finish it (accept) or cancel it first")
    meta = await start_capture(
        ctx, "calibration", body.name, {"facing_deg": body.facing_deg, "actor": body.actor}
    )
    ctx.wizard.begin(meta["id"], body.facing_deg, body.actor)
    ctx.wizard.set_configs(ctx.ingest.configs())
    return ctx.wizard.status()


#: with the demo suit, a step's window opens this long after the virtual actor has blended into
#: the step's pose; the walk's window opens this long before it sets off (it is judged from
#: standing to standing: a window that opens mid-walk takes the walking speed for zero). Both on
#: the sample clock, so a server that lags behind the suit still captures the action.
DEMO_MARGIN_S = 0.25
DEMO_WALK_STAND_S = 0.5


@router.post("/step/{step}", status_code=202)
async def step(step: str, body: StepRequest, ctx: Ctx) -> dict:
    """Start a step's capture window. With ``--demo`` the virtual actor performs the step."""
    if step not in STEPS:
        raise HTTPException(404, f"unknown step {step!r}; the steps are {', '.join(STEPS)}")
    ctx.wizard.set_configs(ctx.ingest.configs())
    lead = 0.0
    suit = getattr(ctx.suit_runner, "suit", None)
    if (
        suit is not None
        and hasattr(suit, "perform")
        and ctx.wizard.state == "capturing"
        and ctx.wizard.current is None
    ):
        t_action = suit.action_time_s(suit.perform(step))
        t_open = t_action - DEMO_WALK_STAND_S if step == "walk" else t_action + DEMO_MARGIN_S
        if ctx.wizard.t_latest is not None:
            lead = max(0.0, t_open - ctx.wizard.t_latest)
    try:
        return ctx.wizard.start_step(step, body.duration_s, lead_s=lead)
    except WizardError as exc:
        raise HTTPException(409, str(exc)) from None
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None


@router.get("/step/{step}")
async def step_state(step: str, ctx: Ctx) -> dict:
    if step not in ctx.wizard.steps:
        raise HTTPException(404, f"step {step!r} has not been started")
    return ctx.wizard.public_step(step)


@router.post("/result")
async def result(ctx: Ctx) -> dict:
    from fusion.calibration.result import CalibrationRefused

    try:
        res = await asyncio.get_running_loop().run_in_executor(None, ctx.wizard.compute)
    except WizardError as exc:
        raise HTTPException(409, str(exc)) from None
    except CalibrationRefused as exc:
        raise HTTPException(409, {"message": str(exc), "step": exc.step, "node": exc.node}) from None
    finally:  # demo: the virtual actor stands in the N-pose while the result is looked at (and after)
        suit = getattr(ctx.suit_runner, "suit", None)
        if suit is not None and hasattr(suit, "perform") and ctx.wizard.current is None:
            suit.perform("npose")
    d = res.to_dict()
    return {"state": ctx.wizard.state, "nodes": d["segments"], "quality": d["quality"], "calibration": d}


@router.post("/accept")
async def accept(ctx: Ctx) -> dict:
    """Apply the result to the wizard's actor and save it (with the session, and as in force).

    It also becomes the default (every actor without a calibration of its own) when there is no
    default yet or no other actor is on the server, so a single suit, and the demo, calibrate the
    server as a whole. ``default`` in the answer says whether it did.
    """
    from backend.sessions.calibrations import actor_file_name
    from backend.sessions.store import write_json_atomic

    w = ctx.wizard
    if w.result is None:
        raise HTTPException(
            409, "there is no result to accept: compute it first (POST /api/calibration/result)"
        )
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
    folder = ctx.store.folder(sid)
    write_json_atomic(folder / "calibration.json", cal.to_dict())  # the session's result
    if actor is not None:  # its own exports and playback use it for the calibrated actor
        write_json_atomic(folder / actor_file_name(actor), cal.to_dict())
    ctx.store.update(
        sid,
        result_quality=cal.to_dict()["quality"],
        accepted=True,
        actor=actor,
        accepted_as_default=as_default,
        steps=_jsonable(w.status()["steps"]),
    )
    ctx.save_current_calibration()
    w.state = "accepted"
    return {**w.status(), "default": as_default}


@router.delete("/actors/{actor}")
async def drop_actor_calibration(actor: int, ctx: Ctx) -> dict:
    """Drop an actor's own calibration: its nodes fall back to the default from the next sample on."""
    own = ctx.pipeline.actor_calibrations
    if actor not in own:
        have = ", ".join(map(str, sorted(own))) or "none"
        raise HTTPException(
            404,
            f"actor {actor} has no calibration of its own (actors with one: {have}); "
            f"GET /api/health -> calibration.actors lists them",
        )
    ctx.pipeline.set_calibration(None, actor=actor)
    ctx.actor_calibration_sources.pop(actor, None)
    ctx.save_current_calibration()
    return calibration_summary(ctx)


def calibration_summary(ctx) -> dict:
    """The calibrations in force: ``in_force`` (a default), its ``source``, ``actors`` (gateway ids
    with a calibration of their own) and ``actor_sources`` (gateway id -> where it came from)."""
    own = sorted(ctx.pipeline.actor_calibrations)
    return {
        "in_force": ctx.pipeline.calibration is not None,
        "source": ctx.calibration_source,
        "actors": own,
        "actor_sources": {str(a): ctx.actor_calibration_sources.get(a) for a in own},
    }


@router.post("/redo")
async def redo(ctx: Ctx, step: str | None = None) -> dict:
    if ctx.wizard.state not in ("capturing", "result"):
        raise HTTPException(409, "no calibration is running: start one (POST /api/calibration/start)")
    if step is not None and step not in STEPS:
        raise HTTPException(404, f"unknown step {step!r}; the steps are {', '.join(STEPS)}")
    ctx.wizard.redo(step)
    return ctx.wizard.status()


@router.post("/cancel")
async def cancel(ctx: Ctx) -> dict:
    sid = ctx.wizard.session_id
    if sid is not None and ctx.capture.session_id == sid:
        await ctx.capture.stop(sid)
        ctx.store.update(sid, accepted=False, steps=_jsonable(ctx.wizard.status()["steps"]))
    ctx.wizard.reset()
    return ctx.wizard.status()
