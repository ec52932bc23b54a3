"""``Annotated`` dependency aliases for the routers.

Dependencies here are ``async def``: FastAPI runs a plain ``def`` dependency in its thread pool,
which costs every request three turns of the event loop (two checkpoints and the worker
thread's answer) and a GIL hand-over, for a lookup that needs neither. Under a connection flood
a turn took 12-15 ms, so that was 35-45 ms of each ``/api/health``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from backend.server.context import ServerContext


async def get_ctx(request: Request) -> ServerContext:
    """The app's :class:`~backend.server.context.ServerContext` (on the event loop, no thread)."""
    return request.app.state.ctx


Ctx = Annotated[ServerContext, Depends(get_ctx)]
