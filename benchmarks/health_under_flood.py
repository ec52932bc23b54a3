"""How fast ``/api/health`` answers right after a connection flood, on a real ``imucap serve --demo``.

The flood is the one of ``tests/backend/test_connection_floods.py``: 2,000 half-sent HTTP
requests (headers never finished) and 100 WebSocket handshakes to ``/api/live`` whose clients
never read, all from 127.0.0.1, sent as fast as this process can. Right after the last handshake
one ``/api/health`` is timed (the "first"), then ``--later`` more, 50 ms apart. The flood's
sockets are then closed and the server is given time to let go of them before the next run.

    python benchmarks/health_under_flood.py --runs 5

prints one line a run and the median and max over the runs, with the machine's load average.
Settings as in the flood test (request timeout 3 s, send timeout 2 s, 1,500 connections at most),
changed with ``--max-connections`` and friends. Timings are printed, never asserted.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from local_server import LocalServer, start_server  # noqa: E402

from backend.testing.connection_flood import open_flood  # noqa: E402
from backend.testing.viewer_helpers import free_port  # noqa: E402


def health_s(base: str) -> float:
    """Seconds for one ``GET /api/health`` (a new connection, as a probe makes it)."""
    t0 = time.perf_counter()
    with urllib.request.urlopen(base + "/api/health", timeout=30) as r:
        r.read()
    return time.perf_counter() - t0


def wait_quiet(srv: LocalServer, timeout_s: float = 60.0) -> int:
    """Wait until the server holds at most a few connections; returns how many it holds."""
    t_end = time.monotonic() + timeout_s
    n = -1
    while time.monotonic() < t_end:
        n = srv.get("/api/health")["connections"]["open"]
        if n <= 2:
            break
        time.sleep(0.5)
    return n


def one_run(srv: LocalServer, port: int, args) -> tuple[float, float, list[float]]:
    """(seconds to send the flood, first /api/health s, later /api/health s)."""
    t0 = time.perf_counter()
    half, ws = [], []
    open_flood(port, args.half_sent, args.ws_clients, half, ws)
    socks = half + ws
    sent_s = time.perf_counter() - t0
    try:
        first = health_s(srv.base)
        later = []
        for _ in range(args.later):
            time.sleep(0.05)
            later.append(health_s(srv.base))
    finally:
        for s in socks:
            s.close()
    return sent_s, first, later


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--later", type=int, default=20, help="requests timed after the first")
    p.add_argument("--half-sent", type=int, default=2000)
    p.add_argument("--ws-clients", type=int, default=100)
    p.add_argument("--max-connections", type=int, default=1500)
    p.add_argument("--header-timeout", type=float, default=3.0)
    p.add_argument("--send-timeout", type=float, default=2.0)
    p.add_argument("--settle", type=float, default=8.0, help="s to wait between runs")
    p.add_argument("--port", type=int, help="flood a server already listening on 127.0.0.1:PORT")
    args = p.parse_args()
    if args.port:  # e.g. one started under a profiler
        srv = LocalServer(None, f"http://127.0.0.1:{args.port}", 0, Path("."))
        for i in range(args.runs):
            sent_s, first, later = one_run(srv, args.port, args)
            print(f"run {i + 1}: flood sent in {sent_s:.2f} s; first /api/health {1e3 * first:.0f} ms")
            time.sleep(args.settle)
        return 0

    os.environ["IMUCAP_HTTP_HEADER_TIMEOUT_S"] = str(args.header_timeout)
    os.environ["IMUCAP_WS_SEND_TIMEOUT_S"] = str(args.send_timeout)
    os.environ["IMUCAP_MAX_CONNECTIONS"] = str(args.max_connections)
    extra = ["--demo", "--no-view", "--slimevr-port", str(free_port(socket.SOCK_DGRAM))]
    srv = start_server(extra, "imucap-flood-")
    port = int(srv.base.rsplit(":", 1)[1])
    try:
        t_end = time.monotonic() + 120
        while True:
            try:
                if srv.get("/api/health")["pipeline"]["poses"] > 50:
                    break
            except OSError:
                pass
            if time.monotonic() > t_end or srv.proc.poll() is not None:
                print("server did not start", file=sys.stderr)
                return 1
            time.sleep(0.3)
        base = [health_s(srv.base) for _ in range(10)]
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"/api/health before any flood: median {1e3 * statistics.median(base):.1f} ms")
        print(
            f"flood: {args.half_sent} half-sent requests + {args.ws_clients} WebSocket handshakes, "
            f"max connections {args.max_connections}"
        )
        firsts, laters = [], []
        for i in range(args.runs):
            sent_s, first, later = one_run(srv, port, args)
            firsts.append(first)
            laters += later
            print(
                f"run {i + 1}: flood sent in {sent_s:.2f} s; first /api/health {1e3 * first:.0f} ms; "
                f"later median {1e3 * statistics.median(later):.1f} ms, max {1e3 * max(later):.1f} ms",
                flush=True,
            )
            time.sleep(args.settle)
            wait_quiet(srv)
        c = srv.get("/api/health")["connections"]
        print(
            f"first /api/health after the flood over {args.runs} runs: median "
            f"{1e3 * statistics.median(firsts):.0f} ms, max {1e3 * max(firsts):.0f} ms; "
            f"later ones: median {1e3 * statistics.median(laters):.1f} ms, max {1e3 * max(laters):.1f} ms"
        )
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print("connections:", c)
    finally:
        srv.proc.terminate()
        srv.proc.wait(20)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
