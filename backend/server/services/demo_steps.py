"""Starting a wizard step; with ``--demo`` the virtual actor performs it in time for its window."""

from __future__ import annotations

import math

from backend.server.context import ServerContext
from backend.sessions.errors import Invalid

__all__ = ["DEMO_MARGIN_S", "DEMO_WALK_STAND_S", "back_to_motion", "start_step", "stand_in_npose"]

#: with the demo suit, a step's window opens this long after the virtual actor has blended into
#: the step's pose; the walk's window opens this long before it sets off (it is judged from
#: standing to standing: a window that opens mid-walk takes the walking speed for zero). Both on
#: the sample clock, so a server that lags behind the suit still captures the action.
DEMO_MARGIN_S = 0.25
DEMO_WALK_STAND_S = 0.5


def start_step(ctx: ServerContext, step: str, duration_s: float | None) -> dict:
    """Start ``step``'s capture window (``duration_s`` s, None: the step's default) and return
    the step; the demo suit, if it runs, performs the step first.

    Raises WizardError if the wizard cannot start it now, :class:`~backend.sessions.errors.Invalid`
    for a bad step or duration.
    """
    ctx.wizard.set_configs(ctx.ingest.configs())
    lead = 0.0
    suit = getattr(ctx.suit_runner, "suit", None)
    if (
        suit is not None
        and hasattr(suit, "perform")
        and ctx.wizard.state == "capturing"
        and ctx.wizard.current is None
    ):
        # told the facing the wizard was started with, the actor turns to it (as an actor does)
        t_action = suit.action_time_s(suit.perform(step, facing_rad=ctx.wizard.facing_rad))
        t_open = t_action - DEMO_WALK_STAND_S if step == "walk" else t_action + DEMO_MARGIN_S
        if ctx.wizard.t_latest is not None:
            lead = max(0.0, t_open - ctx.wizard.t_latest)
    try:
        return ctx.wizard.start_step(step, duration_s, lead_s=lead)
    except ValueError as exc:
        raise Invalid(str(exc)) from None


def stand_in_npose(ctx: ServerContext) -> None:
    """Demo: the virtual actor stands in the N-pose (while a result is looked at, and after)."""
    suit = getattr(ctx.suit_runner, "suit", None)
    if suit is not None and hasattr(suit, "perform") and ctx.wizard.current is None:
        suit.perform("npose")


def back_to_motion(ctx: ServerContext) -> None:
    """Demo: the virtual actor stands in the N-pose ``settings.demo_stand_s`` s (as an actor
    does after a calibration), then returns to its captured motion, so later takes move. A wizard
    step or a reset asked for meanwhile cancels the return."""
    suit = getattr(ctx.suit_runner, "suit", None)
    if suit is None or not hasattr(suit, "perform"):
        return
    suit.perform("npose")
    stand_s = ctx.settings.demo_stand_s
    if math.isfinite(stand_s):
        suit.perform("captured", after_s=stand_s)
