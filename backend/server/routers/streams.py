"""Live streams of poses to other tools (VMC, VRChat OSC): start, list, stop."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError

from backend.server.deps import Ctx
from backend.server.schemas.base import MODEL_ROUTE
from backend.server.schemas.streams import StreamList, StreamRequest, StreamStatus
from backend.server.strict_json import StrictJsonRoute
from backend.sessions.errors import Conflict, NotFound
from backend.streams.manager import StreamError, StreamSpec, resolve

router = APIRouter(prefix="/api/streams", tags=["streams"], route_class=StrictJsonRoute)


def _invalid(exc: StreamError) -> RequestValidationError:
    return RequestValidationError(
        [{"type": "value_error", "loc": ("body", exc.field), "msg": str(exc), "input": None}]
    )


def _manager(ctx):
    if ctx.streams is None:
        raise Conflict("the server is not running yet: try again in a moment")
    return ctx.streams


@router.get("", response_model=StreamList, **MODEL_ROUTE)
async def list_streams(ctx: Ctx) -> dict:
    return {"streams": _manager(ctx).status()}


@router.post("", response_model=StreamStatus, status_code=201, **MODEL_ROUTE)
async def start_stream(body: StreamRequest, ctx: Ctx) -> dict:
    manager = _manager(ctx)
    try:
        spec = StreamSpec(**body.model_dump())
        address = await asyncio.get_running_loop().run_in_executor(None, resolve, spec.host, spec.port)
        return manager.start(spec, address).status()
    except StreamError as exc:
        raise _invalid(exc) from None


@router.delete("/{stream_id}", response_model=StreamStatus, **MODEL_ROUTE)
async def stop_stream(stream_id: str, ctx: Ctx) -> dict:
    stream = _manager(ctx).stop(stream_id)
    if stream is None:
        raise NotFound(f"no stream {stream_id!r}; GET /api/streams lists them")
    return stream.status()
