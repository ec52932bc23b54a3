"""Loss that the virtual suit's simulated WiFi jitter alone causes at the ingest's jitter buffer.

Replays the soak's suits (``backend.testing.suit_load.build_suit``: same layout and seeds,
gateway ids 1..) offline into an :class:`~backend.ingest.hub.Ingest`, each datagram arriving
exactly at its send time (a perfect link: no sockets, no scheduling), and prints per suit the
samples lost, how many of them arrived late (after the jitter buffer had given up waiting for
them), and the datagrams lost and reordered. What it prints is what a soak run with the same
``--jitter-ms`` loses without any fault of the transport or the server (a real run may lose a
little less: the server's flush timer fires a bit after the buffer's length).

    python benchmarks/jitter_buffer_loss.py [--seconds 600] [--jitter-ms 2] [--nodes 40]
"""

from __future__ import annotations

import argparse
import sys
import time

from backend.testing.suit_load import build_suit


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--suits", type=int, default=3)
    ap.add_argument("--nodes", type=int, default=40)
    ap.add_argument("--jitter-ms", type=float, default=2.0, help="mean simulated WiFi delay, ms (default 2)")
    args = ap.parse_args()
    from backend.ingest.hub import Ingest

    t_start = time.monotonic()
    base = 1e9  # receive clock, s
    totals = [0, 0, 0, 0, 0]
    print(
        f"{args.suits} suits x {args.nodes} nodes x 100 Hz for {args.seconds:g} s, jitter {args.jitter_ms:g} ms "
        "(mean, exponential), arrival = send time"
    )
    print(
        f"{'suit':>4} {'datagrams':>10} {'samples lost':>13} {'of them late':>13} {'datagrams lost':>15} "
        f"{'reordered':>10}"
    )
    for g in range(1, args.suits + 1):
        ing = Ingest()
        sent = 0
        for pkt in build_suit(g, args.nodes, args.jitter_ms / 1e3).packets(duration_s=args.seconds):
            now = base + pkt.send_time
            ing.flush(now)  # what the server's timer does when a held datagram is due
            ing.feed_datagram(pkt.payload, now)
            sent += 1
        ing.flush(base + args.seconds + 1.0, force=True)
        snap = ing.stats.snapshot()
        row = [
            sent,
            snap["lost"],
            sum(n["late"] for n in snap["nodes"]),
            snap["datagrams_lost"],
            snap["datagrams_reordered"],
        ]
        totals = [a + b for a, b in zip(totals, row)]
        print(f"{g:>4} {row[0]:>10,} {row[1]:>13,} {row[2]:>13,} {row[3]:>15,} {row[4]:>10,}")
    print(
        f"{'all':>4} {totals[0]:>10,} {totals[1]:>13,} {totals[2]:>13,} {totals[3]:>15,} {totals[4]:>10,}"
        f"   ({time.monotonic() - t_start:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
