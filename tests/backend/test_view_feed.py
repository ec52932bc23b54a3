"""The server's 3D-view feed (``backend.viewer.feed.ViewFeed``) draws every actor: three suits'
poses from the live pipeline into a running viewer, one figure each, side by side."""

from __future__ import annotations

import asyncio
import heapq
from types import SimpleNamespace

import numpy as np

from backend.ingest import Ingest
from backend.live.pipeline import LivePipeline
from backend.live.poses import PoseHub
from backend.viewer.feed import ViewFeed
from tests.backend.conftest import suits_sharing_mountings


def test_the_view_draws_every_actor_side_by_side():
    hub = PoseHub()
    feed = ViewFeed(max_rate_hz=240.0)
    ctx = SimpleNamespace(playback=None, poses=hub)
    asyncio.run(feed.start(ctx))
    try:
        suits, cal = suits_sharing_mountings((7, 3, 5))
        ing = Ingest()
        pipe = LivePipeline(hub, ing.configs, calibration=cal)
        ing.add_sample_listener(pipe.on_samples)
        for p in heapq.merge(*[s.packets(duration_s=3.0) for s in suits]):
            ing.feed_datagram(p.payload)
        v = feed.viewer
        assert v.wait_drawn(v.stats().drawn)
        st = feed.stats()
        assert st["actors"] == [7, 3, 5] and st["feed_errors"] == 0 and st["rejected"] == 0
        assert v.figure_count == 3
        B = len(v.layout.bone_segment)
        bones = v.handles()["/body/bones"].batched_positions
        assert bones.shape == (3 * B, 3)
        # the actors stand side by side in the order they came, 1 m apart, each within the
        # recentring distance (1.5 m) of its place
        y = [float(np.mean(bones[k * B : (k + 1) * B, 1])) for k in range(3)]
        print("figures' mean y, m:", np.round(y, 2))
        for k in range(3):
            assert abs(y[k] - (k - 1) * feed.figure_spacing_m) < 1.5 + 0.5
            assert np.all(bones[k * B : (k + 1) * B, 2] > -0.2)  # on the floor, not sunk through it
        assert len({round(v, 3) for v in y}) == 3
    finally:
        asyncio.run(feed.stop())
