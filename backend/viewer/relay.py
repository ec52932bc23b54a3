"""The 3D view through the FastAPI app: viser's client page and a WebSocket relay.

viser runs its own server on a loopback port (:class:`backend.viewer.SkeletonViewer`).
Instead of sending browsers there (another port, no login), the app serves viser's
single-file client (``viser/client/build/index.html`` from the installed package: no
external URLs, works offline) and relays its WebSocket to viser, so one port and one
token cover the 3D view.

Routes added by :func:`mount_viewer` (``prefix`` defaults to ``/view``):

- ``GET {prefix}`` redirects to the body view;
- ``GET {prefix}/body`` and ``GET {prefix}/hand``: the client page. Without camera options
  in the URL they first redirect to the same page with the view's initial camera
  (``?initialCameraPosition=..&initialCameraLookAt=..&initialCameraUp=..``; other query
  parameters, such as a token, are kept), so each view is a plain bookmarkable URL;
- ``WS {prefix}/body`` and ``WS {prefix}/hand``: the relay. The client opens its WebSocket
  on its own page URL without the query, i.e. exactly these paths; the relay connects to
  viser with the client's ``sec-websocket-protocol`` (``viser-v<version>``) and echoes the
  subprotocol viser picked, then copies frames both ways until either side closes.

Every route gets ``auth_dependency`` (the server's token check), the WebSocket included.
A browser sends the page's cookies with the WebSocket handshake (same origin), so a
token-then-cookie login covers the relay; the dependency must accept an
``starlette.requests.HTTPConnection`` (not a ``Request``) to work for both kinds of route.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import logging
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from urllib.parse import urlencode

from fastapi import APIRouter, Depends, FastAPI, HTTPException, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.requests import Request
from starlette.websockets import WebSocketDisconnect, WebSocketState

from backend.viewer import VIEWS, SkeletonViewer

__all__ = ["mount_viewer", "client_html_path", "client_html"]

log = logging.getLogger(__name__)

#: a WebSocket close code for "the 3D view is not available" (RFC 6455: try again later)
CLOSE_UNAVAILABLE = 1013


def client_html_path() -> Path:
    """Path of viser's built single-file client in the installed package."""
    import viser  # imported here: no work at import time

    path = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
    if not path.is_file():
        raise FileNotFoundError(
            f"viser's client is missing at {path}; reinstall viser (pip install --force-reinstall viser)"
        )
    return path


#: run first in the client page: take ``?token=`` (any spelling the server accepts) out of the
#: address bar (the server set its cookie with the page; the view's own options stay). The same
#: as ``backend.server.auth.STRIP_TOKEN_JS`` (this package sits below the server's).
STRIP_TOKEN_JS = (
    "(function(){var u=new URL(location.href),k=[];u.searchParams.forEach(function(v,n){"
    "if(n.trim().toLowerCase()==='token')k.push(n)});if(k.length){k.forEach(function(n)"
    "{u.searchParams.delete(n)});history.replaceState(history.state,'',u.pathname+u.search+u.hash)}})();"
)


@lru_cache(maxsize=1)
def client_html() -> tuple[bytes, bytes]:
    """viser's client page as ``(plain, gzipped)`` bytes (read once), with
    :data:`STRIP_TOKEN_JS` as the first script of its ``<head>``."""
    raw = client_html_path().read_bytes()
    head = raw.find(b"<head>")
    if head >= 0:
        at = head + len(b"<head>")
        raw = raw[:at] + f"<script>{STRIP_TOKEN_JS}</script>".encode() + raw[at:]
    return raw, gzip.compress(raw, compresslevel=6)


def _upstream_host(host: str) -> str:
    if host in ("", "0.0.0.0"):
        return "127.0.0.1"
    if host == "::":
        return "::1"
    return host


def mount_viewer(
    app: FastAPI,
    viewer: SkeletonViewer,
    auth_dependency: Callable | None = None,
    *,
    prefix: str = "/view",
) -> None:
    """Add the 3D view's pages and WebSocket relay to ``app`` (see the module docstring).

    Parameters
    ----------
    app : FastAPI
    viewer : SkeletonViewer
        May be started later (e.g. in the app's lifespan); the relay closes WebSockets with
        code 1013 while it is not running.
    auth_dependency : callable, optional
        A FastAPI dependency applied to every route, WebSocket included; it should take an
        ``HTTPConnection`` and raise ``HTTPException`` (401/403) to refuse.
    prefix : str
        URL prefix of the routes (default ``/view``).
    """
    if not prefix.startswith("/") or prefix.endswith("/"):
        raise ValueError(f"prefix must start and not end with '/', got {prefix!r}")
    if auth_dependency is not None:
        _check_dependency(auth_dependency)
    deps = [Depends(auth_dependency)] if auth_dependency is not None else []
    router = APIRouter()

    @router.get(prefix, include_in_schema=False, dependencies=deps)
    async def view_index(request: Request) -> RedirectResponse:
        q = f"?{request.url.query}" if request.url.query else ""
        return RedirectResponse(f"{prefix}/body{q}", status_code=307)

    @router.get(prefix + "/{view}", include_in_schema=True, dependencies=deps,
                summary="The 3D view (viser client page): body or hand")  # fmt: skip
    async def view_page(view: str, request: Request) -> Response:
        if view not in VIEWS:
            raise HTTPException(404, f"unknown view {view!r}; views are {', '.join(VIEWS)}")
        if "initialCameraPosition" not in request.query_params:
            params = dict(request.query_params)
            params.update(viewer.camera(view).query())
            return RedirectResponse(f"{prefix}/{view}?{urlencode(params, safe=',')}", status_code=307)
        plain, zipped = client_html()
        headers = {"Cache-Control": "no-cache", "Vary": "Accept-Encoding"}
        if "gzip" in request.headers.get("accept-encoding", ""):
            headers["Content-Encoding"] = "gzip"
            return Response(zipped, media_type="text/html; charset=utf-8", headers=headers)
        return Response(plain, media_type="text/html; charset=utf-8", headers=headers)

    @router.websocket(prefix + "/{view}", dependencies=deps)
    async def view_socket(websocket: WebSocket, view: str) -> None:
        if view not in VIEWS:  # accepted, then closed: the client sees the code and the reason
            await websocket.accept()
            await websocket.close(code=1008, reason=f"unknown view {view!r}")
            return
        if not viewer.running:
            await _refuse(websocket, "the 3D view is not running")
            return
        headers = getattr(viewer, "upstream_headers", None)  # viser's key (backend.viewer.viser_guard)
        await _relay(websocket, f"ws://{_upstream_host(viewer.host)}:{viewer.port}/", headers)

    app.include_router(router)


def _check_dependency(dep: Callable) -> None:
    """Refuse a dependency that cannot run on a WebSocket route (one taking a ``Request``)."""
    import inspect
    import typing

    try:
        hints = typing.get_type_hints(dep)
    except Exception:  # noqa: BLE001 - unresolvable annotations: let FastAPI judge
        hints = {}
    for name, param in inspect.signature(dep).parameters.items():
        ann = hints.get(name, param.annotation)
        is_request = (isinstance(ann, type) and issubclass(ann, Request)) or (
            isinstance(ann, str) and ann.rsplit(".", 1)[-1] == "Request"
        )
        if is_request:
            raise TypeError(
                f"auth_dependency's parameter {name!r} is a Request, which WebSocket routes do "
                "not have: annotate it as starlette.requests.HTTPConnection (headers, cookies "
                "and query parameters work the same)"
            )


async def _refuse(websocket: WebSocket, reason: str) -> None:
    """Accept, then close with :data:`CLOSE_UNAVAILABLE` so the client sees why (it retries)."""
    await websocket.accept()
    await websocket.close(code=CLOSE_UNAVAILABLE, reason=reason)


async def _relay(websocket: WebSocket, upstream_url: str, headers: dict | None = None) -> None:
    """Connect to ``upstream_url`` with the client's subprotocols and copy frames both ways."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed, InvalidHandshake

    subprotocols = list(websocket.scope.get("subprotocols") or [])
    try:
        upstream = await connect(
            upstream_url,
            subprotocols=subprotocols or None,
            additional_headers=headers,
            max_size=None,
            compression=None,
            open_timeout=5,
            ping_interval=None,
        )
    except (OSError, InvalidHandshake, asyncio.TimeoutError) as exc:
        log.warning("3D view relay: cannot reach viser at %s: %s", upstream_url, exc)
        await _refuse(websocket, "the 3D view is not reachable")
        return
    try:
        await websocket.accept(subprotocol=upstream.subprotocol)

        async def client_to_upstream() -> None:
            while True:
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                if msg.get("bytes") is not None:
                    await upstream.send(msg["bytes"])
                elif msg.get("text") is not None:
                    await upstream.send(msg["text"])

        async def upstream_to_client() -> None:
            async for data in upstream:
                if isinstance(data, bytes):
                    await websocket.send_bytes(data)
                else:
                    await websocket.send_text(data)

        tasks = [asyncio.create_task(client_to_upstream()), asyncio.create_task(upstream_to_client())]
        done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in pending:
            t.cancel()
        for t in pending:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        for t in done:
            exc = t.exception()
            if exc is not None and not isinstance(exc, (ConnectionClosed, WebSocketDisconnect, RuntimeError)):
                log.warning("3D view relay ended: %r", exc)
    finally:
        await upstream.close()
        if websocket.client_state == WebSocketState.CONNECTED:
            with contextlib.suppress(Exception):
                await websocket.close()
