"""``Annotated`` dependency aliases for the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from backend.server.context import ServerContext


def get_ctx(request: Request) -> ServerContext:
    """The app's :class:`~backend.server.context.ServerContext`."""
    return request.app.state.ctx


Ctx = Annotated[ServerContext, Depends(get_ctx)]
