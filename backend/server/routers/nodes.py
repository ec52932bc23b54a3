"""``GET /api/nodes``: every node seen, with its segment, rate, loss, battery and calibration state."""

from __future__ import annotations

import time

from fastapi import APIRouter

from backend.server.deps import Ctx

router = APIRouter(prefix="/api", tags=["nodes"])

#: a node that delivered nothing for this long is reported quiet
QUIET_S = 1.0


def node_list(ctx) -> list[dict]:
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


@router.get("/nodes")
async def nodes(ctx: Ctx) -> list[dict]:
    return node_list(ctx)
