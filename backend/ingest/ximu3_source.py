"""x-io x-IMU3 sensors live, through x-io's own ``ximu3`` package (PyPI; its API 1.9).

``Ximu3Source(ingest, [parse_ximu3_spec("auto")])`` ... ``await src.start()`` ... ``await src.stop()``.
Each target is one of

- ``auto``: discover devices on the network: every x-IMU3 broadcasts a network announcement
  (JSON, UDP port 10000, once a second: name, serial number, IP address, TCP and UDP ports);
  ``ximu3.NetworkAnnouncement`` listens for them and each new device is connected over UDP;
- ``udp://HOST[:PORT[:SEND_PORT]]``: a device at HOST over UDP; PORT is the port the device
  receives on (its "UDP receive port" setting, default 9000), SEND_PORT the port this host
  listens on. Default 0: a free port, from which the ping is sent, for a device that sends to
  the host and port that commanded it (what its "UDP IP address" and "UDP send port" settings of
  0, x-io's defaults, are taken to mean; not checked on a device). A device set to send to a
  fixed port needs that port as SEND_PORT;
- ``tcp://HOST[:PORT]``: a device at HOST over TCP (its ``tcp_port``, default 7000).

Every connection is pinged (``{"ping":null}``): the reply names the device, and its name decides
its segment. Its inertial, magnetometer, quaternion, battery and temperature messages arrive on
the ``ximu3`` package's threads; the callbacks only copy the fields and the host's receive time
into a queue, and the asyncio loop hands them to :class:`~backend.ingest.ximu3_devices.Ximu3Gateway`
(every device a node of one x-IMU3 "suit" gateway; units, clocks and segments are described
there), so the hub is only ever fed from the loop.

Devices that vanish: a device silent for ``silent_s`` (default 3 s) is marked ``silent`` and
its connection is closed and opened again every ``reconnect_s`` (default 5 s) until messages
flow again; a discovered device that announces itself at a new address is connected there.
Failures (a connection that cannot open, discovery that cannot listen) are counted per reason
and reported in :meth:`Ximu3Source.status` (``/api/health``), never raised out of the loop.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import re
import socket
import time
from dataclasses import dataclass

import ximu3

from backend.ingest.hub import Ingest
from backend.ingest.ximu3_devices import GATEWAY_ID, Ximu3Gateway
from backend.protocol.ximu3_units import UNITS_NOTE

__all__ = [
    "Ximu3Target",
    "Ximu3Source",
    "parse_ximu3_spec",
    "DEFAULT_TCP_PORT",
    "DEFAULT_UDP_PORT",
    "DEFAULT_UDP_SEND_PORT",
]

log = logging.getLogger("imucap.ximu3")

DEFAULT_TCP_PORT = 7000
DEFAULT_UDP_PORT = 9000  # the device receives on it
DEFAULT_UDP_SEND_PORT = 0  # this host listens on a free port; the device answers it
DRAIN_S = 0.010  # messages are handed to the hub at most this often, s (the hub's cost is per datagram)
STOP_WAIT_S = 2.0  # stop() waits this long at most for a connection being opened (a ping takes 1 s)
SPEC = re.compile(r"^(?P<kind>udp|tcp)://(?P<host>[^:/\[\]\s]+)(?::(?P<port>\d+))?(?::(?P<send>\d+))?/?$")
SPEC_HELP = "auto, udp://HOST[:PORT[:SEND_PORT]] or tcp://HOST[:PORT] (e.g. udp://192.168.1.10:9000:8000)"


@dataclass(frozen=True)
class Ximu3Target:
    """Where to find x-IMU3 devices: ``kind`` "auto" (discover), "udp" or "tcp"."""

    kind: str
    host: str = ""
    port: int = 0
    send_port: int = 0

    def __str__(self) -> str:
        if self.kind == "auto":
            return "auto"
        tail = f":{self.send_port}" if self.kind == "udp" else ""
        return f"{self.kind}://{self.host}:{self.port}{tail}"


def parse_ximu3_spec(spec: str) -> Ximu3Target:
    """``"auto"``, ``"udp://HOST[:PORT[:SEND_PORT]]"`` or ``"tcp://HOST[:PORT]"`` -> a target;
    ValueError saying what is expected otherwise."""
    text = (spec or "").strip()
    if text.lower() == "auto":
        return Ximu3Target("auto")
    if "[" in text:
        raise ValueError(
            f"bad x-IMU3 address {spec!r}: the ximu3 package speaks IPv4 only; give an IPv4 address or name"
        )
    m = SPEC.match(text)
    if m is None:
        raise ValueError(f"bad x-IMU3 address {spec!r}: expected {SPEC_HELP}")
    kind, host = m["kind"], m["host"]
    if kind == "tcp" and m["send"] is not None:
        raise ValueError(f"bad x-IMU3 address {spec!r}: tcp:// takes one port (tcp://HOST:PORT)")
    default = DEFAULT_TCP_PORT if kind == "tcp" else DEFAULT_UDP_PORT
    port = int(m["port"]) if m["port"] is not None else default
    send = int(m["send"]) if m["send"] is not None else (DEFAULT_UDP_SEND_PORT if kind == "udp" else 0)
    if not 1 <= port <= 65535 or not 0 <= send <= 65535:
        raise ValueError(f"bad x-IMU3 address {spec!r}: ports are 1..65535 (SEND_PORT 0: any free one)")
    return Ximu3Target(kind, host, port, send)


def _config(t: Ximu3Target):
    """The package's connection config of ``t``; its host resolved to an IPv4 address (the package
    takes IPv4 addresses only, and reads anything else as 0.0.0.0). OSError if it does not resolve."""
    ip = socket.gethostbyname(t.host)
    if t.kind == "udp":
        return ximu3.UdpConnectionConfig(ip, t.port, t.send_port)
    return ximu3.TcpConnectionConfig(ip, t.port)


class _Link:
    """One ``ximu3.Connection`` to one device (``target``: where), its callbacks and its
    reconnect clock."""

    def __init__(self, key: str, target: Ximu3Target, address: str):
        self.key, self.target, self.address = key, target, address
        self.connection = None
        self.callback_ids: list[int] = []
        self.last_attempt = 0.0
        self.opening = False


class Ximu3Source:
    """x-IMU3 devices at ``targets`` (:class:`Ximu3Target`) fed into ``ingest`` as gateway
    ``gateway_id``. Use from a running loop: ``await start()`` ... ``await stop()``."""

    name = "ximu3"

    def __init__(
        self,
        ingest: Ingest,
        targets: list[Ximu3Target],
        *,
        gateway_id: int = GATEWAY_ID,
        silent_s: float = 3.0,
        reconnect_s: float = 5.0,
    ):
        self.ingest = ingest
        self.targets = list(targets)
        self.gateway = Ximu3Gateway(ingest, gateway_id)
        self.silent_s, self.reconnect_s = silent_s, reconnect_s
        self.discovery = "off"
        self._links: dict[str, _Link] = {}
        self._inbox: collections.deque = collections.deque()
        self._wake_pending = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._announcement = None
        self._announcement_id = None
        self._tasks: set[asyncio.Task] = set()
        self._watch: asyncio.Task | None = None

    @property
    def running(self) -> bool:
        return self._loop is not None

    # ---- the package's threads -> the loop --------------------------------------------------
    def _post(self, key: str, kind: str, fields: tuple) -> None:
        """On any thread: queue one message (with its receive time) for the loop."""
        self._inbox.append((key, kind, time.time(), fields))
        if not self._wake_pending and self._loop is not None:
            self._wake_pending = True
            try:
                self._loop.call_soon_threadsafe(self._schedule_drain)
            except RuntimeError:  # the loop closed while the package still delivered
                pass

    def _schedule_drain(self) -> None:
        self._loop.call_later(DRAIN_S, self._drain)

    def _drain(self) -> None:
        self._wake_pending = False
        items = []
        while self._inbox:
            items.append(self._inbox.popleft())
        for _, _, _, fields in (i for i in items if i[1] == "announcement"):
            try:
                self._on_announcement(fields)
            except Exception as exc:  # noqa: BLE001 - a bad announcement must not stop ingest
                self.gateway.errors["bad_announcement"] += 1
                log.warning("x-IMU3 announcement %r not used: %r", fields, exc)
        try:
            self.gateway.feed([i for i in items if i[1] != "announcement"])
        except Exception as exc:  # noqa: BLE001 - never stop ingest
            self.gateway.errors["feed_error"] += 1
            log.warning("x-IMU3 messages could not be fed: %r", exc)

    def message_callbacks(self, key: str) -> dict:
        """The callbacks of device ``key``, by ``ximu3.Connection.add_<name>_callback`` name; each
        takes the package's message object (or anything with its attributes) on any thread."""
        post = self._post
        return {
            "inertial": lambda m: post(
                key,
                "inertial",
                (
                    m.timestamp,
                    m.gyroscope_x,
                    m.gyroscope_y,
                    m.gyroscope_z,
                    m.accelerometer_x,
                    m.accelerometer_y,
                    m.accelerometer_z,
                ),
            ),
            "magnetometer": lambda m: post(key, "magnetometer", (m.timestamp, m.x, m.y, m.z)),
            "quaternion": lambda m: post(key, "quaternion", (m.timestamp, m.w, m.x, m.y, m.z)),
            "battery": lambda m: post(
                key, "battery", (m.timestamp, m.percentage, m.voltage, m.charging_status)
            ),
            "temperature": lambda m: post(key, "temperature", (m.timestamp, m.temperature)),
            "receive_error": lambda e: post(key, "receive_error", (ximu3.receive_error_to_string(e),)),
        }

    def announcement_callback(self, m) -> None:
        """``ximu3.NetworkAnnouncement``'s callback (a ``NetworkAnnouncementMessage``, or anything
        with its attributes), on any thread."""
        fields = (
            m.device_name,
            m.serial_number,
            m.ip_address,
            m.tcp_port,
            m.udp_send,
            m.udp_receive,
            m.battery,
        )
        self._post("", "announcement", fields)

    # ---- connections (on the loop) ---------------------------------------------------------
    def _spawn(self, coro) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _on_announcement(self, fields: tuple) -> None:
        name, serial, ip, _tcp, send, receive, battery = fields
        key = f"ximu3:{serial or name + '@' + ip}"
        address = f"udp://{ip}:{receive}:{send}"
        link = self._links.get(key)
        if link is not None and link.address == address:
            dev = self.gateway.devices.get(key)
            if dev is not None and battery is not None and battery >= 0 and dev.battery_percent is None:
                dev.battery_percent = float(battery)
            return
        if link is not None:  # the device moved: connect where it is now
            self._close(link)
            self.gateway.devices[key].address = address
        self._add_link(key, Ximu3Target("udp", ip, int(receive), int(send)), address, name, serial)

    def _add_link(
        self, key: str, target: Ximu3Target, address: str, name: str = "", serial: str = ""
    ) -> None:
        if self.gateway.add_device(key, name, serial, address) is None:
            log.warning("x-IMU3 %s: more than 64 devices; not connected", address)
            return
        link = self._links[key] = _Link(key, target, address)
        self._spawn(self._open(link))

    async def _open(self, link: _Link) -> None:
        """Open ``link`` (on an executor thread: a name lookup or a TCP connect blocks), then ping
        the device: its answer names it."""
        if link.opening:
            return
        link.opening = True
        link.last_attempt = time.time()
        dev = self.gateway.devices[link.key]
        loop = asyncio.get_running_loop()
        conn, ids = None, []
        try:
            config = await loop.run_in_executor(None, _config, link.target)
            conn = ximu3.Connection(config)
            ids = [
                getattr(conn, f"add_{k}_callback")(fn) for k, fn in self.message_callbacks(link.key).items()
            ]
            await loop.run_in_executor(None, conn.open)
        except Exception as exc:  # noqa: BLE001 - the package raises plain Exceptions
            for i in ids:
                conn.remove_callback(i)
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            dev.state, dev.last_error = "failed", f"cannot connect to {link.address}: {why}"
            self.gateway.errors["connect_failed"] += 1
            log.warning("x-IMU3 %s", dev.last_error)
            link.opening = False
            return
        link.connection, link.callback_ids = conn, ids
        try:
            ping = await loop.run_in_executor(None, conn.ping)
        finally:
            link.opening = False
        if ping is None:
            self.gateway.errors["no_ping_response"] += 1
            dev.last_error = f"no ping response from {link.address}; the device name is unknown"
        elif self._links.get(link.key) is link:
            self.gateway.rename(link.key, ping.device_name, ping.serial_number)

    def _close(self, link: _Link) -> None:
        """Close ``link``'s connection; its callbacks go first, so none runs after."""
        conn, link.connection = link.connection, None
        if conn is None:
            return
        for i in link.callback_ids:
            conn.remove_callback(i)
        link.callback_ids = []
        conn.close()

    async def _watch_loop(self) -> None:
        while True:
            await asyncio.sleep(1.0)
            now = time.time()
            try:
                for dev in self.gateway.tick(now, self.silent_s):
                    link = self._links.get(dev.key)
                    if link is None or link.opening or now - link.last_attempt < self.reconnect_s:
                        continue
                    self.gateway.errors["reconnects"] += 1
                    log.info("x-IMU3 %s (%s) is silent: connecting again", dev.name or dev.key, link.address)
                    self._close(link)
                    self._spawn(self._open(link))
            except Exception as exc:  # noqa: BLE001 - never stop ingest
                self.gateway.errors["watch_error"] += 1
                log.warning("x-IMU3 watch failed: %r", exc)

    # ---- start / stop / status -------------------------------------------------------------
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        for t in self.targets:
            if t.kind == "auto":
                self._start_discovery()
            else:
                self._add_link(f"ximu3:{t}", t, str(t))
        self._watch = asyncio.ensure_future(self._watch_loop())

    def _start_discovery(self) -> None:
        if self._announcement is not None:
            return
        try:
            self._announcement = ximu3.NetworkAnnouncement()
        except Exception as exc:  # noqa: BLE001 - port 10000 taken, no network
            self.discovery = f"cannot listen for network announcements on UDP port 10000: {exc}"
            self.gateway.errors["discovery_failed"] += 1
            log.error("x-IMU3 %s; connect to devices by address (--ximu3 udp://HOST)", self.discovery)
            return
        self._announcement_id = self._announcement.add_callback(self.announcement_callback)
        self.discovery = "listening on UDP port 10000"

    async def stop(self) -> None:
        if self._watch is not None:
            self._watch.cancel()
            await asyncio.gather(self._watch, return_exceptions=True)
            self._watch = None
        for task in list(self._tasks):
            await asyncio.wait([task], timeout=STOP_WAIT_S)
        if self._announcement is not None:
            self._announcement.remove_callback(self._announcement_id)
            self._announcement = None
        for link in self._links.values():
            self._close(link)
        await asyncio.sleep(2 * DRAIN_S)  # let a scheduled drain run
        self._drain()
        self._loop = None

    def status(self) -> dict:
        """What ``/api/health`` shows under ``ximu3``: targets, discovery, every device
        (state, name, segment, node, rate, messages per second, battery, temperature, the
        device's own quaternion), errors by reason and the unit conversions."""
        return {
            "gateway_id": self.gateway.gateway_id,
            "targets": [str(t) for t in self.targets],
            "discovery": self.discovery,
            "devices": self.gateway.status(),
            "errors": dict(self.gateway.errors),
            "units": dict(UNITS_NOTE),
        }
