"""Gateway and node bookkeeping against phantoms: silence expiry and the counts of what was dropped.

Anyone on the network can send a hello datagram (17 KB announce 1,984 nodes from 31 gateway
ids): without limits those nodes stayed until a restart, every live status message listed them
and the gateway table stayed full, so a real suit that started later was refused. So ingest
(:class:`backend.ingest.hub.Ingest`) forgets what falls silent and caps what it tracks:

- a **node** that delivered samples and then nothing for ``gateway_timeout_s`` is forgotten
  (its counters, its timeline, its row in the live pipeline); its configuration stays while its
  gateway lives (a real gateway re-sends it every second anyway);
- a **gateway** none of whose nodes delivered a sample for ``gateway_timeout_s`` (counted from
  its first packet if none ever did: a node that only said hello counts as silent) is
  forgotten with everything it had;
- at most ``max_gateways`` gateways and ``max_nodes_per_gateway`` configured nodes per gateway
  are tracked; what is beyond is dropped and counted. A new gateway finds room once the
  silent ones expired.

Every drop is counted by reason in ``IngestStats.dropped`` (:data:`DROP_REASONS`), shown by
``GET /api/health`` (``ingest.dropped``) and the dashboard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from backend.ingest.clock_guard import ClockGuard, ClockGuardParams
from backend.ingest.timing import NodeTimelines, ReorderBuffer, seq_diff
from backend.protocol.can_codec import ClassicAssembler
from backend.protocol.layout import NodeConfig

__all__ = [
    "DROP_REASONS",
    "Expired",
    "GatewayState",
    "silent_nodes",
    "gateway_is_silent",
    "expire_silent",
    "forget_nodes",
    "check_limits",
]

#: the reasons ingest drops a gateway, a node or a packet for, keys of ``IngestStats.dropped``:
#: gateways and nodes forgotten after their silence, hello entries of nodes beyond
#: ``max_nodes_per_gateway``, packets of new gateways beyond ``max_gateways``
DROP_REASONS = ("expired_gateways", "expired_nodes", "over_node_cap", "over_gateway_cap")


@dataclass(frozen=True)
class Expired:
    """What one expiry pass forgot: a whole gateway (``nodes`` None) or some of its nodes."""

    gateway_id: int
    nodes: tuple[int, ...] | None


def silent_nodes(last_seen: np.ndarray, now: float, timeout_s: float) -> np.ndarray:
    """Node ids (of 64) that delivered samples (``last_seen`` > 0, host clock s) and nothing
    for more than ``timeout_s``."""
    return np.flatnonzero((last_seen > 0.0) & (now - last_seen > timeout_s))


def gateway_is_silent(
    last_seen: np.ndarray | None, first_contact: float, now: float, timeout_s: float
) -> bool:
    """True if none of a gateway's nodes delivered a sample for more than ``timeout_s``
    (``last_seen``: per node, 0 never; None: no counters), counted from ``first_contact``
    (host clock s) when none ever did."""
    newest = first_contact if last_seen is None else max(first_contact, float(np.max(last_seen)))
    return now - newest > timeout_s


def expire_silent(gateways: dict, stats, status: dict, timeout_s: float, now: float) -> list[Expired]:
    """Forget what has been silent for more than ``timeout_s`` (host clock ``now``, s).

    ``gateways``: the hub's per-gateway states by id (each with ``first_contact`` and
    ``timelines``); ``stats``: its :class:`~backend.ingest.stats.IngestStats`; ``status``: its
    last status reports by ``(gateway, node)``. Whole gateways are removed from all three;
    silent nodes of live gateways lose their counters, timeline and status. Counts go to
    ``stats.dropped``. Returns what was forgotten."""
    out = []
    for gid, gw in list(gateways.items()):
        c = stats.counters.get(gid)
        if gateway_is_silent(None if c is None else c.last_seen, gw.first_contact, now, timeout_s):
            del gateways[gid]
            stats.counters.pop(gid, None)
            for key in [k for k in status if k[0] == gid]:
                del status[key]
            stats.dropped["expired_gateways"] += 1
            stats.dropped["expired_nodes"] += 0 if c is None else int(c.seen.sum())
            out.append(Expired(gid, None))
            continue
        quiet = [] if c is None else silent_nodes(c.last_seen, now, timeout_s).tolist()
        if quiet:
            c.forget(quiet)
            gw.timelines.reset(quiet)
            for n in quiet:
                status.pop((gid, n), None)
            stats.dropped["expired_nodes"] += len(quiet)
            out.append(Expired(gid, tuple(quiet)))
    return out


def forget_nodes(gw, stats, status: dict, nodes) -> Expired:
    """Forget ``nodes`` (ids) of the live gateway ``gw`` now, configs included: a SlimeVR board
    moved to another actor (:mod:`backend.ingest.slimevr_actors`). ``stats`` and ``status`` as
    :func:`expire_silent`. Returns what was forgotten."""
    nodes = sorted({int(n) for n in nodes})
    for n in nodes:
        gw.configs[n], gw.announced[n], gw.rate[n] = None, None, 0.0
        status.pop((gw.gateway_id, n), None)
    if (c := stats.counters.get(gw.gateway_id)) is not None:
        c.forget(nodes)
    gw.timelines.reset(nodes)
    return Expired(gw.gateway_id, tuple(nodes))


def check_limits(timeout_s: float | None, max_gateways: int, max_nodes_per_gateway: int) -> None:
    """Raise ``ValueError`` (what to change) for limits that cannot work."""
    if timeout_s is not None and not (np.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"gateway_timeout_s must be a positive number of seconds or None, got {timeout_s!r}")
    if not 1 <= max_gateways <= 65536:
        raise ValueError(f"max_gateways must be 1..65536, got {max_gateways!r}")
    if not 1 <= max_nodes_per_gateway <= 64:
        raise ValueError(
            f"max_nodes_per_gateway must be 1..64 (node ids are 6 bits), got {max_nodes_per_gateway!r}"
        )


class GatewayState:
    """One gateway's state in the ingest: node configs and their scale factors, timelines, the
    clock guard, the jitter buffer, the CAN frame assembler. ``params`` is the ingest's
    :class:`~backend.ingest.hub.IngestParams`; ``now`` its first packet's receive time, s."""

    def __init__(self, gateway_id: int, params, now: float = 0.0):
        self.gateway_id = gateway_id
        self.first_contact = now  # host clock, s: its first packet
        self.max_nodes = params.max_nodes_per_gateway
        self.configs: list[NodeConfig | None] = [None] * 64  # in force (a segment assigned in place)
        self.announced: list[str | None] = [None] * 64  # the segment each node announced
        self.rate = np.zeros(64)
        self.lsb = np.zeros((64, 3))  # gyr, acc, mag per node
        self.timelines = NodeTimelines(params.timing)
        self.clock = ClockGuard(ClockGuardParams(params.timing.clock_jump_s))
        self.reorder = ReorderBuffer(
            params.timing.jitter_buffer_s, request_missing=params.timing.request_missing
        )
        self.nack_seq = 0
        self.reply: Callable[[bytes], None] | None = None  # back to the gateway (its last datagram's address)
        self.assembler = ClassicAssembler()
        self.last_time_us: int | None = None  # newest gateway timestamp seen
        if params.assume_config is not None:
            for n in range(64):
                self.set_config(
                    NodeConfig(
                        n,
                        None,
                        params.assume_config.rate_hz,
                        params.assume_config.gyr_range_dps,
                        params.assume_config.acc_range_g,
                        params.assume_config.mag_ut_per_lsb,
                    )
                )

    def admits(self, node: int) -> bool:
        """True if ``node`` is configured already or there is room for one more."""
        return self.configs[node] is not None or sum(c is not None for c in self.configs) < self.max_nodes

    def set_config(self, cfg: NodeConfig) -> bool:
        """Store a node's config; True if its rate changed (its timeline must restart)."""
        old = self.configs[cfg.node]
        self.configs[cfg.node] = cfg
        self.rate[cfg.node] = cfg.rate_hz
        self.lsb[cfg.node] = (cfg.gyr_lsb, cfg.acc_lsb, cfg.mag_ut_per_lsb)
        return old is not None and old.rate_hz != cfg.rate_hz

    def restarted(self, seq: int, time_us: int, epoch: bool, clock_jump_s: float) -> tuple[bool, bool]:
        """Whether a datagram (its sequence number, its clock on the session's time base, us, and
        whether it starts a new clock epoch) shows the gateway rebooted (clock and sequence numbers
        restarted), and whether it is a clock jump that is no reboot: ``(restart, clock_jump)``.
        Keeps the newest clock seen (``last_time_us``)."""
        seq_back = self.reorder.next_seq is None or seq_diff(seq, self.reorder.next_seq) < 0
        restart = (
            epoch or (self.last_time_us is not None and time_us + clock_jump_s * 1e6 < self.last_time_us)
        ) and (seq_back and not self.reorder.was_requested(seq))
        last = self.last_time_us
        self.last_time_us = time_us if restart or last is None else max(last, time_us)
        return restart, epoch and not restart
