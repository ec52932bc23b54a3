"""Sample timing: counter unwrapping, anchoring to the gateway clock, gap/duplicate/late
detection (per node, vectorised over the nodes of one gateway), and the datagram jitter buffer.

Each node counts its samples with a 16-bit counter at its announced rate. For node ``n``
the unwrapped counter ``u`` gives the sample time ``t = offset_n + u / rate_n`` on the gateway
clock. ``offset_n`` is anchored by each packet: the newest sample of node ``n`` in a packet
was taken at or just before the packet's gateway timestamp, so ``anchor - u_newest / rate``
measures the offset plus a delay that is never negative. The estimate is therefore a
minimum filter that may drift up by ``anchor_drift_ppm`` (the two crystals' tolerance):
``offset = min(measurement, offset + drift * elapsed)``; it converges to the least-delayed
packets and ignores the others (batching, WiFi or USB latency). A measurement further than
``clock_jump_s`` above the estimate re-anchors (a gateway clock jump or restart).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from backend.ingest.timeline_kernel import process_packet

__all__ = ["TimingParams", "NodeTimelines", "TimelineResult", "ReorderBuffer", "seq_diff"]

_N = 64  # node ids per gateway


@dataclass(frozen=True)
class TimingParams:
    """Timing settings.

    Attributes
    ----------
    jitter_buffer_s : float
        How long a datagram that arrives ahead of a missing sequence number is held waiting for
        the missing one, s (default 0.01). In-order datagrams are never held.
    max_gap_s : float
        A forward counter jump longer than this re-anchors the node (node reboot), s (default 5).
    max_late_run : int
        This many consecutive 'late' samples from one node re-anchor it (a counter restart that
        landed just behind the old count), default 8.
    anchor_drift_ppm : float
        How fast the clock-offset estimate may rise between packets, parts per million of the
        elapsed time (default 200: two 100 ppm crystals).
    clock_jump_s : float
        An offset measurement further than this from the estimate re-anchors, s (default 0.5).
    request_missing : int
        Ask the gateway to send missing datagrams again (a NACK) when a gap of at most this many
        sequence numbers opens, while the jitter buffer waits for them (default 64; 0: never).
        Only UDP sources that can answer the sender do so.
    """

    jitter_buffer_s: float = 0.01
    max_gap_s: float = 5.0
    max_late_run: int = 8
    anchor_drift_ppm: float = 200.0
    clock_jump_s: float = 0.5
    request_missing: int = 64

    def __post_init__(self):
        if self.jitter_buffer_s < 0 or self.max_gap_s <= 0 or self.clock_jump_s <= 0:
            raise ValueError("jitter_buffer_s must be >= 0, max_gap_s and clock_jump_s > 0")
        if self.anchor_drift_ppm < 0:
            raise ValueError(f"anchor_drift_ppm must be >= 0, got {self.anchor_drift_ppm}")
        if not 0 <= self.request_missing <= 0xFFFF:
            raise ValueError(f"request_missing must be 0..65535, got {self.request_missing}")


@dataclass
class TimelineResult:
    """Per record of the input: ``keep`` (deliver it), unwrapped ``counter``, time ``t`` (s)."""

    keep: np.ndarray
    counter: np.ndarray
    t: np.ndarray
    lost: np.ndarray  # (64,) new gaps per node
    duplicates: np.ndarray  # (64,)
    late: np.ndarray  # (64,)
    resyncs: np.ndarray  # (64,)
    clock_jumps: int

    @property
    def any_events(self) -> bool:
        return bool(self.lost.any() or self.duplicates.any() or self.late.any() or self.resyncs.any())


class NodeTimelines:
    """Timing state of the (up to 64) nodes of one gateway; arrays indexed by node id."""

    def __init__(self, params: TimingParams = TimingParams()):
        self.params = params
        self.u_max = np.full(_N, -1, np.int64)  # highest unwrapped counter delivered, -1 = none
        self.window = np.zeros(_N, np.uint64)  # bit k: sample u_max - k was received
        self.offset = np.zeros(_N)  # s, gateway clock
        self.anchor_t = np.zeros(_N)  # s, the packet time of the last offset update
        self.late_run = np.zeros(_N, np.int64)
        self.last_t = np.full(_N, -np.inf)
        p = params
        self._tp = np.array([p.max_gap_s, p.max_late_run, p.anchor_drift_ppm, p.clock_jump_s], float)

    def reset(self, nodes=None) -> None:
        """Forget the timeline of ``nodes`` (all if None): the next sample re-anchors."""
        idx = slice(None) if nodes is None else np.asarray(nodes)
        self.u_max[idx] = -1
        self.window[idx] = 0
        self.late_run[idx] = 0
        self.last_t[idx] = -np.inf

    def process(
        self, node, counter, rate_hz, anchor_s: float, reset=None, *, reference: bool = False
    ) -> TimelineResult:
        """Classify and timestamp the samples of one packet.

        Parameters
        ----------
        node, counter : (K,) int
            Node ids and raw 16-bit counters, in packet order.
        rate_hz : (64,) float
            Announced rate of every node id (> 0 for the nodes in ``node``).
        anchor_s : float
            The packet's gateway time (UDP) or receive time (CAN), s.
        reset : (K,) bool or None
            Samples flagged as the first after a node reset (re-anchor before them).
        reference : bool
            Run the numpy steps below instead of their compiled copy
            (:func:`backend.ingest.timeline_kernel.process_packet`; the same bits, tested).
        """
        node = np.asarray(node, np.int64)
        counter = np.asarray(counter, np.int64)
        K = len(node)
        if not reference and K:
            keep, u_out, t = np.empty(K, bool), np.empty(K, np.int64), np.empty(K)
            ev = np.zeros((4, _N), np.int64)  # lost, duplicates, late, resyncs
            jumps = process_packet(
                node, counter, np.zeros(K, bool) if reset is None else np.asarray(reset, bool),
                np.asarray(rate_hz, float), float(anchor_s), self.u_max, self.window, self.offset,
                self.anchor_t, self.late_run, self.last_t, self._tp, u_out, t, keep, ev,
            )  # fmt: skip
            return TimelineResult(keep, u_out, t, ev[0], ev[1], ev[2], ev[3], int(jumps))
        keep = np.zeros(K, bool)
        u_out = np.zeros(K, np.int64)
        lost = np.zeros(_N, np.int64)
        dups = np.zeros(_N, np.int64)
        late = np.zeros(_N, np.int64)
        resyncs = np.zeros(_N, np.int64)
        if K == 0:
            return TimelineResult(keep, u_out, np.zeros(0), lost, dups, late, resyncs, 0)
        # rank of each record among the records of its node (0 for the first), so that each
        # round below touches every node at most once and can be vectorised
        unique = np.bincount(node, minlength=_N).max() <= 1
        if unique:  # the usual case: one sample per node in a packet
            rank = None
            n_rounds = 1
        else:
            order = np.argsort(node, kind="stable")
            sn = node[order]
            start = np.r_[0, np.flatnonzero(np.diff(sn)) + 1]
            rank_sorted = np.arange(K) - np.repeat(start, np.diff(np.r_[start, K]))
            rank = np.empty(K, np.int64)
            rank[order] = rank_sorted
            n_rounds = int(rank.max()) + 1
        max_gap = (self.params.max_gap_s * rate_hz).astype(np.int64)
        for r in range(n_rounds):
            idx = np.arange(K) if rank is None else np.flatnonzero(rank == r)
            n, c = node[idx], counter[idx]
            fresh = self.u_max[n] < 0
            if reset is not None:
                rs = np.asarray(reset)[idx] & ~fresh
                if rs.any():
                    self.reset(n[rs])
                    resyncs[n[rs]] += 1
                    fresh |= rs
            d = ((c - (self.u_max[n] & 0xFFFF) + 32768) & 0xFFFF) - 32768
            jump = ~fresh & ((d > max_gap[n]) | (self.late_run[n] >= self.params.max_late_run))
            if jump.any():
                resyncs[n[jump]] += 1
                self.reset(n[jump])
                fresh |= jump
            u = np.where(fresh, c, self.u_max[n] + d)
            d = np.where(fresh, 1, d)
            fwd = d > 0
            u_out[idx] = u
            keep[idx] = fwd
            # forward: gaps are losses, shift the received window
            nf, df = n[fwd], d[fwd]
            lost[nf] += np.where(fresh[fwd], 0, df - 1)
            shifted = np.where(df < 64, self.window[nf] << np.minimum(df, 63).astype(np.uint64), 0)
            self.window[nf] = shifted | np.uint64(1)
            self.u_max[nf] = u[fwd]
            self.late_run[nf] = 0
            # not forward: a duplicate if its window bit is set, else a late arrival
            nb, kb = n[~fwd], -d[~fwd]
            if len(nb):
                inwin = kb < 64
                bit = np.where(
                    inwin, (self.window[nb] >> np.minimum(kb, 63).astype(np.uint64)) & np.uint64(1), 0
                )
                is_dup = bit.astype(bool)
                np.add.at(dups, nb[is_dup], 1)
                np.add.at(late, nb[~is_dup], 1)
                self.late_run[nb[~is_dup]] += 1
                self.late_run[nb[is_dup]] = 0
                mark = ~is_dup & inwin
                self.window[nb[mark]] |= np.uint64(1) << kb[mark].astype(np.uint64)
        # anchor the offsets on the newest delivered sample of each node in this packet
        clock_jumps = 0
        kn = node[keep]
        if len(kn):
            nodes_here = np.unique(kn)
            rate = rate_hz[nodes_here]
            cand = anchor_s - self.u_max[nodes_here] / rate
            first = ~np.isfinite(self.last_t[nodes_here])
            allowed = self.offset[nodes_here] + self.params.anchor_drift_ppm * 1e-6 * np.maximum(
                0.0, anchor_s - self.anchor_t[nodes_here]
            )
            jumped = ~first & (np.abs(cand - self.offset[nodes_here]) > self.params.clock_jump_s)
            clock_jumps = int(jumped.sum())
            self.offset[nodes_here] = np.where(first | jumped, cand, np.minimum(cand, allowed))
            self.anchor_t[nodes_here] = anchor_s
        t = self.offset[node] + u_out / np.where(rate_hz[node] > 0, rate_hz[node], 1.0)
        # times strictly increase per node even while the offset estimate moves
        if len(kn):
            kept = np.flatnonzero(keep)
            if unique:
                floor = self.last_t[kn] + 0.5 / rate_hz[kn]
                t[kept] = np.maximum(t[kept], floor)
                self.last_t[kn] = t[kept]
            else:
                for i in kept:
                    n = node[i]
                    floor = self.last_t[n] + 0.5 / rate_hz[n]
                    if t[i] < floor:
                        t[i] = floor
                    self.last_t[n] = t[i]
        return TimelineResult(keep, u_out, t, lost, dups, late, resyncs, clock_jumps)


def seq_diff(a: int, b: int) -> int:
    """``a - b`` for 32-bit datagram sequence numbers that wrap: negative when ``a`` is older."""
    return ((a - b + 0x80000000) & 0xFFFFFFFF) - 0x80000000


class ReorderBuffer:
    """Datagram jitter buffer of one gateway, keyed by the 32-bit sequence number.

    ``push`` returns the datagrams that can be processed now, in sequence order: an in-order
    datagram passes straight through (no added latency); one that arrives ahead of a gap is held
    until the gap fills or ``jitter_buffer_s`` has passed (``flush``). A datagram from behind the
    released sequence is passed on as is (its samples are then found late or duplicate); a jump
    back by more than ``restart_window`` is a gateway restart.

    When a gap of at most ``request_missing`` sequence numbers opens, its missing numbers are
    queued for a retransmission request (:meth:`take_requests`), and once more halfway through
    the jitter buffer if still missing; those that then arrive in time count as ``recovered``,
    those that come after the buffer gave them up as ``too_late`` (dropped).
    """

    def __init__(self, jitter_buffer_s: float, restart_window: int = 1000, request_missing: int = 0):
        self.jitter_buffer_s = jitter_buffer_s
        self.restart_window = restart_window
        self.request_missing = request_missing if jitter_buffer_s > 0 else 0
        self.next_seq: int | None = None
        self.held: dict[int, tuple[float, object]] = {}
        self._held_dups: dict[int, list] = {}  # copies of held datagrams, released after them
        self.lost = 0
        self.reordered = 0
        self.restarts = 0
        self.requested = 0  # sequence numbers asked for again
        self.recovered = 0  # of those, arrived in time
        self.too_late = 0  # of those, arrived after the buffer gave them up (dropped)
        self._recent: set[int] = set()  # the last asked-for numbers, to know their late copies
        self._given_up: set[int] = set()  # asked for, declared lost before they came
        self._recent_order: collections.deque[int] = collections.deque()
        self._requests: list[tuple[int, int]] = []  # (first, count) not yet taken
        self._asked: dict[int, float] = {}  # asked for, still awaited -> when to ask again (once)
        self._asked_upto: int | None = None  # numbers before this one (from next_seq) were handled

    def take_requests(self) -> list[tuple[int, int]]:
        """The ``(first, count)`` ranges of sequence numbers to ask the gateway for, once."""
        out, self._requests = self._requests, []
        return out

    def _request_gap(self, seq: int, now: float) -> None:
        """``seq`` arrived ahead of ``next_seq``: queue the missing numbers not asked for yet
        (asked again once, halfway through the jitter buffer, if still missing)."""
        lo = self.next_seq
        if self._asked_upto is not None and seq_diff(self._asked_upto, lo) > 0:
            lo = self._asked_upto
        if seq_diff(seq, lo) < 0:
            return  # inside a gap already asked for
        self._asked_upto = (seq + 1) & 0xFFFFFFFF
        if seq_diff(seq, self.next_seq) > self.request_missing:
            return  # an outage, not a few lost datagrams: the gateway's history will not reach
        first = None
        k = lo
        while seq_diff(seq, k) > 0:
            if k in self.held:
                if first is not None:
                    self._requests.append((first, seq_diff(k, first)))
                    first = None
            else:
                self._asked[k] = now + 0.5 * self.jitter_buffer_s
                self._remember(k)
                self.requested += 1
                if first is None:
                    first = k
            k = (k + 1) & 0xFFFFFFFF
        if first is not None:
            self._requests.append((first, seq_diff(seq, first)))

    def _remember(self, seq: int) -> None:
        self._recent.add(seq)
        self._recent_order.append(seq)
        if len(self._recent_order) > 4096:
            self._recent.discard(self._recent_order.popleft())

    def was_requested(self, seq: int) -> bool:
        """Whether ``seq`` was asked for again lately (a copy of it may come late, with an old
        gateway time: that is no gateway restart)."""
        return seq in self._recent

    def _restart(self, seq: int) -> None:
        self.restarts += 1
        self.next_seq = (seq + 1) & 0xFFFFFFFF
        self._asked.clear()
        self._asked_upto = None
        self._recent.clear()
        self._recent_order.clear()
        self._given_up.clear()

    def _forget_asked(self) -> None:
        """Drop the asked-for numbers the buffer no longer waits for (declared lost); a copy
        of one that still comes is dropped as too late."""
        if self._asked:
            gone = [k for k in self._asked if seq_diff(k, self.next_seq) < 0]
            for k in gone:
                del self._asked[k]
            self._given_up.update(gone)
            if len(self._given_up) > 4096:
                self._given_up = {k for k in self._given_up if k in self._recent}

    def _ask_again(self, now: float) -> None:
        """Queue a second request for the numbers still missing at their retry time."""
        again = sorted(
            (k for k, t in self._asked.items() if t <= now), key=lambda k: seq_diff(k, self.next_seq)
        )
        for k in again:
            self._asked[k] = math.inf
            if self._requests and (self._requests[-1][0] + self._requests[-1][1]) & 0xFFFFFFFF == k:
                self._requests[-1] = (self._requests[-1][0], self._requests[-1][1] + 1)
            else:
                self._requests.append((k, 1))

    def push(self, seq: int, item, now: float, restart: bool = False) -> list:
        """Offer datagram ``item`` with sequence number ``seq``; ``restart`` forces a restart
        (the caller saw the gateway clock go back)."""
        if restart and self.next_seq is not None:
            out = self._pop_all(sorted(self.held, key=lambda k: seq_diff(k, self.next_seq)))
            self._restart(seq)
            return out + [("restart", item)]
        if self.next_seq is None:
            self.next_seq = (seq + 1) & 0xFFFFFFFF
            return [item] + self.flush(now)
        d = seq_diff(seq, self.next_seq)
        if self._asked and d >= 0 and seq in self._asked and seq not in self.held:
            del self._asked[seq]
            self.recovered += 1
        if d == 0:
            if self.held:
                self.reordered += 1
            self.next_seq = (seq + 1) & 0xFFFFFFFF
            return [item] + self._drain()
        if d < 0:
            if -d > self.restart_window:
                out = self._pop_all(sorted(self.held))
                self._restart(seq)
                return out + [("restart", item)]
            if seq in self._given_up:  # sent again, but after the buffer gave it up: its samples
                self._given_up.discard(seq)  # were counted lost and later ones delivered
                self.too_late += 1
                return []
            self.reordered += 1
            return [item]
        if d > self.restart_window:  # far ahead: a restart (or a long outage); do not wait
            out = self._pop_all(sorted(self.held, key=lambda k: seq_diff(k, self.next_seq)))
            self._restart(seq)
            return out + [("restart", item)]
        if self.jitter_buffer_s <= 0:
            self.lost += d
            self.next_seq = (seq + 1) & 0xFFFFFFFF
            return [item]
        if seq in self.held:  # a copy of a held datagram: pass it on after the original,
            self._held_dups.setdefault(seq, []).append(item)  # so its samples count as duplicates
        else:
            if self.request_missing:
                self._request_gap(seq, now)
            self.held[seq] = (now, item)
        return self.flush(now)

    def _pop(self, seq: int) -> list:
        return [self.held.pop(seq)[1]] + self._held_dups.pop(seq, [])

    def _pop_all(self, seqs) -> list:
        return [x for s in list(seqs) for x in self._pop(s)]

    def _drain(self) -> list:
        out = []
        while self.next_seq in self.held:
            out += self._pop(self.next_seq)
            self.next_seq = (self.next_seq + 1) & 0xFFFFFFFF
        return out

    def due(self) -> float | None:
        """When the oldest held datagram must be released or a missing one asked for again
        (same clock as ``now``), or None."""
        if not self.held:
            return None
        release = min(t for t, _ in self.held.values()) + self.jitter_buffer_s
        return min(release, min(self._asked.values(), default=math.inf))

    def flush(self, now: float, force: bool = False) -> list:
        """Release held datagrams older than the jitter buffer (all of them if ``force``), and
        queue second requests for missing ones that are due (:meth:`take_requests`)."""
        if self._asked and not force:
            self._ask_again(now)
        out = self._drain()
        while self.held:
            first = min(self.held, key=lambda s: seq_diff(s, self.next_seq))
            t0 = min(t for t, _ in self.held.values())
            if not force and now - t0 < self.jitter_buffer_s:
                break
            d = seq_diff(first, self.next_seq)
            self.lost += d
            self.next_seq = first
            out += self._drain()
            self._forget_asked()
        return out
