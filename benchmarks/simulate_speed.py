"""Virtual suit speed: how much faster than real time the suit makes its packets.

    python benchmarks/simulate_speed.py [--seconds 60]

Per configuration: the one-off build (BVH -> truth signals for every node, fusion.simulation.motion_imu),
then packet generation (sensor errors, quantisation, batching, encoding) for ``--seconds`` of
looping motion, without pacing. Real-time factor = simulated seconds / wall seconds.
"""

from __future__ import annotations

import argparse
import time

from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    a = ap.parse_args()
    print(f"virtual suit speed, motion {DEMO_MOTION.name}, {a.seconds:.0f} s simulated per row")
    print(
        f"{'nodes':>5} {'hands':>5} {'Hz':>4} {'transport':>9} {'build s':>8} {'packets':>8} {'gen s':>7} {'x real time':>11}"
    )
    for hands, rate, transport, fd in [
        (False, 100, "udp", False),
        (True, 100, "udp", False),
        (True, 200, "udp", False),
        (True, 100, "can", True),
        (True, 100, "can", False),
    ]:
        t0 = time.perf_counter()
        suit = VirtualSuit.from_bvh(
            DEMO_MOTION, SuitParams(rate_hz=rate, hands=hands, loop=True, seed=1, jitter_s=0.002)
        )
        t1 = time.perf_counter()
        n = sum(1 for _ in suit.packets(transport, fd=fd, duration_s=a.seconds))
        t2 = time.perf_counter()
        name = f"{transport}{' FD' if fd else ''}"
        print(
            f"{suit.n_nodes:>5} {str(hands):>5} {rate:>4} {name:>9} {t1 - t0:>8.2f} {n:>8} {t2 - t1:>7.2f} "
            f"{a.seconds / (t2 - t1):>11.1f}"
        )


if __name__ == "__main__":
    main()
