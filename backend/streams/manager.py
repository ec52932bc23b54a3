"""The running streams: each sends one actor's poses to one UDP address, at its own rate.

A stream subscribes to the pose hub (:class:`backend.live.poses.PoseHub`) as the viewer does; on
the event loop it only keeps the newest pose of its actor and source. Its own thread sends a frame
every ``1 / rate_hz`` s against deadlines on the monotonic clock (they carry over, so a thread that
wakes late sends the frames it owes back to back): the newest pose turned into datagrams (VMC
bundle or VRChat tracker messages) through a connected, non-blocking UDP socket, the last pose
sent again when no new one arrived. The thread, not an event-loop task, keeps the rate while the
event loop is busy (fusion, WebSocket clients, downloads): a task there was measured at 31-53 Hz
of 60 with the machine loaded, the loop waking up to a second late. A receiver that is not there
(ICMP port unreachable), a full socket buffer or any other send error is counted in ``errors`` and
the stream carries on; it never reaches the pipeline. ``rate_measured_hz`` is the frames sent in
the last :data:`RATE_WINDOW_S` seconds.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field

from backend.streams.humanoid import humanoid_pose
from backend.streams.vmc import vmc_bundle
from backend.streams.vrchat import vrchat_datagrams

__all__ = [
    "KINDS",
    "MAX_CATCH_UP",
    "RATE_WINDOW_S",
    "StreamSpec",
    "Stream",
    "StreamManager",
    "StreamError",
    "parse_host_port",
]

log = logging.getLogger("imucap.streams")

#: the kinds of stream
KINDS = ("vmc", "vrchat")

#: frames a late sender thread sends back to back at most (the rest are skipped)
MAX_CATCH_UP = 8

#: the window of ``rate_measured_hz``, s
RATE_WINDOW_S = 2.0


class StreamError(ValueError):
    """A stream cannot be started as asked; ``field`` names the field that is wrong."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class StreamSpec:
    """What a stream sends where.

    Attributes
    ----------
    kind : str
        ``"vmc"`` or ``"vrchat"``.
    host : str
        Receiver's address or name.
    port : int
        Receiver's UDP port (VMC receivers: 39539 by default; VRChat: 9000).
    actor : int or None
        The actor (suit gateway id) to send; None: the first actor whose pose arrives.
    rate_hz : float
        Frames a second, default 60.
    mirror : bool
        Send the actor mirrored (left and right swapped), default False.
    source : str
        ``"live"`` (default) or ``"playback"`` poses.
    """

    kind: str
    host: str
    port: int
    actor: int | None = None
    rate_hz: float = 60.0
    mirror: bool = False
    source: str = "live"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise StreamError("kind", f"unknown stream kind {self.kind!r}; choose one of {', '.join(KINDS)}")
        if not (0 < self.port < 65536):
            raise StreamError("port", f"port {self.port} is not a UDP port: give 1..65535")
        if not (0 < self.rate_hz <= 240):
            raise StreamError("rate_hz", f"rate {self.rate_hz} Hz: give a rate in (0, 240] Hz")
        if self.source not in ("live", "playback"):
            raise StreamError("source", "source must be 'live' or 'playback'")


def parse_host_port(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` (``"[::1]:39539"`` for IPv6) -> ``(host, port)``; :class:`StreamError` if not."""
    host, sep, port = text.strip().rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not (0 < int(port) < 65536):
        raise StreamError("vmc", f"{text!r} is not HOST:PORT (e.g. 127.0.0.1:39539)")
    return host, int(port)


def resolve(host: str, port: int) -> tuple:
    """The UDP address of ``host:port`` (blocking name lookup); :class:`StreamError` if none."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError, ValueError) as exc:
        raise StreamError(
            "host", f"cannot resolve host {host!r} ({exc}): give an IP address or a known name"
        ) from None
    if not infos:
        raise StreamError("host", f"host {host!r} has no address")
    family, _, _, _, addr = infos[0]
    return family, addr


@dataclass(eq=False)
class Stream:
    """One running stream and its counts (:meth:`start` runs it on its own thread)."""

    id: str
    spec: StreamSpec
    address: tuple
    sock: socket.socket
    started: float = field(default_factory=time.time)
    sent: int = 0  # frames sent (VMC bundles; VRChat: sets of tracker messages)
    datagrams: int = 0
    errors: int = 0
    last_error: str | None = None
    actor: int | None = None  # the actor it follows (the spec's, or the first one seen)
    _newest: object = None  # the newest pose of the actor (set on the event loop)
    _made: tuple = (None, [])  # (pose, its datagrams): a pose sent again is not encoded again
    _t0: float | None = None
    _sent_at: collections.deque = field(default_factory=collections.deque)  # monotonic, s
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _unsubscribe: object = None

    def on_pose(self, pose) -> None:
        """Pose hub subscriber: keep the newest pose of this stream's source and actor."""
        if pose.source != self.spec.source:
            return
        if self.actor is None:
            self.actor = pose.actor
        if pose.actor == self.actor:
            self._newest = pose

    def start(self) -> None:
        """Send frames on a thread of its own until :meth:`stop`."""
        self._thread = threading.Thread(target=self.run, name=f"imucap-stream-{self.id}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Stop sending (within ``timeout`` s); the thread closes the socket."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def run(self) -> None:
        """Send a frame every ``1 / rate_hz`` s of the newest pose (the last one again when none
        arrived; nothing before the first). Deadlines carry over: a thread that wakes late sends
        the frames it owes back to back, at most :data:`MAX_CATCH_UP` of them."""
        period = 1.0 / self.spec.rate_hz
        due = time.monotonic() + period
        try:
            while not self._stop.wait(max(0.0, due - time.monotonic())):
                now = time.monotonic()
                owed = min(MAX_CATCH_UP, int((now - due) / period) + 1)
                due = max(due + owed * period, now - period)
                pose = self._newest
                for _ in range(owed if pose is not None else 0):
                    if not self.send(pose):
                        break
        finally:
            self.sock.close()

    def datagrams_of(self, pose) -> list[bytes]:
        """The datagrams of one pose (made once per pose); ValueError if it cannot be sent."""
        made_for, grams = self._made
        if made_for is pose:
            return grams
        hp = humanoid_pose(
            pose.segments, pose.q_world_segment, pose.p_world_joint, pose.p_world_end, mirror=self.spec.mirror
        )
        if self._t0 is None or pose.t < self._t0:
            self._t0 = pose.t  # VMC's time is a float32: from the stream's first pose, s
        grams = [vmc_bundle(hp, pose.t - self._t0)] if self.spec.kind == "vmc" else vrchat_datagrams(hp)
        self._made = (pose, grams)
        return grams

    def send(self, pose) -> bool:
        """Send one pose's datagrams; errors are counted (False)."""
        try:
            grams = self.datagrams_of(pose)
        except (ValueError, FloatingPointError) as exc:
            self._error(f"pose not sent: {exc}")
            return False
        for g in grams:
            try:
                self.sock.send(g)
                self.datagrams += 1
            except OSError as exc:  # refused (no receiver), buffer full, network down
                self._error(f"{type(exc).__name__}: {exc.strerror or exc}")
                return False
        self.sent += 1
        now = time.monotonic()
        with self._lock:
            self._sent_at.append(now)
            while self._sent_at[0] < now - RATE_WINDOW_S:
                self._sent_at.popleft()
        return True

    def rate_measured_hz(self) -> float:
        """Frames sent a second over the last :data:`RATE_WINDOW_S` s (or since the first frame)."""
        now = time.monotonic()
        with self._lock:
            recent = [t for t in self._sent_at if t >= now - RATE_WINDOW_S]
        if len(recent) < 2:
            return 0.0
        span = min(RATE_WINDOW_S, now - recent[0] + 1.0 / self.spec.rate_hz)
        return len(recent) / span

    def _error(self, text: str) -> None:
        self.errors += 1
        if self.last_error != text:
            log.warning("stream %s to %s:%d: %s", self.id, self.spec.host, self.spec.port, text)
        self.last_error = text

    def status(self) -> dict:
        s = self.spec
        return {
            "id": self.id,
            "kind": s.kind,
            "host": s.host,
            "port": s.port,
            "actor": s.actor,
            "following_actor": self.actor,
            "rate_hz": s.rate_hz,
            "rate_measured_hz": round(self.rate_measured_hz(), 2),
            "mirror": s.mirror,
            "source": s.source,
            "started": round(self.started, 3),
            "sent": self.sent,
            "datagrams": self.datagrams,
            "errors": self.errors,
            "last_error": self.last_error,
        }


class StreamManager:
    """The running streams of a server, fed by its pose hub."""

    def __init__(self, poses) -> None:
        self.poses = poses
        self.streams: dict[str, Stream] = {}

    def start(self, spec: StreamSpec, address: tuple | None = None) -> Stream:
        """Start a stream (``address``: a resolved ``(family, sockaddr)``, else looked up here)."""
        family, addr = address if address is not None else resolve(spec.host, spec.port)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.connect(addr)  # connected: a refusal (ICMP port unreachable) comes back as an error
        except OSError as exc:
            sock.close()
            raise StreamError(
                "host", f"cannot send to {spec.host}:{spec.port} ({exc.strerror or exc})"
            ) from None
        stream = Stream(id=uuid.uuid4().hex[:8], spec=spec, address=addr, sock=sock, actor=spec.actor)
        stream._unsubscribe = self.poses.subscribe(stream.on_pose)
        stream.start()
        self.streams[stream.id] = stream
        log.info(
            "streaming %s to %s:%d at %g Hz (id %s)", spec.kind, spec.host, spec.port, spec.rate_hz, stream.id
        )
        return stream

    def stop(self, stream_id: str) -> Stream | None:
        """Stop one stream; None if there is no such stream."""
        stream = self.streams.pop(stream_id, None)
        if stream is not None:
            stream._unsubscribe()
            stream.stop()
        return stream

    def stop_all(self) -> None:
        for sid in list(self.streams):
            self.stop(sid)

    def status(self) -> list[dict]:
        return [s.status() for s in self.streams.values()]


async def start_configured_streams(poses, vmc: list[str]) -> StreamManager:
    """The server's stream manager, with a VMC stream to each ``HOST:PORT`` of ``vmc`` (``--vmc``);
    a receiver whose name does not resolve is logged and left out (the server still starts)."""
    manager = StreamManager(poses)
    loop = asyncio.get_running_loop()
    for text in vmc:
        try:
            host, port = parse_host_port(text)
            spec = StreamSpec("vmc", host, port)
            manager.start(spec, await loop.run_in_executor(None, resolve, host, port))
        except StreamError as exc:
            log.error("--vmc %s: %s", text, exc)
    return manager
