"""Fusion robustness on real loopback UDP: the suit's samples through a lossy relay, the
ingest, and streaming ``OrientationFilter(n, "imucap")`` with dt from the timestamps; the
orientation error at 10 % datagram loss must stay within 1.5x of the lossless error (``docs/reliability.md``).

The relay drops 10 % of the datagrams in both directions; the server asks the suit for the
missing ones (NACK) while its jitter buffer waits, so most of them still arrive."""

import numpy as np
import pytest

from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.fault_relay import FaultParams
from backend.testing.relay_harness import (
    LONG_JITTER_BUFFER,
    demo_suit_motion,
    fuse_delivered,
    orientation_rmse_deg,
    run_through_relay,
)

DURATION_S = 20.0
#: times real time the suit runs at: asked-for datagrams come back within the jitter buffer's
#: wall time (50 ms = 0.2 s of the suit's), also on a host a test beside this one keeps busy
SPEED = 4.0


@pytest.fixture(scope="module")
def motion():
    return demo_suit_motion()


def _error(motion, params):
    suit = VirtualSuit(motion, SuitParams(rate_hz=100, loop=True, jitter_s=0.0, seed=3, record_truth=True))
    run = run_through_relay(
        suit, params, duration_s=DURATION_S, speed=SPEED, ingest_params=LONG_JITTER_BUFFER
    )
    per_node = run.per_node(suit.n_nodes)
    q = fuse_delivered(per_node, suit.n_nodes, 100.0)
    for v in q.values():
        assert np.isfinite(v).all()
    return orientation_rmse_deg(q, per_node, suit), run


@pytest.fixture(scope="module")
def lossless(motion):
    err, run = _error(motion, FaultParams())
    assert sum(s.lost for s in run.ingest.stats.nodes.values()) == 0
    return err


@pytest.mark.parametrize("burst", [1.0, 3.0], ids=["independent", "bursts-of-3"])
def test_orientation_error_at_10_percent_loss_within_1_5x(motion, lossless, burst):
    err, run = _error(motion, FaultParams(loss=0.1, burst=burst, spare_first=1, seed=4))
    relay, stats = run.relay.counts, run.ingest.stats
    network_loss = relay.lost / relay.received
    nodes = stats.nodes.values()
    sample_loss = sum(s.lost for s in nodes) / sum(s.lost + s.received for s in nodes)
    print(
        f"\n{100 * network_loss:.1f} % of datagrams lost (burst {burst}), "
        f"{stats.datagrams_recovered} of {stats.datagrams_requested} asked for again arrived, "
        f"{100 * sample_loss:.1f} % of samples lost: RMS total {err['total']:.2f} deg "
        f"(heading {err['heading']:.2f}, inclination {err['inclination']:.2f}); lossless "
        f"{lossless['total']:.2f} ({lossless['heading']:.2f}, {lossless['inclination']:.2f}); "
        f"ratio {err['total'] / lossless['total']:.2f}"
    )
    assert 0.06 < network_loss < 0.14
    # (the relay's count includes the datagrams sent again that it dropped too)
    assert 0.5 * stats.datagrams_requested < stats.datagrams_recovered <= stats.datagrams_requested
    assert stats.datagrams_lost < 0.5 * relay.lost
    assert sample_loss < 0.5 * network_loss
    assert err["total"] <= 1.5 * lossless["total"]
