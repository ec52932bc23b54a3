"""Take every connection the kernel has queued at each turn of the event loop, not one.

libuv, under uvloop (the event loop uvicorn picks), accepts one connection per loop turn (since
libuv 1.45, pull request "unix: don't accept() connections in a loop"). With the server busy
(UDP ingest and fusion, live WebSocket clients), a turn takes 5-50 ms: after a burst of 2,100
connections, a ``/api/health`` probe waited behind the hundred still queued, one turn each
(0.5-3 s), however cheap each of them was.

:class:`QueueDrain` watches a duplicate of each listening socket and accepts everything queued
(at most :data:`ACCEPT_PER_TURN`) each turn; uvloop makes the transports
(``loop.connect_accepted_socket``) and the server's protocol factory the protocols, as for the
connections uvloop accepts itself, so the connection guard sees them all. Each is set up in the
turn it was accepted (:meth:`QueueDrain.connect`), not in a task that starts a turn later.
:class:`DrainingServer` is uvicorn's ``Server`` with one; :func:`run_server` runs it as
``uvicorn.run`` would.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import sys
from collections.abc import Callable

import uvicorn

__all__ = ["ACCEPT_PER_TURN", "QueueDrain", "DrainingServer", "run_server"]

log = logging.getLogger("imucap.server")

#: connections taken from a listening socket's queue per loop turn at most (asyncio's own loop
#: takes up to its backlog)
ACCEPT_PER_TURN = 2048

#: how long accepting pauses when the process is out of descriptors, s (as asyncio does)
ACCEPT_RETRY_S = 1.0


class QueueDrain:
    """Accept what is queued on ``listening`` sockets each loop turn; ``factory()`` makes protocols.

    Parameters
    ----------
    listening : list of socket-like
        The server's listening sockets (anything with ``fileno()``); each is duplicated.
    factory : callable
        The protocol factory (uvicorn's, for the server's HTTP protocol class).
    loop : asyncio.AbstractEventLoop
        The running loop.
    """

    def __init__(self, listening, factory, loop: asyncio.AbstractEventLoop):
        self.factory = factory
        self.loop = loop
        self.socks = [socket.socket(fileno=os.dup(s.fileno())) for s in listening]
        self.accepted = 0
        self.paused: asyncio.TimerHandle | None = None

    def start(self) -> None:
        for s in self.socks:
            s.setblocking(False)
            self.loop.add_reader(s.fileno(), self.drain, s)

    def stop(self) -> None:
        if self.paused is not None:
            self.paused.cancel()
        for s in self.socks:
            self.loop.remove_reader(s.fileno())
            s.close()
        self.socks = []

    def drain(self, sock: socket.socket) -> None:
        """Accept up to :data:`ACCEPT_PER_TURN` connections queued on ``sock``."""
        for _ in range(ACCEPT_PER_TURN):
            try:
                conn, _ = sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionAbortedError:
                continue
            except OSError as exc:  # out of descriptors: pause, as asyncio does
                log.warning("accepting connections paused for %.0f s: %s", ACCEPT_RETRY_S, exc)
                self.pause()
                return
            self.accepted += 1
            self.connect(conn)

    def connect(self, conn: socket.socket) -> None:
        """Make accepted ``conn``'s transport and protocol now, in the turn it was accepted.

        ``loop.connect_accepted_socket`` does its work (the transport, the protocol, its
        ``connection_made`` scheduled) before its one ``await``. Run as a task it would start a
        turn later and the connection would read its request a turn later: under a flood, a
        turn of 10-30 ms, for every connection behind the flood (``/api/health``). Its coroutine
        is stepped here up to that ``await`` and on from the awaited future's callback, as
        Python 3.12's eager tasks start (3.11 has none), with no task made for it."""
        self.step(self.loop.connect_accepted_socket(self.factory, conn), conn)

    def step(self, coro, conn: socket.socket) -> None:
        """Run ``coro`` to its next ``await``; resumed when what it waits for is done."""
        try:
            waiting = coro.send(None)
        except StopIteration:
            return
        except Exception as exc:  # noqa: BLE001 - e.g. reset before it was made: that one goes
            log.debug("an accepted connection could not be set up: %r", exc)
            conn.close()
            return
        if isinstance(waiting, asyncio.Future):
            waiting.add_done_callback(lambda _f: self.step(coro, conn))
        else:  # a bare yield (``asyncio.sleep(0)``): on at the next turn
            self.loop.call_soon(self.step, coro, conn)

    def pause(self) -> None:
        for s in self.socks:
            self.loop.remove_reader(s.fileno())

        def resume():
            self.paused = None
            self.start()

        self.paused = self.loop.call_later(ACCEPT_RETRY_S, resume)


class DrainingServer(uvicorn.Server):
    """uvicorn's server with a :class:`QueueDrain` on its listening sockets; ``started()`` is
    called once the app's lifespan has started and the sockets listen."""

    drain: QueueDrain | None = None

    def __init__(self, config: uvicorn.Config, started: Callable[[], None] | None = None):
        super().__init__(config=config)
        self.started_hook = started

    async def startup(self, sockets=None) -> None:
        await super().startup(sockets)
        if self.started_hook is not None:
            self.started_hook()
        config, loop = self.config, asyncio.get_running_loop()

        def factory():
            return config.http_protocol_class(
                config=config, server_state=self.server_state, app_state=self.lifespan.state, _loop=loop
            )

        listening = [s for server in self.servers for s in server.sockets]
        self.drain = QueueDrain(listening, factory, loop)
        self.drain.start()

    async def shutdown(self, sockets=None) -> None:
        if self.drain is not None:
            self.drain.stop()
        await super().shutdown(sockets)


def run_server(config: uvicorn.Config, started: Callable[[], None] | None = None) -> None:
    """Run a :class:`DrainingServer` until it is stopped, as ``uvicorn.run(app, ...)`` runs its
    own (one process, no reload); exit 1 as it does when the server did not start."""
    server = DrainingServer(config, started)
    try:
        server.run()
    except KeyboardInterrupt:  # pragma: no cover - uvicorn handles the signal itself
        pass
    if not server.started:
        sys.exit(1)
