"""Orientation methods on the virtual suit: error against the suit's truth.

    python benchmarks/virtual_suit_orientation.py [--hands] [--still 3] [--loops 2] [--seed 2]

A cross-check that the suit's signals and the fusion code share their conventions (ENU world,
FLU segments, wxyz, specific force, gyro integration), and a baseline for accuracy under loss.
Error: the total rotation angle between estimate and true ``q_world_sensor`` (deg).
"""

from __future__ import annotations

import argparse

import numpy as np

from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.math import quaternion as quat
from fusion.orientation import METHODS, estimate_orientation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hands", action="store_true")
    ap.add_argument("--still", type=float, default=3.0)
    ap.add_argument("--loops", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2)
    a = ap.parse_args()
    suit = VirtualSuit.from_bvh(
        params=SuitParams(loop=True, seed=a.seed, record_truth=True, still_s=a.still, hands=a.hands)
    )
    suit.generate(a.loops * suit.motion.n_samples)
    tr = suit.truth()
    print(
        f"virtual suit, {suit.n_nodes} nodes, 100 Hz, {len(tr['t']) / 100:.1f} s ({a.loops} loops, "
        f"{a.still:.0f} s still N-pose each), seed {a.seed}"
    )
    print(f"{'method':>8} {'median':>7} {'p95':>7} {'body median':>12} {'after 1 s still':>16}")
    for m in METHODS:
        q = estimate_orientation(tr["gyr"], tr["acc"], tr["mag"], rate_hz=100, method=m)
        err = np.degrees(quat.angle_between(q, tr["q_world_sensor"]))
        print(
            f"{m:>8} {np.median(err):>7.2f} {np.percentile(err, 95):>7.2f} {np.median(err[:, :15]):>12.2f} "
            f"{np.median(err[100]):>16.2f}"
        )


if __name__ == "__main__":
    main()
