"""``GET /api/nodes``: every node seen, with its segment, rate, loss, battery and calibration state."""

from __future__ import annotations

from fastapi import APIRouter

from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.live import NodeInfo
from backend.server.services.nodes import node_list

router = APIRouter(prefix="/api", tags=["nodes"])


@router.get("/nodes", response_model=list[NodeInfo], **MODEL_ROUTE)
async def nodes(ctx: Ctx) -> list[dict]:
    return node_list(ctx)
