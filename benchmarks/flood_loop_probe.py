"""Where the server's event loop spends a connection flood: a probe of ``imucap serve --demo``.

Starts ``imucap serve --demo --no-view`` in a subprocess with its event loop instrumented (the
wall and CPU time of named callbacks and of every task step, the loop thread's time between
ticks of a 1-ms timer, the garbage collector, and for each ``/api/health``: when it was
accepted, when its connection was made, when its request head came and when its response was
complete), sends the flood of ``benchmarks/health_under_flood.py`` ``--runs`` times and prints,
per flood, how long the first ``/api/health`` waited in each phase and what the loop did
meanwhile (CPU by kind of work):

    python benchmarks/flood_loop_probe.py --runs 5

The instrumentation itself costs a few microseconds a callback; the figures are for finding
where the time goes, not for the target (``health_under_flood.py`` is). Timings are printed,
never asserted.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: kinds of loop work, by the start of a record's name
KINDS = (
    ("ingest", "ingest"),
    ("guard.upgrade", "ws handshakes"),
    ("task:ConnectionGuard.ws_protocol", "ws tasks"),
    ("accept", "connections"),
    ("pending.", "connections"),
    ("task:RequestResponseCycle", "http"),
    ("http.", "http"),
    ("gc", "gc"),
)


def serve_probed(argv: list[str], out: str) -> int:
    """Run ``imucap`` with ``argv``, the loop instrumented; the records go to ``out`` at exit."""
    import asyncio
    import atexit
    import collections.abc
    import gc

    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

    import backend.commands.serve as serve
    from backend.ingest.hub import Ingest
    from backend.server import connections, listener

    pc, tt = time.perf_counter, time.thread_time
    off = time.time() - pc()
    rec: list = []  # (start s wall clock, wall s, CPU s, name, nesting depth)
    health: list = []
    depth = [0]

    def timed(name, fn, *a, **kw):
        t0, c0 = pc(), tt()
        depth[0] += 1
        try:
            return fn(*a, **kw)
        finally:
            depth[0] -= 1
            rec.append((t0 + off, pc() - t0, tt() - c0, name, depth[0]))

    def wrap(cls, meth, name):
        f = getattr(cls, meth)
        setattr(cls, meth, lambda *a, **kw: timed(name, f, *a, **kw))

    class TimedCoroutine(collections.abc.Coroutine):
        """A task's coroutine whose every step is timed under the coroutine's name."""

        def __init__(self, coro):
            self.coro, self.name = coro, "task:" + getattr(coro, "__qualname__", type(coro).__name__)

        def send(self, value):
            return timed(self.name, self.coro.send, value)

        def throw(self, *a):
            return timed(self.name, self.coro.throw, *a)

        def close(self):
            return self.coro.close()

        def __await__(self):
            return self.coro.__await__()

    wrap(Ingest, "feed_datagram", "ingest.feed_datagram")
    wrap(connections.ConnectionGuard, "upgrade_next", "guard.upgrade_next")
    wrap(connections.PendingRequest, "data_received", "pending.data_received")
    wrap(HttpToolsProtocol, "data_received", "http.data_received")
    accepted_at: dict[int, float] = {}
    connect = listener.QueueDrain.connect

    def timed_connect(self, conn):
        accepted_at[conn.fileno()] = pc() + off
        timed("accept.connect", connect, self, conn)

    listener.QueueDrain.connect = timed_connect
    made = connections.PendingRequest.connection_made

    def timed_made(self, transport):
        s = transport.get_extra_info("socket")
        self.probe_times = {"accept": accepted_at.pop(s.fileno(), None) if s else None, "made": pc() + off}
        timed("pending.connection_made", made, self, transport)

    connections.PendingRequest.connection_made = timed_made
    hand_over = connections.PendingRequest.hand_over

    def timed_hand_over(self):
        head = bytes(self.head)
        times, transport = self.probe_times, self.transport
        timed("pending.hand_over", hand_over, self)
        if head.startswith(b"GET /api/health ") and b"upgrade:" not in head.lower():
            transport.get_protocol().probe_times = {**times, "head": pc() + off}

    connections.PendingRequest.hand_over = timed_hand_over
    response_complete = HttpToolsProtocol.on_response_complete

    def timed_response_complete(self):
        response_complete(self)
        times = getattr(self, "probe_times", None)
        if times is not None:
            health.append({**times, "done": pc() + off})
            self.probe_times = None

    HttpToolsProtocol.on_response_complete = timed_response_complete
    gc_start = [0.0]

    def on_gc(phase, info):
        if phase == "start":
            gc_start[0] = pc()
        else:
            rec.append((gc_start[0] + off, pc() - gc_start[0], 0.0, f"gc{info['generation']}", depth[0]))

    gc.callbacks.append(on_gc)
    started = serve.freeze_startup_objects

    def probed_start():
        started()
        loop = asyncio.get_running_loop()
        loop.set_task_factory(lambda lp, coro, **kw: asyncio.Task(TimedCoroutine(coro), loop=lp, **kw))
        last = [pc(), tt()]

        def tick():
            now, cpu = pc(), tt()
            rec.append((last[0] + off, now - last[0], cpu - last[1], "tick", -1))
            last[0], last[1] = now, cpu
            loop.call_later(0.001, tick)

        loop.call_later(0.001, tick)

    serve.freeze_startup_objects = probed_start

    def dump():
        with open(out, "w") as f:
            json.dump({"rec": rec, "health": health}, f)

    atexit.register(dump)
    from backend.cli import main

    return main(argv)


def kind(name: str) -> str:
    return next((k for prefix, k in KINDS if name.startswith(prefix)), "other")


def summarise(data: dict, floods: list[dict]) -> None:
    rec = sorted(data["rec"], key=lambda r: r[0])
    for i, e in enumerate(floods):
        h = min(data["health"], key=lambda h: abs(h["done"] - e["health_done"]))
        print(
            f"flood {i + 1}: sent in {1e3 * (e['sent'] - e['start']):.0f} ms; first /api/health "
            f"{1e3 * (e['health_done'] - e['sent']):.0f} ms: accepted +{1e3 * (h['accept'] - e['sent']):.1f}, "
            f"connection made +{1e3 * (h['made'] - h['accept']):.1f}, head +{1e3 * (h['head'] - h['made']):.1f}, "
            f"answered +{1e3 * (h['done'] - h['head']):.1f} ms"
        )
        for label, a, b in (
            ("the flood sent", e["start"], e["sent"]),
            ("sent -> answered", e["sent"], h["done"]),
        ):
            cpu = collections.Counter()
            for t, _wall, c, name, depth in rec:
                if a <= t <= b and depth == 0 and name != "tick":
                    cpu[kind(name)] += c
            ticks = [r for r in rec if a <= r[0] <= b and r[3] == "tick"]
            print(
                f"  {label:17s} {1e3 * (b - a):6.1f} ms; loop thread CPU "
                f"{1e3 * sum(r[2] for r in ticks):5.1f} ms; by kind (CPU ms): "
                + ", ".join(f"{k} {1e3 * v:.1f}" for k, v in cpu.most_common())
            )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--half-sent", type=int, default=2000)
    p.add_argument("--ws-clients", type=int, default=100)
    p.add_argument("--serve-probed", metavar="OUT", help=argparse.SUPPRESS)  # the server's side
    args, rest = p.parse_known_args()
    if args.serve_probed:
        return serve_probed(rest, args.serve_probed)

    from backend.testing.connection_flood import open_flood
    from backend.testing.viewer_helpers import free_port

    tmp = Path(tempfile.mkdtemp(prefix="imucap-probe-"))
    out = tmp / "loop.json"
    port, udp, slimevr = free_port(), free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "IMUCAP_HTTP_HEADER_TIMEOUT_S": "3",
        "IMUCAP_WS_SEND_TIMEOUT_S": "2",
        "IMUCAP_MAX_CONNECTIONS": "1500",
    }
    cmd = [sys.executable, __file__, "--serve-probed", str(out), "serve", "--port", str(port)]
    cmd += ["--udp-port", str(udp), "--slimevr-port", str(slimevr), "--sessions", str(tmp / "sessions")]
    proc = subprocess.Popen([*cmd, "--log-level", "warning", "--demo", "--no-view"], env=env, cwd=ROOT)
    base = f"http://127.0.0.1:{port}"

    def get(path):
        with urllib.request.urlopen(base + path, timeout=30) as r:
            return json.loads(r.read())

    floods = []
    try:
        t_end = time.monotonic() + 120
        while True:
            try:
                if get("/api/health")["pipeline"]["poses"] > 50:
                    break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > t_end:
                print("the server did not start", file=sys.stderr)
                return 1
            time.sleep(0.3)
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        for _ in range(args.runs):
            half, ws = [], []
            t0 = time.time()
            try:
                open_flood(port, args.half_sent, args.ws_clients, half, ws)
                t1 = time.time()
                with urllib.request.urlopen(base + "/api/health", timeout=30) as r:
                    r.read()
                floods.append({"start": t0, "sent": t1, "health_done": time.time()})
            finally:
                for s in half + ws:
                    s.close()
            time.sleep(8)
            while get("/api/health")["connections"]["open"] > 2:
                time.sleep(0.5)
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    summarise(json.loads(out.read_text()), floods)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
