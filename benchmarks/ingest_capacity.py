"""Ingest capacity on loopback, decode included: senders in other processes, the ingest
(UdpSource + Ingest on an asyncio loop, uvloop if installed) here. Prints a table.

    python benchmarks/ingest_capacity.py                 # the issue's scenarios
    python benchmarks/ingest_capacity.py --suits 5 --nodes 50 --rate 200 --seconds 10

Each suit is one gateway sending one datagram per tick with one sample per node, paced in real
time. Loss = samples sent - samples delivered. CPU = process time of the ingest process (user +
system) over wall time, in % of one core.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import time

import numpy as np

from backend.ingest import Ingest, UdpSource
from backend.protocol.layout import SAMPLE_DTYPE, NodeConfig
from backend.protocol.udp_codec import encode_hello, encode_samples


def _sender(port: int, suits: int, nodes: int, rate: int, seconds: float, shared_start, ready) -> None:
    """Build every datagram first, signal ``ready``, wait for the start time, then pace."""
    import socket

    rng = np.random.default_rng(0)
    n_ticks = int(seconds * rate)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    grams = []  # per tick, one datagram per suit
    base = np.zeros(nodes, SAMPLE_DTYPE)
    base["node"] = np.arange(nodes)
    base["status"] = 1
    for k in range(n_ticks):
        row = []
        for g in range(suits):
            s = base.copy()
            s["counter"] = k & 0xFFFF
            s["acc"] = rng.integers(-4000, 4000, (nodes, 3))
            row.append(encode_samples(g + 1, k + 1, k * 1_000_000 // rate, s))
        grams.append(row)
    hellos = [
        encode_hello(g + 1, 0, 0, [NodeConfig(n, None, rate) for n in range(nodes)]) for g in range(suits)
    ]
    ready.set()
    while shared_start.value == 0.0:
        time.sleep(0.005)
    while time.time() < shared_start.value:
        time.sleep(0.001)
    for h in hellos:
        sock.sendto(h, ("127.0.0.1", port))
    t0 = time.monotonic()
    for k, row in enumerate(grams):
        wait = t0 + k / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        for d in row:
            sock.sendto(d, ("127.0.0.1", port))


async def _receive(suits, nodes, rate, seconds):
    ingest = Ingest()
    delivered = [0]
    ingest.add_sample_listener(lambda b: delivered.__setitem__(0, delivered[0] + len(b)))
    src = UdpSource(ingest, "127.0.0.1", 0)
    await src.start()
    port = src.address[1]
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    shared_start = ctx.Value("d", 0.0)
    proc = ctx.Process(target=_sender, args=(port, suits, nodes, rate, seconds, shared_start, ready))
    proc.start()
    while not ready.is_set():
        await asyncio.sleep(0.05)
    start_at = time.time() + 0.3
    shared_start.value = start_at
    await asyncio.sleep(max(0.0, start_at - time.time()))
    c0, w0 = time.process_time(), time.monotonic()
    await asyncio.sleep(seconds + 0.3)
    c1, w1 = time.process_time(), time.monotonic()
    proc.join(10)
    await src.stop()
    sent = suits * nodes * int(seconds * rate)
    return {
        "suits": suits,
        "nodes": nodes,
        "rate": rate,
        "sent": sent,
        "delivered": delivered[0],
        "lost": sent - delivered[0],
        "bad": ingest.stats.bad_total,
        "samples_per_s": sent / seconds,
        "cpu_pct": 100 * (c1 - c0) / (w1 - w0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suits", type=int)
    ap.add_argument("--nodes", type=int)
    ap.add_argument("--rate", type=int)
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    scenarios = [(a.suits, a.nodes, a.rate)] if a.suits else [(1, 40, 100), (3, 40, 100), (5, 50, 200)]
    try:
        import uvloop

        loop_name = "uvloop"
        runner = uvloop.run
    except ImportError:
        loop_name = "asyncio"
        runner = asyncio.run
    print(f"ingest capacity, loopback, {loop_name}, {a.seconds:.0f} s per scenario, {os.cpu_count()} cores")
    print(
        f"{'suits':>5} {'nodes':>5} {'Hz':>5} {'samples/s':>10} {'sent':>9} {'delivered':>9} {'lost':>6} {'bad':>4} {'CPU %':>6} {'CPU %/suit':>10}"
    )
    for suits, nodes, rate in scenarios:
        r = runner(_receive(suits, nodes, rate, a.seconds))
        print(
            f"{suits:>5} {nodes:>5} {rate:>5} {r['samples_per_s']:>10.0f} {r['sent']:>9} {r['delivered']:>9} "
            f"{r['lost']:>6} {r['bad']:>4} {r['cpu_pct']:>6.1f} {r['cpu_pct'] / suits:>10.1f}"
        )


if __name__ == "__main__":
    main()
