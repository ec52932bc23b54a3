"""Answers and requests about actors (suits): name, height and segment lengths."""

from __future__ import annotations

from pydantic import Field

from backend.server.schemas.base import Answer, Real
from backend.server.schemas.requests import RequestBody

__all__ = ["ActorInfo", "ActorList", "ActorUpdate", "Proportions"]

LENGTHS_DOC = (
    "measured lengths, m, by name (pelvis, chest, head, upper_arm, forearm, hand, thigh, shank, foot, "
    "ankle_height, hip_width, shoulder_width); each within half to twice the model's length for the height"
)


class ActorInfo(Answer):
    """One actor: its id (its suit's gateway id), name, height (m), the segment lengths given for
    it (m; ``fusion.skeleton.body_model.BODY_LENGTH_NAMES``), every length its skeleton uses (m;
    those not given come from the height), whether its suit is sending now."""

    id: int
    name: str | None = None
    height_m: Real
    segment_lengths_m: dict[str, Real]
    all_segment_lengths_m: dict[str, Real]
    live: bool


class ActorList(Answer):
    actors: list[ActorInfo]


class ActorUpdate(RequestBody):
    """New settings of an actor; a field left out keeps its value. ``segment_lengths_m`` replaces
    the lengths given before ({}: every length from the height)."""

    name: str | None = Field(None, max_length=200, description="e.g. the performer's name")
    height_m: float | None = Field(None, gt=0, description="standing height, m (0.5 to 2.5)")
    segment_lengths_m: dict[str, float] | None = Field(None, description=LENGTHS_DOC)


class Proportions(RequestBody):
    """An actor's height and the segment lengths measured on them (the others from the height)."""

    height_m: float = Field(..., gt=0, description="standing height, m (0.5 to 2.5)")
    segment_lengths_m: dict[str, float] = Field(default_factory=dict, description=LENGTHS_DOC)
