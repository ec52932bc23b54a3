"""SlimeVR ingest: a UDP endpoint (port 6969 by default) for SlimeVR trackers and owoTrack
phones, feeding the :class:`~backend.ingest.slimevr_feed.SlimeVRFeed` of an
:class:`~backend.ingest.hub.Ingest`, and a heartbeat a second to every board it heard from."""

from __future__ import annotations

import asyncio
import time
from functools import partial

from backend.aio import UdpEndpoint, open_udp_endpoint
from backend.ingest.hub import Ingest
from backend.ingest.slimevr_feed import address_key
from backend.protocol.slimevr import DEFAULT_SLIMEVR_PORT

__all__ = ["SlimeVRSource", "DEFAULT_SLIMEVR_PORT", "HEARTBEAT_S"]

#: how often the server's heartbeat goes to every board, s (the firmware waits 3 s at most)
HEARTBEAT_S = 1.0


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, source: SlimeVRSource):
        self.source = source

    def datagram_received(self, data: bytes, addr) -> None:
        src = self.source
        src.ingest.slimevr.feed(
            data, time.time(), address_key(addr[0], addr[1]), reply=partial(src.send, addr=addr)
        )

    def error_received(self, exc) -> None:  # ICMP errors (a tracker gone): count, never stop
        self.source.ingest.stats.bad["socket_error"] += 1


class SlimeVRSource(UdpEndpoint):
    """Listen for SlimeVR trackers on ``host:port`` (port 0 picks a free one; the server's
    setting 0 means off and never builds one). Use from a running loop: ``await src.start()`` ...
    ``await src.stop()``."""

    name = "slimevr"

    def __init__(self, ingest: Ingest, host: str = "0.0.0.0", port: int = DEFAULT_SLIMEVR_PORT):
        self.ingest = ingest
        self.host, self.port = host, port
        self._transport: asyncio.DatagramTransport | None = None
        self._timer: asyncio.TimerHandle | None = None

    async def start(self) -> None:
        self._transport = await open_udp_endpoint(self.host, self.port, 1024 * 1024, lambda: _Protocol(self))
        self._timer = asyncio.get_running_loop().call_later(HEARTBEAT_S, self._beat)

    def send(self, data: bytes, addr) -> None:
        if self._transport is not None:
            self._transport.sendto(data, addr)

    def _beat(self) -> None:
        try:
            self.ingest.slimevr.heartbeat()
        except Exception:  # noqa: BLE001 - never stop ingest
            self.ingest.stats.listener_errors += 1
        if self._transport is not None:
            self._timer = asyncio.get_running_loop().call_later(HEARTBEAT_S, self._beat)

    async def stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
