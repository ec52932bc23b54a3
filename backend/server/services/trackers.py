"""SlimeVR trackers as the health check, ``GET /api/trackers`` and the assignments report them."""

from __future__ import annotations

from backend.server.context import ServerContext
from backend.sessions.tracker_assignments import save_assignments

__all__ = ["slimevr_status", "assign_tracker"]


def slimevr_status(ctx: ServerContext) -> dict:
    """Where the SlimeVR listener listens (or why not), boards and trackers, the feed's counts."""
    feed = ctx.ingest.slimevr
    addr = ctx.slimevr_address
    return {
        "host": None if addr is None else addr[0],
        "port": None if addr is None else addr[1],
        "error": ctx.slimevr_error,
        "boards": len(feed.boards),
        "trackers": sum(len(b.trackers) for b in feed.boards.values()),
        **feed.counts,
    }


def assign_tracker(ctx: ServerContext, mac: str, sensor: int, segment: str | None) -> None:
    """Put tracker ``sensor`` of board ``mac`` on ``segment`` (None: none), save it, and have the
    pipeline follow now. ValueError for an unknown segment or sensor id; OSError if the file
    cannot be written."""
    ctx.ingest.slimevr.assign(mac, sensor, segment)
    save_assignments(ctx.store.root, ctx.ingest.slimevr.assignments)
    ctx.pipeline.check_segments()
