"""CAN ingest through python-can: any interface it supports, configured the python-can way.

``CanSource(ingest, interface="slcan", channel="/dev/ttyACM0", bitrate=1_000_000)``;
``interface`` / ``channel`` / ``bitrate`` / ``fd`` / ``data_bitrate`` go to :class:`can.Bus`
(extra interface options in ``bus_options``), or pass an open ``bus``. A :class:`can.Notifier`
on the running asyncio loop calls back on the loop, so the ingest stays single-threaded.
"""

from __future__ import annotations

import asyncio

import can

from backend.ingest.hub import Ingest

__all__ = ["CanSource", "parse_can_spec", "parse_can_options"]


def parse_can_options(items: list[str] | None) -> dict:
    """``["KEY=VALUE", ...]`` (the CLI's ``--can-option``) -> interface options; integers and
    ``true``/``false`` are converted. Raises ValueError on an item without ``=``."""
    out: dict = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"expected KEY=VALUE, got {item!r}")
        low = value.lower()
        out[key] = (
            int(value) if value.lstrip("-").isdigit() else {"true": True, "false": False}.get(low, value)
        )
    return out


def parse_can_spec(spec: str) -> tuple[str, str | None]:
    """``"INTERFACE[:CHANNEL]"`` -> ``(interface, channel)``, e.g. ``"slcan:/dev/ttyACM0"``."""
    if not spec or spec.startswith(":"):
        raise ValueError(f"expected INTERFACE[:CHANNEL], e.g. socketcan:can0, got {spec!r}")
    iface, _, channel = spec.partition(":")
    return iface, (channel or None)


class _Listener(can.Listener):
    def __init__(self, ingest: Ingest, gateway_id: int):
        self.ingest = ingest
        self.gateway_id = gateway_id

    def on_message_received(self, msg: can.Message) -> None:
        self.ingest.feed_can_message(msg, gateway_id=self.gateway_id)

    def on_error(self, exc: Exception) -> None:
        self.ingest.stats.bad["bus_error"] += 1


class CanSource:
    """Receive protocol frames from one CAN bus. ``gateway_id`` names the bus in the sample
    stream (default 256, outside the UDP gateways' usual ids).

    ``interface`` None with no ``bus`` uses python-can's own configuration (``~/can.ini``,
    ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE``); ``bitrate`` None leaves the bit rate
    to that configuration or to the interface (socketcan's is set with ``ip link``)."""

    name = "can"

    def __init__(
        self,
        ingest: Ingest,
        interface: str | None = None,
        channel: str | None = None,
        *,
        bitrate: int | None = None,
        fd: bool = False,
        data_bitrate: int | None = None,
        bus_options: dict | None = None,
        bus: can.BusABC | None = None,
        gateway_id: int = 256,
    ):
        self.ingest = ingest
        self.interface, self.channel = interface, channel
        self.bitrate, self.fd, self.data_bitrate = bitrate, fd, data_bitrate
        self.bus_options = dict(bus_options or {})
        self.gateway_id = gateway_id
        self.bus = bus
        self._own_bus = bus is None
        self._notifier: can.Notifier | None = None

    @property
    def running(self) -> bool:
        return self._notifier is not None

    def _open_bus(self) -> can.BusABC:
        kw = dict(self.bus_options)
        if self.bitrate is not None and self.interface != "virtual":
            kw.setdefault("bitrate", self.bitrate)
        if self.fd:
            kw.setdefault("fd", True)
            if self.data_bitrate is not None:
                kw.setdefault("data_bitrate", self.data_bitrate)
        return can.Bus(interface=self.interface, channel=self.channel, **kw)

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        if self.bus is None:
            self.bus = self._open_bus()
        self._notifier = can.Notifier(
            self.bus, [_Listener(self.ingest, self.gateway_id)], timeout=0.1, loop=loop
        )

    async def stop(self) -> None:
        if self._notifier is not None:
            notifier, self._notifier = self._notifier, None
            await asyncio.get_running_loop().run_in_executor(None, notifier.stop)
        if self._own_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None
