"""UDP ingest: an asyncio datagram endpoint feeding an :class:`~backend.ingest.hub.Ingest`."""

from __future__ import annotations

import asyncio
import socket
import time

from backend.ingest.hub import Ingest

__all__ = ["UdpSource", "DEFAULT_UDP_PORT"]

DEFAULT_UDP_PORT = 9870


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, ingest: Ingest):
        self.ingest = ingest

    def datagram_received(self, data: bytes, addr) -> None:
        self.ingest.feed_datagram(data, time.time())

    def error_received(self, exc) -> None:  # ICMP errors etc.: count, never stop
        self.ingest.stats.bad["socket_error"] += 1


class UdpSource:
    """Listen for gateway datagrams on ``host:port`` (port 0 picks a free one).

    Use from a running loop: ``await src.start()`` ... ``await src.stop()``. A background task
    flushes the jitter buffer every ``flush_interval_s``.
    """

    name = "udp"

    def __init__(self, ingest: Ingest, host: str = "127.0.0.1", port: int = DEFAULT_UDP_PORT,
                 *, rcvbuf_bytes: int = 4 * 1024 * 1024, flush_interval_s: float = 0.005):
        self.ingest = ingest
        self.host, self.port = host, port
        self.rcvbuf_bytes = rcvbuf_bytes
        self.flush_interval_s = flush_interval_s
        self._transport: asyncio.DatagramTransport | None = None
        self._flusher: asyncio.Task | None = None

    @property
    def running(self) -> bool:
        return self._transport is not None

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)`` (the real port when 0 was asked for)."""
        if self._transport is None:
            raise RuntimeError("UdpSource is not started")
        return self._transport.get_extra_info("sockname")[:2]

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf_bytes)
        except OSError:
            pass
        sock.bind((self.host, self.port))
        self._transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self.ingest), sock=sock)
        self._flusher = loop.create_task(self._flush_loop())

    async def _flush_loop(self) -> None:
        while True:
            await asyncio.sleep(self.flush_interval_s)
            try:
                self.ingest.flush()
            except Exception:  # noqa: BLE001 - never stop ingest
                self.ingest.stats.listener_errors += 1

    async def stop(self) -> None:
        if self._flusher is not None:
            self._flusher.cancel()
            try:
                await self._flusher
            except asyncio.CancelledError:
                pass
            self._flusher = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self.ingest.flush(force=True)
