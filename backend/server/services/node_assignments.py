"""Assigning any node to a segment from the studio (``PUT``/``DELETE /api/nodes/{gateway}/{node}``).

A SlimeVR tracker's assignment is kept per board (its MAC and sensor id, :func:`assign_tracker`,
whatever actor the board is in); every other
node's per gateway in ``Ingest.node_segments``, in place of the segment it announces
(:mod:`backend.ingest.segment_assignments`), saved in ``<sessions>/node_segments.json``. Either
way the live pipeline follows at once, and recordings keep what was in force.
"""

from __future__ import annotations

import copy

from backend.ingest import segment_assignments as sa
from backend.server.context import ServerContext
from backend.server.services.segment_holders import segment_holder, taken_message
from backend.server.services.trackers import assign_tracker
from backend.sessions.errors import NotFound
from backend.sessions.tracker_assignments import NODES, save_assignments

__all__ = ["assign_node", "restore_node"]


def _known(ctx: ServerContext, gateway_id: int, node: int) -> None:
    if (gateway_id, node) not in ctx.ingest.stats.nodes:
        raise NotFound(f"no node {node} of gateway {gateway_id} is connected; GET /api/nodes lists them")


def _apply(ctx: ServerContext, table: sa.Assignments) -> None:
    """Save ``table`` as the nodes' assignments, then have ingest and the pipeline follow
    (nothing changes if the save fails: OSError)."""
    save_assignments(ctx.store.root, table, NODES)
    ctx.ingest.node_segments = table
    ctx.ingest.apply_node_segments()
    ctx.pipeline.check_segments()


def assign_node(ctx: ServerContext, gateway_id: int, node: int, segment: str | None) -> None:
    """Put ``node`` of ``gateway_id`` on ``segment`` (None: on none, out of the figure) in place
    of what it announces, save it, and have the pipeline follow now.

    Raises NotFound for a node not connected, ValueError for an unknown segment or one another
    node of the same gateway (actor) is on, OSError if the file cannot be written."""
    _known(ctx, gateway_id, node)
    sa.check_assignment(node, segment)
    if segment is not None and (other := segment_holder(ctx, gateway_id, node, segment)) is not None:
        raise ValueError(taken_message(segment, gateway_id, other))
    tracker = ctx.ingest.slimevr.tracker_at(gateway_id, node)
    if tracker is not None:
        assign_tracker(ctx, *tracker, segment)
        return
    table = copy.deepcopy(ctx.ingest.node_segments)
    sa.assign(table, sa.gateway_key(gateway_id), node, segment)
    _apply(ctx, table)


def restore_node(ctx: ServerContext, gateway_id: int, node: int) -> None:
    """``node`` of ``gateway_id`` goes back to the segment it announces (a SlimeVR tracker: to
    none), saved. NotFound if it is neither connected nor assigned; OSError as :func:`assign_node`."""
    tracker = ctx.ingest.slimevr.tracker_at(gateway_id, node)
    if tracker is not None:
        _known(ctx, gateway_id, node)
        assign_tracker(ctx, *tracker, None)
        return
    table = copy.deepcopy(ctx.ingest.node_segments)
    if not sa.unassign(table, sa.gateway_key(gateway_id), node):
        _known(ctx, gateway_id, node)
        return  # it has its own already
    _apply(ctx, table)
