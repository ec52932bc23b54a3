"""SlimeVR trackers: ``GET /api/trackers`` (boards, trackers, assignments, actors),
``PUT /api/trackers/{mac}`` (put a board in an actor: every board is in one actor until moved)
and ``PUT /api/trackers/{mac}/{sensor}`` (assign a tracker to a segment, once per actor). Both
are saved per board, reused when it reconnects and after a restart, and recorded with sessions."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError

from backend.ingest.slimevr_actors import DEFAULT_ACTOR, SLIMEVR_ACTORS
from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.trackers import Assignment, BoardPlacement, TrackerList
from backend.server.services.trackers import assign_tracker, move_board
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.errors import NotFound, StorageError

router = APIRouter(prefix="/api/trackers", tags=["trackers"], route_class=StrictJsonRoute)


def _listing(ctx) -> dict:
    feed = ctx.ingest.slimevr
    connected = {b.identity for b in feed.boards.values()}
    in_use = feed.actors.actors() | {feed.actors.actor_of(m) for m in connected}
    free = (a for a in range(DEFAULT_ACTOR, DEFAULT_ACTOR + SLIMEVR_ACTORS) if a not in in_use)
    return {
        "boards": feed.status(),
        "assignments": {
            mac: {str(s): seg for s, seg in per.items()} for mac, per in feed.assignments.items()
        },
        "actors": {mac: feed.actors.actor_of(mac) for mac in sorted(set(feed.actors.places) | connected)},
        "default_actor": DEFAULT_ACTOR,
        "new_actor": next(free, DEFAULT_ACTOR),
    }


def _invalid(field: str, exc: ValueError, value) -> RequestValidationError:
    return RequestValidationError(
        [{"type": "value_error", "loc": ("body", field), "msg": str(exc), "input": value}]
    )


def _saved(exc: OSError, what: str) -> StorageError:
    return StorageError(exc.errno, f"cannot save the {what}: {exc.strerror or exc}")


@router.get("", response_model=TrackerList, **MODEL_ROUTE)
async def list_trackers(ctx: Ctx) -> dict:
    return _listing(ctx)


@router.put("/{mac}", response_model=TrackerList, **MODEL_ROUTE)
async def place(mac: str, body: BoardPlacement, ctx: Ctx) -> dict:
    """Put board ``mac`` in ``actor`` (a gateway id: a SlimeVR actor, ``new_actor`` of the
    listing for a new one, or another suit's for a mixed actor): its trackers leave their actor
    at once and keep their segments. 404 for a board never seen, 422 for a bad actor, one with no
    free node id or where a segment of the board's trackers is taken, 507 if the file is refused."""
    mac, feed = mac.lower(), ctx.ingest.slimevr
    if mac not in feed.actors.places and all(b.identity != mac for b in feed.boards.values()):
        raise NotFound(f"no SlimeVR board {mac} has connected; GET /api/trackers lists them")
    try:
        move_board(ctx, mac, body.actor)
    except ValueError as exc:
        raise _invalid("actor", exc, body.actor) from None
    except OSError as exc:
        raise _saved(exc, "board's actor") from exc
    return _listing(ctx)


@router.put("/{mac}/{sensor}", response_model=TrackerList, **MODEL_ROUTE)
async def assign(mac: str, sensor: int, body: Assignment, ctx: Ctx) -> dict:
    """Put tracker ``sensor`` of board ``mac`` on ``segment`` (null: none). 422 for an unknown
    segment or one another node of the board's actor is on, 507 if the file is refused."""
    try:
        assign_tracker(ctx, mac.lower(), sensor, body.segment)
    except ValueError as exc:
        raise _invalid("segment", exc, body.segment) from None
    except OSError as exc:
        raise _saved(exc, "assignment") from exc
    return _listing(ctx)
