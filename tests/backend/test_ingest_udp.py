"""simulate -> a real UDP socket on 127.0.0.1 -> ingest reproduces the simulated samples."""

import asyncio
import threading

import numpy as np

from backend.ingest import Ingest, UdpSource
from backend.suit.senders import UdpSender
from fusion.sensor import MAG_UT_PER_LSB, accel_lsb_m_s2, gyro_lsb_rad_s
from tests.backend.conftest import reconstruct


async def _run_suit_over_udp(suit, seconds, ingest):
    src = UdpSource(ingest, "127.0.0.1", 0)
    await src.start()
    host, port = src.address
    sender = UdpSender(host, port)
    th = threading.Thread(target=suit.run, args=(sender,), kwargs=dict(realtime=False, duration_s=seconds))
    th.start()
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, th.join)
    n0 = -1
    while ingest.stats.packets != n0:  # until the socket is drained
        n0 = ingest.stats.packets
        await asyncio.sleep(0.1)
    await src.stop()
    sender.close()


def test_udp_ingest_reproduces_samples_within_quantisation(small_suit_factory):
    suit = small_suit_factory(rate_hz=100, jitter_s=0.0)
    ingest = Ingest()
    got = []
    ingest.add_sample_listener(got.append)
    asyncio.run(_run_suit_over_udp(suit, 2.0, ingest))
    truth = suit.truth()
    per_node = reconstruct(got, suit.n_nodes)
    assert len(per_node) == suit.n_nodes
    lsb = {"gyr": gyro_lsb_rad_s(2000), "acc": accel_lsb_m_s2(16), "mag": MAG_UT_PER_LSB}
    for n, d in per_node.items():
        k = d["counter"] - truth["counter"][0, n]
        assert k[0] == 0 and np.all(np.diff(k) == 1), "every sample, in order"
        for a in ("gyr", "acc", "mag"):
            np.testing.assert_array_less(np.abs(d[a] - truth[a][k, n]), lsb[a] / 2 + 1e-12)
        np.testing.assert_allclose(np.diff(d["t"]), 0.01, atol=1e-6)
    assert ingest.stats.bad_total == 0
    assert sum(s.lost for s in ingest.stats.nodes.values()) == 0


def test_udp_loss_is_counted_against_the_truth(small_suit_factory):
    suit = small_suit_factory(rate_hz=100, loss=0.1, loss_burst=3, jitter_s=0.0, seed=11)
    ingest = Ingest()
    got = []
    ingest.add_sample_listener(got.append)
    asyncio.run(_run_suit_over_udp(suit, 3.0, ingest))
    truth = suit.truth()
    sent = truth["sent"]
    per_node = reconstruct(got, suit.n_nodes)
    for n, d in per_node.items():
        k = d["counter"] - truth["counter"][0, n]
        np.testing.assert_array_equal(k, np.flatnonzero(sent[:, n]))
        first, last = k[0], k[-1]
        s = ingest.stats.nodes[(1, n)]
        assert s.lost == int((~sent[first : last + 1, n]).sum())
    assert 0.03 < 1 - sent.mean() < 0.25


def test_demo_suit_started_from_a_running_loop():
    """What the server's --demo does: UdpSource on the loop, the suit in its thread, real time."""
    from backend.suit.virtual_suit import SuitParams, start_suit_udp

    async def main():
        ingest = Ingest()
        src = UdpSource(ingest, "127.0.0.1", 0)
        await src.start()
        runner = await start_suit_udp("127.0.0.1", src.address[1], SuitParams(loop=True, seed=3))
        await asyncio.sleep(1.5)
        await asyncio.get_running_loop().run_in_executor(None, runner.stop)
        await src.stop()
        return ingest, runner

    ingest, runner = asyncio.run(main())
    assert runner.error is None and not runner.running
    snap = ingest.stats.snapshot()
    assert len(snap["nodes"]) == 15 and snap["samples"] > 15 * 50 and snap["bad_packets"] == 0


def test_a_held_datagram_is_released_by_the_timer_without_more_traffic():
    from backend.protocol.layout import SAMPLE_DTYPE, NodeConfig
    from backend.protocol.udp_codec import encode_hello, encode_samples

    async def main():
        ingest = Ingest()
        got = []
        ingest.add_sample_listener(got.append)
        src = UdpSource(ingest, "127.0.0.1", 0)
        await src.start()
        sender = UdpSender(*src.address)
        sender(encode_hello(1, 0, 0, [NodeConfig(0)]))
        s = np.zeros(1, SAMPLE_DTYPE)
        s["counter"] = 5
        sender(encode_samples(1, 5, 50_000, s))  # seq 1..4 never come: held for the jitter buffer
        await asyncio.sleep(0.3)
        n = sum(len(b) for b in got)
        await src.stop()
        sender.close()
        return n, ingest.stats.datagrams_lost

    assert asyncio.run(main()) == (1, 4)
