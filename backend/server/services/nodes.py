"""Every node seen, as ``GET /api/nodes`` and the live status messages report them."""

from __future__ import annotations

import time

from backend.ingest import segment_assignments as sa
from backend.ingest.stats import RATE_PEAK_S
from backend.server.context import ServerContext

__all__ = ["QUIET_S", "STATUS_MAX_NODES", "node_list", "status_nodes"]

#: a node that delivered nothing for this long is reported quiet
QUIET_S = 1.0

#: nodes listed in one live status message at most (active ones only; the rest are counted)
STATUS_MAX_NODES = 128


def node_list(ctx: ServerContext, *, active_only: bool = False) -> list[dict]:
    """Per node seen: its ingest counters (``NodeStats.as_dict``), ``in_skeleton``, ``calibrated``
    and ``orientation`` (``"imucap"``, or ``"tracker"``: it fused on board; from the pipeline),
    its last ``status`` report, ``quiet`` (nothing for :data:`QUIET_S`), ``silent_s`` (s since
    its last sample, None if never), ``health`` (what the filter knows of its sensors now,
    :class:`backend.live.node_health.NodeHealth`, at most every 0.5 s; ``{}`` before it fused)
    and ``calibration_age_s`` (s since the calibration in force for its actor was made; None:
    not calibrated, or not known when); ``segment_announced`` (what the node says),
    ``segment_assigned`` (``segment`` was assigned from the studio), ``mac`` (a SlimeVR
    tracker's board) and ``rate_rad_s`` (its peak angular rate of the last half second, 0 if
    quiet since: the node being shaken has the largest).

    Silent gateways and nodes are forgotten first (``Ingest.expire``). ``active_only``: only the
    nodes that delivered samples (not those that only said hello)."""
    ctx.ingest.expire()
    now = time.time()
    pipe = {(n["gateway_id"], n["node"]): n for n in ctx.pipeline.nodes()}
    health = ctx.pipeline.health.nodes()
    own = ctx.pipeline.actor_calibrations
    announced = ctx.ingest.announced()
    feed = ctx.ingest.slimevr
    out = []
    for (gw, n), st in ctx.ingest.stats.nodes.items():
        if active_only and st.last_seen == 0.0:
            continue
        d = st.as_dict()
        p = pipe.get((gw, n), {})
        d["in_skeleton"] = p.get("in_skeleton", False)
        d["calibrated"] = p.get("calibrated", False)
        d["orientation"] = p.get("orientation", "imucap")
        d["status"] = ctx.ingest.status.get((gw, n))
        d["quiet"] = st.last_seen == 0.0 or now - st.last_seen > QUIET_S
        d["silent_s"] = None if st.last_seen == 0.0 else round(now - st.last_seen, 3)
        d["health"] = health.get((gw, n), {})
        made = ctx.calibration_times.get(gw if gw in own else None)
        d["calibration_age_s"] = None if made is None or not d["calibrated"] else round(now - made, 1)
        tracker = feed.tracker_at(gw, n)
        d["mac"], d["sensor"] = (None, None) if tracker is None else tracker
        mac = d["mac"]
        if tracker is None:
            d["segment_announced"] = announced.get((gw, n))
            d["segment_assigned"] = (
                sa.assigned(ctx.ingest.node_segments, sa.gateway_key(gw), n, False) is not False
            )
        else:  # a tracker announces none: its segment is its assignment
            d["segment_announced"] = None
            d["segment_assigned"] = sa.assigned(feed.assignments, mac, tracker[1]) is not None
        if st.last_seen == 0.0 or now - st.last_seen > RATE_PEAK_S:
            d["rate_rad_s"] = 0.0
        out.append(d)
    return out


def status_nodes(ctx: ServerContext) -> tuple[list[dict], int]:
    """The nodes of a live status message: the active ones (:func:`node_list`), at most
    :data:`STATUS_MAX_NODES` (the most recently heard first kept), and how many were left out."""
    nodes = node_list(ctx, active_only=True)
    if len(nodes) <= STATUS_MAX_NODES:
        return nodes, 0
    kept = sorted(nodes, key=lambda d: -d["last_seen"])[:STATUS_MAX_NODES]
    kept.sort(key=lambda d: (d["gateway_id"], d["node"]))
    return kept, len(nodes) - len(kept)
