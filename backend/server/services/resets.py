"""A quick reset of one actor's calibration: capture, compute, apply, save.

The reset's calibration becomes the actor's own (and the default when there is none or no other
actor, as an accepted wizard result does), is written to ``calibration_current.json`` and so goes
with every recording started after it. With ``--demo`` the virtual actor performs what the reset
asks for (stands in the N-pose; for the mounting reset, squats) in time for the window, then
stands a while and walks on (``demo_stand_s``).
"""

from __future__ import annotations

import asyncio
import math
import time

from backend.live.resets import DEFAULT_RESET_S, INSTRUCTIONS, ResetCapture, compute_reset
from backend.server.context import ServerContext
from backend.server.services.demo_steps import DEMO_MARGIN_S, back_to_motion
from backend.sessions.errors import Conflict, Invalid, NotFound
from fusion.calibration.resets import calibration_facing
from fusion.calibration.result import CalibrationRefused

__all__ = ["run_reset"]

#: longer than the capture, the request gives up (the suit stopped sending), s
WAIT_MARGIN_S = 10.0


def _actor(ctx: ServerContext, actor: int | None) -> int:
    actors = list(ctx.pipeline.actors)
    if actor is None:
        if not actors:
            raise Conflict("no suit is sending: switch it on and wait for its nodes to appear, then reset")
        return actors[0]
    if actor not in actors:
        have = ", ".join(map(str, actors)) or "none"
        raise NotFound(f"actor {actor} is not sending (actors sending: {have}); GET /api/nodes lists them")
    return actor


def _demo_perform(ctx: ServerContext, kind: str):
    """Demo: the virtual actor stands (or squats); the window's opening on the sample clock."""
    suit = getattr(ctx.suit_runner, "suit", None)
    if suit is None or not hasattr(suit, "perform"):
        return None
    if kind == "mounting":
        return suit.action_time_s(suit.perform("squat")) + 0.3  # inside its standing second
    return suit.action_time_s(suit.perform("npose")) + DEMO_MARGIN_S


def _source(kind: str, previous: str | None) -> str:
    stamp = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    base = (previous or "uncalibrated").split("; before: ")[-1]
    return f"{kind} reset {stamp}; before: {base}"


async def run_reset(
    ctx: ServerContext, kind: str, actor: int | None, duration_s: float | None, facing_deg: float | None
) -> dict:
    """Reset ``actor``'s calibration (``kind``: heading, full, mounting) and return what was done.

    Raises Conflict (nothing to reset, or the suit stopped), NotFound (no such actor) or Invalid
    (the actor moved when it should stand, or too little was captured)."""
    gw = _actor(ctx, actor)
    cal = ctx.pipeline.calibration_of(gw)
    if cal is None:
        raise Conflict(
            f"actor {gw} has no calibration to reset: calibrate it first (POST /api/calibration/start)"
        )
    if ctx.wizard.state == "capturing" and ctx.wizard.actor == gw and ctx.wizard.current is not None:
        raise Conflict(f"the calibration wizard is capturing actor {gw}: wait until its step is done")
    facing = math.radians(facing_deg) if facing_deg is not None else calibration_facing(cal)
    if facing is None:
        raise Conflict(
            f"the calibration of actor {gw} does not say which way is forward: give facing_deg "
            "(the heading the actor faces, ENU, deg) or calibrate again with the wizard"
        )
    d = DEFAULT_RESET_S[kind] if duration_s is None else float(duration_s)
    t_open = _demo_perform(ctx, kind)
    cap = ResetCapture(ctx.pipeline.q_world_sensor, gw, d, t_open)
    loop = asyncio.get_running_loop()
    finished = asyncio.Event()
    cap.on_done = lambda: loop.call_soon_threadsafe(finished.set)
    ctx.ingest.add_sample_listener(cap.on_samples)
    lead = 0.0 if t_open is None else 3.0  # the demo actor blends into the pose first
    try:
        await asyncio.wait_for(finished.wait(), timeout=d + lead + WAIT_MARGIN_S)
    except TimeoutError:
        raise Conflict(
            f"actor {gw} stopped sending during the reset: check the suit and reset again"
        ) from None
    finally:
        ctx.ingest.remove_sample_listener(cap.on_samples)
        if t_open is not None:
            back_to_motion(ctx)  # demo: stand again (after the squat), then walk on
    try:
        new = await loop.run_in_executor(None, compute_reset, kind, cal, cap, facing)
    except (CalibrationRefused, ValueError) as exc:
        raise Invalid(f"{exc} ({INSTRUCTIONS[kind]})") from None
    as_default = ctx.pipeline.calibration is None or not set(ctx.pipeline.actors) - {gw}
    source = _source(kind, ctx.actor_calibration_sources.get(gw, ctx.calibration_source))
    ctx.pipeline.set_calibration(new, actor=gw)
    ctx.actor_calibration_sources[gw] = source
    if as_default:
        ctx.pipeline.set_calibration(new)
        ctx.calibration_source = source
    ctx.save_current_calibration(changed=(gw, None) if as_default else (gw,))
    q = new.quality["reset"]
    return {
        "kind": kind,
        "actor": gw,
        "state": "applied",
        "instruction": INSTRUCTIONS[kind],
        "facing_deg": q["facing_deg"],
        "captured_s": round(cap.t[-1] - cap.t[0], 3) if cap.t else 0.0,
        "samples": len(cap.t),
        "heading_change_deg": q["heading_change_deg"],
        "nodes": q.get("nodes"),
        "source": source,
        "default": as_default,
        "calibration": new.to_dict(),
    }
