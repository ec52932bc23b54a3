"""A UDP relay that injects network faults: loss (independent or in Gilbert-Elliott bursts),
reordering, duplicates, and any datagram rewriting a ``transform`` does.

It knows nothing of imucap's protocol (protocol-aware faults -- a silent node, a gateway
restart, a clock jump -- are transforms in :mod:`backend.testing.datagram_faults`), so tests and
benchmarks can put it between any sender and receiver::

    relay = FaultRelay(("127.0.0.1", ingest_port), FaultParams(loss=0.1, burst=3, seed=1))
    await relay.start()                       # listens on 127.0.0.1, a free port
    suit.start_udp(*relay.address)            # the sender talks to the relay
    ...
    await relay.stop(); print(relay.counts)

Replies from the receiver (imucap's NACKs) go back to the last sender, through the same loss
model (its own channel, independent of the forward one); nothing else is done to them.

Every decision is drawn from one seeded generator in arrival order, so a run is repeatable
for a given packet sequence. ``record=True`` keeps every forwarded datagram (bytes, in send
order), so a test can work out exactly what the receiver should have counted.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from backend.aio import open_udp_endpoint

__all__ = ["FaultParams", "GilbertElliott", "RelayCounts", "FaultRelay", "Transform"]

#: ``transform(datagram, now) -> datagram, or None to drop it`` (``now``: time.monotonic())
Transform = Callable[[bytes, float], "bytes | None"]


@dataclass(frozen=True)
class FaultParams:
    """What the relay does to each datagram.

    Attributes
    ----------
    loss : float
        Mean fraction of datagrams dropped, 0..1 (default 0).
    burst : float
        Mean length of a loss burst, datagrams (>= 1). 1 is independent (Bernoulli) loss;
        larger values give a two-state Gilbert-Elliott channel with the same mean loss.
    duplicate : float
        Probability that a forwarded datagram is sent twice, 0..1.
    duplicate_delay_s : float
        Delay of the second copy, s (default 0: right after the first).
    reorder : float
        Probability that a datagram is held back by ``reorder_delay_s`` while the ones after it
        go on, 0..1.
    reorder_delay_s : float
        How long a reordered datagram is held, s (default 0.003).
    spare_first : int
        The first this many datagrams pass without loss, reordering or duplication (a
        handshake, e.g. imucap's first hello), default 0.
    seed : int or None
        Seed of the relay's random generator.
    """

    loss: float = 0.0
    burst: float = 1.0
    duplicate: float = 0.0
    duplicate_delay_s: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.003
    spare_first: int = 0
    seed: int | None = None

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {v}")
        if self.burst < 1.0:
            raise ValueError(f"burst must be >= 1 datagram, got {self.burst}")
        if self.reorder_delay_s < 0 or self.duplicate_delay_s < 0:
            raise ValueError("delays must be >= 0 s")
        if self.spare_first < 0:
            raise ValueError(f"spare_first must be >= 0, got {self.spare_first}")


class GilbertElliott:
    """Two-state burst-loss channel: in the good state nothing is lost, in the bad state
    everything is; bursts have mean length ``burst`` and the mean loss is ``loss``.

    ``burst == 1`` makes the draws independent (Bernoulli with probability ``loss``).
    """

    def __init__(self, loss: float, burst: float, rng: np.random.Generator):
        if not 0.0 <= loss < 1.0 or burst < 1.0:
            raise ValueError(f"need 0 <= loss < 1 and burst >= 1, got loss={loss}, burst={burst}")
        self.rng = rng
        self.leave = 1.0 / burst  # P(bad -> good)
        self.enter = loss * self.leave / (1.0 - loss) if loss > 0 else 0.0  # P(good -> bad)
        self.bad = False

    def lose(self) -> bool:
        """Draw the fate of the next datagram: True if it is lost."""
        if self.enter == 0.0:
            return False
        u = self.rng.random()
        self.bad = (u >= self.leave) if self.bad else (u < self.enter)
        return self.bad


@dataclass
class RelayCounts:
    """What the relay did (datagrams)."""

    received: int = 0
    forwarded: int = 0  # sent on, duplicates included
    lost: int = 0  # dropped by the loss model
    dropped_by_transform: int = 0
    duplicated: int = 0
    reordered: int = 0
    send_errors: int = 0
    replies: int = 0  # receiver -> sender datagrams passed back
    replies_lost: int = 0
    forwarded_log: list = field(default_factory=list)  # (time.monotonic(), bytes) when record=True


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, relay: FaultRelay):
        self.relay = relay

    def datagram_received(self, data: bytes, addr) -> None:
        self.relay._client = addr
        self.relay._on_datagram(data)

    def error_received(self, exc) -> None:
        self.relay.counts.send_errors += 1


class FaultRelay:
    """Receive on ``host:port`` (0: a free port), apply faults, forward to ``target``.

    Use from a running asyncio loop (``await start()`` / ``await stop()``). ``params`` and
    ``transform`` may be changed while it runs (``set_params``).
    """

    def __init__(
        self,
        target: tuple[str, int],
        params: FaultParams = FaultParams(),
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        transform: Transform | None = None,
        record: bool = False,
        rcvbuf_bytes: int = 4 * 1024 * 1024,
    ):
        self.target = target
        self.host, self.port = host, port
        self.transform = transform
        self.record = record
        self.rcvbuf_bytes = rcvbuf_bytes
        self.counts = RelayCounts()
        self._transport: asyncio.DatagramTransport | None = None
        self._out: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pending: set[asyncio.TimerHandle] = set()
        self._client = None  # the sender's address, for replies
        self.set_params(params)

    def set_params(self, params: FaultParams) -> None:
        """Switch to other faults from the next datagram on (a new seeded generator)."""
        self.params = params
        self.rng = np.random.default_rng(params.seed)
        self.channel = GilbertElliott(params.loss, params.burst, self.rng)
        back = np.random.default_rng(None if params.seed is None else params.seed + 1)
        self.back_channel = GilbertElliott(params.loss, params.burst, back)

    @property
    def address(self) -> tuple[str, int]:
        """Where senders should send: the bound ``(host, port)``."""
        if self._transport is None:
            raise RuntimeError("FaultRelay is not started")
        return self._transport.get_extra_info("sockname")[:2]

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._transport = await open_udp_endpoint(
            self.host, self.port, self.rcvbuf_bytes, lambda: _Protocol(self)
        )
        self._out = socket.socket(
            socket.AF_INET6 if ":" in self.target[0] else socket.AF_INET, socket.SOCK_DGRAM
        )
        self._out.setblocking(False)
        self._loop.add_reader(self._out.fileno(), self._on_reply)

    async def stop(self, drain: bool = True) -> None:
        """Stop receiving; with ``drain``, first send the datagrams still held back."""
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if drain and self._pending:
            await asyncio.sleep(max(self.params.reorder_delay_s, self.params.duplicate_delay_s) + 0.01)
        for h in list(self._pending):
            h.cancel()
        self._pending.clear()
        if self._out is not None:
            self._loop.remove_reader(self._out.fileno())
            self._out.close()
            self._out = None

    # ---- internals -------------------------------------------------------------------------
    def _on_reply(self) -> None:
        """Datagrams the receiver sent back to the relay: on to the sender, lossy."""
        while self._out is not None:
            try:
                data, _ = self._out.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors of earlier sends
                self.counts.send_errors += 1
                continue
            if self._client is None or self._transport is None:
                continue
            if self.back_channel.lose():
                self.counts.replies_lost += 1
                continue
            self._transport.sendto(data, self._client)
            self.counts.replies += 1

    def _on_datagram(self, data: bytes) -> None:
        c, p = self.counts, self.params
        c.received += 1
        if self.transform is not None:
            data = self.transform(data, time.monotonic())
            if data is None:
                c.dropped_by_transform += 1
                return
        if c.received <= p.spare_first:
            self._send(data)
            return
        if self.channel.lose():
            c.lost += 1
            return
        if p.reorder > 0 and self.rng.random() < p.reorder:
            c.reordered += 1
            self._later(p.reorder_delay_s, data)
        else:
            self._send(data)
        if p.duplicate > 0 and self.rng.random() < p.duplicate:
            c.duplicated += 1
            if p.duplicate_delay_s > 0:
                self._later(p.duplicate_delay_s, data)
            else:
                self._send(data)

    def _later(self, delay: float, data: bytes) -> None:
        holder: list[asyncio.TimerHandle] = []

        def fire():
            self._pending.discard(holder[0])
            self._send(data)

        h = self._loop.call_later(delay, fire)
        holder.append(h)
        self._pending.add(h)

    def _send(self, data: bytes) -> None:
        if self._out is None:
            return
        try:
            self._out.sendto(data, self.target)
        except OSError:  # a full socket buffer or an unreachable target: count, go on
            self.counts.send_errors += 1
            return
        self.counts.forwarded += 1
        if self.record:
            self.counts.forwarded_log.append((time.monotonic(), data))
