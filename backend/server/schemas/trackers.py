"""Answers and requests about SlimeVR trackers: boards, their trackers, assignments."""

from __future__ import annotations

from pydantic import Field

from backend.server.schemas.base import Answer, Real
from backend.server.schemas.requests import RequestBody

__all__ = ["TrackerInfo", "BoardInfo", "TrackerList", "Assignment"]


class TrackerInfo(Answer):
    """One tracker of a board: its sensor id (= its node id), state (0 offline, 1 ok, 2 error),
    IMU type code, the segment it is assigned to and its peak angular rate magnitude of the last
    half second (rad/s; the tracker being shaken has the largest)."""

    sensor: int
    node: int
    state: int
    imu: int
    segment: str | None = None
    rate_rad_s: Real = 0.0


class BoardInfo(Answer):
    """One SlimeVR board (or owoTrack phone): its MAC, its gateway id (= its actor), what its
    handshake said, battery (V, 0..1) and WiFi signal (dBm) when it sent them, its trackers."""

    mac: str
    gateway_id: int
    board: int
    imu: int
    mcu: int
    firmware: str
    build: int
    last_packet: Real
    battery_v: Real | None = None
    battery_level: Real | None = None
    rssi_dbm: int | None = None
    trackers: list[TrackerInfo]


class TrackerList(Answer):
    boards: list[BoardInfo]
    assignments: dict[str, dict[str, str]]  # MAC -> sensor id -> segment, also of boards not connected


class Assignment(RequestBody):
    """The segment a tracker is strapped to (``fusion.skeleton.segments.ALL_SEGMENTS``), or null."""

    segment: str | None = Field(None, description="e.g. pelvis, thigh_l, foot_r; null: none")
