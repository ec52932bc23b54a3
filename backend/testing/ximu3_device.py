"""A local x-IMU3 "device" on a real UDP socket, speaking the x-IMU3 communication protocol.

The protocol is documented in x-io's x-IMU3 User Manual ("Communication protocol"): every
message ends with LF; commands are one-key JSON objects (``{"ping":null}``), answered with the
same key (the ping response ``{"ping":{"interface":"UDP","name":NAME,"sn":SERIAL}}``); data
messages are ASCII ``<letter>,<timestamp us>,<values...>`` (or binary, not used here):

- ``I``: inertial, gyroscope x/y/z deg/s, accelerometer x/y/z g;
- ``M``: magnetometer x/y/z a.u.;  ``Q``: quaternion w/x/y/z;
- ``B``: battery %, V, charging status;  ``T``: temperature degC.

:class:`Ximu3UdpDevice` binds 127.0.0.1 on a free port (the device's receive port), answers
pings and other commands from a thread, and sends data messages to whoever sent it the last
command (as a device whose UDP IP address and send port settings are 0 does; the ``ximu3``
package, given a receive port of 0, listens on a free port and commands from it).
:class:`Ximu3TcpDevice` listens on a free TCP port and talks to the host that connects. So the
real ``ximu3`` package parses real bytes and calls its real callbacks; only the device is played.
"""

from __future__ import annotations

import json
import socket
import threading
import time

__all__ = ["Ximu3UdpDevice", "Ximu3TcpDevice", "ascii_message"]


def ascii_message(letter: str, timestamp_us: int, *values: float) -> bytes:
    """One ASCII data message (``"I,1000,0.0000,...\\n"``)."""
    return (",".join([letter, str(int(timestamp_us)), *(f"{v:.6f}" for v in values)]) + "\n").encode()


class _PlayedDevice:
    """What both transports share: the answers to commands and the data messages."""

    interface = ""

    def __init__(self, name: str, serial: str, answer_ping: bool):
        self.name, self.serial, self.answer_ping = name, serial, answer_ping
        self.commands: list[bytes] = []
        self.commanded = threading.Event()
        self._stop = threading.Event()

    def _answers(self, data: bytes) -> list[bytes]:
        """The replies to the commands in ``data`` (LF-separated JSON objects)."""
        out = []
        for line in data.split(b"\n"):
            if not line.strip():
                continue
            self.commands.append(line)
            self.commanded.set()
            try:
                key = next(iter(json.loads(line)))
            except (ValueError, StopIteration, TypeError):
                continue
            if key == "ping" and not self.answer_ping:
                continue
            value = (
                {"interface": self.interface, "name": self.name, "sn": self.serial} if key == "ping" else None
            )
            out.append(json.dumps({key: value}, separators=(",", ":")).encode() + b"\n")
        return out

    def inertial(self, t_us: int, gyr_dps, acc_g) -> bytes:
        return ascii_message("I", t_us, *gyr_dps, *acc_g)

    def magnetometer(self, t_us: int, xyz_au) -> bytes:
        return ascii_message("M", t_us, *xyz_au)

    def quaternion(self, t_us: int, wxyz) -> bytes:
        return ascii_message("Q", t_us, *wxyz)

    def battery(self, t_us: int, percent: float, volts: float, charging: float = 0.0) -> bytes:
        return ascii_message("B", t_us, percent, volts, charging)

    def temperature(self, t_us: int, degc: float) -> bytes:
        return ascii_message("T", t_us, degc)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Ximu3UdpDevice(_PlayedDevice):
    """A played x-IMU3 on UDP: ``with Ximu3UdpDevice("Left Foot") as dev: dev.port ...``."""

    interface = "UDP"

    def __init__(self, name: str = "x-IMU3", serial: str = "0123ABCD", *, answer_ping: bool = True):
        super().__init__(name, serial, answer_ping)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.host_address: tuple | None = None
        self._thread = threading.Thread(target=self._serve, name=f"ximu3-udp-{name}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.host_address = addr
            for answer in self._answers(data):
                self.sock.sendto(answer, addr)

    def send(self, *messages: bytes) -> None:
        """Data messages to the host (the sender of the last command; wait for one first)."""
        if self.host_address is None:
            raise RuntimeError("the host has not sent this device a command yet: wait for dev.commanded")
        self.sock.sendto(b"".join(messages), self.host_address)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


class Ximu3TcpDevice(_PlayedDevice):
    """A played x-IMU3 on TCP (127.0.0.1, a free port): one host connection at a time."""

    interface = "TCP"

    def __init__(self, name: str = "x-IMU3", serial: str = "0123ABCD", *, answer_ping: bool = True):
        super().__init__(name, serial, answer_ping)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.server.settimeout(0.05)
        self.port = self.server.getsockname()[1]
        self.conn: socket.socket | None = None  # the host's connection (the server thread's)
        self._dropping = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"ximu3-tcp-{name}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        conn = None
        while not self._stop.is_set():
            if self._dropping.is_set() and conn is not None:
                conn.close()
                conn = self.conn = None
                self._dropping.clear()
            if conn is None:
                try:
                    conn, _ = self.server.accept()
                except TimeoutError:
                    continue
                except OSError:
                    return
                conn.settimeout(0.05)
                self.conn = conn
            try:
                data = conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                data = b""
            if not data:  # the host closed: wait for the next connection
                conn.close()
                conn = self.conn = None
                continue
            for answer in self._answers(data):
                conn.sendall(answer)
        if conn is not None:
            conn.close()

    def send(self, *messages: bytes) -> None:
        """Data messages to the connected host (wait for ``commanded`` first)."""
        if self.conn is None:
            raise RuntimeError("no host is connected to this device: wait for dev.commanded")
        self.conn.sendall(b"".join(messages))

    def drop(self) -> None:
        """Close the host's connection (a device switched off); the next one is accepted."""
        self.commanded.clear()
        self._dropping.set()
        while self._dropping.is_set() and self._thread.is_alive():
            time.sleep(0.01)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.server.close()
