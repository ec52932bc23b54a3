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
  frame could never be delivered (``aborted``);
- a new connection is a cheap :class:`PendingRequest` until its request head is complete (2,000
  half-sent requests no longer cost 2,000 uvicorn protocols), and WebSocket handshakes are taken
  :data:`UPGRADE_TURN_S` of work a loop turn, and none while new connections come in or plain
  requests are being answered (for :data:`UPGRADE_HOLD_S` at most), so a burst of them does not
  hold up what is queued behind it (``/api/health``).

:class:`ConnectionCounters` holds the counts, shared with the live WebSocket route (its client
cap and slow clients) and shown by ``GET /api/health`` (``connections``).
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections import deque
from dataclasses import dataclass

__all__ = [
    "ConnectionCounters",
    "ConnectionGuard",
    "PendingRequest",
    "PENDING_HEAD_BYTES",
    "WS_TRY_AGAIN_LATER",
    "WS_SLOW_CLIENT",
    "WS_SEND_BUFFER_BYTES",
    "WS_CLOSE_TIMEOUT_S",
    "UPGRADE_TURN_S",
    "UPGRADE_HOLD_S",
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


#: time spent on queued WebSocket handshakes a loop turn, s (at least one is taken): each turn
#: of a burst of them is this much longer at most
UPGRADE_TURN_S = 0.005

#: how long queued WebSocket handshakes wait at most, s, while new connections come in or plain
#: requests are being answered; then one turn's share (:data:`UPGRADE_TURN_S`) is taken and they
#: may wait again: a handshake in a flood of connections still goes on, 5 ms of them per 50 ms
UPGRADE_HOLD_S = 0.05

#: how often held WebSocket handshakes look again whether they may go on, s
UPGRADE_RECHECK_S = 0.002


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
    requests: int = 0  # plain HTTP requests being answered now (head in, response not complete)
    upgrades_held: int = 0  # times queued WebSocket handshakes waited for new connections or requests
    ws_left_queued: int = 0  # WebSocket clients gone before their queued handshake was taken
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
        self.upgrades: deque = deque()  # PendingRequests with a WebSocket handshake, in turn
        self._upgrading: asyncio.Handle | None = None
        self.opened_seen = 0  # counters.accepted when the handshakes last looked
        self.held_since: float | None = None  # perf_counter s: handshakes waiting since
        counters.guarded = True

    # ---- HTTP ------------------------------------------------------------------------------
    def http_protocol(self) -> type:
        """The HTTP protocol class for uvicorn: a :class:`PendingRequest` factory with the guard.

        A connection is a cheap :class:`PendingRequest` until its request head is complete, then
        uvicorn's own protocol (httptools if installed, else h11) with the guard takes over.
        """
        return PendingRequest.factory(self, self.guarded_http_class())

    def guarded_http_class(self) -> type:
        """uvicorn's HTTP protocol (httptools if installed, else h11) with the guard."""
        try:
            from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as base
        except ImportError:  # pragma: no cover - httptools is a dependency of uvicorn[standard]
            from uvicorn.protocols.http.h11_impl import H11Protocol as base
        guard = self

        class GuardedHttp(base):
            waiting_since: float | None = None  # monotonic s: waiting for a request since
            answering = 0  # requests of this connection whose response is not complete

            def connection_lost(self, exc):
                guard.http.pop(self, None)
                guard.count_open()
                guard.counters.requests -= self.answering
                self.answering = 0
                super().connection_lost(exc)

            def on_headers_complete(self):
                cycle = self.cycle
                super().on_headers_complete()
                if self.cycle is not cycle:  # a request (not a WebSocket handshake) came
                    self.answering += 1
                    guard.counters.requests += 1

            def on_response_complete(self):
                if self.answering:
                    self.answering -= 1
                    guard.counters.requests -= 1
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
                if self.transport.is_closing():  # the client left while its handshake waited
                    guard.counters.ws_left_queued += 1
                    return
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
        """Count new HTTP connection ``p`` in, making room (or refusing it) at the cap."""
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

    def upgrade_later(self, pending) -> None:
        """Queue ``pending`` (its head a WebSocket handshake), taken :data:`UPGRADE_TURN_S` of
        work a loop turn (at least one).

        A handshake costs about a millisecond (uvicorn's and websockets' parsing, the ASGI
        app's checks, the route's first messages): a burst of 100 of them taken in one turn
        kept every connection behind them in the kernel's queue (a ``/api/health`` probe) for
        its whole length. Queued, it counts as a WebSocket: never evicted, never timed out."""
        self.http.pop(pending, None)
        self.ws.add(pending)
        self.upgrades.append(pending)
        if self._upgrading is None:  # a new burst: its own connection is no reason to wait
            self.opened_seen = self.counters.accepted
            self._upgrading = asyncio.get_running_loop().call_soon(self.upgrade_next)

    def upgrade_next(self) -> None:
        """Hand over queued WebSocket handshakes for one loop turn's share of time, unless
        connections came in since the last look or plain requests are being answered: then they
        wait (:meth:`hold_upgrades`)."""
        self._upgrading = None
        if self.hold_upgrades():
            self._upgrading = asyncio.get_running_loop().call_later(UPGRADE_RECHECK_S, self.upgrade_next)
            return
        t_end = time.perf_counter() + UPGRADE_TURN_S
        while self.upgrades:
            pending = self.upgrades.popleft()
            self.ws.discard(pending)
            if pending.transport.is_closing():  # the client left while it waited
                self.counters.ws_left_queued += 1
                continue
            pending.hand_over()
            if time.perf_counter() > t_end:
                break
        if self.upgrades:
            self._upgrading = asyncio.get_running_loop().call_soon(self.upgrade_next)

    def hold_upgrades(self) -> bool:
        """True if queued WebSocket handshakes should wait: connections were opened since the
        last look (their requests, a ``/api/health`` among them, come first) or plain requests
        are being answered, and they have not waited :data:`UPGRADE_HOLD_S` yet.

        A handshake and the route's first messages cost about a millisecond of the loop each,
        the request behind a burst of them a few turns: taken in the same turns, a hundred of
        them made each of those turns 10-25 ms longer."""
        now = time.perf_counter()
        busy = self.counters.accepted != self.opened_seen or self.counters.requests > 0
        self.opened_seen = self.counters.accepted
        if busy and (self.held_since is None or now - self.held_since < UPGRADE_HOLD_S):
            if self.held_since is None:
                self.held_since = now
                self.counters.upgrades_held += 1
            return True
        self.held_since = None
        return False

    def promoted(self, pending, p) -> None:
        """HTTP connection ``pending`` is now ``p`` (its request head came), as old as it was."""
        p.waiting_since = pending.waiting_since
        self.http.pop(pending, None)
        self.http[p] = True  # (a WebSocket handshake leaves again in handle_websocket_upgrade)


#: a request head longer than this is handed to uvicorn's parser as it is (which answers it)
PENDING_HEAD_BYTES = 64 * 1024


class PendingRequest(asyncio.Protocol):
    """A new HTTP connection until its request head is complete: its bytes kept, nothing parsed.

    uvicorn's protocol costs tens of microseconds a connection to make (its parser, flow control,
    addresses, ...): paid for the 2,000 half-sent requests of a flood, that kept the server from
    the connections queued behind them (a ``/api/health`` probe) for a few hundred milliseconds.
    A pending connection costs a few object fields and a search of its bytes; the guard counts
    it, times it out and evicts it like any other (``cycle`` None: waiting for its request).

    Handed over to the guarded uvicorn protocol (``transport.set_protocol``, as uvicorn upgrades
    to a WebSocket) when the head ends (an empty line; a WebSocket handshake waits for its turn,
    :meth:`ConnectionGuard.upgrade_later`), when it grows beyond
    :data:`PENDING_HEAD_BYTES`, or at once when the bytes cannot be the start of a request line
    (garbage, TLS), so uvicorn's parser answers those as before (a wrong guess only hands over
    early).
    """

    cycle = None  # for ConnectionGuard.waiting: no request yet

    def __init__(self, guard, http_class, config, server_state, app_state, _loop=None):
        self.guard = guard
        self.http_class = http_class
        self.uvicorn_args = (config, server_state, app_state, _loop)
        self.transport = None
        self.waiting_since = 0.0
        self.head = bytearray()
        self.line_checked = False  # the request line is complete and was looked at
        self.queued = False  # a WebSocket handshake waiting for its turn (ConnectionGuard.upgrades)

    @classmethod
    def factory(cls, guard, http_class) -> type:
        """A subclass uvicorn can make as it makes its own (``config=``, ``server_state=``, ...)."""

        class GuardedPendingRequest(cls):
            def __init__(self, config, server_state, app_state, _loop=None):
                super().__init__(guard, http_class, config, server_state, app_state, _loop)

        return GuardedPendingRequest

    # ---- asyncio.Protocol --------------------------------------------------------------------
    def connection_made(self, transport) -> None:
        self.transport = transport
        self.waiting_since = time.monotonic()
        self.uvicorn_args[1].connections.add(self)  # uvicorn's shutdown closes it
        self.guard.opened(self)

    def data_received(self, data: bytes) -> None:
        head = self.head
        start = len(head)
        head += data  # in place (a bytearray): a byte at a time costs no copies of the rest
        if not self.line_checked:
            end = head.find(b"\n", start)
            if end >= 0:
                self.line_checked = True
                if not self.request_line(bytes(head[:end])):
                    return self.hand_over()
            elif not 65 <= head[0] <= 90:  # a method starts with a capital "A".."Z"
                return self.hand_over()
        if self.queued:
            return
        if head.find(b"\n\r\n", max(0, start - 2)) >= 0 or head.find(b"\n\n", max(0, start - 1)) >= 0:
            if b"upgrade:" in head.lower():  # a WebSocket handshake: in turn
                self.queued = True
                self.guard.upgrade_later(self)
            else:
                self.hand_over()
        elif len(head) > PENDING_HEAD_BYTES:
            self.hand_over()

    def connection_lost(self, exc) -> None:
        self.uvicorn_args[1].connections.discard(self)
        self.guard.http.pop(self, None)
        self.guard.ws.discard(self)  # a queued handshake (left in the queue: skipped there)
        self.guard.count_open()

    # ---- uvicorn's server calls these on every connection (graceful shutdown) ----------------
    def shutdown(self) -> None:
        self.transport.close()

    def retire(self, within: float) -> None:
        """Nothing to do: the uvicorn protocol made later sees the lame duck itself."""

    # ---- own ---------------------------------------------------------------------------------
    @staticmethod
    def request_line(line: bytes) -> bool:
        """True if ``line`` (without its newline) looks like ``METHOD target HTTP/x.y``."""
        parts = line.rstrip(b"\r").split(b" ")
        return len(parts) == 3 and parts[0].isalpha() and parts[2].startswith(b"HTTP/")

    def hand_over(self) -> None:
        """Make uvicorn's protocol for this connection and give it the bytes so far."""
        config, server_state, app_state, loop = self.uvicorn_args
        server_state.connections.discard(self)
        p = self.http_class(config=config, server_state=server_state, app_state=app_state, _loop=loop)
        self.transport.set_protocol(p)
        p.connection_made(self.transport)
        self.guard.promoted(self, p)
        head, self.head = bytes(self.head), bytearray()
        p.data_received(head)
