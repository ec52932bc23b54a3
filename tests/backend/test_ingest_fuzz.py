"""Hostile traffic into a running ingest: nothing escapes, every bad packet is counted by reason,
valid traffic in between still arrives."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.ingest import Ingest
from backend.protocol.layout import SAMPLE_DTYPE, NodeConfig
from backend.protocol.udp_codec import encode_hello, encode_samples


def _valid(k):
    s = np.zeros(3, SAMPLE_DTYPE)
    s["node"] = [0, 1, 2]
    s["counter"] = k
    return encode_samples(1, k + 1, k * 10_000, s)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.one_of(st.binary(max_size=1600), st.tuples(st.integers(0, 200), st.integers(0, 255))),
        min_size=1,
        max_size=30,
    )
)
def test_hostile_datagrams_between_valid_ones(junk):
    ing = Ingest()
    got = []
    ing.add_sample_listener(got.append)
    ing.feed_datagram(encode_hello(1, 0, 0, [NodeConfig(n) for n in range(3)]), 0.0)
    n_bad_expected = 0
    for k, j in enumerate(junk):
        ing.feed_datagram(_valid(k), k * 0.01)
        if isinstance(j, tuple):  # a mutated copy of a valid datagram (CRC not fixed: always bad)
            b = bytearray(_valid(k))
            i, x = j
            b[i % len(b)] ^= x or 1
            data = bytes(b)
        else:
            data = j
        before = ing.stats.bad_total
        ing.feed_datagram(data, k * 0.01 + 0.005)
        n_bad_expected += ing.stats.bad_total - before
    ing.flush(force=True)
    assert sum(len(b) for b in got) == 3 * len(junk)
    assert ing.stats.bad_total == n_bad_expected == ing.stats.packets - 1 - len(junk)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(max_size=64), st.booleans()), max_size=50))
def test_hostile_can_frames_never_stop_ingest(frames):
    ing = Ingest()
    for arb, data, fd in frames:
        ing.feed_can(arb, data, recv_time=1.0, is_fd=fd)
    assert ing.stats.packets == len(frames)


def test_a_failing_listener_is_counted_not_raised():
    ing = Ingest()
    ing.add_sample_listener(lambda b: 1 / 0)
    ing.add_raw_listener(lambda p: [][1])
    ing.feed_datagram(encode_hello(1, 0, 0, [NodeConfig(n) for n in range(3)]), 0.0)
    ing.feed_datagram(_valid(0), 0.01)
    assert ing.stats.listener_errors == 3  # raw twice (hello, samples), samples once


def test_forged_gateway_ids_cannot_exhaust_memory():
    from backend.ingest import IngestParams

    ing = Ingest(IngestParams(max_gateways=4))
    for g in range(100):
        ing.feed_datagram(encode_hello(g, 0, 0, [NodeConfig(0)]), 0.0)
    assert len(ing.stats.counters) == 4 and ing.stats.bad["too_many_gateways"] == 96


def test_a_looping_suit_without_truth_keeps_no_history():
    from backend.suit.virtual_suit import SuitParams, VirtualSuit

    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=1))
    for _ in range(3):
        suit.generate(suit.motion.n_samples)
    assert suit._chunks == [] and suit.sent_mask == []
