"""Every node seen, as ``GET /api/nodes`` and the live status messages report them."""

from __future__ import annotations

import time

from backend.server.context import ServerContext

__all__ = ["QUIET_S", "node_list"]

#: a node that delivered nothing for this long is reported quiet
QUIET_S = 1.0


def node_list(ctx: ServerContext) -> list[dict]:
    """Per node seen: its ingest counters (``NodeStats.as_dict``), ``in_skeleton`` and
    ``calibrated`` (from the pipeline), its last ``status`` report, ``quiet`` (nothing for
    :data:`QUIET_S`) and ``silent_s`` (s since its last sample, None if never)."""
    now = time.time()
    pipe = {(n["gateway_id"], n["node"]): n for n in ctx.pipeline.nodes()}
    out = []
    for (gw, n), st in ctx.ingest.stats.nodes.items():
        d = st.as_dict()
        p = pipe.get((gw, n), {})
        d["in_skeleton"] = p.get("in_skeleton", False)
        d["calibrated"] = p.get("calibrated", False)
        d["status"] = ctx.ingest.status.get((gw, n))
        d["quiet"] = st.last_seen == 0.0 or now - st.last_seen > QUIET_S
        d["silent_s"] = None if st.last_seen == 0.0 else round(now - st.last_seen, 3)
        out.append(d)
    return out
