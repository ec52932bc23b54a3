"""SlimeVR trackers: ``GET /api/trackers`` (boards, trackers, assignments) and
``PUT /api/trackers/{mac}/{sensor}`` (assign a tracker to a segment; saved per board, reused
when it reconnects)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError

from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.trackers import Assignment, TrackerList
from backend.server.services.trackers import assign_tracker
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.errors import StorageError

router = APIRouter(prefix="/api/trackers", tags=["trackers"], route_class=StrictJsonRoute)


def _listing(ctx) -> dict:
    feed = ctx.ingest.slimevr
    return {
        "boards": feed.status(),
        "assignments": {
            mac: {str(s): seg for s, seg in per.items()} for mac, per in feed.assignments.items()
        },
    }


@router.get("", response_model=TrackerList, **MODEL_ROUTE)
async def list_trackers(ctx: Ctx) -> dict:
    return _listing(ctx)


@router.put("/{mac}/{sensor}", response_model=TrackerList, **MODEL_ROUTE)
async def assign(mac: str, sensor: int, body: Assignment, ctx: Ctx) -> dict:
    try:
        assign_tracker(ctx, mac.lower(), sensor, body.segment)
    except ValueError as exc:
        raise RequestValidationError(
            [{"type": "value_error", "loc": ("body", "segment"), "msg": str(exc), "input": body.segment}]
        ) from None
    except OSError as exc:
        raise StorageError(exc.errno, f"cannot save the assignment: {exc.strerror or exc}") from exc
    return _listing(ctx)
