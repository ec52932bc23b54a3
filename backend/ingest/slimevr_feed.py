"""SlimeVR trackers in the ingest: boards become gateways, their trackers nodes, their
quaternions samples that bring their own orientation.

A SlimeVR board (an ESP8266/ESP32 with one or more IMUs, or a phone running owoTrack) says who
it is once, in its handshake (board, IMU and MCU types, firmware, MAC); every later packet is
known only by the address it came from. So the feed keeps a table of boards by sender address
(``key``: the IPv4 address as a u32 and the port, as the raw file stores them), and

- puts each board in an **actor** (a gateway id) by its MAC (:attr:`SlimeVRFeed.actors`,
  :mod:`backend.ingest.slimevr_actors`): every board in one SlimeVR actor
  (:data:`~backend.ingest.slimevr_actors.DEFAULT_ACTOR`) until the user moves one
  (:meth:`SlimeVRFeed.move`) to another SlimeVR actor or to any gateway's actor (a mixed
  actor), so the hub's gateway table, its caps and its silence expiry
  (:mod:`backend.ingest.gateways`) hold for trackers as for imucap suits;
- makes each tracker (sensor id 0..63) a **node** of that actor, its id allocated per
  ``(MAC, sensor)`` and kept (across reconnects, restarts and in recordings), with a
  :class:`~backend.protocol.layout.NodeConfig` of :data:`NOMINAL_RATE_HZ` and the segment
  assigned to ``(MAC, sensor)`` (:meth:`SlimeVRFeed.assign`);
- turns each rotation into a sample: ``q_world_sensor`` as sent (:mod:`backend.protocol.slimevr`),
  time ``t`` the receive time (s, host clock: trackers send no timestamps), angular rate from
  consecutive quaternions (rad/s, sensor frame), specific force from the last linear
  acceleration (m/s^2, sensor frame, at most :data:`ACC_FRESH_S` old, else zero) plus gravity
  turned into the sensor frame, no magnetometer. A bundle's rotations are one batch (one pose).
  Each tracker also keeps the peak of its angular rate magnitude over about
  :data:`RATE_PEAK_S` (``rate_rad_s`` in :meth:`SlimeVRFeed.status`): the tracker the user
  shakes is the one with the largest, which is how the dashboard tells which one moved.

It answers like SlimeVR-Server (through ``reply``, absent on replay): the handshake reply,
sensor info acknowledgements, feature flags (bundles supported) and, from
:meth:`SlimeVRFeed.heartbeat`, a heartbeat a second (the firmware gives up after 3 s of silence).

Bad input is counted by :class:`~backend.protocol.slimevr.SlimeReason` in the hub's
``stats.bad`` and dropped: garbage, unknown types, non-finite or non-unit quaternions, data from
an address without a handshake, stale packet numbers, handshakes beyond
:data:`HANDSHAKES_PER_S` (a flood), boards beyond the hub's ``max_gateways``.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from backend.ingest import segment_assignments as sa
from backend.ingest.gateways import Expired
from backend.ingest.samples import RAW_SLIMEVR, RawPacket, SampleBatch
from backend.ingest.slimevr_actors import DEFAULT_ACTOR, ActorFull, ActorTable, check_actor, is_slimevr_actor
from backend.ingest.stats import RATE_PEAK_S
from backend.protocol import slimevr as sv
from backend.protocol.layout import MAX_NODE_ID, NodeConfig
from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY

__all__ = [
    "SlimeVRFeed",
    "Board",
    "Tracker",
    "address_key",
    "GATEWAY_BASE",
    "NOMINAL_RATE_HZ",
    "ACC_FRESH_S",
    "HANDSHAKES_PER_S",
    "RATE_PEAK_S",
]

#: SlimeVR actors take gateway ids GATEWAY_BASE .. GATEWAY_BASE + 4095
GATEWAY_BASE = DEFAULT_ACTOR
#: the rate announced for a tracker's node (the grid rate of an export; trackers send 50-200 Hz)
NOMINAL_RATE_HZ = 100
#: a linear acceleration older than this is not paired with a rotation, s
ACC_FRESH_S = 0.2
#: handshakes taken per second (a burst of twice as many); the firmware sends one a second
HANDSHAKES_PER_S = 20.0
#: angular rate is derived only between rotations at most this far apart, s
RATE_MAX_GAP_S = 0.5
_G_WORLD = np.array([0.0, 0.0, GRAVITY])


def address_key(host: str, port: int) -> tuple[int, int]:
    """A sender's ``(u32, port)`` key: the IPv4 address as a number, else a CRC-32 of the host."""
    parts = host.split(".")
    if len(parts) == 4 and all(p.isdigit() and int(p) < 256 for p in parts):
        return int.from_bytes(bytes(int(p) for p in parts), "big"), int(port)
    return zlib.crc32(host.encode()) & 0xFFFFFFFF, int(port)


@dataclass
class Tracker:
    """One tracker's last values (a node: ``node``, its id in its board's actor)."""

    sensor: int
    node: int
    state: int = 1
    imu: int = 0
    counter: int = 0
    q_world_sensor: np.ndarray | None = None  # (4,) wxyz
    t: float = float("nan")  # s, host clock: when q_world_sensor arrived
    acc_lin: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2, sensor frame
    acc_t: float = float("-inf")
    raw_imu: sv.RawImu | None = None
    rate_peak: float = 0.0  # rad/s: the largest angular rate magnitude since rate_peak_t
    rate_peak_t: float = float("-inf")  # s, host clock

    def hold_rate(self, rate_rad_s: float, now: float) -> None:
        """Take one angular rate magnitude (rad/s) received at ``now``: a peak held for
        :data:`RATE_PEAK_S`, then the newest value."""
        if rate_rad_s >= self.rate_peak or now - self.rate_peak_t > RATE_PEAK_S:
            self.rate_peak, self.rate_peak_t = rate_rad_s, now

    def recent_rate(self, now: float) -> float:
        """The peak angular rate magnitude (rad/s) of the last :data:`RATE_PEAK_S`; 0 if none."""
        return self.rate_peak if now - self.rate_peak_t <= RATE_PEAK_S else 0.0


@dataclass
class Board:
    """One SlimeVR board: its handshake, its actor's gateway id, trackers and how to answer it."""

    key: tuple[int, int]
    identity: str  # MAC text (or the sender's address when the firmware sent no MAC)
    gateway_id: int
    handshake: sv.Handshake
    last_packet: float
    last_number: int = -1
    reply: Callable[[bytes], None] | None = None
    sent: int = 0  # packet number of the server's own packets to it
    trackers: dict[int, Tracker] = field(default_factory=dict)
    status: dict = field(default_factory=dict)  # battery_v, battery_level, rssi_dbm

    def send(self, make: Callable[[int], bytes]) -> None:
        if self.reply is None:
            return
        self.sent += 1
        try:
            self.reply(make(self.sent))
        except OSError:
            pass  # a full socket buffer: the firmware asks again


class SlimeVRFeed:
    """The SlimeVR part of one :class:`~backend.ingest.hub.Ingest` (``hub``), which creates it."""

    def __init__(self, hub):
        self.hub = hub
        self.boards: dict[tuple[int, int], Board] = {}
        #: segments by board identity (MAC text) and sensor id; kept when a board goes away
        #: (:mod:`backend.ingest.segment_assignments`)
        self.assignments: sa.Assignments = {}
        #: every board's actor and its trackers' node ids, by identity; kept when a board goes away
        self.actors = ActorTable()
        #: called after the feed changed :attr:`actors` itself (a new tracker's node id), to save it
        self.on_actors_change: Callable[[], None] | None = None
        self.counts = {"handshakes": 0, "rotations": 0, "raw_imu": 0, "unused": 0}
        self._tokens, self._token_t = 2 * HANDSHAKES_PER_S, 0.0
        hub.add_expiry_listener(self._expired)

    # ---- feeding ---------------------------------------------------------------------------
    def feed(
        self,
        data: bytes,
        recv_time: float | None = None,
        key: tuple[int, int] = (0, 0),
        reply: Callable[[bytes], None] | None = None,
        source: str = "slimevr",
    ) -> None:
        """One datagram from the sender ``key`` (:func:`address_key`), received at ``recv_time``
        (host ``time.time()``, default now); ``reply(datagram)`` answers it (None: replay)."""
        hub, now = self.hub, time.time() if recv_time is None else recv_time
        hub.stats.packets += 1
        hub.stats.bytes += len(data)
        hub.expire_if_due(now)
        try:
            _, number, pkt = sv.decode_packet(data)
        except sv.SlimeDecodeError as exc:
            return self._refuse(data, now, key, exc.reason.value, str(exc))
        except Exception as exc:  # noqa: BLE001 - a decoder bug must not stop ingest
            return self._refuse(data, now, key, "decoder_error", repr(exc))
        if isinstance(pkt, sv.Handshake):
            board = self._handshake(key, pkt, now, reply)
            if board is None:
                return self._refuse(data, now, key, None, "")
            hub.tap(RawPacket(RAW_SLIMEVR, now, bytes(data), key[0], True, key[1]))
            if reply is not None:
                try:
                    reply(sv.HANDSHAKE_REPLY)
                except OSError:
                    pass
            return
        board = self.boards.get(key)
        if board is None:
            return self._refuse(data, now, key, sv.SlimeReason.NO_HANDSHAKE.value, f"sender {key}")
        if number != 0 and number <= board.last_number:  # 0: not numbered (owoTrack, old firmware)
            return self._refuse(data, now, key, sv.SlimeReason.STALE_PACKET.value, f"packet {number}")
        gw = hub.gateway_state(board.gateway_id, now)  # again after its expiry: within the cap
        if gw is None:
            return self._refuse(data, now, key, None, "")
        hub.tap(RawPacket(RAW_SLIMEVR, now, bytes(data), key[0], True, key[1]))
        board.last_number, board.last_packet = max(board.last_number, number), now
        board.reply = reply if reply is not None else board.reply
        rotations = []
        items = pkt.packets if isinstance(pkt, sv.Bundle) else (pkt,)
        for p in items:
            self._take(board, gw, p, now, rotations)
        if any(isinstance(p, (sv.Battery, sv.SignalStrength)) for p in items):
            self._board_status(board)
        if rotations:
            self._deliver(board, rotations, now, source)

    def _refuse(self, data: bytes, now: float, key, reason: str | None, detail: str) -> None:
        if reason is not None:
            self.hub.count_bad(reason, detail)
        self.hub.tap(RawPacket(RAW_SLIMEVR, now, bytes(data), key[0], False, key[1]))

    def _handshake(self, key, hs: sv.Handshake, now: float, reply) -> Board | None:
        """The board after its handshake; None (counted) in a flood or beyond the gateway cap."""
        self._tokens = min(2 * HANDSHAKES_PER_S, self._tokens + (now - self._token_t) * HANDSHAKES_PER_S)
        self._token_t = now
        if self._tokens < 1.0:
            self.hub.count_bad(sv.SlimeReason.HANDSHAKE_FLOOD.value, f"handshake from {key}")
            return None
        self._tokens -= 1.0
        self.counts["handshakes"] += 1
        identity = sv.mac_text(hs.mac) if hs.mac else f"address {key[0]:08x}:{key[1]}"
        old = self.boards.get(key)
        if old is not None and old.identity == identity:  # again (a reboot, or our reply was lost)
            old.handshake, old.last_number, old.last_packet = hs, -1, now
            old.reply = reply if reply is not None else old.reply
            return old
        for k in [k for k, b in self.boards.items() if b.identity == identity or k == key]:
            del self.boards[k]  # the same board from a new address, or a new board at this one
        gid = self.actors.actor_of(identity)
        gw = self.hub.gateway_state(gid, now)
        if gw is None:
            return None
        if len(self.boards) >= 4 * self.hub.params.max_gateways:  # bounded: the quietest goes
            del self.boards[min(self.boards, key=lambda k: self.boards[k].last_packet)]
        board = self.boards[key] = Board(key, identity, gid, hs, now, reply=reply)
        return board

    def _tracker(self, board: Board, gw, sensor: int) -> Tracker | None:
        """The tracker ``sensor`` of ``board`` (a node of its actor with its config); None
        (counted) above 63 or when its actor has no node id left."""
        tr = board.trackers.get(sensor)
        if tr is None:
            if sensor > MAX_NODE_ID:
                self.hub.count_bad(sv.SlimeReason.BAD_SENSOR.value, f"sensor id {sensor}")
                return None
            known = self.actors.node_of(board.identity, sensor) is not None
            try:
                node = self.actors.allocate(board.identity, sensor, self._reserved(board.gateway_id))
            except ActorFull:
                self.hub.stats.dropped["over_node_cap"] += 1
                return None
            tr = board.trackers[sensor] = Tracker(sensor, node)
            if not known:
                self._actors_changed()
        cfg = gw.configs[tr.node]
        if cfg is None or cfg.segment != self.segment_of(board, sensor):
            self.hub.set_node_config(gw, NodeConfig(tr.node, self.segment_of(board, sensor), NOMINAL_RATE_HZ))
        return tr

    def _reserved(self, actor: int) -> set[int]:
        """The node ids of ``actor`` that are not trackers (its suit's own): none in a SlimeVR actor."""
        if is_slimevr_actor(actor):
            return set()
        trackers = self.actors.used(actor)
        return {n for g, n in self.hub.configs() if g == actor and n not in trackers}

    def _actors_changed(self) -> None:
        if self.on_actors_change is not None:
            self.on_actors_change()

    def _take(self, board: Board, gw, p, now: float, rotations: list) -> None:
        if isinstance(p, sv.RotationAcceleration):
            self._take(board, gw, p.acceleration, now, rotations)
            p = p.rotation
        if isinstance(p, sv.Rotation):
            if (tr := self._tracker(board, gw, p.sensor)) is not None:
                rotations.append((tr, np.array(p.q_world_sensor)))
        elif isinstance(p, sv.Acceleration):
            if (tr := self._tracker(board, gw, p.sensor)) is not None:
                tr.acc_lin, tr.acc_t = np.array(p.acc_m_s2), now
        elif isinstance(p, sv.SensorInfo):
            if (tr := self._tracker(board, gw, p.sensor)) is not None:
                tr.state, tr.imu = p.state, p.imu
                board.send(lambda n: sv.encode_sensor_info_ack(n, p.sensor, p.state))
        elif isinstance(p, sv.FeatureFlags):
            board.send(sv.encode_feature_flags)
        elif isinstance(p, sv.Battery):
            board.status.update(battery_v=p.voltage_v, battery_level=p.level)
        elif isinstance(p, sv.SignalStrength):
            board.status["rssi_dbm"] = p.rssi_dbm
        elif isinstance(p, sv.Temperature):
            if (tr := board.trackers.get(p.sensor)) is not None:
                self.hub.status.setdefault((board.gateway_id, tr.node), {})["temperature_c"] = p.celsius
        elif isinstance(p, sv.RawImu):
            self.counts["raw_imu"] += 1
            if p.sensor in board.trackers:
                board.trackers[p.sensor].raw_imu = p
        elif isinstance(p, sv.Unused):
            self.counts["unused"] += 1

    def _board_status(self, board: Board) -> None:
        """The board's battery and signal on every tracker's status."""
        for tr in board.trackers.values():
            st = self.hub.status.setdefault((board.gateway_id, tr.node), {})
            if "battery_v" in board.status and np.isfinite(board.status["battery_v"]):
                st["battery_mv"] = int(round(board.status["battery_v"] * 1000))
            st.update({k: board.status[k] for k in ("battery_level", "rssi_dbm") if k in board.status})

    def _deliver(self, board: Board, rotations: list, now: float, source: str) -> None:
        """One sample per rotation (the newest of a tracker if a bundle has several)."""
        latest = {tr.sensor: (tr, q) for tr, q in rotations}
        trackers = [tr for tr, _ in latest.values()]
        K = len(trackers)
        q_ws = qt.positive_w(np.array([q for _, q in latest.values()]))
        dt = now - np.array([tr.t for tr in trackers])
        prev = np.array(
            [q_ws[k] if tr.q_world_sensor is None else tr.q_world_sensor for k, tr in enumerate(trackers)]
        )
        gyr = np.zeros((K, 3))
        rate = (dt > 0.0) & (dt <= RATE_MAX_GAP_S)  # NaN (no rotation yet) is neither
        if rate.any():  # body frame: the rotation from the previous orientation over the step
            gyr[rate] = qt.to_rotvec(qt.mul(qt.conj(prev[rate]), q_ws[rate])) / dt[rate, None]
        lin = np.array([tr.acc_lin if now - tr.acc_t <= ACC_FRESH_S else np.zeros(3) for tr in trackers])
        acc = lin + qt.rotate(qt.conj(q_ws), _G_WORLD)  # specific force: +g up at rest
        node, counter = np.zeros(K, np.uint8), np.zeros(K, np.int64)
        rate_norm = np.linalg.norm(gyr, axis=1)
        for k, tr in enumerate(trackers):
            tr.q_world_sensor, tr.t = q_ws[k], now
            tr.hold_rate(float(rate_norm[k]), now)
            tr.counter += 1
            node[k], counter[k] = tr.node, tr.counter
        self.counts["rotations"] += K
        batch = SampleBatch(
            source,
            board.gateway_id,
            now,
            node,
            counter,
            np.full(K, now),
            gyr,
            acc,
            np.zeros((K, 3)),
            np.zeros(K, np.uint8),
            np.zeros(K, bool),
            q_ws,
        )
        self.hub.publish(batch, now)

    def _expired(self, e: Expired) -> None:
        """The hub forgot a gateway or nodes: a board keeps its address and identity (its next
        packet takes a gateway again), its forgotten trackers start over (same node ids)."""
        gone = None if e.nodes is None else {int(n) for n in e.nodes}
        for board in self.boards.values():
            if board.gateway_id == e.gateway_id:
                for s in [s for s, t in board.trackers.items() if gone is None or t.node in gone]:
                    del board.trackers[s]

    # ---- the server's side -------------------------------------------------------------------
    def heartbeat(self, now: float | None = None) -> None:
        """Send every board heard from within the gateway timeout (30 s default) a heartbeat."""
        now = time.time() if now is None else now
        timeout = self.hub.params.gateway_timeout_s or 30.0
        for board in self.boards.values():
            if now - board.last_packet <= timeout:
                board.send(sv.encode_heartbeat)

    def segment_of(self, board: Board, sensor: int) -> str | None:
        return sa.assigned(self.assignments, board.identity, sensor)

    def tracker_at(self, gateway_id: int, node: int) -> tuple[str, int] | None:
        """``(identity, sensor)`` of the tracker that is node ``node`` of actor ``gateway_id``
        (connected or not); None if no tracker is."""
        return self.actors.tracker_at(gateway_id, node)

    def segments_in(self, actor: int, but: str | None = None) -> dict[int, str]:
        """The segments assigned to the trackers of ``actor`` (connected or not; not those of
        board ``but``): ``{node id: segment}``."""
        out = {}
        for n, (mac, s) in self.actors.used(actor, but).items():
            if (seg := sa.assigned(self.assignments, mac, s)) is not None:
                out[n] = seg
        return out

    def move(self, identity: str, actor: int, now: float | None = None) -> None:
        """Put board ``identity`` (MAC text) in ``actor`` (a gateway id): its trackers leave their
        actor at once and are nodes of the new one, with new node ids there, kept from now on.
        ValueError for a bad actor, ActorFull (nothing changed) if it has too few free node ids."""
        actor, now = check_actor(actor), time.time() if now is None else now
        if self.actors.actor_of(identity) == actor and identity in self.actors.places:
            return
        boards = [b for b in self.boards.values() if b.identity == identity]
        sensors = {s for b in boards for s in b.trackers}
        self.actors.move(identity, actor, sensors, self._reserved(actor))
        for board in boards:
            self.hub.forget_nodes(board.gateway_id, [t.node for t in board.trackers.values()])
            board.gateway_id, board.trackers = actor, {}  # the next rotation takes the new node ids
        self._actors_changed()

    def assign(self, identity: str, sensor: int, segment: str | None) -> None:
        """Put tracker ``sensor`` of board ``identity`` (MAC text) on ``segment`` (None: none); a
        connected board's node follows at once. ValueError for an unknown segment or sensor."""
        if segment is None:  # a tracker announces none: no entry is none
            sa.check_assignment(sensor, None)
            sa.unassign(self.assignments, identity, sensor)
        else:
            sa.assign(self.assignments, identity, sensor, segment)
        for board in self.boards.values():
            if board.identity == identity and sensor in board.trackers:
                gw = self.hub.gateway_state(board.gateway_id, time.time())
                if gw is not None:
                    self._tracker(board, gw, sensor)

    def status(self, now: float | None = None) -> list[dict]:
        """Per board: identity, gateway id (its actor's), handshake, battery/signal, trackers (their
        node ids in the actor, ``rate_rad_s``: their peak angular rate of the last
        :data:`RATE_PEAK_S` before ``now``)."""
        now = time.time() if now is None else now
        return [
            {
                "mac": b.identity,
                "gateway_id": b.gateway_id,
                "actor": b.gateway_id,
                "board": b.handshake.board,
                "imu": b.handshake.imu,
                "mcu": b.handshake.mcu,
                "firmware": b.handshake.firmware,
                "build": b.handshake.build,
                "last_packet": b.last_packet,
                **{k: v for k, v in b.status.items() if np.isfinite(v)},
                "trackers": [
                    {
                        "sensor": s,
                        "node": t.node,
                        "state": t.state,
                        "imu": t.imu,
                        "segment": self.segment_of(b, s),
                        "rate_rad_s": t.recent_rate(now),
                    }
                    for s, t in sorted(b.trackers.items())
                ],
            }
            for b in sorted(self.boards.values(), key=lambda b: (b.gateway_id, b.identity))
        ]
