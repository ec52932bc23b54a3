"""CAN ingest over python-can's virtual bus and over slcan on a socat pseudo-terminal pair."""

import asyncio
import shutil
import subprocess
import threading
import time
import uuid

import can
import numpy as np
import pytest

from backend.ingest import CanSource, Ingest
from backend.suit.senders import CanSender
from fusion.sensor import accel_lsb_m_s2, gyro_lsb_rad_s
from tests.backend.conftest import reconstruct


async def _send_and_settle(suit, send, ingest, *, settle_s, **run_kwargs):
    """Run the suit into ``send`` in a thread, then wait until the receiver has caught up."""
    th = threading.Thread(target=suit.run, args=(send,), kwargs=dict(transport="can", **run_kwargs))
    th.start()
    await asyncio.get_running_loop().run_in_executor(None, th.join)
    n0 = -1
    while ingest.stats.packets != n0:
        n0 = ingest.stats.packets
        await asyncio.sleep(settle_s)


async def _run(suit, ingest, tx_bus, rx_kwargs, fd, seconds, settle_s=0.3):
    src = CanSource(ingest, **rx_kwargs)
    await src.start()
    await _send_and_settle(
        suit, CanSender(tx_bus), ingest, settle_s=settle_s, fd=fd, realtime=False, duration_s=seconds
    )
    await src.stop()


def _check(suit, got, ingest, gateway_id=256):
    truth = suit.truth()
    per_node = reconstruct(got, suit.n_nodes)
    assert len(per_node) == suit.n_nodes
    for n, d in per_node.items():
        k = d["counter"] - truth["counter"][0, n]
        assert np.all(np.diff(k) == 1)
        np.testing.assert_array_less(np.abs(d["gyr"] - truth["gyr"][k, n]), gyro_lsb_rad_s(2000) / 2 + 1e-12)
        np.testing.assert_array_less(np.abs(d["acc"] - truth["acc"][k, n]), accel_lsb_m_s2(16) / 2 + 1e-12)
    assert ingest.stats.bad_total == 0 and ingest.stats.incomplete == 0


@pytest.mark.parametrize("fd", [False, True])
def test_can_virtual_bus(small_suit_factory, fd):
    suit = small_suit_factory(rate_hz=100)
    channel = f"imucap-{uuid.uuid4().hex}"
    ingest = Ingest()
    got = []
    ingest.add_sample_listener(got.append)
    tx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        asyncio.run(_run(suit, ingest, tx, dict(interface="virtual", channel=channel, fd=fd), fd, 1.0, 0.1))
    finally:
        tx.shutdown()
    _check(suit, got, ingest)
    assert len(got) > 0.9 * 100 * suit.n_nodes


def test_can_slcan_over_socat_pty(small_suit_factory, tmp_path):
    if shutil.which("socat") is None:
        pytest.skip("socat is not installed (apt-get install socat): no pseudo-terminal pair for slcan")
    a, b = tmp_path / "ttyA", tmp_path / "ttyB"
    proc = subprocess.Popen(["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"])
    try:
        for _ in range(100):
            if a.exists() and b.exists():
                break
            time.sleep(0.02)
        suit = small_suit_factory(rate_hz=50)
        ingest = Ingest()
        got = []
        ingest.add_sample_listener(got.append)
        tx = can.Bus(interface="slcan", channel=str(a), bitrate=1_000_000, sleep_after_open=0.1)
        try:
            # ~2,250 frames/s: within slcan-over-pty's ~5.9k frames/s; paced in real time
            async def main():
                src = CanSource(
                    ingest, "slcan", str(b), bitrate=1_000_000, bus_options={"sleep_after_open": 0.1}
                )
                await src.start()
                await _send_and_settle(
                    suit, CanSender(tx), ingest, settle_s=0.3, realtime=True, duration_s=1.0
                )
                await src.stop()

            asyncio.run(main())
        finally:
            tx.shutdown()
        _check(suit, got, ingest)
        assert len(got) > 0.9 * 50 * suit.n_nodes
    finally:
        proc.terminate()
        proc.wait(5)


def test_a_suit_on_two_buses_is_one_actor(small_suit_factory):
    """A suit whose nodes sit on two CAN buses (one python-can virtual channel each): both
    sources carry the suit's gateway id, so its nodes make one actor, as on one bus."""
    from backend.live.pipeline import LivePipeline
    from backend.live.poses import PoseHub

    suit = small_suit_factory(rate_hz=100)
    channels = [f"imucap-{uuid.uuid4().hex}" for _ in range(2)]
    ingest, hub = Ingest(), PoseHub()
    pipe = LivePipeline(hub, ingest.configs)
    ingest.add_sample_listener(pipe.on_samples)
    tx = [can.Bus(interface="virtual", channel=c, receive_own_messages=False) for c in channels]
    senders = [CanSender(b) for b in tx]

    def send(frame):  # even nodes on the first bus, odd ones on the second
        senders[(frame.arbitration_id & 0x3F) % 2](frame)

    async def main():
        sources = [CanSource(ingest, "virtual", c, gateway_id=300) for c in channels]
        for src in sources:
            await src.start()
        await _send_and_settle(suit, send, ingest, settle_s=0.1, realtime=False, duration_s=1.0)
        for src in sources:
            await src.stop()

    try:
        asyncio.run(main())
    finally:
        for b in tx:
            b.shutdown()
    assert ingest.stats.bad_total == 0 and ingest.stats.incomplete == 0
    assert list(pipe.actors) == [300] and len(pipe.actors[300].rig_slots) == suit.n_nodes
    assert all(n["in_skeleton"] for n in pipe.nodes()) and len(pipe.nodes()) == suit.n_nodes
