"""Ingest statistics: per node (rate, loss, last seen, saturation, bad packets) and per reason."""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

__all__ = ["NodeStats", "IngestStats", "RateLimitedLog"]


@dataclass
class NodeStats:
    """Counters of one node (key: gateway id, node id). Times are host wall-clock seconds."""

    gateway_id: int
    node: int
    segment: str | None = None
    rate_hz_announced: float = 0.0
    received: int = 0  # samples delivered downstream
    lost: int = 0  # counter gaps never filled
    duplicates: int = 0
    late: int = 0  # arrived after later samples had been delivered (dropped)
    resyncs: int = 0  # counter restarts / jumps that re-anchored the timeline
    saturated: int = 0
    no_config: int = 0  # samples dropped because no hello/config was known yet
    bad: int = 0  # bad frames attributable to this node (CAN)
    first_seen: float = 0.0
    last_seen: float = 0.0
    last_t: float = 0.0
    last_gyr: tuple = (0.0, 0.0, 0.0)
    last_acc: tuple = (0.0, 0.0, 0.0)
    last_mag: tuple = (0.0, 0.0, 0.0)
    _rate_mark: tuple = (0.0, 0)  # (recv time, received) at the last rate update
    rate_hz: float = 0.0  # measured delivery rate over the last >= 1 s

    @property
    def loss(self) -> float:
        """Fraction of samples lost, 0..1."""
        n = self.received + self.lost
        return self.lost / n if n else 0.0

    def update_rate(self, now: float) -> None:
        t0, n0 = self._rate_mark
        if t0 == 0.0:
            self._rate_mark = (now, self.received)
        elif now - t0 >= 1.0:
            self.rate_hz = (self.received - n0) / (now - t0)
            self._rate_mark = (now, self.received)

    def as_dict(self) -> dict:
        return {
            "gateway_id": self.gateway_id,
            "node": self.node,
            "segment": self.segment,
            "rate_hz": round(self.rate_hz, 2),
            "rate_hz_announced": self.rate_hz_announced,
            "received": self.received,
            "lost": self.lost,
            "loss": round(self.loss, 5),
            "duplicates": self.duplicates,
            "late": self.late,
            "resyncs": self.resyncs,
            "saturated": self.saturated,
            "no_config": self.no_config,
            "bad": self.bad,
            "last_seen": self.last_seen,
            "last_t": self.last_t,
            "last_gyr": list(self.last_gyr),
            "last_acc": list(self.last_acc),
            "last_mag": list(self.last_mag),
        }


@dataclass
class IngestStats:
    """Everything counted by one :class:`backend.ingest.Ingest`."""

    packets: int = 0  # datagrams / frames seen
    bytes: int = 0
    bad: Counter = field(default_factory=Counter)  # reason value -> count
    gateway_restarts: int = 0
    datagrams_lost: int = 0  # gaps in gateway sequence numbers
    datagrams_reordered: int = 0
    clock_jumps: int = 0
    incomplete: int = 0  # classic CAN samples missing one of their three frames
    listener_errors: int = 0
    nodes: dict = field(default_factory=dict)  # (gateway_id, node) -> NodeStats

    def node(self, gateway_id: int, node: int) -> NodeStats:
        key = (gateway_id, node)
        s = self.nodes.get(key)
        if s is None:
            s = self.nodes[key] = NodeStats(gateway_id, node)
        return s

    @property
    def bad_total(self) -> int:
        return sum(self.bad.values())

    def snapshot(self) -> dict:
        """A JSON-ready summary (``imucap listen --json``, ``GET /api/health``)."""
        nodes = [self.nodes[k].as_dict() for k in sorted(self.nodes)]
        return {
            "packets": self.packets,
            "bytes": self.bytes,
            "samples": sum(n["received"] for n in nodes),
            "lost": sum(n["lost"] for n in nodes),
            "bad_packets": self.bad_total,
            "bad_by_reason": dict(sorted(self.bad.items())),
            "gateway_restarts": self.gateway_restarts,
            "datagrams_lost": self.datagrams_lost,
            "datagrams_reordered": self.datagrams_reordered,
            "clock_jumps": self.clock_jumps,
            "incomplete": self.incomplete,
            "listener_errors": self.listener_errors,
            "nodes": nodes,
        }


class RateLimitedLog:
    """Log at most one message per key every ``interval_s``, with the count suppressed since."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0):
        self.logger = logger
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: Counter = Counter()

    def warning(self, key: str, msg: str, *args) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -np.inf) < self.interval_s:
            self._suppressed[key] += 1
            return
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        if n:
            self.logger.warning(msg + " (%d more like it suppressed)", *args, n)
        else:
            self.logger.warning(msg, *args)
