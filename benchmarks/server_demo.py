"""The server with the demo suit: pose latency and recording completeness, measured.

Starts ``imucap serve --demo`` on free loopback ports, connects one WebSocket client, records
``--seconds`` (default 20), and reports

- pose latency from packet arrival to the pose being published (server side, ``/api/health``),
  and to a WebSocket client receiving it (same host clock), median / p99 / max;
- recording completeness: per node, the distinct sample counters in the raw file over the
  counter span (100 % = nothing lost between the suit and the disk).

    .venv/bin/python benchmarks/server_demo.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

import numpy as np
from local_server import start_server
from server_measure import completeness


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--no-view", action="store_true", help="run the server without the 3D view")
    args = ap.parse_args()
    from websockets.sync.client import connect

    srv = start_server(["--demo", *(["--no-view"] if args.no_view else [])], prefix="imucap-bench-")
    tmp, proc, get, post = srv.tmp, srv.proc, srv.get, srv.post
    port = int(srv.base.rsplit(":", 1)[1])

    try:
        for _ in range(300):
            try:
                if get("/api/health")["pipeline"]["poses"] > 100:
                    break
            except OSError:
                pass
            time.sleep(0.3)
        ws_lat = []
        stop = threading.Event()

        def client():
            with connect(f"ws://127.0.0.1:{port}/api/live?rate=240&source=live", max_size=2**22) as ws:
                while not stop.is_set():
                    try:
                        m = json.loads(ws.recv(timeout=0.5))
                    except TimeoutError:
                        continue
                    if m["type"] == "pose":
                        ws_lat.append(time.time() - m["recv_time"])

        th = threading.Thread(target=client, daemon=True)
        th.start()
        time.sleep(1.0)
        sid = post("/api/sessions", {"kind": "recording", "name": "benchmark"})["id"]
        time.sleep(args.seconds)
        meta = post(f"/api/sessions/{sid}/stop")
        health = get("/api/health")
        stop.set()
        th.join(5)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(20)

    nodes = completeness(tmp / "sessions" / sid / "raw.imucraw")  # one gateway: the demo suit
    comp = [got / span for got, span in nodes.values()]
    lat = health["pipeline"]["latency"]
    w = np.asarray(ws_lat[len(ws_lat) // 10 :]) * 1e3
    print(f"3D view: {'off' if args.no_view else health['view']}")
    print(f"recording: {meta['duration_s']:.2f} s, {meta['packets']} packets, {len(nodes)} nodes")
    print(
        f"recording completeness: min {100 * min(comp):.3f} %, mean {100 * np.mean(comp):.3f} % "
        f"(distinct counters / counter span per node)"
    )
    print(
        f"pose latency, arrival -> published (last {min(lat['count'], 2000)} poses): median {lat['median_ms']:.2f} ms, "
        f"p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms"
    )
    print(
        f"pose processing per datagram (15 nodes): median {health['pipeline']['process']['median_ms']:.2f} ms, "
        f"p99 {health['pipeline']['process']['p99_ms']:.2f} ms"
    )
    print(
        f"pose latency, arrival -> WebSocket client ({len(w)} poses at <= 240 Hz): median {np.median(w):.2f} ms, "
        f"p99 {np.percentile(w, 99):.2f} ms"
    )
    print(
        f"ingest: {health['ingest']['samples']} samples, lost {health['ingest']['lost']}, "
        f"bad packets {health['ingest']['bad_packets']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
