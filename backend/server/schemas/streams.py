"""Request and response models of ``/api/streams`` (live VMC and VRChat OSC streams)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from backend.server.schemas.base import Answer, Real
from backend.server.schemas.requests import RequestBody

__all__ = ["StreamRequest", "StreamStatus", "StreamList"]


class StreamRequest(RequestBody):
    """Start a stream: where to, what, how often."""

    kind: Literal["vmc", "vrchat"] = Field(
        "vmc", description="vmc: VMC protocol (Blender, Unity EVMC4U, VSeeFace, VNyan); vrchat: OSC trackers"
    )
    host: str = Field("127.0.0.1", min_length=1, max_length=253, description="receiver's IP address or name")
    port: int = Field(
        39539, ge=1, le=65535, description="receiver's UDP port (VMC: 39539 by default; VRChat: 9000)"
    )
    actor: int | None = Field(
        None, ge=0, le=255, description="actor (suit gateway id); none: the first actor seen"
    )
    rate_hz: float = Field(60.0, gt=0, le=240, description="frames a second")
    mirror: bool = Field(False, description="send the actor mirrored (left and right swapped)")
    source: Literal["live", "playback"] = Field("live", description="live poses or a playback's")


class StreamStatus(Answer):
    """One running stream and its counts."""

    id: str
    kind: str
    host: str
    port: int
    actor: int | None = Field(None, description="the actor asked for (none: the first seen)")
    following_actor: int | None = Field(None, description="the actor it sends")
    rate_hz: Real = Field(description="frames a second asked for")
    rate_measured_hz: Real = Field(description="frames a second sent over the last 2 s")
    mirror: bool
    source: str
    started: Real = Field(description="wall clock, s")
    sent: int = Field(description="frames sent (VMC bundles, or VRChat tracker sets)")
    datagrams: int = Field(description="UDP datagrams sent")
    errors: int = Field(description="sends that failed (no receiver, buffer full) or poses not sent")
    last_error: str | None = None


class StreamList(Answer):
    streams: list[StreamStatus]
