"""Fault injection on real loopback UDP: virtual suit -> FaultRelay -> UdpSource -> Ingest.

Every fault must be counted as docs/protocol.md defines it, ingest keeps running, delivered
samples are finite, and a node that comes back flows again from its first sample.
What the relay forwarded is recorded, so the expected counts are worked out exactly.
"""

import numpy as np
import pytest

from backend.protocol import udp_codec
from backend.protocol.layout import MsgType
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.datagram_faults import ClockJump, GatewayRestart, NodeSilence, chain
from backend.testing.fault_relay import FaultParams, GilbertElliott
from backend.testing.relay_harness import LONG_JITTER_BUFFER, demo_suit_motion, run_through_relay


@pytest.fixture(scope="module")
def motion():
    return demo_suit_motion()


def make_suit(motion, seed=5):
    return VirtualSuit(motion, SuitParams(rate_hz=100, loop=True, jitter_s=0.0, seed=seed))


def forwarded(run, suit):
    """Per node, the ticks (sample index since the suit's start) of every forwarded sample,
    duplicates included, and the sequence numbers of all forwarded datagrams."""
    ticks = {n: [] for n in range(suit.n_nodes)}
    seqs = []
    for _, data in run.relay.counts.forwarded_log:
        dg = udp_codec.decode_datagram(data)
        seqs.append(dg.seq)
        if dg.type is MsgType.SAMPLES:
            for r in dg.records:
                n = int(r["node"])
                ticks[n].append((int(r["counter"]) - int(suit.counter0[n])) & 0xFFFF)
    return {n: np.array(v, int) for n, v in ticks.items()}, np.array(seqs)


def assert_finite(run):
    for _, b in run.batches:
        for a in (b.t, b.gyr, b.acc, b.mag):
            assert np.isfinite(a).all()


def assert_accounting(run, suit):
    """Delivered = the unique forwarded samples; lost = the holes; duplicates = the repeats."""
    ticks, seqs = forwarded(run, suit)
    per_node = run.per_node(suit.n_nodes)
    nodes = run.ingest.stats.nodes
    for n in range(suit.n_nodes):
        fwd = ticks[n]
        uniq = np.unique(fwd)
        got = per_node[n]["counter"] - int(suit.counter0[n])
        np.testing.assert_array_equal(got, uniq, err_msg=f"node {n}: delivered != forwarded")
        s = nodes[(suit.params.gateway_id, n)]
        assert s.lost == (uniq[-1] - uniq[0] + 1) - len(uniq), f"node {n} lost"
        assert s.duplicates == len(fwd) - len(uniq), f"node {n} duplicates"
        assert s.late == 0 and s.no_config == 0 and s.resyncs == 0
    all_seq = np.unique(seqs)
    assert run.ingest.stats.datagrams_lost == (all_seq[-1] - all_seq[0] + 1) - len(all_seq)
    assert run.ingest.stats.bad_total == 0
    assert run.ingest.stats.gateway_restarts == 0


def test_gilbert_elliott_has_the_asked_mean_loss_and_burst_length():
    ch = GilbertElliott(0.1, 4.0, np.random.default_rng(0))
    lost = np.array([ch.lose() for _ in range(200_000)])
    assert abs(lost.mean() - 0.1) < 0.01
    edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
    runs = edges[1::2] - edges[::2]
    assert abs(runs.mean() - 4.0) < 0.3
    iid = GilbertElliott(0.3, 1.0, np.random.default_rng(1))
    lost = np.array([iid.lose() for _ in range(100_000)])
    assert abs(lost.mean() - 0.3) < 0.01


@pytest.mark.parametrize(
    "params",
    [
        FaultParams(),
        FaultParams(loss=0.1, burst=1.0, spare_first=1, seed=1),
        FaultParams(loss=0.3, burst=3.0, spare_first=1, seed=2),
    ],
    ids=["lossless", "loss10-iid", "loss30-burst3"],
)
def test_loss_is_counted_exactly(motion, params):
    suit = make_suit(motion)
    run = run_through_relay(suit, params, duration_s=3.0, speed=5.0, ingest_params=LONG_JITTER_BUFFER)
    c = run.relay.counts
    assert c.lost == 0 if params.loss == 0 else 0.5 * params.loss < c.lost / c.received < 1.6 * params.loss
    assert_finite(run)
    assert_accounting(run, suit)


def test_reordering_and_duplicates_are_undone_and_counted(motion):
    suit = make_suit(motion)
    params = FaultParams(reorder=0.2, reorder_delay_s=0.003, duplicate=0.1, spare_first=1, seed=3)
    run = run_through_relay(suit, params, duration_s=3.0, speed=5.0, ingest_params=LONG_JITTER_BUFFER)
    c = run.relay.counts
    assert c.reordered > 20 and c.duplicated > 10
    assert_finite(run)
    assert_accounting(run, suit)
    s = run.ingest.stats
    assert s.datagrams_reordered > 0 and s.datagrams_lost == 0
    for d in run.per_node(suit.n_nodes).values():
        assert np.all(np.diff(d["counter"]) == 1) and np.all(np.diff(d["t"]) > 0)


def test_a_silent_node_is_counted_lost_and_flows_again_at_once(motion):
    suit = make_suit(motion)
    silence = NodeSilence(3, 1.0, 2.0)
    run = run_through_relay(
        suit, FaultParams(), transform=silence, duration_s=3.0, speed=5.0, ingest_params=LONG_JITTER_BUFFER
    )
    assert_finite(run)
    assert silence.removed == 100  # 1 s at 100 Hz
    s = run.ingest.stats.nodes
    assert s[(1, 3)].lost == silence.removed
    assert all(s[(1, n)].lost == 0 for n in range(suit.n_nodes) if n != 3)
    d = run.per_node(suit.n_nodes)[3]
    back = np.flatnonzero(np.diff(d["counter"]) > 1)
    assert len(back) == 1
    i = back[0] + 1
    when_sent, counter_sent = silence.first_back
    assert (d["counter"][i] - counter_sent) % 65536 == 0, "the first sample after the silence is delivered"
    assert run.ingest.stats.nodes  # snapshot still works after the fault
    # measured (not asserted): wall time from the relay forwarding it to its delivery
    print(
        f"returning node: first sample delivered {1e3 * (d['arrival'][i] - when_sent):.2f} ms after it was sent"
    )


def test_a_long_silence_resyncs_the_node_without_counting_it_lost(motion):
    suit = make_suit(motion)
    silence = NodeSilence(7, 1.0, 7.0)  # longer than TimingParams.max_gap_s (5 s)
    run = run_through_relay(
        suit, FaultParams(), transform=silence, duration_s=8.0, speed=10.0, ingest_params=LONG_JITTER_BUFFER
    )
    assert_finite(run)
    s = run.ingest.stats.nodes[(1, 7)]
    assert s.resyncs == 1 and s.lost == 0
    d = run.per_node(suit.n_nodes)[7]
    assert len(d["counter"]) == 200  # 0-1 s and 7-8 s: every sample after the return
    assert np.all(np.diff(d["counter"][100:]) == 1)
    assert abs(d["t"][100] - d["t"][99] - 6.01) < 0.05  # re-anchored on the gateway clock
    assert np.all(np.diff(d["t"]) > 0)


def test_a_rebooted_node_restarts_its_timeline(motion):
    suit = make_suit(motion)
    reboot = NodeSilence(2, 1.0, 1.5, reboot=True)
    run = run_through_relay(
        suit, FaultParams(), transform=reboot, duration_s=3.0, speed=5.0, ingest_params=LONG_JITTER_BUFFER
    )
    assert_finite(run)
    s = run.ingest.stats.nodes[(1, 2)]
    assert s.resyncs == 1 and s.late == 0 and s.duplicates == 0
    d = run.per_node(suit.n_nodes)[2]
    i = int(np.flatnonzero(d["counter"] == 0)[0])  # counter restarted from 0 with the reset bit
    assert i == 100 and np.all(np.diff(d["counter"][i:]) == 1) and len(d["counter"]) - i == 150


def test_a_gateway_restart_is_counted_and_samples_flow_on(motion):
    suit = make_suit(motion)
    restart = GatewayRestart(1.5, outage_s=0.2)
    run = run_through_relay(
        suit, FaultParams(), transform=restart, duration_s=3.0, speed=5.0, ingest_params=LONG_JITTER_BUFFER
    )
    assert_finite(run)
    st = run.ingest.stats
    assert restart.restarted and st.gateway_restarts == 1 and st.bad_total == 0
    for n, d in run.per_node(suit.n_nodes).items():
        k = d["counter"] - int(suit.counter0[n])
        assert k[0] == 0 and k[-1] == 299
        assert len(k) == 300 - 20, "everything but the 0.2 s outage"
        assert st.nodes[(1, n)].duplicates == 0 and st.nodes[(1, n)].late == 0


@pytest.mark.parametrize("jump_s", [2.0, -2.0])
def test_a_clock_jump_is_counted_per_node_and_loses_nothing(motion, jump_s):
    suit = make_suit(motion)
    jump = ClockJump(1.5, jump_s)
    run = run_through_relay(
        suit, FaultParams(), transform=jump, duration_s=3.0, speed=5.0, ingest_params=LONG_JITTER_BUFFER
    )
    assert_finite(run)
    st = run.ingest.stats
    assert st.gateway_restarts == 0
    # one clock epoch, aligned on receive time: no node re-anchors (times stay 10 ms apart)
    assert st.clock_jumps == 1 and st.bad_total == 0
    for n, d in run.per_node(suit.n_nodes).items():
        assert len(d["counter"]) == 300 and np.all(np.diff(d["counter"]) == 1)
        assert np.all(np.diff(d["t"]) > 0)
        assert st.nodes[(1, n)].lost == 0


def test_everything_at_once_keeps_ingest_running(motion):
    suit = make_suit(motion)
    faults = chain(
        NodeSilence(4, 0.5, 1.0),
        NodeSilence(9, 0.8, 1.2, reboot=True),
        ClockJump(1.6, 1.0),
        GatewayRestart(2.2, outage_s=0.1),
    )
    params = FaultParams(loss=0.2, burst=3.0, reorder=0.1, duplicate=0.05, spare_first=1, seed=9)
    run = run_through_relay(
        suit, params, transform=faults, duration_s=3.0, speed=5.0, ingest_params=LONG_JITTER_BUFFER
    )
    assert_finite(run)
    st = run.ingest.stats
    # >= 1: a datagram from before the restart that was held back (reordered) and arrives after
    # it looks like one more restart
    assert st.gateway_restarts >= 1 and st.bad_total == 0 and st.listener_errors == 0
    per_node = run.per_node(suit.n_nodes)
    assert set(per_node) == set(range(suit.n_nodes))
    for d in per_node.values():  # every node delivers up to the end
        assert d["arrival"][-1] > run.batches[-1][0] - 0.5


def test_a_copy_of_a_held_datagram_comes_out_after_it():
    from backend.ingest.timing import ReorderBuffer

    rb = ReorderBuffer(0.01)
    assert rb.push(0, "d0", 0.0) == ["d0"]
    assert rb.push(2, "d2", 0.001) == []  # ahead of the missing 1: held
    assert rb.push(2, "d2 copy", 0.002) == []
    assert rb.push(1, "d1", 0.003) == ["d1", "d2", "d2 copy"]
