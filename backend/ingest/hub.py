"""The ingest core: one object every source feeds, that decodes, times, counts and fans out.

Sources (:mod:`backend.ingest.udp_source`, :mod:`~backend.ingest.can_source`,
:mod:`~backend.ingest.replay_source`, :mod:`~backend.ingest.slimevr_source`) only receive bytes
and call :meth:`Ingest.feed_datagram`, :meth:`Ingest.feed_can` or ``Ingest.slimevr.feed``
(:class:`~backend.ingest.slimevr_feed.SlimeVRFeed`); everything else happens here,
synchronously on the caller's thread (the asyncio loop in the server). Listeners get

- every packet as received (:class:`RawPacket`, bad ones too, flagged) -- for the recorder;
- the decoded, timestamped samples in SI units (:class:`SampleBatch`) -- for the pipeline.

A malformed or hostile packet is counted by reason (``stats.bad``), logged at a limited rate
and dropped; an exception in a listener is counted and logged; neither stops ingest.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from backend.ingest import segment_assignments as sa
from backend.ingest.clock_guard import QUARANTINE_REASON
from backend.ingest.gateways import Expired, GatewayState, check_limits, expire_silent, forget_nodes
from backend.ingest.samples import RAW_CAN, RAW_CAN_FD, RAW_SLIMEVR, RAW_UDP, RawPacket, SampleBatch
from backend.ingest.slimevr_feed import SlimeVRFeed
from backend.ingest.stats import IngestStats, RateLimitedLog
from backend.ingest.timing import TimingParams
from backend.protocol import can_codec
from backend.protocol.can_codec import Kind
from backend.protocol.layout import UDP_MAX_NACK, DecodeError, MsgType, NodeConfig, Reason, Status
from backend.protocol.udp_codec import Datagram, decode_datagram, encode_nack

__all__ = ["IngestParams", "Ingest", "SampleListener", "RawListener", "ExpiryListener"]

log = logging.getLogger("imucap.ingest")

SampleListener = Callable[[SampleBatch], None]
RawListener = Callable[[RawPacket], None]
ExpiryListener = Callable[[Expired], None]


@dataclass(frozen=True)
class IngestParams:
    """Ingest settings.

    Attributes
    ----------
    timing : TimingParams
        Jitter buffer and timeline settings.
    assume_config : NodeConfig or None
        Rate and ranges assumed for nodes that never sent a hello/config (hardware without
        one). Default None: their samples are dropped and counted as ``no_config`` until the
        hello (re-sent every second by the gateway) arrives. Its ``node`` field is ignored.
    log_interval_s : float
        At most one log line per reason every this many seconds (default 5).
    max_gateways : int
        Gateways (UDP gateway ids and CAN sources) tracked at most (default 32); packets of
        further ones are dropped as ``too_many_gateways`` (and ``dropped["over_gateway_cap"]``),
        so forged ids cannot exhaust memory. The server tracks 8 (``--max-gateways``).
    gateway_timeout_s : float or None
        Silence after which a node or a gateway is forgotten, s (:mod:`backend.ingest.gateways`).
        Default None: never (replays and offline processing keep everything); the server uses
        30 s (``--gateway-timeout``).
    max_nodes_per_gateway : int
        Configured nodes tracked per gateway at most (default 64, all the protocol allows); hello
        entries of further node ids are dropped, counted ``dropped["over_node_cap"]``.
    """

    timing: TimingParams = TimingParams()
    assume_config: NodeConfig | None = None
    log_interval_s: float = 5.0
    max_gateways: int = 32
    gateway_timeout_s: float | None = None
    max_nodes_per_gateway: int = 64

    def __post_init__(self):
        check_limits(self.gateway_timeout_s, self.max_gateways, self.max_nodes_per_gateway)


class Ingest:
    """Decode, time, count and fan out the packets of any number of gateways and buses.

    Not thread-safe: feed it from one thread (the asyncio loop; python-can's ``Notifier`` with
    ``loop=`` calls back on the loop).
    """

    def __init__(self, params: IngestParams = IngestParams()):
        self.params = params
        self.stats = IngestStats()
        self._gateways: dict[int, GatewayState] = {}
        self._sample_listeners: list[SampleListener] = []
        self._raw_listeners: list[RawListener] = []
        self._expiry_listeners: list[ExpiryListener] = []
        self._next_expiry = 0.0
        self._log = RateLimitedLog(log, params.log_interval_s)
        self.status: dict[tuple[int, int], dict] = {}  # (gateway, node) -> last status report
        self.slimevr = SlimeVRFeed(self)  # SlimeVR trackers: boards grouped into actors (gateways)
        self.node_segments: sa.Assignments = {}  # segments in place of the announced: apply_node_segments

    # ---- listeners -------------------------------------------------------------------------
    def add_sample_listener(self, fn: SampleListener) -> None:
        """Call ``fn(batch)`` for every :class:`SampleBatch` (on the feeding thread)."""
        self._sample_listeners.append(fn)

    def remove_sample_listener(self, fn: SampleListener) -> None:
        self._sample_listeners.remove(fn)

    def add_raw_listener(self, fn: RawListener) -> None:
        """Call ``fn(packet)`` for every packet as received, before its samples are delivered."""
        self._raw_listeners.append(fn)

    def remove_raw_listener(self, fn: RawListener) -> None:
        self._raw_listeners.remove(fn)

    def add_expiry_listener(self, fn: ExpiryListener) -> None:
        """Call ``fn(expired)`` (:class:`~backend.ingest.gateways.Expired`) for every gateway or
        set of nodes forgotten after its silence (the live pipeline drops their rows)."""
        self._expiry_listeners.append(fn)

    n_gateways = property(lambda self: len(self._gateways), doc="Gateways tracked now.")

    def expire(self, now: float | None = None) -> list[Expired]:
        """Forget nodes and gateways silent for ``params.gateway_timeout_s`` (:mod:`~backend.ingest.gateways`;
        no-op without one), tell the expiry listeners. Feeding calls it once a second."""
        timeout = self.params.gateway_timeout_s
        if timeout is None:
            return []
        now = time.time() if now is None else now
        self._next_expiry = now + min(1.0, timeout / 4)
        out = expire_silent(self._gateways, self.stats, self.status, timeout, now)
        if out:
            self._sync_gateway_counters()
            self._log.warning(
                "expired", "forgot silent gateways/nodes: %s", [(e.gateway_id, e.nodes) for e in out]
            )
        self._tell_expired(out)
        return out

    def forget_nodes(self, gateway_id: int, nodes) -> None:
        """Forget ``nodes`` of ``gateway_id`` now, configs too (a SlimeVR board moved to another
        actor), and tell the expiry listeners as after a silence."""
        if (gw := self._gateways.get(gateway_id)) is not None and len(nodes):
            self._tell_expired([forget_nodes(gw, self.stats, self.status, nodes)])

    def _tell_expired(self, out: list[Expired]) -> None:
        for e in out:
            for fn in self._expiry_listeners:
                try:
                    fn(e)
                except Exception as exc:  # noqa: BLE001 - a listener must not stop ingest
                    self.stats.listener_errors += 1
                    self._log.warning("expiry_listener", "expiry listener %r failed: %r", fn, exc)

    def expire_if_due(self, now: float) -> None:
        """:meth:`expire` if its once-a-second turn has come (every feed calls this)."""
        if now >= self._next_expiry:
            self.expire(now)

    def configs(self) -> dict[tuple[int, int], NodeConfig]:
        """Known node configs by ``(gateway_id, node)``."""
        return {(g, c.node): c for g, gw in self._gateways.items() for c in gw.configs if c is not None}

    def announced(self) -> dict[tuple[int, int], str | None]:
        """The segment each configured node announced itself (:meth:`configs`: those in force)."""
        return {(g, n): self._gateways[g].announced[n] for g, n in self.configs()}

    # ---- feeding ---------------------------------------------------------------------------
    def feed_datagram(
        self,
        data: bytes,
        recv_time: float | None = None,
        source: str = "udp",
        reply: Callable[[bytes], None] | None = None,
    ) -> None:
        """One UDP datagram as received (``recv_time``: host ``time.time()``, default now).

        ``reply(datagram)`` sends back to the datagram's sender; when given, a gap in the
        gateway's sequence numbers is answered with a NACK asking for the missing datagrams
        (``TimingParams.request_missing``), which the jitter buffer then waits for.
        """
        now = time.time() if recv_time is None else recv_time
        self.stats.packets += 1
        self.stats.bytes += len(data)
        self.expire_if_due(now)
        try:
            dg = decode_datagram(data)
        except DecodeError as exc:
            self._bad(exc)
            self.tap(RawPacket(RAW_UDP, now, bytes(data), 0, False))
            return
        except Exception as exc:  # a decoder bug must not stop ingest either
            self._bad(DecodeError(Reason.DECODER_ERROR, repr(exc)))
            return
        if dg.type is MsgType.NACK:  # NACKs go from servers to gateways, never the other way
            self._bad(DecodeError(Reason.BAD_TYPE, "a NACK sent to the server"))
            self.tap(RawPacket(RAW_UDP, now, bytes(data), 0, False))
            return
        gw = self.gateway_state(dg.gateway_id, now)
        if gw is None:
            self.tap(RawPacket(RAW_UDP, now, bytes(data), 0, False))
            return
        self.tap(RawPacket(RAW_UDP, now, bytes(data), 0, True))
        gw.reorder.request_missing = self.params.timing.request_missing if reply is not None else 0
        gw.reply = reply
        before = gw.clock.quarantined  # an implausible clock is held, then quarantined or a new epoch
        for item, time_us, epoch in gw.clock.admit(
            dg, dg.gateway_time_us, now, dg.seq, dg.type is not MsgType.SAMPLES
        ):
            self._admit_datagram(gw, replace(item, gateway_time_us=time_us), epoch, now, source)
        if gw.clock.quarantined > before:
            self.stats.bad[QUARANTINE_REASON] += gw.clock.quarantined - before
            self._log.warning(
                QUARANTINE_REASON,
                "quarantined datagrams of gateway %d: clock far from receive time",
                gw.gateway_id,
            )
        self._request_missing(gw)
        self._sync_gateway_counters()

    def _admit_datagram(self, gw: GatewayState, dg: Datagram, epoch: bool, now: float, source: str) -> None:
        """A datagram on the session's time base; ``epoch``: the first of a new clock epoch."""
        restart, jumped = gw.restarted(dg.seq, dg.gateway_time_us, epoch, self.params.timing.clock_jump_s)
        self.stats.clock_jumps += int(jumped)
        for item in gw.reorder.push(dg.seq, dg, now, restart):
            self._process_datagram(gw, item, now, source)

    def _request_missing(self, gw: GatewayState) -> None:
        """Send the gateway a NACK for the sequence numbers its jitter buffer now waits for."""
        ranges = gw.reorder.take_requests()
        if gw.reply is None:
            return
        for i in range(0, len(ranges), UDP_MAX_NACK):
            try:
                gw.reply(encode_nack(gw.gateway_id, gw.nack_seq, ranges[i : i + UDP_MAX_NACK]))
            except OSError as exc:  # a full socket buffer: the datagrams stay missing
                self.stats.nack_errors += 1
                self._log.warning("nack", "could not send a NACK to gateway %d: %r", gw.gateway_id, exc)
                continue
            gw.nack_seq += 1
            self.stats.nacks_sent += 1

    def feed_can(
        self,
        arbitration_id: int,
        data: bytes,
        *,
        recv_time: float | None = None,
        is_fd: bool = False,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
        gateway_id: int = 256,
        source: str = "can",
    ) -> None:
        """One CAN frame (the fields of a :class:`can.Message`)."""
        now = time.time() if recv_time is None else recv_time
        self.stats.packets += 1
        self.stats.bytes += len(data)
        self.expire_if_due(now)
        kind = RAW_CAN_FD if is_fd else RAW_CAN
        raw = RawPacket(kind, now, bytes(data), int(arbitration_id) & 0xFFFFFFFF, True, gateway_id & 0xFFFF)
        try:
            d = can_codec.decode_frame(
                int(arbitration_id),
                data,
                is_extended_id=is_extended_id,
                is_remote_frame=is_remote_frame,
                is_error_frame=is_error_frame,
            )
        except DecodeError as exc:
            self._bad(exc)
            self.tap(RawPacket(raw.kind, now, raw.data, raw.can_id, False, raw.channel))
            if exc.reason is not Reason.BAD_FRAME and 0 <= arbitration_id <= 0x7FF:
                c = self.stats.gateway(gateway_id)
                c.bad[int(arbitration_id) & 0x3F] += 1
                c.seen[int(arbitration_id) & 0x3F] = True
            return
        except Exception as exc:
            self._bad(DecodeError(Reason.DECODER_ERROR, repr(exc)))
            return
        gw = self.gateway_state(gateway_id, now)
        if gw is None:
            self.tap(RawPacket(raw.kind, now, raw.data, raw.can_id, False, raw.channel))
            return
        self.tap(raw)
        if d.kind is Kind.CONFIG:
            self.set_node_config(gw, d.value)
        elif d.kind in (Kind.ACC, Kind.GYR, Kind.MAG):
            before = gw.assembler.incomplete
            rec = gw.assembler.push(d)
            self.stats.incomplete += gw.assembler.incomplete - before
            if rec is not None:
                self._deliver(gw, rec.reshape(1), now, now, source)
        elif d.kind is Kind.FD_SAMPLE:
            self._deliver(gw, d.value.reshape(1), now, now, source)
        elif d.kind is Kind.STATUS:
            mv, cc, flags = d.value
            self.status[(gateway_id, d.node)] = {"battery_mv": mv, "temperature_c": cc / 100, "flags": flags}
        # SYNC frames are decoded and counted; CAN samples are anchored to receive times

    def feed_can_message(self, msg, gateway_id: int = 256, source: str = "can") -> None:
        """A :class:`can.Message` (as python-can's ``Notifier`` hands it over)."""
        self.feed_can(
            msg.arbitration_id,
            bytes(msg.data),
            recv_time=msg.timestamp or time.time(),
            is_fd=msg.is_fd,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            gateway_id=gateway_id,
            source=source,
        )

    def feed_raw(self, pkt: RawPacket, recv_time: float, source: str = "replay") -> None:
        """A packet as the recorder stored it (:class:`RawPacket`, a replay or a playback), received
        at ``recv_time`` (s, epoch): a UDP datagram or a CAN frame on its recorded channel."""
        if pkt.kind == RAW_UDP:
            self.feed_datagram(pkt.data, recv_time, source=source)
        elif pkt.kind == RAW_SLIMEVR:
            self.slimevr.feed(pkt.data, recv_time, (pkt.can_id, pkt.channel), source=source)
        elif pkt.kind in (RAW_CAN, RAW_CAN_FD):
            self.feed_can(
                pkt.can_id,
                pkt.data,
                recv_time=recv_time,
                is_fd=pkt.kind == RAW_CAN_FD,
                gateway_id=pkt.channel,
                source=source,
            )

    def flush(self, now: float | None = None, force: bool = False) -> None:
        """Release datagrams held by the jitter buffers longer than its length (sources call
        this every few milliseconds; ``force`` releases everything, e.g. at the end of a replay)."""
        now = time.time() if now is None else now
        for gw in list(self._gateways.values()):
            for item in gw.reorder.flush(now, force):
                self._process_datagram(gw, item, now, "udp")
            self._request_missing(gw)
        self._sync_gateway_counters()

    def next_flush_due(self) -> float | None:
        """The receive-clock time at which :meth:`flush` has work (a held datagram), or None."""
        dues = [d for gw in self._gateways.values() if (d := gw.reorder.due()) is not None]
        return min(dues) if dues else None

    # ---- internals -------------------------------------------------------------------------
    def gateway_state(self, gateway_id: int, now: float) -> GatewayState | None:
        """Gateway ``gateway_id``'s state (created on first contact); None, counted, beyond the limit
        (the silent ones are forgotten at least once a second while packets arrive)."""
        gw = self._gateways.get(gateway_id)
        if gw is None:
            if len(self._gateways) >= self.params.max_gateways:
                self.stats.dropped["over_gateway_cap"] += 1
                self._bad(DecodeError(Reason.TOO_MANY_GATEWAYS, f"gateway {gateway_id}"))
                return None
            gw = self._gateways[gateway_id] = GatewayState(gateway_id, self.params, now)
            if sa.gateway_key(gateway_id) in self.node_segments:  # assumed configs take them too
                self.apply_node_segments()
        return gw

    def _sync_gateway_counters(self) -> None:
        gws = self._gateways.values()
        self.stats.datagrams_lost = sum(g.reorder.lost for g in gws)
        self.stats.datagrams_reordered = sum(g.reorder.reordered for g in gws)
        self.stats.datagrams_requested = sum(g.reorder.requested for g in gws)
        self.stats.datagrams_recovered = sum(g.reorder.recovered for g in gws)
        self.stats.datagrams_too_late = sum(g.reorder.too_late for g in gws)
        self.stats.gateway_restarts = sum(g.reorder.restarts for g in gws)

    def _bad(self, exc: DecodeError) -> None:
        self.count_bad(exc.reason.value, str(exc))

    def count_bad(self, reason: str, detail: str) -> None:
        """Count a dropped packet under ``reason`` (``/api/health``: ``ingest.bad_by_reason``), log it
        at a limited rate."""
        self.stats.bad[reason] += 1
        self._log.warning(reason, "dropped a bad packet: %s", detail)

    def tap(self, pkt: RawPacket) -> None:
        for fn in self._raw_listeners:
            try:
                fn(pkt)
            except Exception as exc:  # noqa: BLE001 - a listener must not stop ingest
                self.stats.listener_errors += 1
                self._log.warning("raw_listener", "raw listener %r failed: %r", fn, exc)

    def apply_node_segments(self) -> None:
        """Every configured node takes its segment again: :attr:`node_segments`'s, else its own."""
        for g, gw in self._gateways.items():
            for n, cfg in enumerate(gw.configs):
                if cfg is not None:  # the same rate: the timeline goes on
                    gw.set_config(sa.effective(self.node_segments, g, replace(cfg, segment=gw.announced[n])))
                    if (c := self.stats.counters.get(g)) is not None:
                        c.segment[n] = gw.configs[n].segment

    def set_node_config(self, gw: GatewayState, cfg: NodeConfig) -> None:
        """Take ``cfg`` for its node of ``gw`` (a hello entry; a SlimeVR tracker's), within the cap,
        with the segment :attr:`node_segments` assigns it, if any, in place of ``cfg.segment``."""
        if not gw.admits(cfg.node):
            self.stats.dropped["over_node_cap"] += 1
            self._log.warning(
                "over_node_cap",
                "gateway %d: node %d is over the cap of %d nodes",
                gw.gateway_id,
                cfg.node,
                gw.max_nodes,
            )
            return
        gw.announced[cfg.node] = cfg.segment
        cfg = sa.effective(self.node_segments, gw.gateway_id, cfg)
        if gw.set_config(cfg):
            gw.timelines.reset([cfg.node])
        c = self.stats.gateway(gw.gateway_id)
        c.seen[cfg.node] = True
        c.segment[cfg.node] = cfg.segment
        c.rate_announced[cfg.node] = float(cfg.rate_hz)

    def _process_datagram(self, gw: GatewayState, item, now: float, source: str) -> None:
        if isinstance(item, tuple):  # ("restart", datagram): sequence numbers started over
            gw.timelines.reset()
            item = item[1]
        dg: Datagram = item
        if dg.type is MsgType.HELLO:
            for cfg in dg.configs:
                self.set_node_config(gw, cfg)
        elif dg.type is MsgType.STATUS:
            for r in dg.records:
                self.status[(gw.gateway_id, int(r["node"]))] = {
                    "battery_mv": int(r["battery_mv"]),
                    "temperature_c": int(r["temperature_cc"]) / 100,
                    "flags": int(r["flags"]),
                }
        else:
            self._deliver(gw, dg.records, dg.gateway_time_us * 1e-6, now, source)

    def _deliver(self, gw: GatewayState, rec: np.ndarray, anchor_s: float, now: float, source: str) -> None:
        node = rec["node"].astype(np.int64)
        known = gw.rate[node] > 0
        counters = self.stats.gateway(gw.gateway_id)
        if not known.all():
            bad = node[~known]
            counters.seen[bad] = True
            np.add.at(counters.no_config, bad, 1)
            self._log.warning(
                "no_config", "samples from nodes without a hello/config: %s", sorted(set(bad.tolist()))
            )
            rec, node = rec[known], node[known]
            if not len(rec):
                return
        reset = (rec["status"] & int(Status.RESET)).astype(bool)
        res = gw.timelines.process(node, rec["counter"], gw.rate, anchor_s, reset if reset.any() else None)
        self.stats.clock_jumps += res.clock_jumps
        if res.any_events:
            counters.lost += res.lost
            counters.duplicates += res.duplicates
            counters.late += res.late
            counters.resyncs += res.resyncs
        keep = res.keep
        if not keep.any():
            return
        if not keep.all():
            rec, node = rec[keep], node[keep]
        lsb = gw.lsb[node]
        acc_c, gyr_c = rec["acc"], rec["gyr"]
        sat = ((acc_c == 32767) | (acc_c == -32768) | (gyr_c == 32767) | (gyr_c == -32768)).any(1)
        sat |= (rec["status"] & int(Status.ACC_SATURATED | Status.GYR_SATURATED)) != 0
        batch = SampleBatch(
            source=source,
            gateway_id=gw.gateway_id,
            recv_time=now,
            node=rec["node"].copy(),
            counter=res.counter[keep],
            t=res.t[keep],
            gyr=gyr_c * lsb[:, 0:1],
            acc=acc_c * lsb[:, 1:2],
            mag=rec["mag"] * lsb[:, 2:3],
            status=rec["status"].copy(),
            saturated=sat,
        )
        self.publish(batch, now)

    def publish(self, batch: SampleBatch, now: float) -> None:
        """Count ``batch`` as delivered (received at ``now``) and hand it to the sample listeners."""
        self.stats.gateway(batch.gateway_id).delivered(
            batch.node.astype(np.int64), batch.t, batch.gyr, batch.acc, batch.mag, batch.saturated, now
        )
        for fn in self._sample_listeners:
            try:
                fn(batch)
            except Exception as exc:  # noqa: BLE001
                self.stats.listener_errors += 1
                self._log.warning("sample_listener", "sample listener %r failed: %r", fn, exc)
