"""Answers of the calibration wizard."""

from __future__ import annotations

from typing import Any

from backend.server.schemas.base import Answer, Real

__all__ = [
    "Refusal",
    "StepStatus",
    "WizardStatus",
    "AcceptedCalibration",
    "ComputedCalibration",
    "ResetNode",
    "ResetResult",
]


class Refusal(Answer):
    """Why calibration input was refused: an instruction, the step and the node (if one)."""

    message: str
    step: str | None = None
    node: str | None = None


class StepStatus(Answer):
    """One wizard step's capture window: state (capturing, done, refused), duration (s),
    progress (0..1), instruction, quality figures, refusal."""

    step: str
    state: str
    duration_s: Real
    progress: Real
    instruction: str
    quality: Any = None
    refused: Refusal | None = None


class WizardStatus(Answer):
    """The wizard: state (idle, capturing, result, accepted), its session and actor, the steps,
    the next instruction, the result's quality or why it was refused."""

    state: str
    session_id: str | None = None
    actor: int | None = None  # gateway id
    current_step: str | None = None
    steps: dict[str, StepStatus] = {}
    facing_deg: Real | None = None
    captured_s: Real = 0.0
    instruction: str
    result_quality: dict[str, Any] | None = None
    result_error: Refusal | None = None


class AcceptedCalibration(WizardStatus):
    """The wizard after accepting; ``default``: the result also became the default calibration."""

    default: bool


class ComputedCalibration(Answer):
    """The computed result: ``nodes`` (the segments), its quality, the calibration
    (``imucap-calibration`` v1)."""

    state: str
    nodes: list[str]
    quality: dict[str, Any]
    calibration: dict[str, Any]


class ResetNode(Answer):
    """What a mounting reset did with one segment's node: ``method`` (``axis``: mounting from
    the motion's rotation axis, ``level``: re-levelled only, ``unchanged``: no data), the largest
    angle it turned during the motion (deg) and the share of that on one axis (0..1)."""

    method: str
    rotation_deg: Real
    planarity: Real


class ResetResult(Answer):
    """A quick reset, applied: its kind (heading, full, mounting), the actor (gateway id), the
    forward direction it turned to (deg, ENU), what was captured (s, samples), how far each
    segment's heading turned (deg), per node what a mounting reset did, the calibration's new
    ``source``, whether it also became the default, and the calibration (``imucap-calibration`` v1)."""

    kind: str
    actor: int
    state: str
    instruction: str
    facing_deg: Real
    captured_s: Real
    samples: int
    heading_change_deg: dict[str, Real]
    nodes: dict[str, ResetNode] | None = None
    source: str
    default: bool
    calibration: dict[str, Any]
