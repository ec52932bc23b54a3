"""Answers and requests about SlimeVR trackers: boards, their trackers, assignments."""

from __future__ import annotations

from pydantic import Field

from backend.server.schemas.base import Answer, Real
from backend.server.schemas.requests import RequestBody

__all__ = ["TrackerInfo", "BoardInfo", "TrackerList", "Assignment", "BoardPlacement"]


class TrackerInfo(Answer):
    """One tracker of a board: its sensor id, its node id in the board's actor (allocated once per
    board and sensor, kept), state (0 offline, 1 ok, 2 error), IMU type code, the segment it is assigned to and its peak angular rate magnitude of the last
    half second (rad/s; the tracker being shaken has the largest)."""

    sensor: int
    node: int
    state: int
    imu: int
    segment: str | None = None
    rate_rad_s: Real = 0.0


class BoardInfo(Answer):
    """One SlimeVR board (or owoTrack phone): its MAC, the actor it is in (``actor``, a gateway
    id, = ``gateway_id``: every board in one actor until moved), what its handshake said, battery
    (V, 0..1) and WiFi signal (dBm) when it sent them, its trackers."""

    mac: str
    gateway_id: int
    actor: int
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
    """The boards connected now; every board's segments and actor, also of boards not connected;
    the actor a board moved to a new one gets (``new_actor``: the first SlimeVR actor no board
    is in)."""

    boards: list[BoardInfo]
    assignments: dict[str, dict[str, str]]  # MAC -> sensor id -> segment, also of boards not connected
    actors: dict[str, int] = Field(description="MAC -> the actor (gateway id) the board is in")
    default_actor: int = Field(description="the actor every board is in until it is moved")
    new_actor: int = Field(
        description="a SlimeVR actor no board is in yet: move a board there for a new actor"
    )


class BoardPlacement(RequestBody):
    """The actor a SlimeVR board is in: a gateway id (a SlimeVR actor, or another suit's actor
    to make a mixed one)."""

    actor: int = Field(description="gateway id 0..65535, e.g. 61440 (the default SlimeVR actor)")


class Assignment(RequestBody):
    """The segment a tracker is strapped to (``fusion.skeleton.segments.ALL_SEGMENTS``), or null."""

    segment: str | None = Field(None, description="e.g. pelvis, thigh_l, foot_r; null: none")
