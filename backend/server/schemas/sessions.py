"""Answers about sessions: their metadata, markers, joint angles for plots."""

from __future__ import annotations

from typing import Any

from backend.server.schemas.base import Answer, Real

__all__ = ["SessionMeta", "SessionMarker", "JointAngles"]


class SessionMeta(Answer):
    """A session's ``meta.json`` (``imucap-session`` v1) and ``size_bytes`` (its folder on disk).

    After the keys named here come the kind's own: ``nodes``, ``fusion`` (method, params,
    height_m), ``started``, ``stopped``, ``duration_s``, ``packets``, ``bytes``, ``markers``,
    ``calibration_in_force``, ``calibration_actors``; derived sessions ``parent`` and
    ``calibration_from``; calibration sessions ``facing_deg``, ``actor``, ``steps``,
    ``result_quality``, ``accepted``, ``accepted_as_default``; interrupted ones ``raw`` and ``error``.
    Times: wall clock, s since the epoch.
    """

    format: str | None = None  # "imucap-session"
    version: int | None = None
    id: str
    kind: str | None = None  # recording, calibration, derived
    name: str | None = None
    state: str | None = None  # recording, calibrating, complete, interrupted, error
    created: Real | None = None
    created_utc: str | None = None
    software: dict[str, Any] | None = None


class SessionMarker(Answer):
    """A marker in a session: ``t_s`` s from its start, a label."""

    t_s: Real
    label: str


class JointAngles(Answer):
    """One actor's joint angles over time (rad), decimated: ``joints[joint][angle]`` is a list
    aligned with ``t`` (s)."""

    actor: int
    actors: list[int]
    t: list[Real]
    rate_hz: Real
    joints: dict[str, dict[str, list[Real]]]
    markers: list[SessionMarker] = []
