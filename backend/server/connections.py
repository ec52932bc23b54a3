"""Connection floods: a cap on open connections, a request-read timeout, slow WebSocket clients.

uvicorn (0.58) has ``limit_concurrency`` (answer 503 once as many connections or tasks are open)
and ``timeout_keep_alive`` (close an idle connection after its response), but nothing that closes
a connection whose request never completes: 20,000 half-sent requests held 20,000 file
descriptors until the process ran out (normal requests and checkpoint writes failed). And a
WebSocket client that never reads fills its buffer: the server's send then waits forever, and
closing it waits for the buffer to drain, so its descriptor is never given back.

:class:`ConnectionGuard` makes uvicorn protocol classes that fix this below the ASGI app:

- every HTTP connection must send its whole request (headers and body) within
  ``header_timeout_s`` of opening, or of its previous response; otherwise it is closed
  (``header_timeouts``). One sweep a second checks them all;
- at most ``max_connections`` are open (HTTP and WebSocket): a new one beyond it first closes the
  connection that has waited longest for its request (``evicted``: a flood of half-sent requests
  cannot lock out a real one), else, when every open connection is busy or a WebSocket, it is
  refused at once (``refused``);
- a WebSocket closed while its send buffer is full is cut (``transport.abort()``), since the close
  frame could never be delivered (``aborted``).

:class:`ConnectionCounters` holds the counts, shared with the live WebSocket route (its client
cap and slow clients) and shown by ``GET /api/health`` (``connections``).
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from dataclasses import dataclass

__all__ = [
    "ConnectionCounters",
    "ConnectionGuard",
    "WS_TRY_AGAIN_LATER",
    "WS_SLOW_CLIENT",
    "WS_SEND_BUFFER_BYTES",
    "WS_CLOSE_TIMEOUT_S",
]

log = logging.getLogger("imucap.server")

#: close code of a live WebSocket over ``--ws-max-clients`` (RFC 6455 "try again later")
WS_TRY_AGAIN_LATER = 1013
#: close code of a live WebSocket dropped as slow (RFC 6455 "policy violation"); a client whose
#: buffer is full never sees it: its connection is cut
WS_SLOW_CLIENT = 1008


#: kernel send buffer of a WebSocket connection, bytes (a second of poses at 240 Hz; Linux
#: doubles it): instead of autotuning up to 4 MB a client, so a client that stops reading is
#: found within ``ws_send_timeout_s`` plus a few seconds
WS_SEND_BUFFER_BYTES = 256 * 1024


#: how long a closed WebSocket waits for the client's close frame before the connection goes, s
#: (uvicorn waits 10: a refused client would hold its descriptor that long)
WS_CLOSE_TIMEOUT_S = 2.0


@dataclass
class ConnectionCounters:
    """What the guard and the live WebSocket route counted (since the start)."""

    open: int = 0  # HTTP and WebSocket connections open now (the guard's count; 0 without it)
    guarded: bool = False  # True when the server runs with the guard (``imucap serve``)
    accepted: int = 0
    refused: int = 0  # over max_connections with nothing to close
    evicted: int = 0  # closed to make room: waited longest for their request
    header_timeouts: int = 0  # closed: request not complete within the timeout
    aborted: int = 0  # WebSockets cut: closed with a full send buffer
    ws_clients: int = 0  # live WebSocket clients now
    ws_refused: int = 0  # over ws_max_clients (closed with 1013)
    ws_slow_dropped: int = 0  # dropped as slow (not taking messages)
    refused_host: int = 0  # requests for a name not allowed (421; WebSockets closed with 4403)
    refused_origin: int = 0  # from another site or port (403; WebSockets closed with 4403)

    def snapshot(self) -> dict:
        return dict(self.__dict__)


class ConnectionGuard:
    """Protocol classes for uvicorn (``http=`` and ``ws=``) that cap and time out connections.

    Parameters
    ----------
    counters : ConnectionCounters
        Where to count (the app's ``ctx.connections``).
    max_connections : int
        Open connections at most (HTTP and WebSocket).
    header_timeout_s : float
        Time a connection has to send its whole request, s.
    """

    def __init__(self, counters: ConnectionCounters, max_connections: int, header_timeout_s: float):
        if max_connections < 1 or not header_timeout_s > 0:
            raise ValueError("max_connections must be >= 1 and header_timeout_s > 0")
        self.counters = counters
        self.max_connections = max_connections
        self.header_timeout_s = header_timeout_s
        self.http: dict = {}  # open HTTP connections (not upgraded), longest waiting first
        self.ws: set = set()
        self._sweep: asyncio.TimerHandle | None = None
        counters.guarded = True

    # ---- HTTP ------------------------------------------------------------------------------
    def http_protocol(self) -> type:
        """uvicorn's HTTP protocol (httptools if installed, else h11) with the guard."""
        try:
            from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as base
        except ImportError:  # pragma: no cover - httptools is a dependency of uvicorn[standard]
            from uvicorn.protocols.http.h11_impl import H11Protocol as base
        guard = self

        class GuardedHttp(base):
            waiting_since: float | None = None  # monotonic s: waiting for a request since

            def connection_made(self, transport):
                super().connection_made(transport)
                self.waiting_since = time.monotonic()
                guard.opened(self)

            def connection_lost(self, exc):
                guard.http.pop(self, None)
                guard.count_open()
                super().connection_lost(exc)

            def on_response_complete(self):
                super().on_response_complete()
                self.waiting_since = time.monotonic()
                if guard.http.pop(self, None) is not None:  # to the end: it waits the shortest now
                    guard.http[self] = True

            def handle_websocket_upgrade(self, *args):
                guard.http.pop(self, None)
                super().handle_websocket_upgrade(*args)

        return GuardedHttp

    def ws_protocol(self) -> type:
        """uvicorn's WebSocket protocol (websockets, sans-I/O) with the guard."""
        from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

        guard = self

        class GuardedWebSocket(WebSocketsSansIOProtocol):
            def connection_made(self, transport):
                super().connection_made(transport)
                self.close_timeout = WS_CLOSE_TIMEOUT_S
                sock = transport.get_extra_info("socket")
                if sock is not None:  # bounded kernel buffer: a stuck client is found in seconds
                    try:
                        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, WS_SEND_BUFFER_BYTES)
                    except OSError:
                        pass
                guard.ws.add(self)
                guard.count_open()

            def connection_lost(self, exc):
                guard.ws.discard(self)
                guard.count_open()
                super().connection_lost(exc)

            async def send(self, message):
                if (
                    message["type"] == "websocket.close"
                    and self.handshake_complete
                    and not self.writable.is_set()
                ):
                    guard.counters.aborted += 1
                    self.transport.abort()  # the close frame could never go out
                    return
                await super().send(message)

            async def run_asgi(self):
                await super().run_asgi()
                if not self.writable.is_set():  # closing would wait for a buffer that never drains
                    guard.counters.aborted += 1
                    self.transport.abort()

        return GuardedWebSocket

    # ---- bookkeeping -----------------------------------------------------------------------
    def count_open(self) -> None:
        self.counters.open = len(self.http) + len(self.ws)

    @staticmethod
    def waiting(p) -> bool:
        """True if HTTP connection ``p`` has not sent its whole request yet (or idles between two)."""
        c = p.cycle
        return c is None or c.response_complete or (not c.response_started and c.more_body)

    def opened(self, p) -> None:
        self.counters.accepted += 1
        if len(self.http) + len(self.ws) >= self.max_connections:
            oldest = next((q for q in self.http if self.waiting(q)), None)
            if oldest is not None:
                self.counters.evicted += 1
                del self.http[oldest]
                oldest.transport.abort()
            else:
                self.counters.refused += 1
                p.transport.abort()
                return
        self.http[p] = True
        self.count_open()
        if self._sweep is None:
            self._sweep = asyncio.get_running_loop().call_later(1.0, self.sweep)

    def sweep(self) -> None:
        """Close the connections that have waited longer than the timeout for their request."""
        self._sweep = None
        now = time.monotonic()
        for p in list(self.http):
            if self.waiting(p) and now - p.waiting_since > self.header_timeout_s:
                self.counters.header_timeouts += 1
                del self.http[p]
                p.transport.abort()
        self.count_open()
        if self.http:
            self._sweep = asyncio.get_running_loop().call_later(1.0, self.sweep)
