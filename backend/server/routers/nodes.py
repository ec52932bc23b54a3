"""``GET /api/nodes``: every node seen, with its segment, rate, loss, battery and calibration state;
``PUT /api/nodes/{gateway_id}/{node}`` (``{"segment": name or null}``): the node is on that segment
in place of the one it announces (SlimeVR trackers: per board), saved across restarts, followed
live and recorded with every session; ``DELETE`` the same: back to the one it announces."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError

from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.live import NodeInfo
from backend.server.schemas.trackers import Assignment
from backend.server.services.node_assignments import assign_node, restore_node
from backend.server.services.nodes import node_list
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.errors import StorageError

router = APIRouter(prefix="/api", tags=["nodes"], route_class=StrictJsonRoute)


@router.get("/nodes", response_model=list[NodeInfo], **MODEL_ROUTE)
async def nodes(ctx: Ctx) -> list[dict]:
    return node_list(ctx)


def _saved(exc: OSError) -> StorageError:
    return StorageError(exc.errno, f"cannot save the assignment: {exc.strerror or exc}")


@router.put("/nodes/{gateway_id}/{node}", response_model=list[NodeInfo], **MODEL_ROUTE)
async def assign(gateway_id: int, node: int, body: Assignment, ctx: Ctx) -> list[dict]:
    """Put the node on ``segment`` (null: on none, out of the figure); answers the node list.
    404 for a node not connected, 422 for an unknown segment or one another node of the same
    gateway (actor) is on, 507 if the sessions folder refuses the file."""
    try:
        assign_node(ctx, gateway_id, node, body.segment)
    except ValueError as exc:
        raise RequestValidationError(
            [{"type": "value_error", "loc": ("body", "segment"), "msg": str(exc), "input": body.segment}]
        ) from None
    except OSError as exc:
        raise _saved(exc) from exc
    return node_list(ctx)


@router.delete("/nodes/{gateway_id}/{node}", response_model=list[NodeInfo], **MODEL_ROUTE)
async def restore(gateway_id: int, node: int, ctx: Ctx) -> list[dict]:
    """The node goes back to the segment it announces (a SlimeVR tracker: to none)."""
    try:
        restore_node(ctx, gateway_id, node)
    except OSError as exc:
        raise _saved(exc) from exc
    return node_list(ctx)
