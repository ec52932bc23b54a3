"""What a SlimeVR board costs the server: decoding its bundles, and the whole live path.

    python benchmarks/slimevr_ingest.py [--bundles 3000] [--trackers 9]

One board with ``--trackers`` trackers on body segments sends bundles (one rotation and one
linear acceleration per tracker, as the firmware bundles them at 100 Hz); they are decoded
alone (``backend.protocol.slimevr.decode_packet``), then fed to an ``Ingest`` whose live pipeline
makes a pose of each (codec, feed, pipeline, skeleton). Prints a table of microseconds per
bundle. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from backend.ingest import Ingest
from backend.ingest.slimevr_feed import address_key
from backend.live.pipeline import LivePipeline, warm_up
from backend.live.poses import PoseHub
from backend.protocol import slimevr as sv
from fusion.math import quaternion as qt

SEGMENTS = ("pelvis", "chest", "head", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
MAC = bytes([1, 2, 3, 4, 5, 6])


def bundles(n: int, trackers: int) -> list[bytes]:
    """``n`` bundles of ``trackers`` rotations (turning about z) and accelerations."""
    out = []
    for k in range(n):
        pk = []
        for s in range(trackers):
            q = qt.from_axis_angle([0, 0, 1], 0.01 * k + s)
            pk += [sv.Rotation(s, tuple(float(v) for v in q)), sv.Acceleration(s, (0.1, 0.0, 0.2))]
        out.append(sv.encode_packet(sv.Bundle(tuple(pk)), k + 1))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundles", type=int, default=3000)
    ap.add_argument("--trackers", type=int, default=len(SEGMENTS), choices=range(1, len(SEGMENTS) + 1))
    args = ap.parse_args()
    warm_up()
    data = bundles(args.bundles, args.trackers)
    t0 = time.perf_counter()
    for b in data:
        sv.decode_packet(b)
    decode_us = (time.perf_counter() - t0) / len(data) * 1e6

    ingest = Ingest()
    for s in range(args.trackers):
        ingest.slimevr.assign(sv.mac_text(MAC), s, SEGMENTS[s])
    pipe = LivePipeline(PoseHub(), ingest.configs)
    ingest.add_sample_listener(pipe.on_samples)
    key = address_key("10.0.0.2", 4000)
    ingest.slimevr.feed(sv.encode_packet(sv.Handshake(mac=MAC), 0), 1000.0, key)
    t0 = time.perf_counter()
    for k, b in enumerate(data):
        ingest.slimevr.feed(b, 1000.0 + 0.01 * (k + 1), key)
    live_us = (time.perf_counter() - t0) / len(data) * 1e6
    share = live_us * 100 / 1e6 * 100  # % of one core at 100 bundles/s

    print(
        "| trackers | bundle bytes | decode, us | decode + feed + pipeline + pose, us | one core at 100 Hz | poses |"
    )
    print("|---|---|---|---|---|---|")
    print(
        f"| {args.trackers} | {len(data[0])} | {decode_us:.0f} | {live_us:.0f} | {share:.0f} % | {pipe.poses} |"
    )
    finite = np.isfinite(pipe.q_world_sensor()["pelvis"]).all()
    print(f"pelvis orientation finite: {finite}; bad packets: {dict(ingest.stats.bad)}")


if __name__ == "__main__":
    main()
