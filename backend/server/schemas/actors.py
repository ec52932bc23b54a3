"""Answers and requests about actors (suits): name, height and segment lengths."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from backend.server.schemas.base import Answer, Real
from backend.server.schemas.requests import RequestBody

__all__ = ["ActorInfo", "ActorList", "ActorUpdate", "Proportions", "EstimateRequest", "ActorEstimate"]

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


class EstimateRequest(RequestBody):
    """What is known of the actor: its height and/or lengths measured on it. The lengths not
    measured are estimated from the height (anthropometric ratios); without a height, the height
    is estimated from the measured lengths, and without either, the actor's height now is used.
    With ``"from": "walk"`` the height comes from the legs the walk of the actor's last accepted
    calibration measured (the calibration wizard's walk step: docs/skeleton.md); the lengths measured
    are still kept."""

    from_: Literal["lengths", "walk"] = Field(
        "lengths",
        alias="from",
        description="lengths: from the height and the lengths given (default); walk: the height from "
        "the legs measured by the walk of the actor's last accepted calibration (no height_m then)",
    )

    height_m: float | None = Field(None, gt=0, description="standing height, m (0.5 to 2.5), if measured")
    segment_lengths_m: dict[str, float] = Field(
        default_factory=dict, description="lengths measured on the actor, kept as they are; " + LENGTHS_DOC
    )
    save: bool = Field(
        True, description="save the estimate as the actor's proportions (as PUT does); false: only answer"
    )


class ActorEstimate(Answer):
    """An estimate of an actor's proportions: the actor (saved with it, or as it is when
    ``saved`` is false), the height used (m) and where it came from (``given``, ``lengths``: from
    the measured lengths, ``walk``: from the legs the calibration walk measured, ``current``: the
    actor's height), every length (m), which of them were estimated and each estimate's
    uncertainty (m; an assumed 5 % spread of the ratios between people, and the walk's scatter;
    the height's under ``height_m`` when estimated), ``walk``: what the walk measured (with
    ``from: walk``; its calibration session in ``session_id``), and ``proportions``: what to send
    as ``PUT /api/actors/{id}`` or a reprocess's ``proportions`` to use it."""

    actor: ActorInfo
    saved: bool
    height_m: Real
    height_from: Literal["given", "lengths", "walk", "current"]
    segment_lengths_m: dict[str, Real]
    estimated: list[str]
    uncertainty_m: dict[str, Real]
    walk: dict | None = None
    proportions: dict
