"""Orientation error under datagram loss, with and without retransmission (``docs/reliability.md``).

    .venv/bin/python benchmarks/fault_fusion.py [--seeds 3] [--seconds 20]

20 s of the shipped CMU walk (15 nodes, 100 Hz) from the virtual suit, through the fault relay
(loss in both directions) into the ingest on loopback, fused by streaming
``OrientationFilter(15, "imucap")``; RMS total error against the suit's truth after a 5 s
warm-up (``backend/testing/relay_harness.py``). Each loss setting runs with the server's NACKs
on (the default) and off, with the same relay seeds, in one run.
"""

from __future__ import annotations

import argparse

import numpy as np

from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.fault_relay import FaultParams
from backend.testing.relay_harness import (
    LONG_JITTER_BUFFER,
    demo_suit_motion,
    fuse_delivered,
    orientation_rmse_deg,
    run_through_relay,
)

SETTINGS = [(0.0, 1.0), (0.1, 1.0), (0.1, 3.0), (0.3, 3.0)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--speed", type=float, default=10.0, help="suit speed-up over real time")
    args = ap.parse_args()
    motion = demo_suit_motion()

    def one(loss, burst, seed, nack):
        suit = VirtualSuit(
            motion, SuitParams(rate_hz=100, loop=True, jitter_s=0.0, seed=3, record_truth=True)
        )
        run = run_through_relay(
            suit,
            FaultParams(loss=loss, burst=burst, spare_first=1, seed=seed),
            duration_s=args.seconds,
            speed=args.speed,
            ingest_params=LONG_JITTER_BUFFER,
            nack=nack,
        )
        per_node = run.per_node(suit.n_nodes)
        err = orientation_rmse_deg(fuse_delivered(per_node, suit.n_nodes, 100.0), per_node, suit)["total"]
        nodes = run.ingest.stats.nodes.values()
        sample_loss = sum(s.lost for s in nodes) / max(1, sum(s.lost + s.received for s in nodes))
        return err, run.relay.counts.lost / max(1, run.relay.counts.received), sample_loss

    base = one(0.0, 1.0, 0, True)[0]
    print(f"lossless RMS total {base:.2f} deg; {args.seeds} relay seeds per row\n")
    print("| datagram loss | burst | NACK | network loss | samples lost | RMS total (deg) | vs lossless |")
    print("|---|---|---|---|---|---|---|")
    for loss, burst in SETTINGS[1:]:
        for nack in (True, False):
            r = np.array([one(loss, burst, 4 + k, nack) for k in range(args.seeds)])
            err = r[:, 0]
            print(
                f"| {100 * loss:.0f} % | {burst:g} | {'on' if nack else 'off'} | {100 * r[:, 1].mean():.1f} % "
                f"| {100 * r[:, 2].mean():.1f} % | {err.mean():.2f} ({err.min():.2f}-{err.max():.2f}) "
                f"| {err.mean() / base:.2f}x (worst {err.max() / base:.2f}x) |"
            )


if __name__ == "__main__":
    main()
