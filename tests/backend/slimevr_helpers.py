"""Helpers of the SlimeVR tests: the third-party ``slimevr-tracker-emulator`` (PyPI) run as a
real UDP client on a thread of its own, and the firmware's packets for a board of our own."""

from __future__ import annotations

import asyncio
import threading

import numpy as np

from backend.protocol import slimevr as sv

#: the emulator's MAC as its handshake reads (it writes a NUL after the firmware string, so
#: the server's parser, like SlimeVR-Server's, takes the MAC one byte late)
EMULATOR_MAC = "00:78:78:78:78:78"


class Emulator:
    """``slimevr_tracker_emulator``'s board with ``n`` trackers (sensor ids 0..n-1), talking to
    ``host:port`` from a thread; ``set(sensor, q_wxyz)`` changes what a tracker sends next.
    It sends again whenever the server sends it something (heartbeat, acknowledgements)."""

    def __init__(self, port: int, n: int, host: str = "127.0.0.1"):
        from slimevr_tracker_emulator.async_tracker_emulator import SlimeVRTrackerEmulatorAsync
        from slimevr_tracker_emulator.tracker_types import (
            ImuType,
            SensorAcceleration,
            SensorData,
            SensorPosition,
            SensorRotationQuat,
            SensorState,
        )

        self._quat = SensorRotationQuat
        self.emu = SlimeVRTrackerEmulatorAsync()
        self.sent: dict[int, list[np.ndarray]] = {s: [np.array([1.0, 0, 0, 0])] for s in range(n)}
        self.loop = asyncio.new_event_loop()
        self._task = None
        for s in range(n):
            data = SensorData(
                s,
                SensorState.SENSOR_OK,
                ImuType.BNO080,
                SensorRotationQuat(0.0, 0.0, 0.0, 1.0),
                SensorAcceleration(0.0, 0.0, 0.0),
                SensorPosition(0.0, 0.0, 1.0),
            )
            self.loop.run_until_complete(self.emu.set_tracker(data))
        self._thread = threading.Thread(target=self._run, args=((host, port),), daemon=True)

    def _run(self, addr) -> None:
        asyncio.set_event_loop(self.loop)
        self._task = self.loop.create_task(self.emu.run(addr))
        try:
            self.loop.run_until_complete(self._task)
        except asyncio.CancelledError:
            pass

    def set(self, sensor: int, q_wxyz) -> None:
        w, x, y, z = (float(v) for v in q_wxyz)
        self.sent[sensor].append(np.array([w, x, y, z]))
        asyncio.run_coroutine_threadsafe(
            self.emu.set_tracker_rotation(sensor, self._quat(x, y, z, w)), self.loop
        ).result(5)

    def __enter__(self) -> Emulator:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._task is not None:
            self.loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(5)


def board_packets(mac: bytes, quats: list, sensor: int = 0, start: int = 1) -> list[bytes]:
    """A handshake of board ``mac``, then one rotation packet per quaternion (``wxyz``) of
    ``sensor``, numbered from ``start``: what the firmware sends."""
    out = [sv.encode_packet(sv.Handshake(board=2, imu=10, mcu=2, build=17, firmware="0.5.0", mac=mac), 0)]
    for k, q in enumerate(quats):
        out.append(sv.encode_packet(sv.Rotation(sensor, tuple(float(v) for v in q)), start + k))
    return out


class SocketBoard:
    """A SlimeVR board of our own over real UDP (the emulator has one fixed MAC): its MAC, its
    trackers' sensor ids; ``hello()`` sends the handshake from a new local port (a reconnect from
    another address), ``send(q_wxyz)`` one bundle of every tracker's rotation, numbered on."""

    def __init__(self, port: int, mac: bytes, sensors=(0, 1), host: str = "127.0.0.1"):
        import socket

        self._socket = socket
        self.addr, self.mac, self.sensors = (host, port), mac, tuple(sensors)
        self.number, self.sock = 0, None

    def hello(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.sock = self._socket.socket(self._socket.AF_INET, self._socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.number = 0
        self.sock.sendto(board_packets(self.mac, [])[0], self.addr)

    def send(self, q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        self.number += 1
        rot = tuple(sv.Rotation(s, tuple(float(v) for v in q_wxyz)) for s in self.sensors)
        self.sock.sendto(sv.encode_packet(sv.Bundle(rot), self.number), self.addr)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
