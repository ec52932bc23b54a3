"""Gateway clock plausibility and epochs: a datagram's clock is trusted only as far as receive
times bear it out.

A gateway stamps each datagram with its clock (``gateway_time_us``). Between two datagrams of one
gateway its clock must advance about as much as the host's receive clock: the difference is
network delay variation (WiFi: milliseconds, a NACKed copy at most the jitter buffer plus a round
trip), and crystal drift (200 ppm, 0.2 ms per second of silence). So with the last trusted
datagram's ``(gateway time, receive time)``, a datagram is *plausible* when its clock is at most
``window_s`` ahead of ``last_gateway + (recv - last_recv)`` (nothing arrives before it was sent)
and at most ``window_s`` behind ``last_gateway`` (a datagram delayed on the way, or by a host
whose loop stalled and then read a burst, advanced less than the receive time). The window is the ingest's
``clock_jump_s`` (0.5 s by default): fifty 10-ms jitter buffers, a hundred times any delay
variation the jitter buffer is built to absorb, yet far below any clock a forged datagram would
need to stretch a session noticeably. Comparing with the *last* datagram (not a long-term
estimate) keeps the rule independent of how fast the gateway's clock runs against the host's
over a long time: a replay at 4x, or the fault relay pacing a suit 10x faster, passes.

A datagram outside the window is held as a *candidate* of a new clock epoch (a gateway that
rebooted, or whose clock stepped): ``confirm`` consecutive candidates that agree with each other
(the same rule) start the epoch, and are released. Otherwise they are *quarantined*: dropped and
counted (a single forged datagram with a valid CRC and the suit's gateway id, whatever clock it
claims: +300 s, +1e9 s, zero). Candidates are dropped when ``confirm`` plausible datagrams arrive
after them (the current epoch goes on), not at the first: a datagram sent just before a reboot
and held back on the way (reordered, or lost and sent again) still fits the old epoch when it
arrives after the new epoch's first datagram, and says nothing about the candidates.

Each epoch's clock is shifted onto the previous one's, aligned on receive time: the first
datagram of an epoch gets ``last_gateway + (recv - last_recv)`` (minus nothing, plus nothing),
so a session's time base advances with the receive clock across reboots and jumps, and no
datagram can move it by more than ``window_s`` from where receive times put it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ClockGuardParams", "ClockGuard", "QUARANTINE_REASON", "plausible_steps"]

#: the ``IngestStats.bad`` key (``bad_by_reason`` in ``/api/health``) of quarantined datagrams
QUARANTINE_REASON = "implausible_clock"

#: a late copy of a datagram (reordered, or sent again after a NACK) is at most this many
#: sequence numbers and this many windows behind the last trusted one (a gateway that rebooted
#: after more than 2.5 s of 100-Hz datagrams is not)
LATE_SEQ = 256
LATE_WINDOWS = 10


@dataclass(frozen=True)
class ClockGuardParams:
    """Clock plausibility settings.

    Attributes
    ----------
    window_s : float
        Largest difference between a datagram's clock and the one receive times predict, s
        (default 0.5, the ingest's ``clock_jump_s``).
    confirm : int
        Consecutive agreeing datagrams outside the window that start a new epoch (default 3:
        30 ms of a 100-Hz gateway; one or two forged datagrams never do).
    """

    window_s: float = 0.5
    confirm: int = 3

    def __post_init__(self):
        if not (self.window_s > 0 and math.isfinite(self.window_s)):
            raise ValueError(f"window_s must be a finite time > 0 s, got {self.window_s}")
        if not 1 <= self.confirm <= 64:
            raise ValueError(f"confirm must be 1..64 datagrams, got {self.confirm}")


class ClockGuard:
    """The clock epochs of one gateway.

    :meth:`admit` takes each datagram (any object) with its raw clock and its receive time and
    returns the ones to process now as ``(item, time_us, new_epoch)``: ``time_us`` is the clock
    on the session's time base (the first epoch's clock, continued on receive time), ``new_epoch``
    True for the first datagram of an epoch after the first. ``quarantined`` counts the dropped;
    ``epochs`` the epochs started (1 after the first datagram).
    """

    def __init__(self, params: ClockGuardParams = ClockGuardParams()):
        self.params = params
        self.shift_us = 0.0  # raw clock - session time base, us, of the current epoch
        self.last_us: float | None = None  # session time base of the last trusted datagram, us
        self.last_recv = 0.0
        self.last_seq: int | None = None
        self.epochs = 0
        self.quarantined = 0
        self._prev: tuple | None = None  # the previous epoch's (shift, last, last_recv, last_seq)
        self._held: list[tuple] = []  # candidates: (item, raw us, recv, seq)
        self._plausible_since_held = 0  # plausible datagrams (not late copies) since the first

    def _fits(self, raw_us: float, recv: float, ref_raw_us: float, ref_recv: float) -> bool:
        """Ahead of the reference by at most the receive time elapsed plus the window (nothing
        arrives before it was sent), and behind it by at most the window (a datagram delayed on
        the way, or by a host that stalled, has advanced less than receive time: plausible)."""
        w = self.params.window_s * 1e6
        return ref_raw_us - w <= raw_us <= ref_raw_us + max(0.0, recv - ref_recv) * 1e6 + w

    def admit(
        self, item, raw_us: int, recv: float, seq: int | None = None, timeless: bool = False
    ) -> list[tuple[object, int, bool]]:
        """Offer one datagram: its raw gateway clock ``raw_us`` (us), receive time ``recv`` (s) and
        32-bit sequence number ``seq``. A datagram behind the last trusted one in both sequence
        and clock (a late or resent copy) passes as it is and moves nothing. ``timeless``: a
        datagram without samples (hello, status): it passes at once, timed by receive time, and
        its clock moves nothing (a hello a recording starts with is stamped with the start time,
        its clock up to a hello interval older; a forged one cannot move the time base)."""
        raw = float(raw_us)
        if not math.isfinite(raw) or not math.isfinite(recv):
            self.quarantined += 1
            return []
        if timeless:  # no samples to time: its clock is neither checked nor trusted
            if self.last_us is None:
                return [(item, int(raw), False)]
            return [(item, int(round(self.last_us + max(0.0, recv - self.last_recv) * 1e6)), False)]
        if self.last_us is None:  # the first datagram of this gateway: the time base starts here
            self.epochs = 1
            self.shift_us = 0.0
            return [self._trust(item, raw, recv, False, seq)]
        if self._fits(raw, recv, self.last_us + self.shift_us, self.last_recv):
            if self._held and not self._behind(seq):  # the current epoch may go on: after
                self._plausible_since_held += 1  # ``confirm`` such, the candidates were not one
                if self._plausible_since_held >= self.params.confirm:  # (a late copy says nothing)
                    self._drop_held()
            return [self._trust(item, raw, recv, False, seq)]
        if self._behind(seq):
            late_us = self.last_us - (raw - self.shift_us)  # a late copy (reordered, sent again):
            if 0 < late_us <= LATE_WINDOWS * self.params.window_s * 1e6:  # a little behind in both
                return [(item, int(round(raw - self.shift_us)), False)]  # cannot stretch anything
        if self._prev is not None:  # a late copy from before the epoch began (sent again, held
            p_shift, p_last, p_recv, p_seq = self._prev  # back on the way): on the old time base
            near = (
                seq is None or p_seq is None or abs(((seq - p_seq + 2**31) & 0xFFFFFFFF) - 2**31) <= LATE_SEQ
            )
            w = self.params.window_s * 1e6
            ahead = raw - (p_last + p_shift)
            if near and -LATE_WINDOWS * w <= ahead <= max(0.0, recv - p_recv) * 1e6 + w:
                return [(item, int(round(raw - p_shift)), False)]
        if self._held and not self._fits(raw, recv, self._held[-1][1], self._held[-1][2]):
            self._drop_held()  # candidates that disagree with each other: keep the newest only
        self._held.append((item, raw, recv, seq))
        if len(self._held) < self.params.confirm:
            return []
        # a new epoch: its first datagram lands where receive times put it
        held, self._held = self._held, []
        self._plausible_since_held = 0
        _, raw0, recv0, _ = held[0]
        self._prev = (self.shift_us, self.last_us, self.last_recv, self.last_seq)
        self.shift_us = raw0 - (self.last_us + (recv0 - self.last_recv) * 1e6)
        self.epochs += 1
        return [self._trust(it, r, t, i == 0, q) for i, (it, r, t, q) in enumerate(held)]

    def _trust(self, item, raw: float, recv: float, new_epoch: bool, seq) -> tuple[object, int, bool]:
        self.last_us = raw - self.shift_us
        self.last_recv = recv
        self.last_seq = seq
        return item, int(round(self.last_us)), new_epoch

    @property
    def holding(self) -> bool:
        """Whether candidates of a new epoch are held (the next datagram may release them)."""
        return bool(self._held)

    def plausible(self, raw_us: float, recv: float) -> bool:
        """Whether a datagram's raw clock fits the last trusted datagram's (False before the first)."""
        return self.last_us is not None and self._fits(
            raw_us, recv, self.last_us + self.shift_us, self.last_recv
        )

    def trust_run(self, raw_us: np.ndarray, recv: np.ndarray, seq: int) -> np.ndarray:
        """Trust a run of datagrams of the current epoch at once, each plausible after the one
        before (:meth:`plausible` for the first, :func:`plausible_steps` for the others, nothing
        held): what :meth:`admit` does to each of them. ``raw_us``, ``recv``: their clocks, us, and
        receive times, s; ``seq``: the last one's sequence number. Returns their clocks on the
        session's time base, us (int64)."""
        self.last_us = float(raw_us[-1]) - self.shift_us
        self.last_recv = float(recv[-1])
        self.last_seq = seq
        return np.rint(np.asarray(raw_us, float) - self.shift_us).astype(np.int64)

    def _behind(self, seq) -> bool:
        """Whether ``seq`` is a little behind the last trusted datagram's (a late copy)."""
        if seq is None or self.last_seq is None:
            return False
        return 0 < (self.last_seq - seq) & 0xFFFFFFFF <= LATE_SEQ

    def _drop_held(self) -> None:
        self.quarantined += len(self._held)
        self._held = []
        self._plausible_since_held = 0


def plausible_steps(raw_us: np.ndarray, recv: np.ndarray, shift_us: float, window_s: float) -> np.ndarray:
    """``ok[i]``: datagram ``i`` of a gateway (raw clocks ``raw_us``, us; receive times ``recv``,
    s) fits datagram ``i - 1`` once that one is trusted in an epoch of shift ``shift_us`` (the
    rule of :meth:`ClockGuard.admit`, on arrays; ``ok[0]`` is False)."""
    raw = np.asarray(raw_us, float)
    recv = np.asarray(recv, float)
    ok = np.zeros(len(raw), bool)
    if len(raw) < 2:
        return ok
    w = window_s * 1e6
    ref = (raw[:-1] - shift_us) + shift_us
    ok[1:] = (ref - w <= raw[1:]) & (raw[1:] <= ref + np.maximum(0.0, recv[1:] - recv[:-1]) * 1e6 + w)
    return ok
