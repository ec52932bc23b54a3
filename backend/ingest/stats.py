"""Ingest statistics: per node (rate, loss, last seen, saturation, bad packets) and per reason."""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from backend.ingest.gateways import DROP_REASONS
from backend.ingest.stats_kernel import count_delivered

__all__ = ["NodeStats", "NodeCounters", "IngestStats", "RateLimitedLog", "RATE_PEAK_S"]

#: how long a node's peak angular rate is held (``NodeStats.rate_rad_s``), s: the node the user
#: shakes is the one with the largest
RATE_PEAK_S = 0.5
_LARGEST = np.finfo(float).max


@dataclass(frozen=True)
class NodeStats:
    """A snapshot of one node's counters (key: gateway id, node id). Times: host wall clock, s."""

    gateway_id: int
    node: int
    segment: str | None
    rate_hz_announced: float
    rate_hz: float  # measured delivery rate over the last >= 1 s
    received: int  # samples delivered downstream
    lost: int  # counter gaps never filled
    duplicates: int
    late: int  # arrived after later samples had been delivered (dropped)
    resyncs: int  # counter restarts / jumps that re-anchored the timeline
    saturated: int
    no_config: int  # samples dropped because no hello/config was known yet
    bad: int  # bad frames attributable to this node (CAN)
    first_seen: float
    last_seen: float
    last_t: float
    last_gyr: tuple
    last_acc: tuple
    last_mag: tuple
    rate_rad_s: float = 0.0  # peak angular rate magnitude of the RATE_PEAK_S up to last_seen

    @property
    def loss(self) -> float:
        """Fraction of samples lost, 0..1."""
        n = self.received + self.lost
        return self.lost / n if n else 0.0

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["loss"] = round(self.loss, 5)
        d["rate_hz"] = round(self.rate_hz, 2)
        d["last_gyr"], d["last_acc"], d["last_mag"] = (
            list(self.last_gyr),
            list(self.last_acc),
            list(self.last_mag),
        )
        return d


class NodeCounters:
    """The live counters of the 64 node ids of one gateway, as arrays (updated vectorised)."""

    _INT = ("received", "lost", "duplicates", "late", "resyncs", "saturated", "no_config", "bad")

    def __init__(self, gateway_id: int):
        self.gateway_id = gateway_id
        self.seen = np.zeros(64, bool)
        self.segment: list[str | None] = [None] * 64
        self.rate_announced = np.zeros(64)
        for name in self._INT:
            setattr(self, name, np.zeros(64, np.int64))
        self.first_seen = np.zeros(64)
        self.last_seen = np.zeros(64)
        self.last_t = np.zeros(64)
        self.last = np.zeros((3, 64, 3))  # gyr, acc, mag
        self.mark_t = np.zeros(64)
        self.mark_n = np.zeros(64, np.int64)
        self.rate = np.zeros(64)
        self.windowed = np.zeros(64, bool)  # a full >= 1 s rate window has been measured
        self.rate_peak = np.zeros(64)  # rad/s: the largest angular rate magnitude since rate_peak_t
        self.rate_peak_t = np.zeros(64)  # host clock, s
        self._last_index, self._peak = np.zeros(64, np.int64), np.zeros(64)  # the kernel's scratch

    def delivered(self, node: np.ndarray, t, gyr, acc, mag, sat, now: float, reference: bool = False) -> None:
        """Count delivered samples ``(K,)`` and keep the last values of every node: in one compiled
        call (:func:`backend.ingest.stats_kernel.count_delivered`), or with ``reference`` in the
        numpy steps below, its reference (the same counters, bit for bit)."""
        if not reference:
            if count_delivered(
                np.ascontiguousarray(node, dtype=np.int64), np.ascontiguousarray(t, dtype=float),
                np.ascontiguousarray(gyr, dtype=float), np.ascontiguousarray(acc, dtype=float),
                np.ascontiguousarray(mag, dtype=float), np.ascontiguousarray(sat, dtype=np.bool_),
                np.sqrt(np.einsum("ij,ij->i", gyr, gyr)), float(now), RATE_PEAK_S, _LARGEST, self.seen, self.received, self.saturated, self.last_t,
                self.last, self.first_seen, self.last_seen, self.rate_peak, self.rate_peak_t, self.mark_t,
                self.mark_n, self.rate, self.windowed, self._last_index, self._peak,
            ):  # fmt: skip
                return
        self.seen[node] = True
        counts = np.bincount(node, minlength=64)
        self.received += counts
        if sat.any():
            self.saturated += np.bincount(node, sat, minlength=64).astype(np.int64)
        # rad/s, as np.nan_to_num would give it (a norm is >= 0: NaN -> 0, inf -> the largest float)
        rate = np.sqrt(np.einsum("ij,ij->i", gyr, gyr))
        rate = np.minimum(np.where(rate != rate, 0.0, rate), _LARGEST)
        if counts.max() <= 1:  # the usual batch: one sample per node, no node twice
            u = node
            peak = np.zeros(64)
            peak[node] = rate
            self.last_t[u] = t
            self.last[0, u], self.last[1, u], self.last[2, u] = gyr, acc, mag
        else:  # the last occurrence of each node wins
            rev = node[::-1]
            u, i = np.unique(rev, return_index=True)
            last = len(node) - 1 - i
            self.last_t[u] = t[last]
            self.last[0, u], self.last[1, u], self.last[2, u] = gyr[last], acc[last], mag[last]
            peak = np.zeros(64)
            np.maximum.at(peak, node, rate)
        new = self.first_seen[u] == 0.0
        self.first_seen[u[new]] = now
        self.last_seen[u] = now
        # peak angular rate: held for RATE_PEAK_S, then the newest batch's
        hold = (peak[u] >= self.rate_peak[u]) | (now - self.rate_peak_t[u] > RATE_PEAK_S)
        self.rate_peak[u[hold]], self.rate_peak_t[u[hold]] = peak[u[hold]], now
        # measured rate: samples delivered over the last >= 1 s
        start = self.mark_t[u] == 0.0
        self.mark_t[u[start]] = now
        self.mark_n[u[start]] = self.received[u[start]]
        young = u[~self.windowed[u] & (now - self.first_seen[u] >= 0.1)]  # first second: since first seen
        if len(young):
            self.rate[young] = (self.received[young] - 1) / (now - self.first_seen[young])
        due = u[(now - self.mark_t[u]) >= 1.0]
        if len(due):
            self.rate[due] = (self.received[due] - self.mark_n[due]) / (now - self.mark_t[due])
            self.mark_t[due] = now
            self.mark_n[due] = self.received[due]
            self.windowed[due] = True

    def forget(self, nodes) -> None:
        """Clear everything about ``nodes`` (ids): they are as never seen (expired)."""
        nodes = np.asarray(nodes, np.int64)
        self.seen[nodes] = False
        for n in nodes.tolist():
            self.segment[n] = None
        for name in (
            "rate_announced",
            *self._INT,
            "first_seen",
            "last_seen",
            "last_t",
            "mark_t",
            "mark_n",
            "rate",
            "rate_peak",
            "rate_peak_t",
        ):
            getattr(self, name)[nodes] = 0
        self.last[:, nodes] = 0.0
        self.windowed[nodes] = False

    def snapshot(self, n: int) -> NodeStats:
        return NodeStats(
            self.gateway_id,
            n,
            self.segment[n],
            float(self.rate_announced[n]),
            float(self.rate[n]),
            *(int(getattr(self, k)[n]) for k in self._INT),
            float(self.first_seen[n]),
            float(self.last_seen[n]),
            float(self.last_t[n]),
            *(tuple(self.last[j, n].tolist()) for j in range(3)),
            float(self.rate_peak[n]),
        )


@dataclass
class IngestStats:
    """Everything counted by one :class:`backend.ingest.Ingest`."""

    packets: int = 0  # datagrams / frames seen
    bytes: int = 0
    bad: Counter = field(default_factory=Counter)  # reason value -> count
    gateway_restarts: int = 0
    datagrams_lost: int = 0  # gaps in gateway sequence numbers
    datagrams_reordered: int = 0
    datagrams_requested: int = 0  # missing sequence numbers asked for again (NACK)
    datagrams_recovered: int = 0  # of those, arrived while the jitter buffer waited
    datagrams_too_late: int = 0  # of those, arrived after it gave up (dropped)
    nacks_sent: int = 0
    nack_errors: int = 0  # NACKs the socket would not send
    clock_jumps: int = 0
    incomplete: int = 0  # classic CAN samples missing one of their three frames
    listener_errors: int = 0
    # gateways and nodes forgotten or refused, by reason (backend.ingest.gateways.DROP_REASONS)
    dropped: Counter = field(default_factory=Counter)
    counters: dict = field(default_factory=dict)  # gateway id -> NodeCounters

    def gateway(self, gateway_id: int) -> NodeCounters:
        c = self.counters.get(gateway_id)
        if c is None:
            c = self.counters[gateway_id] = NodeCounters(gateway_id)
        return c

    @property
    def nodes(self) -> dict[tuple[int, int], NodeStats]:
        """Snapshots of every node seen (delivered, announced or dropped), by (gateway, node)."""
        out = {}
        for g in sorted(self.counters):
            c = self.counters[g]
            for n in np.flatnonzero(c.seen):
                out[(g, int(n))] = c.snapshot(int(n))
        return out

    @property
    def bad_total(self) -> int:
        return sum(self.bad.values())

    def snapshot(self) -> dict:
        """A JSON-ready summary (``imucap listen --json``, ``GET /api/health``)."""
        nodes = [s.as_dict() for s in self.nodes.values()]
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
            "datagrams_requested": self.datagrams_requested,
            "datagrams_recovered": self.datagrams_recovered,
            "datagrams_too_late": self.datagrams_too_late,
            "nacks_sent": self.nacks_sent,
            "nack_errors": self.nack_errors,
            "clock_jumps": self.clock_jumps,
            "incomplete": self.incomplete,
            "listener_errors": self.listener_errors,
            "gateways": len(self.counters),
            "dropped": {r: self.dropped[r] for r in DROP_REASONS},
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
