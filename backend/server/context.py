"""``ServerContext``: everything the routers and the viewer share (``app.state.ctx``).

The app factory makes it with the settings and the token check; the lifespan fills in the
parts that run (store, ingest, pipeline, capture, wizard, ...), which are None before it starts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from backend.server.auth import TokenAuth
from backend.server.connections import ConnectionCounters
from backend.server.settings import Settings

if TYPE_CHECKING:
    from fastapi import FastAPI

    from backend.ingest import CanSource, Ingest, SlimeVRSource, UdpSource
    from backend.ingest.ximu3_source import Ximu3Source
    from backend.live.pipeline import LivePipeline
    from backend.live.poses import PoseHub
    from backend.live.wizard import CalibrationWizard
    from backend.sessions.actors import ActorSettings
    from backend.sessions.manager import CaptureManager
    from backend.sessions.playback import Playback
    from backend.sessions.store import SessionStore
    from backend.streams.manager import StreamManager
    from backend.suit.senders import SuitRunner

__all__ = ["ServerContext", "Viewer"]


class Viewer(Protocol):
    """The viewer seam (see :mod:`backend.server.app`). Each method is optional: the server
    calls the ones the viewer has."""

    def attach(self, app: FastAPI, ctx: ServerContext) -> None: ...

    async def start(self, ctx: ServerContext) -> None: ...

    async def stop(self) -> None: ...

    def stats(self) -> dict: ...


@dataclass
class ServerContext:
    """Everything the routers and the viewer share (``app.state.ctx``)."""

    settings: Settings
    auth: TokenAuth
    started: float = field(default_factory=time.time)  # wall clock, s
    poses: PoseHub | None = None
    ingest: Ingest | None = None
    pipeline: LivePipeline | None = None
    store: SessionStore | None = None
    capture: CaptureManager | None = None
    wizard: CalibrationWizard | None = None
    playback: Playback | None = None  # the running playback
    sources: list[UdpSource | CanSource | SlimeVRSource | Ximu3Source] = field(default_factory=list)
    suit_runner: SuitRunner | None = None  # the demo suit
    udp_address: tuple | None = None  # (host, port, ...) the UDP source listens on
    slimevr_address: tuple | None = None  # (host, port, ...) the SlimeVR source listens on (None: off)
    slimevr_error: str | None = None  # why the SlimeVR source is not listening, when it was asked to
    connections: ConnectionCounters = field(default_factory=ConnectionCounters)  # floods, WebSocket caps
    calibration_source: str | None = None  # where the default calibration came from
    actor_calibration_sources: dict[int, str | None] = field(default_factory=dict)  # gateway id -> source
    actors: dict[int, ActorSettings] = field(default_factory=dict)  # gateway id -> name, proportions
    # when each calibration in force was made (host time.time(), s): gateway id, None: the default
    calibration_times: dict[int | None, float] = field(default_factory=dict)
    viewer: Viewer | None = None
    streams: StreamManager | None = None  # live VMC / VRChat OSC streams
    ximu3: Ximu3Source | None = None  # x-IMU3 sensors (--ximu3)

    def save_current_calibration(self, changed: tuple[int | None, ...] = ()) -> None:
        """Write the calibrations in force (the default and every actor's own, with where they
        came from and when they were made) to ``calibration_current.json``, so a restart puts
        them back in force; ``changed``: the ones just made (gateway ids; None: the default)."""
        from backend.sessions.current_calibration import save_current_calibration

        p = self.pipeline
        now = time.time()
        self.calibration_times.update({a: now for a in changed})
        own = p.actor_calibrations
        for a in [a for a in self.calibration_times if a is not None and a not in own]:
            del self.calibration_times[a]
        save_current_calibration(
            self.store.root,
            p.calibration,
            self.calibration_source,
            p.actor_calibrations,
            self.actor_calibration_sources,
            self.calibration_times,
        )
