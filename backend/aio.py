"""Small asyncio helpers shared by the ingest sources, the relay and the session tasks."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable

__all__ = ["cancel_and_wait", "open_udp_endpoint", "UdpEndpoint"]


async def cancel_and_wait(task: asyncio.Task | None) -> None:
    """Cancel ``task`` (if any) and wait until it has ended; its cancellation is swallowed."""
    if task is None:
        return
    task.cancel()
    try:
        await task
    except asyncio.CancelledError:
        pass


async def open_udp_endpoint(
    host: str, port: int, rcvbuf_bytes: int, protocol_factory: Callable[[], asyncio.DatagramProtocol]
) -> asyncio.DatagramTransport:
    """A datagram endpoint bound to ``(host, port)`` (IPv6 when ``host`` has a colon), asking the
    kernel for a receive buffer of ``rcvbuf_bytes`` (best effort) so bursts are not dropped."""
    loop = asyncio.get_running_loop()
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
    except OSError:
        pass
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    transport, _ = await loop.create_datagram_endpoint(protocol_factory, sock=sock)
    return transport


class UdpEndpoint:
    """What a UDP source shares: its datagram transport (set by its ``start()``, from
    :func:`open_udp_endpoint`), whether it runs, and the address it is bound to."""

    _transport: asyncio.DatagramTransport | None = None

    @property
    def running(self) -> bool:
        return self._transport is not None

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)`` (the real port when 0 was asked for)."""
        if self._transport is None:
            raise RuntimeError(f"{type(self).__name__} is not started")
        return self._transport.get_extra_info("sockname")[:2]
