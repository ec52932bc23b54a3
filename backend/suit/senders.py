"""The virtual suit's transmitters: where its packets go, and the thread that sends them.

:class:`UdpSender` sends datagrams to a server (and answers its NACKs from a short history,
as a gathering node does); :class:`CanSender` puts frames on a python-can bus;
:class:`SuitRunner` runs a :class:`backend.suit.virtual_suit.VirtualSuit` through one of them
in a daemon thread, in real time (``VirtualSuit.start_udp`` / ``start_can`` build one).
"""

from __future__ import annotations

import collections
import select
import socket
import threading
import time

from backend.protocol import can_codec, udp_codec
from backend.protocol.layout import DecodeError, MsgType

__all__ = ["UdpSender", "CanSender", "SuitRunner"]


class UdpSender:
    """``send(datagram)`` to ``host:port`` (errors such as ECONNREFUSED are counted, not raised).

    Like a gathering node, it keeps its last ``history`` datagrams and answers a server's NACK
    (``docs/protocol.md``) by sending the asked-for ones again, unchanged; :meth:`wait` (used
    by :meth:`VirtualSuit.run` between datagrams) serves NACKs while it waits, and
    :meth:`serve_requests` serves the ones already queued.
    """

    def __init__(self, host: str, port: int, history: int = 256):
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.addr = (host, port)
        self.errors = 0
        self.history = history
        self._sent: dict[int, bytes] = {}  # seq -> datagram, the newest ``history``
        self._order: collections.deque[int] = collections.deque()
        self.nacks = 0  # NACKs received and understood
        self.resent = 0  # datagrams sent again
        self.not_in_history = 0  # asked for, too old or never sent
        self.bad_requests = 0  # datagrams received that are not a NACK

    def __call__(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.addr)
        except OSError:
            self.errors += 1
        if self.history and len(data) >= 12:
            seq = int.from_bytes(data[8:12], "little")
            if seq not in self._sent:
                self._order.append(seq)
            self._sent[seq] = data
            while len(self._order) > self.history:
                self._sent.pop(self._order.popleft(), None)

    def serve_requests(self) -> int:
        """Answer the NACKs waiting on the socket; returns the datagrams sent again."""
        n = 0
        while True:
            try:
                data, _ = self.sock.recvfrom(2048, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:  # e.g. ECONNREFUSED reported for an earlier send
                self.errors += 1
                continue
            try:
                dg = udp_codec.decode_datagram(data)
            except DecodeError:
                self.bad_requests += 1
                continue
            if dg.type is not MsgType.NACK:
                self.bad_requests += 1
                continue
            self.nacks += 1
            for first, count, _ in dg.records.tolist():
                for k in range(min(count, self.history)):  # more than it keeps cannot be there
                    old = self._sent.get((first + k) & 0xFFFFFFFF)
                    if old is None:
                        self.not_in_history += 1
                        continue
                    try:
                        self.sock.sendto(old, self.addr)
                    except OSError:
                        self.errors += 1
                        continue
                    self.resent += 1
                    n += 1

    def wait(self, seconds: float, stop: threading.Event | None = None) -> bool:
        """Sleep ``seconds`` while answering NACKs; True if ``stop`` got set meanwhile."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return False
            ready, _, _ = select.select([self.sock], [], [], min(left, 0.05))
            if ready:
                self.serve_requests()
            if stop is not None and stop.is_set():
                return True

    def close(self) -> None:
        self.sock.close()


class CanSender:
    """``send(frame)`` on a python-can bus (bus errors are counted, not raised)."""

    def __init__(self, bus):
        import can

        self._can = can
        self.bus = bus
        self.errors = 0

    def __call__(self, frame: can_codec.CanFrame) -> None:
        msg = self._can.Message(
            arbitration_id=frame.arbitration_id,
            data=frame.data,
            is_extended_id=False,
            is_fd=frame.is_fd,
            bitrate_switch=frame.is_fd,
        )
        try:
            self.bus.send(msg, timeout=0.1)
        except self._can.CanError:
            self.errors += 1

    def close(self) -> None:
        pass


class SuitRunner:
    """A virtual suit running in a daemon thread. ``stop()`` ends it; ``packets_sent`` counts.

    ``suit``: a :class:`backend.suit.virtual_suit.VirtualSuit` (anything with its
    ``run(send, stop=..., **run_kwargs)``); ``sender``: the ``send(payload)`` it runs through
    (:class:`UdpSender`, :class:`CanSender`), closed by :meth:`stop`.
    """

    def __init__(self, suit, sender, **run_kwargs):
        self.suit = suit
        self.sender = sender
        self._stop = threading.Event()
        self.packets_sent = 0
        self.error: BaseException | None = None

        def main():
            try:
                self.packets_sent = suit.run(sender, stop=self._stop, **run_kwargs)
            except BaseException as exc:  # noqa: BLE001 - reported through .error
                self.error = exc

        self.thread = threading.Thread(target=main, name="imucap-virtual-suit", daemon=True)
        self.thread.start()

    @property
    def running(self) -> bool:
        return self.thread.is_alive()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self.thread.join(timeout)
        self.sender.close()

    def join(self, timeout: float | None = None) -> None:
        self.thread.join(timeout)
