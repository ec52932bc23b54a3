"""The soak's parts (``benchmarks/soak.py``, its suits ``backend.testing.suit_load``, its 3D-view
client ``backend.testing.view_client``) and the whole-run latency histogram it reads from the
server (``backend.live.pipeline.LatencyMeter``).

The soak itself runs in CI as ``make soak-ci`` (a real server for 60 s); these are the quick checks.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import soak  # noqa: E402

from backend.live.pipeline import LatencyMeter  # noqa: E402
from backend.testing import suit_load  # noqa: E402
from backend.testing.view_client import ViewClient  # noqa: E402
from backend.testing.viewer_helpers import decode_viser_frame  # noqa: E402
from fusion.skeleton.segments import ALL_SEGMENTS, BODY_SEGMENTS  # noqa: E402


# ---- nodes per suit ----------------------------------------------------------------------------
def test_suit_segments_are_the_first_of_body_and_hands():
    assert suit_load.suit_segments(15) == BODY_SEGMENTS
    forty = suit_load.suit_segments(40)
    assert forty[:15] == BODY_SEGMENTS and forty == ALL_SEGMENTS[:40] and len(set(forty)) == 40
    assert "thumb1_r" in forty and "little3_r" not in forty
    for bad in (0, 46):
        with pytest.raises(ValueError, match="1..45"):
            suit_load.suit_segments(bad)


def test_a_40_node_suit_sends_40_nodes():
    from backend.protocol import udp_codec

    suit = suit_load.build_suit(2, 40)
    assert suit.n_nodes == 40 and [c.segment for c in suit.configs] == list(ALL_SEGMENTS[:40])
    pkts = list(suit.packets(duration_s=0.05))
    samples = [d for d in (udp_codec.decode_datagram(p.payload) for p in pkts) if d.type.name == "SAMPLES"]
    assert len(samples) == 5 and all(len(d.records) == 40 and d.gateway_id == 2 for d in samples)
    seqs = [udp_codec.decode_datagram(p.payload).seq for p in pkts]
    assert seqs == sorted(seqs)  # no simulated WiFi jitter by default: loopback, in order
    assert suit_load.build_suit(1, 15, jitter_s=0.002).params.jitter_s == 0.002


def test_options():
    a = soak.parse_args([])
    assert (a.nodes, a.view, a.view_clients, a.clients, a.seconds) == (40, True, 1, 3, 600.0)
    assert soak.parse_args(["--no-hands"]).nodes == 15
    assert soak.parse_args([]).jitter_ms == 0 and soak.parse_args(["--jitter-ms", "2"]).jitter_ms == 2
    assert soak.parse_args(["--no-view"]).view_clients == 0
    assert len(soak.parse_args(["--token"]).token) > 20
    for bad in (
        ["--no-hands", "--nodes", "40"],
        ["--nodes", "46"],
        ["--seconds", "0"],
        ["--jitter-ms", "-1"],
    ):
        with pytest.raises(SystemExit):
            soak.parse_args(bad)


# ---- viser frames ------------------------------------------------------------------------------
def _frame(messages, ts=12.5, raw=b""):
    import msgspec
    import zstandard

    inner = msgspec.msgpack.encode(
        {"messages": messages, "timestampSec": ts, "binaryBufferLengths": [len(raw)]}
    )
    comp = zstandard.ZstdCompressor().compress(inner)
    pad = b"\0" * ((8 - (16 + len(comp)) % 8) % 8)
    return len(inner).to_bytes(8, "little") + len(comp).to_bytes(8, "little") + comp + pad + raw


def test_decode_viser_frame():
    msgs, ts = decode_viser_frame(_frame([{"type": "SceneNodeUpdateMessage", "name": "/x"}], raw=b"\1" * 24))
    assert ts == 12.5 and msgs == [{"type": "SceneNodeUpdateMessage", "name": "/x"}]
    good = _frame([{"type": "A"}])
    for bad, why in [
        (b"short", "16 bytes"),
        (good[:20], "compressed bytes"),
        (good[:16] + b"\xff" * (len(good) - 16), "does not decode"),
    ]:
        with pytest.raises(ValueError, match=why):
            decode_viser_frame(bad)


def test_view_client_through_the_relay():
    """A real viewer behind a real relay: the client gets the scene, then a frame per update."""
    from backend.testing.viewer_helpers import random_pose, relayed_viewer
    from fusion.skeleton.body_model import build_body

    sk = build_body(1.75, hands=True)
    with relayed_viewer(sk) as (viewer, srv):
        client = ViewClient(srv.url)
        try:
            client.start()
            assert client.wait_connected(10.0), client.stats().closed
            client.mark()
            rng = np.random.default_rng(0)
            for k in range(30):
                viewer.publish(*random_pose(sk, rng, root=(0.01 * k, 0.0, 0.95)))
                time.sleep(0.02)
            time.sleep(0.3)
            s = client.stats()
        finally:
            client.stop()
    assert client.subprotocol.startswith("viser-v") and client.page_bytes > 100_000
    assert s.closed is None and s.errors == 0 and s.snapshot_bytes > 0
    assert s.frames >= 10 and s.messages >= s.frames and s.bytes > 0 and len(s.delay_s) == s.frames
    assert 0 <= np.median(s.delay_s) < 1.0  # viser's perf_counter and ours share a clock
    assert s.types.get("SceneNodeUpdateMessage", 0) > 0


def test_view_client_reports_a_refused_connection():
    from backend.testing.viewer_helpers import free_port

    client = ViewClient(f"http://127.0.0.1:{free_port()}", open_timeout_s=2.0).start()
    assert not client.wait_connected(5.0)
    assert "could not open the 3D view" in client.stats().closed
    client.stop()


# ---- the whole-run latency histogram -----------------------------------------------------------
def test_latency_meter_since_start_is_within_a_bin_of_exact():
    rng = np.random.default_rng(1)
    x = rng.lognormal(np.log(1.5e-3), 0.6, 20_000)
    m = LatencyMeter(n=100)
    for v in x:
        m.add(float(v))
    s = m.summary()
    assert s["count"] == 20_000
    for q, key in [(50, "median_ms"), (99, "p99_ms")]:
        exact = 1e3 * np.percentile(x, q)
        assert exact <= s["since_start"][key] <= exact * 1.024 + 1e-3
    assert s["since_start"]["max_ms"] == pytest.approx(1e3 * x.max(), abs=1e-3)
    # the window covers only the last 100 values
    assert s["max_ms"] == pytest.approx(1e3 * x[-100:].max(), abs=1e-3)


def test_latency_meter_edges():
    m = LatencyMeter()
    assert m.summary()["since_start"] == {"median_ms": None, "p99_ms": None, "max_ms": None}
    assert m.percentile_since_start(99) is None
    for v in (-0.5, 0.0, 1e-9, 1e6):  # clock steps, zero, below the first bin, beyond the last
        m.add(v)
    assert m.percentile_since_start(0) <= 1e-5 and m.percentile_since_start(100) == 1e6
    with pytest.raises(ValueError, match="q must be"):
        m.percentile_since_start(101)
