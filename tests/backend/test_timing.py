import numpy as np

from backend.ingest import Ingest, IngestParams, TimingParams
from backend.protocol.layout import SAMPLE_DTYPE, NodeConfig
from backend.protocol.udp_codec import encode_hello, encode_samples

RATE = 100


class Feed:
    """A fake gateway: node 0 and 1 at 100 Hz, one datagram per tick."""

    def __init__(self, jitter_s=0.01, start=65530):
        self.ing = Ingest(IngestParams(timing=TimingParams(jitter_buffer_s=jitter_s)))
        self.out = []
        self.ing.add_sample_listener(self.out.append)
        self.start = start
        self.ing.feed_datagram(
            encode_hello(1, 0, 0, [NodeConfig(0, rate_hz=RATE), NodeConfig(1, rate_hz=RATE)]), 0.0
        )

    def dg(self, k, seq=None, t_us=None, nodes=(0, 1)):
        s = np.zeros(len(nodes), SAMPLE_DTYPE)
        s["node"] = nodes
        s["counter"] = (self.start + k) & 0xFFFF
        s["acc"][:, 0] = k
        return encode_samples(1, k + 1 if seq is None else seq, k * 10_000 if t_us is None else t_us, s)

    def send(self, k, now=None, **kw):
        self.ing.feed_datagram(self.dg(k, **kw), k * 0.01 if now is None else now)

    def node0(self):
        b = [x.select(x.node == 0) for x in self.out]
        return np.concatenate([x.counter for x in b]), np.concatenate([x.t for x in b])

    def stats(self, n=0):
        return self.ing.stats.nodes[(1, n)]


def test_counter_unwraps_and_times_follow_the_rate():
    f = Feed()
    for k in range(20):
        f.send(k)
    u, t = f.node0()
    np.testing.assert_array_equal(u, 65530 + np.arange(20))
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)
    assert f.stats().lost == 0 and f.stats().received == 20


def test_gap_duplicate_and_late_are_counted():
    f = Feed(jitter_s=0.0)
    for k in [0, 1, 2, 5, 5, 6, 3]:
        f.send(k, seq=k + 1)
    u, _ = f.node0()
    np.testing.assert_array_equal(u - 65530, [0, 1, 2, 5, 6])
    s = f.stats()
    assert (s.lost, s.duplicates, s.late) == (2, 1, 1)


def test_jitter_buffer_puts_reordered_datagrams_back_in_order():
    f = Feed(jitter_s=0.05)
    for k, now in [(0, 0.0), (2, 0.02), (1, 0.021), (3, 0.03)]:
        f.send(k, now=now)
    u, _ = f.node0()
    np.testing.assert_array_equal(u - 65530, [0, 1, 2, 3])
    assert f.stats().late == 0 and f.ing.stats.datagrams_reordered == 1


def test_jitter_buffer_gives_up_on_a_lost_datagram():
    f = Feed(jitter_s=0.02)
    f.send(0, now=0.0)
    f.send(2, now=0.02)  # 1 is lost: held
    assert len(f.node0()[0]) == 1
    f.ing.flush(now=0.05)
    u, _ = f.node0()
    np.testing.assert_array_equal(u - 65530, [0, 2])
    assert f.stats().lost == 1 and f.ing.stats.datagrams_lost == 1


def test_gateway_restart_and_node_restart_reanchor():
    f = Feed(jitter_s=0.0)
    for k in range(10):
        f.send(k, t_us=100_000_000 + k * 10_000)
    f.start = 0
    for k in range(5):  # gateway reboots: seq, counters and its clock start over
        f.send(k, seq=k, t_us=2_000_000 + k * 10_000, now=1.0 + k * 0.01)
    u, t = f.node0()
    assert len(u) == 15
    assert f.ing.stats.gateway_restarts == 1
    np.testing.assert_allclose(np.diff(t[-5:]), 0.01, atol=1e-9)


def test_clock_jump_starts_an_epoch_aligned_on_receive_time():
    f = Feed(jitter_s=0.0)
    for k in range(5):
        f.send(k)
    for k in range(5, 10):
        f.send(k, t_us=k * 10_000 + 5_000_000)
    _, t = f.node0()
    assert f.ing.stats.clock_jumps >= 1
    # every sample kept, 10 ms apart: the +5 s of the gateway clock do not stretch the time base
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)
    assert len(t) == 10


def test_samples_without_config_are_dropped_and_counted():
    f = Feed()
    f.send(0, nodes=(0, 7))
    assert f.stats(7).no_config == 1 and f.stats(0).received == 1


def test_a_node_that_reboots_is_reanchored():
    from backend.protocol.layout import Status

    f = Feed(jitter_s=0.0, start=1000)
    for k in range(10):
        f.send(k)
    # node 0 reboots (counter back to 0, reset bit) while the gateway keeps going
    s = np.zeros(2, SAMPLE_DTYPE)
    s["node"] = [0, 1]
    for j, k in enumerate(range(10, 15)):
        s["counter"] = [j, 1000 + k]
        s["status"] = [int(Status.RESET) if j == 0 else 0, 0]
        f.ing.feed_datagram(encode_samples(1, k + 1, k * 10_000, s), k * 0.01)
    u, t = f.node0()
    assert len(u) == 15 and f.stats().resyncs == 1 and f.stats().late == 0
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-6)  # time carries on across the reboot


def test_a_reboot_without_reset_bit_recovers_after_a_few_late_samples():
    f = Feed(jitter_s=0.0, start=1000)
    for k in range(10):
        f.send(k)
    f.start = 1000 - 10 - 50  # counter restarted 50 behind: looks "late"
    for k in range(10, 40):
        f.send(k)
    u, _ = f.node0()
    assert f.stats().resyncs == 1
    assert len(u) >= 10 + 30 - 8 - 1


def test_wifi_jitter_reordering_is_undone_by_the_jitter_buffer(small_suit_factory):

    def run(jitter_buffer_s):
        suit = small_suit_factory(jitter_s=0.006, seed=21)  # mean 6 ms extra delay at 100 Hz: reorders
        ing = Ingest(IngestParams(timing=TimingParams(jitter_buffer_s=jitter_buffer_s)))
        for p in suit.packets("udp", duration_s=5.0):
            ing.feed_datagram(p.payload, p.send_time)
        ing.flush(force=True)
        nodes = ing.stats.nodes.values()
        return ing.stats.datagrams_reordered, sum(s.late for s in nodes), sum(s.received for s in nodes)

    reordered, late0, got0 = run(0.0)
    assert late0 > 0  # without a buffer, reordered datagrams arrive late and are dropped
    reordered, late, got = run(0.03)
    assert reordered > 0 and late == 0 and got == 15 * 500


def test_anchoring_locks_onto_the_least_delayed_packets_and_follows_drift():
    rng = np.random.default_rng(5)
    for ppm in (+100.0, -100.0):
        f = Feed(jitter_s=0.0, start=0)
        n = 3000  # 30 s
        true_t = np.arange(n) * 0.01 * (1 + ppm * 1e-6)  # the node's samples on the gateway clock
        delay = rng.exponential(0.002, n)  # the gateway stamps datagrams a little later
        for k in range(n):
            f.send(k, t_us=int(round((true_t[k] + delay[k]) * 1e6)))
        _, t = f.node0()
        err = t - true_t
        assert np.abs(err[100:]).max() < 0.002  # never worse than a typical delay
        assert np.median(np.abs(err[100:])) < 0.0005
        assert f.ing.stats.clock_jumps == 0


def test_the_compiled_timelines_give_the_numpy_steps_bits():
    """Random packets of a few nodes (several samples of a node in one packet, duplicates, late
    and lost samples, counter wraps, resets, reboots, clock jumps): NodeTimelines.process and its
    numpy reference leave the same state and give the same results, bit for bit."""
    from backend.ingest.timing import NodeTimelines

    rng = np.random.default_rng(7)
    params = TimingParams(max_gap_s=0.5, max_late_run=4)
    fast, ref = NodeTimelines(params), NodeTimelines(params)
    rate = np.zeros(64)
    rate[[0, 3, 5, 63]] = [100.0, 100.0, 50.0, 200.0]
    nodes = np.array([0, 3, 5, 63])
    count = {n: int(rng.integers(0, 65536)) for n in nodes}
    t_anchor = 1000.0
    events = 0
    for k in range(3000):
        t_anchor += rng.exponential(0.01) + (rng.random() < 0.002) * rng.choice([-3.0, 2.0])
        node, counter = [], []
        for n in rng.choice(nodes, size=int(rng.integers(1, 9))):
            step = rng.choice([1, 1, 1, 1, 2, 0, -1, -3, 80, 300])  # gaps, duplicates, late, reboots
            count[n] = (count[n] + int(step)) & 0xFFFF
            node.append(n)
            counter.append(count[n])
        node, counter = np.array(node), np.array(counter)
        reset = rng.random(len(node)) < 0.01 if k % 3 else None
        a = fast.process(node, counter, rate, t_anchor, reset)
        b = ref.process(node, counter, rate, t_anchor, reset, reference=True)
        for f in ("keep", "counter", "t", "lost", "duplicates", "late", "resyncs"):
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and x.shape == y.shape, f
            np.testing.assert_array_equal(x, y, err_msg=f"packet {k}: {f}")
        assert a.clock_jumps == b.clock_jumps
        events += b.clock_jumps + int(
            b.duplicates.sum() + b.late.sum() + b.resyncs.sum() + (b.lost > 0).sum()
        )
    for f in ("u_max", "window", "offset", "anchor_t", "late_run", "last_t"):
        np.testing.assert_array_equal(getattr(fast, f), getattr(ref, f), err_msg=f)
    assert events > 500  # the sequence exercised every rule, not only in-order samples
