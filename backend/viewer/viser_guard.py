"""A key on viser's own loopback port: only the app's relay reaches the 3D view's viser.

viser (1.x) listens on a TCP port of its own (``websockets.asyncio.server.serve``) and has no
option for a token, an Origin check or a Unix socket. Without a guard any local process, and any
web page open in a browser on this machine (a WebSocket to ``ws://127.0.0.1:<port>`` needs no
permission), could watch the scene and use its panel. :func:`require_key` wraps the ``serve``
that viser calls so that every request it answers (its WebSocket and its static page) must carry
``X-Imucap-View-Key: <key>``; a browser cannot set that header on a WebSocket, and the key is a
fresh random one per view process, sent to the server over the process's private socket pair
(:mod:`backend.viewer.process`), never on a command line. Requests without it get ``403``.

It changes what ``websockets.asyncio.server.serve`` is in the process that calls it: the view's
own process calls it (nothing else there serves WebSockets). With ``--view-in-process`` (viser in
the server's process, :meth:`backend.viewer.scene.SkeletonViewer.require_key`) the server's own
WebSockets are not affected: uvicorn serves them with its own protocol classes, not ``serve``.
"""

from __future__ import annotations

import hmac
from http import HTTPStatus

__all__ = ["KEY_HEADER", "require_key"]

#: the header the relay sends to viser with the key
KEY_HEADER = "X-Imucap-View-Key"


def require_key(key: str) -> None:
    """Make every viser server started after this call, in this process, refuse requests
    without ``KEY_HEADER: key`` (HTTP 403). Calling it again replaces the key."""
    if len(key) < 16:
        raise ValueError("the view's key needs at least 16 characters (use secrets.token_urlsafe(32))")
    import websockets.asyncio.server as ws_server

    original = getattr(ws_server.serve, "imucap_original", ws_server.serve)
    expected = key.encode()

    def guarded_serve(handler, *args, process_request=None, **kwargs):
        def check(connection, request):
            given = request.headers.get(KEY_HEADER, "")
            if not hmac.compare_digest(given.encode("utf-8", "replace"), expected):
                return connection.respond(
                    HTTPStatus.FORBIDDEN,
                    "the 3D view is reached through the imucap server: open /view/body\n",
                )
            return None if process_request is None else process_request(connection, request)

        return original(handler, *args, process_request=check, **kwargs)

    guarded_serve.imucap_original = original
    ws_server.serve = guarded_serve
