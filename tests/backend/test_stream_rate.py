"""A stream holds its rate while the server's event loop is busy: the stream manager on a real
pose hub and event loop, sending VMC over real UDP to a loopback socket, while the loop runs
CPU-bound callbacks of 200 ms (as a big download, a reprocess or many WebSocket clients make it).
"""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import pytest

from backend.live.poses import Pose, PoseHub
from backend.streams.manager import StreamManager, StreamSpec
from fusion.skeleton.body_model import build_body
from fusion.skeleton.kinematics import forward_kinematics, npose_orientations

RATE_HZ = 60.0
BUSY_S = 3.0
BLOCK_S = 0.2


def _pose(seq: int) -> Pose:
    sk = build_body(1.75)
    q = npose_orientations(sk, facing_rad=0.01 * seq)
    fk = forward_kinematics(sk, q, np.array([0.0, 0.0, 0.95]))
    return Pose(
        seq,
        "live",
        seq / 50,
        time.time(),
        sk.segments,
        sk.parents,
        q,
        fk.joints,
        fk.ends,
        fk.joints[0],
        actor=1,
    )


def _busy(seconds: float) -> None:
    """Pure Python work that holds the event loop (and the GIL between switches) for ``seconds``."""
    t_end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < t_end:
        x += sum(range(200))


async def _stream_while_busy(port: int) -> tuple[int, float, dict, int]:
    """Frames sent while busy, the time, the stream's status then, and every datagram it sent
    (counted once it has stopped: its thread may send one more after the status is read)."""
    hub = PoseHub()
    manager = StreamManager(hub)
    stream = manager.start(StreamSpec("vmc", "127.0.0.1", port, rate_hz=RATE_HZ))
    try:
        hub.publish(_pose(0))
        await asyncio.sleep(0.5)
        sent0, t0 = stream.sent, time.monotonic()
        seq = 1
        while time.monotonic() - t0 < BUSY_S:
            hub.publish(_pose(seq))
            seq += 1
            _busy(BLOCK_S)  # the loop wakes nobody for 200 ms: 12 frames' time at 60 Hz
            await asyncio.sleep(0)
        sent, dt = stream.sent - sent0, time.monotonic() - t0
        status = stream.status()
    finally:
        manager.stop_all()
    return sent, dt, status, stream.status()["datagrams"]


def test_the_rate_holds_while_the_event_loop_is_busy():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.bind(("127.0.0.1", 0))
    try:
        sent, dt, status, datagrams = asyncio.run(_stream_while_busy(rx.getsockname()[1]))
        rx.setblocking(False)
        got = 0
        while True:
            try:
                rx.recv(65536)
                got += 1
            except BlockingIOError:
                break
    finally:
        rx.close()
    rate = sent / dt
    print(f"frames sent while the loop was busy: {rate:.1f} Hz (asked {RATE_HZ:g}); received {got} datagrams")
    assert status["errors"] == 0 and got == datagrams  # every bundle arrived
    assert rate == pytest.approx(RATE_HZ, rel=0.15)
    assert status["rate_measured_hz"] == pytest.approx(RATE_HZ, rel=0.15)
