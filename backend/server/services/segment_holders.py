"""Who holds a segment in an actor: a segment is taken once per actor (by a node of its gateway,
connected or assigned while away, or by a SlimeVR tracker of a board in it)."""

from __future__ import annotations

from backend.ingest import segment_assignments as sa
from backend.server.context import ServerContext

__all__ = ["segment_holder", "taken_message"]


def segment_holder(
    ctx: ServerContext, actor: int, node: int | None, segment: str, but_board: str | None = None
) -> int | None:
    """Another node of ``actor`` (a gateway id) than ``node`` that is on ``segment`` now, or
    will be when it is back (assigned while away); None if none. ``but_board``: the trackers of
    that board (MAC) do not count (it is the one moving)."""
    feed = ctx.ingest.slimevr
    mine = {n for n, (mac, _) in feed.actors.used(actor).items() if mac == but_board}
    for (g, n), cfg in sorted(ctx.ingest.configs().items()):
        if g == actor and n != node and n not in mine and cfg.segment == segment:
            return n
    away = dict(ctx.ingest.node_segments.get(sa.gateway_key(actor), {}))
    away.update(feed.segments_in(actor, but_board))  # the trackers' kept by their board's MAC
    return next(
        (n for n, seg in sorted(away.items()) if n != node and n not in mine and seg == segment), None
    )


def taken_message(segment: str, actor: int, other: int) -> str:
    """What a 422 says when ``segment`` is taken by node ``other`` of ``actor``."""
    return (
        f"{segment} is taken by node {other} of actor {actor} (a segment once per actor): "
        f"unassign that one first (PUT /api/nodes/{actor}/{other} with segment null)"
    )
