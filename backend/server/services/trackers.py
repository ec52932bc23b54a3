"""SlimeVR trackers as the health check, ``GET /api/trackers`` and the assignments report them;
a tracker put on a segment, a board put in an actor."""

from __future__ import annotations

from backend.ingest.slimevr_actors import check_actor
from backend.server.context import ServerContext
from backend.server.services.segment_holders import segment_holder, taken_message
from backend.sessions.tracker_assignments import save_assignments, save_tracker_actors

__all__ = ["slimevr_status", "assign_tracker", "move_board"]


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
    pipeline follow now. ValueError for an unknown segment or sensor id, or a segment another
    node of the board's actor is on; OSError if the file cannot be written."""
    feed = ctx.ingest.slimevr
    actor = feed.actors.actor_of(mac)
    if segment is not None:
        other = segment_holder(ctx, actor, feed.actors.node_of(mac, sensor), segment)
        if other is not None:
            raise ValueError(taken_message(segment, actor, other))
    feed.assign(mac, sensor, segment)
    save_assignments(ctx.store.root, feed.assignments)
    ctx.pipeline.check_segments()


def move_board(ctx: ServerContext, mac: str, actor: int) -> None:
    """Put board ``mac`` in ``actor`` (a gateway id), save it, and have the pipeline follow now.
    ValueError for a bad actor, one with too few free node ids, or one where a segment of the
    board's trackers is taken; OSError if the file cannot be written (the move is in force, not kept
    across a restart)."""
    feed = ctx.ingest.slimevr
    actor = check_actor(actor)
    for sensor, segment in sorted(feed.assignments.get(mac, {}).items()):
        if segment is not None and (other := segment_holder(ctx, actor, None, segment, mac)) is not None:
            raise ValueError(
                f"tracker {sensor} of {mac} is on {segment}, and so is node {other} of actor {actor} "
                f"(a segment once per actor): unassign one first"
            )
    feed.move(mac, actor)
    ctx.pipeline.check_segments()
    save_tracker_actors(ctx.store.root, feed.actors)
