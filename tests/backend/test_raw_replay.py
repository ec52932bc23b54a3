import asyncio

import numpy as np

from backend.ingest import Ingest, RawWriter, ReplaySource, read_raw, replay_into
from tests.backend.conftest import reconstruct


def _live(suit, ingest, seconds):
    for p in suit.packets("udp", duration_s=seconds):
        ingest.feed_datagram(p.payload, 1000.0 + p.send_time)
    ingest.feed_datagram(b"garbage", 1000.0 + seconds)
    ingest.flush(force=True)


def test_record_raw_then_replay_gives_the_same_samples(small_suit_factory, tmp_path):
    suit = small_suit_factory(jitter_s=0.01)
    live, got_live = Ingest(), []
    live.add_sample_listener(got_live.append)
    path = tmp_path / "take.imuraw"
    with RawWriter(path) as w:
        live.add_raw_listener(w)
        _live(suit, live, 1.0)
    info = {}
    pkts = list(read_raw(path, stats=info))
    assert info == {"records": live.stats.packets, "truncated": False}
    assert sum(not p.valid for p in pkts) == 1  # the garbage is recorded as received, flagged
    rep, got_rep = Ingest(), []
    rep.add_sample_listener(got_rep.append)
    replay_into(rep, path)
    a, b = reconstruct(got_live, suit.n_nodes), reconstruct(got_rep, suit.n_nodes)
    for n in a:
        for k in a[n]:
            np.testing.assert_array_equal(a[n][k], b[n][k])
    assert rep.stats.bad == live.stats.bad


def test_a_torn_tail_keeps_the_rest_readable(small_suit_factory, tmp_path):
    suit = small_suit_factory()
    ing = Ingest()
    path = tmp_path / "take.imuraw"
    w = RawWriter(path)
    ing.add_raw_listener(w)
    _live(suit, ing, 0.5)
    w.close()
    data = path.read_bytes()
    path.write_bytes(data[:-7])  # a crash in the middle of the last record
    info = {}
    n = sum(1 for _ in read_raw(path, stats=info))
    assert info["truncated"] and n == ing.stats.packets - 1


def test_replay_source_on_the_loop(small_suit_factory, tmp_path):
    suit = small_suit_factory()
    ing = Ingest()
    path = tmp_path / "take.imuraw"
    with RawWriter(path) as w:
        ing.add_raw_listener(w)
        _live(suit, ing, 0.5)
    rep, got = Ingest(), []
    rep.add_sample_listener(got.append)

    async def main():
        src = ReplaySource(rep, path, speed=None)
        await src.start()
        await asyncio.wait_for(src.done.wait(), 10)
        await src.stop()

    asyncio.run(main())
    assert sum(len(b) for b in got) == sum(s.received for s in ing.stats.nodes.values())


def test_can_recording_keeps_each_bus_apart(small_suit_factory, tmp_path):
    suit_a, suit_b = small_suit_factory(seed=1), small_suit_factory(seed=2)
    live = Ingest()
    path = tmp_path / "can.imuraw"
    with RawWriter(path) as w:
        live.add_raw_listener(w)
        for gw, suit in ((300, suit_a), (301, suit_b)):
            for p in suit.packets("can", fd=True, duration_s=0.2):
                f = p.payload
                live.feed_can(f.arbitration_id, f.data, recv_time=p.send_time, is_fd=True, gateway_id=gw)
    rep = Ingest()
    replay_into(rep, path)
    assert set(rep.stats.counters) == {300, 301}
    assert {k: s.received for k, s in rep.stats.nodes.items()} == {
        k: s.received for k, s in live.stats.nodes.items()
    }
