"""Protocol-aware faults for :class:`backend.testing.fault_relay.FaultRelay`: transforms that rewrite
imucap UDP datagrams the way a misbehaving suit would send them.

- :class:`NodeSilence`: one node stops sending and comes back later (a radio drop-out, or a
  reboot that restarts its sample counter with the reset status bit);
- :class:`GatewayRestart`: the gathering node reboots: nothing for a while, then sequence
  numbers and gateway clock start again from zero;
- :class:`ClockJump`: the gateway clock steps forward or back (the counters go on).

Times are seconds of gateway clock after the first datagram a transform sees, so a run is
the same whatever the sending speed. A datagram that does not decode is passed on untouched.
Each transform counts what it did, so a test knows what the receiver should report.
"""

from __future__ import annotations

import numpy as np

from backend.protocol import udp_codec
from backend.protocol.layout import DecodeError, MsgType, Status
from backend.protocol.udp_codec import Datagram

__all__ = ["NodeSilence", "GatewayRestart", "ClockJump", "chain"]


def _decode(data: bytes) -> Datagram | None:
    try:
        return udp_codec.decode_datagram(data)
    except DecodeError:
        return None


def _encode(dg: Datagram, seq: int | None = None, time_us: int | None = None, records=None) -> bytes:
    seq = dg.seq if seq is None else seq
    time_us = dg.gateway_time_us if time_us is None else time_us
    records = dg.records if records is None else records
    if dg.type is MsgType.SAMPLES:
        return udp_codec.encode_samples(dg.gateway_id, seq, time_us, records)
    if dg.type is MsgType.HELLO:
        return udp_codec.encode_hello(dg.gateway_id, seq, time_us, dg.configs)
    return udp_codec.encode_status(dg.gateway_id, seq, time_us, records)


class _Clocked:
    """Keeps the gateway time of the first datagram seen; ``rel(dg)`` is seconds after it."""

    def __init__(self):
        self.t0_us: int | None = None

    def rel(self, dg: Datagram) -> float:
        if self.t0_us is None:
            self.t0_us = dg.gateway_time_us
        return (dg.gateway_time_us - self.t0_us) * 1e-6


class NodeSilence(_Clocked):
    """Remove ``node``'s samples from datagrams between ``start_s`` and ``end_s``.

    With ``reboot``, the node comes back as after a power cycle: its counter starts again
    from 0 and its first sample carries :attr:`backend.protocol.layout.Status.RESET`.

    Attributes (after a run): ``removed`` samples taken out; ``first_back`` the
    ``(time.monotonic(), counter as sent)`` of the node's first sample after the silence.
    """

    def __init__(self, node: int, start_s: float, end_s: float, *, reboot: bool = False):
        super().__init__()
        if not 0 <= node <= 63 or not 0 <= start_s < end_s:
            raise ValueError(f"need node 0..63 and 0 <= start_s < end_s, got {node}, {start_s}, {end_s}")
        self.node, self.start_s, self.end_s, self.reboot = node, start_s, end_s, reboot
        self.removed = 0
        self.first_back: tuple[float, int] | None = None
        self._counter0: int | None = None

    def __call__(self, data: bytes, now: float) -> bytes | None:
        dg = _decode(data)
        if dg is None or dg.type is not MsgType.SAMPLES:
            return data
        t = self.rel(dg)
        mine = dg.records["node"] == self.node
        if not mine.any():
            return data
        if self.start_s <= t < self.end_s:
            self.removed += int(mine.sum())
            return _encode(dg, records=dg.records[~mine])
        if t < self.end_s:
            return data
        rec = dg.records
        if self.reboot:
            rec = rec.copy()
            if self._counter0 is None:
                self._counter0 = int(rec["counter"][mine][0])
                first = np.flatnonzero(mine)[0]
                rec["status"][first] |= int(Status.RESET)
            rec["counter"][mine] = (rec["counter"][mine].astype(np.int64) - self._counter0) & 0xFFFF
        if self.first_back is None:
            self.first_back = (now, int(rec["counter"][mine][0]))
        return _encode(dg, records=rec) if self.reboot else data


class GatewayRestart(_Clocked):
    """The gateway reboots at ``at_s``: datagrams during ``outage_s`` are lost, then sequence
    numbers start again at 0 and the gateway clock at ``boot_us``. Node counters go on.

    Attributes: ``dropped`` datagrams lost in the outage; ``restarted`` once it happened.
    """

    def __init__(self, at_s: float, outage_s: float = 0.2, boot_us: int = 1000):
        super().__init__()
        if at_s < 0 or outage_s < 0 or boot_us < 0:
            raise ValueError("at_s, outage_s and boot_us must be >= 0")
        self.at_s, self.outage_s, self.boot_us = at_s, outage_s, boot_us
        self.dropped = 0
        self.restarted = False
        self._seq0: int | None = None
        self._time0_us: int | None = None

    def __call__(self, data: bytes, now: float) -> bytes | None:
        dg = _decode(data)
        if dg is None:
            return data
        t = self.rel(dg)
        if t < self.at_s:
            return data
        if t < self.at_s + self.outage_s:
            self.dropped += 1
            return None
        if self._seq0 is None:
            self._seq0, self._time0_us = dg.seq, dg.gateway_time_us
            self.restarted = True
        return _encode(
            dg,
            seq=(dg.seq - self._seq0) & 0xFFFFFFFF,
            time_us=dg.gateway_time_us - self._time0_us + self.boot_us,
        )


class ClockJump(_Clocked):
    """From ``at_s`` on, the gateway clock reads ``jump_s`` more (negative: it went back)."""

    def __init__(self, at_s: float, jump_s: float):
        super().__init__()
        if at_s < 0:
            raise ValueError("at_s must be >= 0")
        self.at_s, self.jump_us = at_s, int(round(jump_s * 1e6))
        self.jumped = 0

    def __call__(self, data: bytes, now: float) -> bytes | None:
        dg = _decode(data)
        if dg is None or self.rel(dg) < self.at_s:
            return data
        self.jumped += 1
        return _encode(dg, time_us=max(0, dg.gateway_time_us + self.jump_us))


def chain(*transforms):
    """One transform applying ``transforms`` in order (stopping at the first that drops)."""

    def run(data: bytes, now: float) -> bytes | None:
        for tr in transforms:
            data = tr(data, now)
            if data is None:
                return None
        return data

    return run
