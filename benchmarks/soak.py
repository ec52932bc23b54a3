"""Soak: the server under three full suits, WebSocket clients and a recording (issue 8, item 5).

Starts ``imucap serve`` (no demo) on free loopback ports, sends three virtual suits (gateway
ids 1-3, ``--nodes`` per suit: the body and hands, 45 nodes with ``--hands``; 100 Hz, real
time) to its UDP port, connects ``--clients`` WebSocket clients to ``/api/live``, records for
``--seconds`` (default 600; CI: 60), and reports

- ingest loss (counter gaps) and bad packets, from ``/api/health``;
- pose latency from packet arrival to publication (server side) and to a WebSocket client;
- the server's CPU (user+system over wall time) and memory growth (RSS, first 10 % of the run
  against the end);
- the recording's completeness: per (gateway, node), distinct counters in the raw file over
  the counter span.

    PYTHONPATH=. python benchmarks/soak.py [--seconds 600] [--clients 3] [--view]

Loopback only. Nothing is asserted; ``--max-p99-ms``/``--max-growth`` give an exit status 1 when
a target is missed (a CI job can run ``--seconds 60``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from local_server import start_server  # noqa: E402


def proc_usage(pid: int) -> tuple[float, float]:
    """(CPU seconds user+system, RSS MB) of a process, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    with open(f"/proc/{pid}/status") as f:
        rss = next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024
    return cpu, rss


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--suits", type=int, default=3)
    ap.add_argument("--no-hands", action="store_true", help="15 body nodes per suit instead of 45")
    ap.add_argument("--clients", type=int, default=3, help="WebSocket clients on /api/live")
    ap.add_argument("--view", action="store_true", help="run the server's 3D view too")
    ap.add_argument("--max-p99-ms", type=float, default=None)
    ap.add_argument("--max-growth", type=float, default=None, help="largest RSS growth, fraction")
    args = ap.parse_args()
    from websockets.sync.client import connect

    from backend.ingest.hub import Ingest
    from backend.ingest.replay_source import replay_into
    from backend.virtual_suit import SuitParams, VirtualSuit

    srv = start_server([] if args.view else ["--no-view"], prefix="imucap-soak-")
    tmp, proc, udp, get, post = srv.tmp, srv.proc, srv.udp_port, srv.get, srv.post
    port = int(srv.base.rsplit(":", 1)[1])

    runners = []
    ws_lat: list[list[float]] = [[] for _ in range(args.clients)]
    stop = threading.Event()
    try:
        for _ in range(300):
            try:
                get("/api/health")
                break
            except OSError:
                time.sleep(0.3)
        suits = [VirtualSuit.from_bvh(params=SuitParams(rate_hz=100, hands=not args.no_hands, loop=True,
                                                        gateway_id=g + 1, seed=g + 1))
                 for g in range(args.suits)]
        for s in suits:
            runners.append(s.start_udp("127.0.0.1", udp))
        n_nodes = sum(s.n_nodes for s in suits)

        def client(i):
            with connect(f"ws://127.0.0.1:{port}/api/live?rate=60&source=live", max_size=2**23) as ws:
                while not stop.is_set():
                    try:
                        m = json.loads(ws.recv(timeout=0.5))
                    except TimeoutError:
                        continue
                    if m.get("type") == "pose":
                        ws_lat[i].append(time.time() - m["recv_time"])

        threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(args.clients)]
        for th in threads:
            th.start()
        time.sleep(3.0)  # hellos, slots, first poses
        sid = post("/api/sessions", {"kind": "recording", "name": "soak"})["id"]
        t0 = time.monotonic()
        cpu0, rss0 = proc_usage(proc.pid)
        rss_early = None
        while time.monotonic() - t0 < args.seconds:
            time.sleep(min(1.0, args.seconds - (time.monotonic() - t0)))
            if rss_early is None and time.monotonic() - t0 >= 0.1 * args.seconds:
                rss_early = proc_usage(proc.pid)[1]
        wall = time.monotonic() - t0
        cpu1, rss1 = proc_usage(proc.pid)
        meta = post(f"/api/sessions/{sid}/stop")
        health = get("/api/health")
        stop.set()
        for th in threads:
            th.join(5)
    finally:
        for r in runners:
            r.stop()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()

    ing = Ingest()
    got: dict = {}

    def on(b):
        for n, c in zip(b.node.tolist(), b.counter.tolist()):
            got.setdefault((b.gateway_id, n), set()).add(c)

    ing.add_sample_listener(on)
    replay_into(ing, tmp / "sessions" / sid / "raw.imucraw")
    comp = [len(c) / (max(c) - min(c) + 1) for c in got.values()]
    lat = health["pipeline"]["latency"]
    ingest = health["ingest"]
    w = np.concatenate([np.asarray(v[len(v) // 10:]) for v in ws_lat if v] or [np.zeros(0)]) * 1e3
    growth = (rss1 - rss_early) / rss_early if rss_early else float("nan")
    print(f"soak: {args.suits} suits x {n_nodes // args.suits} nodes x 100 Hz, {args.clients} WebSocket clients, "
          f"3D view {'on' if args.view else 'off'}, recording {meta.get('duration_s', float('nan')):.1f} s "
          f"(measured over {wall:.1f} s)")
    print(f"ingest: {ingest['samples']} samples, lost {ingest['lost']} "
          f"({100 * ingest['lost'] / max(1, ingest['samples'] + ingest['lost']):.4f} %), "
          f"bad packets {ingest['bad_packets']}, datagrams lost {ingest['datagrams_lost']}")
    print(f"pose latency, arrival -> published: median {lat['median_ms']} ms, p99 {lat['p99_ms']} ms, "
          f"max {lat['max_ms']} ms")
    if len(w):
        print(f"pose latency, arrival -> WebSocket clients ({len(w)} poses): median {np.median(w):.2f} ms, "
              f"p99 {np.percentile(w, 99):.2f} ms")
    print(f"server CPU {100 * (cpu1 - cpu0) / wall:.0f} % of one core; RSS {rss0:.0f} MB at start, "
          f"{rss_early or float('nan'):.0f} MB at 10 %, {rss1:.0f} MB at the end (growth {100 * growth:.1f} %)")
    print(f"recording: {len(got)} nodes, completeness min {100 * min(comp):.3f} %, "
          f"mean {100 * np.mean(comp):.3f} %")
    ok = True
    if args.max_p99_ms is not None and (lat["p99_ms"] or 1e9) > args.max_p99_ms:
        ok = False
    if args.max_growth is not None and not growth <= args.max_growth:
        ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
