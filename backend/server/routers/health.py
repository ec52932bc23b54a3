"""``GET /api/health``: is it running, ingest counters, pose latency, capture and playback state.

Handlers that read or change state owned by the event loop (ingest, pipeline, wizard, playback)
are ``async def`` so they run on the loop, never concurrently with ingest.
"""

from __future__ import annotations

import time

from fastapi import APIRouter

from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.live import Health
from backend.server.services.calibration import calibration_summary
from backend.server.services.storage import storage_status
from backend.server.services.trackers import slimevr_status

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=Health, **MODEL_ROUTE)
async def health(ctx: Ctx) -> dict:
    from backend import __version__

    ctx.ingest.expire()
    ing = ctx.ingest.stats.snapshot()
    ing.pop("nodes", None)
    ing["gateways"] = ctx.ingest.n_gateways
    return {
        "status": "ok",
        "version": __version__,
        "uptime_s": round(time.time() - ctx.started, 3),
        "udp": None if ctx.udp_address is None else {"host": ctx.udp_address[0], "port": ctx.udp_address[1]},
        "slimevr": slimevr_status(ctx),
        "demo": ctx.suit_runner is not None,
        "auth": ctx.auth.enabled,
        "ingest": ing,
        "pipeline": ctx.pipeline.stats(),
        "pose_subscribers": ctx.poses.n_subscribers,
        "calibration": calibration_summary(ctx),
        "capture": ctx.capture.status(),
        "storage": storage_status(ctx),
        "playback": None if ctx.playback is None else ctx.playback.status(),
        "view": ctx.viewer.stats() if ctx.viewer is not None and hasattr(ctx.viewer, "stats") else None,
        "ximu3": None if ctx.ximu3 is None else ctx.ximu3.status(),
        "connections": {
            **ctx.connections.snapshot(),
            "max_connections": ctx.settings.max_connections,
            "ws_max_clients": ctx.settings.ws_max_clients,
        },
    }
