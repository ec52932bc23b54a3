"""Soak: the server under three suits, WebSocket clients, a 3D-view client and a recording (``docs/reliability.md`` section 5).

Starts ``imucap serve`` (no demo; the 3D view on unless ``--no-view``) on free loopback ports,
sends ``--suits`` virtual suits (gateway ids 1.., ``--nodes`` nodes each, default 40: the first
40 of the 45-node body-and-hands layout; 100 Hz, real time) to its UDP port, connects
``--clients`` WebSocket clients to ``/api/live`` and ``--view-clients`` 3D-view clients to
``/view/body`` (as a browser does: the page, then viser's WebSocket through the server's relay,
see ``backend/testing/view_client.py``), records for ``--seconds`` (default 600; CI: 60), and reports

- ingest loss (counter gaps), bad packets, datagrams sent by the suits and received by the
  server, and the kernel's UDP receive-buffer drops (machine-wide, ``/proc/net/snmp``);
- pose latency from packet arrival to publication, server side, over the whole run
  (``/api/health`` ``since_start``) and per 5-s poll of the server's last-2000-poses window;
  and from packet arrival to the WebSocket clients;
- the 3D-view client: frames (viser message windows), messages and bytes per second, frame
  delay from viser to the client, the longest gap between frames;
- CPU: the server (user+system over wall time), this process (the suits and clients), the
  machine's other processes (all cores busy minus those two) and steal; memory growth (server
  RSS, at 10 % of the run against the end);
- the recording's completeness: per (gateway, node), distinct counters in the raw file over
  the counter span; and whether every node is in it.

    python benchmarks/soak.py [--seconds 600] [--nodes 40] [--clients 3] [--no-view]
    python benchmarks/soak.py --seconds 60 --max-p99-ms 5 --max-growth 0.1 --max-loss 0   # CI

Loopback only. Without limits nothing is judged except that the run worked (every client got
data, the server and the suits kept running): exit status 1 when that fails or a limit
(``--max-p99-ms``, ``--max-growth``, ``--max-loss``) is missed, each failure printed.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from local_server import LocalServer, start_server
from server_measure import (
    POLL_S,
    Sampler,
    completeness,
    machine_cpu,
    pct,
    proc_usage,
    server_usage,
    udp_drops,
)

from backend.testing.suit_load import MAX_NODES, RATE_HZ, build_suit
from backend.testing.view_client import ViewClient, ViewStats


# ---- clients --------------------------------------------------------------------------------------
@dataclass
class LiveClient:
    """One WebSocket client of ``/api/live`` (live poses at 60 Hz per actor) in a thread: the latency of
    every pose from its packet's arrival (``recv_time``, same host clock), s."""

    url: str
    token: str | None
    latency_s: list[float] = field(default_factory=list)
    error: str | None = None

    def run(self, stop: threading.Event) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        try:
            with connect(self.url, max_size=2**23, additional_headers=headers, open_timeout=10) as ws:
                while not stop.is_set():
                    try:
                        m = json.loads(ws.recv(timeout=0.5))
                    except TimeoutError:
                        continue
                    if m.get("type") == "pose":
                        self.latency_s.append(time.time() - m["recv_time"])
        except ConnectionClosed as exc:
            if not stop.is_set():
                self.error = f"/api/live closed: {exc!r}"
        except Exception as exc:  # noqa: BLE001 - reported at the end
            self.error = f"/api/live client failed: {exc!r}"


# ---- the run -----------------------------------------------------------------------------------
def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="length of the recording, s (default 600)")
    ap.add_argument("--suits", type=int, default=3)
    ap.add_argument(
        "--nodes",
        type=int,
        default=None,
        help=f"nodes per suit, 1..{MAX_NODES} (default 40: body, left hand, 10 right-hand phalanges)",
    )
    ap.add_argument("--no-hands", action="store_true", help="15 body nodes per suit (same as --nodes 15)")
    ap.add_argument(
        "--jitter-ms",
        type=float,
        default=0.0,
        help="the suits' simulated WiFi delay per datagram, mean ms (exponential; default 0: loopback, "
        "in order; 2 is the virtual suit's own default, whose tail passes the server's 10-ms "
        "jitter buffer about once in 60,000 datagrams: those count as lost, late)",
    )
    ap.add_argument("--clients", type=int, default=3, help="WebSocket clients on /api/live (default 3)")
    ap.add_argument(
        "--view",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="run the server's 3D view (default on; --no-view: without it and its clients)",
    )
    ap.add_argument(
        "--view-in-process",
        action="store_true",
        help="the server draws the 3D view in its own process (as before the view's child process), for comparison",
    )
    ap.add_argument("--view-clients", type=int, default=1, help="3D-view clients on /view/body (default 1)")
    ap.add_argument(
        "--token",
        nargs="?",
        const="random",
        default=None,
        help="run the server with an access token (given, or a random one): every client logs in",
    )
    ap.add_argument(
        "--max-p99-ms",
        type=float,
        default=None,
        help="limit of the p99 pose latency, arrival -> published, over the whole run, ms",
    )
    ap.add_argument(
        "--max-growth", type=float, default=None, help="limit of the server's RSS growth, fraction"
    )
    ap.add_argument(
        "--max-loss",
        type=float,
        default=None,
        help="limit of the samples lost, fraction: at ingest (counter gaps), in the recording "
        "(per node) and of the datagrams sent (0: none; then any bad packet or send error fails too)",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write the figures (and the 1-s trace) here")
    ap.add_argument(
        "--keep", action="store_true", help="keep the server's temporary folder (sessions, recording)"
    )
    args = ap.parse_args(argv)
    if args.no_hands and args.nodes not in (None, 15):
        ap.error("--no-hands means 15 nodes per suit; do not combine it with --nodes")
    args.nodes = 15 if args.no_hands else (40 if args.nodes is None else args.nodes)
    if not 1 <= args.nodes <= MAX_NODES:
        ap.error(f"--nodes must be 1..{MAX_NODES}, got {args.nodes}")
    if not 1 <= args.suits <= 64 or args.clients < 0 or args.view_clients < 0 or args.seconds <= 0:
        ap.error("--suits must be 1..64, --clients and --view-clients >= 0, --seconds > 0")
    if not args.jitter_ms >= 0:
        ap.error(f"--jitter-ms must be >= 0, got {args.jitter_ms}")
    if not args.view:
        args.view_clients = 0
    if args.token == "random":
        args.token = secrets.token_urlsafe(24)
    return args


def wait_ready(srv: LocalServer, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if srv.proc.poll() is not None:
            raise RuntimeError(f"imucap serve exited with status {srv.proc.returncode} while starting")
        try:
            srv.get("/api/health")
            return
        except OSError:
            time.sleep(0.3)
    raise RuntimeError(f"imucap serve did not answer /api/health within {timeout_s:.0f} s")


def main(argv=None) -> int:
    args = parse_args(argv)
    srv = start_server(
        (["--view-in-process"] if args.view_in_process else []) if args.view else ["--no-view"],
        prefix="imucap-soak-",
        token=args.token,
    )
    port = int(srv.base.rsplit(":", 1)[1])
    problems: list[str] = []  # the run did not work as a soak (reported whatever the limits)
    runners, views = [], []
    live = [
        LiveClient(f"ws://127.0.0.1:{port}/api/live?rate=60&source=live", args.token)
        for _ in range(args.clients)
    ]
    stop = threading.Event()
    sampler = None
    try:
        wait_ready(srv)
        suits = [build_suit(g + 1, args.nodes, args.jitter_ms / 1e3) for g in range(args.suits)]
        udp0 = udp_drops()
        for s in suits:
            runners.append(s.start_udp("127.0.0.1", srv.udp_port))
        threads = [threading.Thread(target=c.run, args=(stop,), daemon=True) for c in live]
        for th in threads:
            th.start()
        views = [ViewClient(srv.base, args.token).start() for _ in range(args.view_clients)]
        for i, v in enumerate(views):
            if not v.wait_connected(20.0) and v.stats().closed is None:
                problems.append(f"3D-view client {i + 1}: no scene within 20 s of opening the page")
        time.sleep(3.0)  # hellos, slots, first poses
        sid = srv.post("/api/sessions", {"kind": "recording", "name": "soak"})["id"]
        t0 = time.monotonic()
        for v in views:
            v.mark()
        for c in live:
            c.latency_s.clear()
        cpu0, vcpu0, rss0 = server_usage(srv.proc.pid)
        own0 = proc_usage("self")[0]
        m0 = machine_cpu()
        sampler = Sampler(srv, t0)
        sampler.thread.start()
        rss_early = None
        while time.monotonic() - t0 < args.seconds:
            time.sleep(max(0.0, min(1.0, args.seconds - (time.monotonic() - t0))))
            if srv.proc.poll() is not None:
                raise RuntimeError(f"imucap serve exited with status {srv.proc.returncode} during the soak")
            if rss_early is None and time.monotonic() - t0 >= 0.1 * args.seconds:
                rss_early = server_usage(srv.proc.pid)[2]
        wall = time.monotonic() - t0
        cpu1, vcpu1, rss1 = server_usage(srv.proc.pid)
        own1 = proc_usage("self")[0]
        m1 = machine_cpu()
        view_stats = [v.stats() for v in views]
        sampler.stop.set()
        meta = srv.post(f"/api/sessions/{sid}/stop")
        for r in runners:
            r.stop()
        time.sleep(0.5)  # the last datagrams in flight
        health = srv.get("/api/health")
        late = sum(n.get("late", 0) for n in srv.get("/api/nodes"))
        udp1 = udp_drops()
        stop.set()
        for th in threads:
            th.join(5)
    finally:
        stop.set()
        for v in views:
            v.stop()
        for r in runners:
            r.stop()
        srv.proc.send_signal(signal.SIGINT)
        try:
            srv.proc.wait(30)
        except subprocess.TimeoutExpired:
            srv.proc.kill()

    # ---- figures ----
    comp = completeness(srv.tmp / "sessions" / sid / "raw.imucraw")
    if args.keep:
        print(f"the server's folder (sessions, the recording) is kept in {srv.tmp}")
    else:
        shutil.rmtree(srv.tmp, ignore_errors=True)
    ing = health["ingest"]
    lat = health["pipeline"]["latency"]
    run_lat = lat.get("since_start") or {}
    sent = sum(r.packets_sent for r in runners)
    send_errors = sum(getattr(r.sender, "errors", 0) for r in runners)
    for i, r in enumerate(runners):
        if r.error is not None:
            problems.append(f"suit {i + 1} stopped with {r.error!r}")
    for i, c in enumerate(live):
        if c.error is not None:
            problems.append(f"WebSocket client {i + 1}: {c.error}")
        elif not c.latency_s:
            problems.append(f"WebSocket client {i + 1} received no pose")
    for i, s in enumerate(view_stats):
        if s.closed is not None:
            problems.append(f"3D-view client {i + 1}: {s.closed}")
        elif s.frames == 0:
            problems.append(f"3D-view client {i + 1} received no frame after the scene in {s.seconds:.0f} s")
        if s.errors:
            problems.append(f"3D-view client {i + 1}: {s.errors} frames were not valid viser windows")
    w = np.concatenate([np.asarray(c.latency_s) for c in live if c.latency_s] or [np.zeros(0)]) * 1e3
    growth = (rss1 - rss_early) / rss_early if rss_early else float("nan")
    ratios = [got / span for got, span in comp.values()]
    n_expected = args.suits * args.nodes
    samples_total = ing["samples"] + ing["lost"]
    loss = ing["lost"] / max(1, samples_total)
    rec_missing = 1.0 - min(ratios) if ratios else 1.0
    polled = [r for r in sampler.rows if r.get("window_p99_ms") is not None] if sampler else []
    worst = max(polled, key=lambda r: r["window_p99_ms"], default=None)
    dtot = max(1e-9, m1[2] - m0[2])
    fig = {
        "config": {
            "seconds": args.seconds,
            "suits": args.suits,
            "nodes": args.nodes,
            "jitter_ms": args.jitter_ms,
            "clients": args.clients,
            "view": args.view,
            "view_in_process": args.view_in_process,
            "view_clients": args.view_clients,
            "token": args.token is not None,
            "cores": os.cpu_count(),
        },
        "wall_s": wall,
        "recording_s": meta.get("duration_s"),
        "ingest": {
            "samples": ing["samples"],
            "lost": ing["lost"],
            "late": late,
            "loss": loss,
            "bad_packets": ing["bad_packets"],
            "datagrams_lost": ing.get("datagrams_lost"),
            "datagrams_reordered": ing.get("datagrams_reordered"),
            "packets_received": ing["packets"],
            "packets_sent": sent,
            "send_errors": send_errors,
            "kernel_udp_drops": udp1 - udp0,
            "listener_errors": ing.get("listener_errors"),
        },
        "latency_ms": {
            "run_median": run_lat.get("median_ms"),
            "run_p99": run_lat.get("p99_ms"),
            "run_max": run_lat.get("max_ms"),
            "last2000_median": lat["median_ms"],
            "last2000_p99": lat["p99_ms"],
            "poses": lat["count"],
            "worst_window_p99": worst and worst["window_p99_ms"],
            "worst_window_t": worst and worst["t"],
            "process_p99": health["pipeline"].get("process", {}).get("p99_ms"),
            "ws_median": pct(w, 50),
            "ws_p99": pct(w, 99),
            "ws_poses": int(len(w)),
            "ws_poses_per_s": [len(c.latency_s) / wall for c in live],
        },
        "cpu": {
            "server": (cpu1 - cpu0) / wall,
            "view_process": (vcpu1 - vcpu0) / wall,
            "soak": (own1 - own0) / wall,
            "machine_busy": (m1[0] - m0[0]) / dtot,
            "machine_steal": (m1[1] - m0[1]) / dtot,
            "worst_machine_busy_1s": max((r["machine_busy"] for r in sampler.rows), default=float("nan")),
            "others": max(
                0.0, (m1[0] - m0[0]) / wall - ((cpu1 - cpu0) + (vcpu1 - vcpu0) + (own1 - own0)) / wall
            ),
        },
        "rss_mb": {"start": rss0, "at_10pct": rss_early, "end": rss1, "growth": growth},
        "recording": {
            "nodes": len(comp),
            "expected_nodes": n_expected,
            "completeness_min": min(ratios, default=0.0),
            "completeness_mean": float(np.mean(ratios)) if ratios else 0.0,
        },
        "view": [
            {
                "frames_per_s": s.per_s("frames"),
                "messages_per_s": s.per_s("messages"),
                "bytes_per_s": s.per_s("bytes"),
                "frames": s.frames,
                "delay_median_ms": 1e3 * pct(s.delay_s, 50),
                "delay_p99_ms": 1e3 * pct(s.delay_s, 99),
                "max_gap_s": s.max_gap_s,
                "snapshot_bytes": s.snapshot_bytes,
                "connect_s": s.connect_s,
                "errors": s.errors,
                "closed": s.closed,
            }
            for s in view_stats
        ],
        "server_view": health.get("view"),
    }
    report(fig, view_stats)

    # ---- limits ----
    fails = list(problems)
    if len(comp) != n_expected:
        fails.append(f"the recording has {len(comp)} nodes, expected {n_expected}")
    if args.max_p99_ms is not None:
        p99 = run_lat.get("p99_ms")
        if p99 is None or not p99 <= args.max_p99_ms:
            fails.append(
                f"p99 pose latency {p99} ms over the run > limit {args.max_p99_ms} ms (the machine's other "
                f"processes took {100 * fig['cpu']['others']:.0f} % of one core; the 3D view was "
                f"{'on' if args.view else 'off'}: see docs/reliability.md section 5)"
            )
    if args.max_growth is not None and not growth <= args.max_growth:
        fails.append(f"RSS growth {100 * growth:.1f} % > limit {100 * args.max_growth:.1f} %")
    if args.max_loss is not None:
        if not loss <= args.max_loss:
            fails.append(
                f"ingest lost {ing['lost']} of {samples_total} samples ({loss:.2e}) > limit {args.max_loss:g}"
            )
        if not rec_missing <= args.max_loss:
            fails.append(
                f"the recording misses {rec_missing:.2e} of a node's samples > limit {args.max_loss:g}"
            )
        dg_loss = max(0, sent - ing["packets"]) / max(1, sent)
        if not dg_loss <= args.max_loss:
            fails.append(
                f"the server received {ing['packets']:,} of the {sent:,} datagrams sent ({dg_loss:.2e}) "
                f"> limit {args.max_loss:g}"
            )
        if ing["bad_packets"] or send_errors:
            fails.append(
                f"{ing['bad_packets']} bad packets at ingest, {send_errors} send errors in the suits "
                "(none expected on loopback)"
            )
    fig["failures"] = fails
    if args.json is not None:
        args.json.write_text(
            json.dumps({**fig, "trace": sampler.rows if sampler else []}, indent=1, default=float)
        )
    for f in fails:
        print(f"FAILED: {f}")
    if not fails:
        limits = [
            f"p99 <= {args.max_p99_ms} ms" if args.max_p99_ms is not None else None,
            f"growth <= {100 * args.max_growth:g} %" if args.max_growth is not None else None,
            f"loss <= {args.max_loss:g}" if args.max_loss is not None else None,
        ]
        print("OK" + (": " + ", ".join(x for x in limits if x) if any(limits) else " (no limits given)"))
    return 1 if fails else 0


def report(fig: dict, view_stats: list[ViewStats]) -> None:
    c, i, lt, cpu = fig["config"], fig["ingest"], fig["latency_ms"], fig["cpu"]
    rss, rec = fig["rss_mb"], fig["recording"]
    jitter = f" (simulated WiFi jitter {c['jitter_ms']:g} ms)" if c["jitter_ms"] else ""
    print(
        f"soak: {c['suits']} suits x {c['nodes']} nodes x {RATE_HZ} Hz{jitter}, {c['clients']} WebSocket clients, "
        f"3D view {'on' if c['view'] else 'off'} with {c['view_clients']} client(s)"
        f"{', token' if c['token'] else ''}; recording {fig['recording_s'] or float('nan'):.1f} s "
        f"(measured over {fig['wall_s']:.1f} s, {c['cores']} cores)"
    )
    print(
        f"ingest: {i['samples']:,} samples, lost {i['lost']} ({100 * i['loss']:.4f} %; {i['late']} of the lost "
        f"arrived after the jitter buffer gave up on them), bad packets "
        f"{i['bad_packets']}, datagrams lost {i['datagrams_lost']} (reordered {i['datagrams_reordered']}); "
        f"datagrams sent {i['packets_sent']:,}, received {i['packets_received']:,}, send errors {i['send_errors']}; "
        f"kernel UDP receive-buffer drops {i['kernel_udp_drops']}"
    )
    print(
        f"pose latency, arrival -> published, whole run ({lt['poses']:,} poses): median {lt['run_median']} ms, "
        f"p99 {lt['run_p99']} ms, max {lt['run_max']} ms; last 2000 poses: median {lt['last2000_median']} ms, "
        f"p99 {lt['last2000_p99']} ms; worst {POLL_S:.0f}-s poll of that window: p99 {lt['worst_window_p99']} ms "
        f"at {lt['worst_window_t']} s"
    )
    print(f"pose processing per datagram (the pipeline alone, last 2000): p99 {lt['process_p99']} ms")
    if lt["ws_poses"]:
        rates = ", ".join(f"{r:.0f}" for r in lt["ws_poses_per_s"])
        print(
            f"pose latency, arrival -> WebSocket clients ({lt['ws_poses']:,} poses; {rates} poses/s each, "
            f"asked 60 per actor): median {lt['ws_median']:.2f} ms, p99 {lt['ws_p99']:.2f} ms"
        )
    for k, (v, s) in enumerate(zip(fig["view"], view_stats)):
        busiest = sorted(s.types.items(), key=lambda x: -x[1])[:2]
        top = ", ".join(f"{t} {n / max(1e-9, s.seconds):.0f}/s" for t, n in busiest)
        print(
            f"3D-view client {k + 1} (/view/body via the relay): {v['frames_per_s']:.1f} frames/s, "
            f"{v['messages_per_s']:.0f} messages/s ({top}), {v['bytes_per_s'] / 1e3:.1f} kB/s; frame delay viser -> "
            f"client median {v['delay_median_ms']:.2f} ms, p99 {v['delay_p99_ms']:.2f} ms; longest gap "
            f"{1e3 * v['max_gap_s']:.0f} ms; scene {v['snapshot_bytes'] / 1e3:.1f} kB "
            f"in {1e3 * v['connect_s']:.0f} ms"
        )
    sv = fig.get("server_view")
    if sv:
        print(
            f"3D view, server side: {sv.get('drawn')} scene updates drawn, {sv.get('coalesced')} poses coalesced, "
            f"draw mean {1e3 * (sv.get('draw_s_mean') or 0):.2f} ms, max {1e3 * (sv.get('draw_s_max') or 0):.1f} ms"
        )
    print(
        f"CPU: server {100 * cpu['server']:.0f} % of one core, its 3D-view process {100 * cpu['view_process']:.0f} %, "
        f"soak process (suits and clients) "
        f"{100 * cpu['soak']:.0f} %, machine {100 * cpu['machine_busy']:.0f} % busy of all cores "
        f"(other processes {100 * cpu['others']:.0f} % of one core; steal {100 * cpu['machine_steal']:.1f} %, "
        f"busiest second {100 * cpu['worst_machine_busy_1s']:.0f} %)"
    )
    print(
        f"server RSS (with its 3D-view process) {rss['start']:.0f} MB at start, {rss['at_10pct'] or float('nan'):.0f} MB at 10 %, "
        f"{rss['end']:.0f} MB at the end (growth {100 * rss['growth']:.1f} %)"
    )
    print(
        f"recording: {rec['nodes']} of {rec['expected_nodes']} nodes, completeness min "
        f"{100 * rec['completeness_min']:.3f} %, mean {100 * rec['completeness_mean']:.3f} %"
    )


if __name__ == "__main__":
    try:
        sys.exit(main())
    except RuntimeError as exc:
        print(f"soak: {exc}", file=sys.stderr)
        sys.exit(1)
