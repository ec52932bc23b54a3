"""UDP ingest: an asyncio datagram endpoint feeding an :class:`~backend.ingest.hub.Ingest`."""

from __future__ import annotations

import asyncio
import time
from functools import partial

from backend.aio import UdpEndpoint, open_udp_endpoint
from backend.ingest.hub import Ingest

__all__ = ["UdpSource", "DEFAULT_UDP_PORT"]

DEFAULT_UDP_PORT = 9870


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, source: UdpSource):
        self.source = source

    def datagram_received(self, data: bytes, addr) -> None:
        src = self.source
        src.ingest.feed_datagram(
            data, time.time(), reply=partial(src._reply, addr=addr) if src.nack else None
        )
        src._schedule_flush()

    def error_received(self, exc) -> None:  # ICMP errors etc.: count, never stop
        self.source.ingest.stats.bad["socket_error"] += 1


class UdpSource(UdpEndpoint):
    """Listen for gateway datagrams on ``host:port`` (port 0 picks a free one).

    Use from a running loop: ``await src.start()`` ... ``await src.stop()``. When the jitter
    buffer holds a datagram (one arrived ahead of a gap), a timer releases it when it is due;
    in-order traffic needs no timer, so an idle or healthy link costs no wake-ups.

    With ``nack`` (default), a gap is answered with a NACK to the datagram's sender, asking the
    gateway to send the missing datagrams again while the jitter buffer waits for them.
    """

    name = "udp"

    def __init__(
        self,
        ingest: Ingest,
        host: str = "127.0.0.1",
        port: int = DEFAULT_UDP_PORT,
        *,
        rcvbuf_bytes: int = 4 * 1024 * 1024,
        nack: bool = True,
    ):
        self.ingest = ingest
        self.nack = nack
        self.host, self.port = host, port
        self.rcvbuf_bytes = rcvbuf_bytes
        self._transport: asyncio.DatagramTransport | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_due = float("inf")
        self._loop: asyncio.AbstractEventLoop | None = None

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._transport = await open_udp_endpoint(
            self.host, self.port, self.rcvbuf_bytes, lambda: _Protocol(self)
        )

    def _reply(self, data: bytes, addr) -> None:
        if self._transport is not None:
            self._transport.sendto(data, addr)

    def _schedule_flush(self) -> None:
        due = self.ingest.next_flush_due()
        if due is None or due >= self._timer_due or self._loop is None:
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_due = due
        self._timer = self._loop.call_later(max(0.0, due - time.time()) + 0.0002, self._on_timer)

    def _on_timer(self) -> None:
        self._timer, self._timer_due = None, float("inf")
        try:
            self.ingest.flush()
        except Exception:  # noqa: BLE001 - never stop ingest
            self.ingest.stats.listener_errors += 1
        self._schedule_flush()

    async def stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer, self._timer_due = None, float("inf")
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self.ingest.flush(force=True)
