"""The calibrations in force, as the health, live and calibration routes report them."""

from __future__ import annotations

from backend.server.context import ServerContext

__all__ = ["calibration_summary"]


def calibration_summary(ctx: ServerContext) -> dict:
    """The calibrations in force: ``in_force`` (a default), its ``source``, ``actors`` (gateway ids
    with a calibration of their own) and ``actor_sources`` (gateway id -> where it came from)."""
    own = sorted(ctx.pipeline.actor_calibrations)
    return {
        "in_force": ctx.pipeline.calibration is not None,
        "source": ctx.calibration_source,
        "actors": own,
        "actor_sources": {str(a): ctx.actor_calibration_sources.get(a) for a in own},
    }
