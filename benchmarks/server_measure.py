"""What the server benchmarks measure of a running ``imucap serve`` (``soak.py``,
``server_demo.py``), from this machine's ``/proc``: CPU and memory of the server and its 3D
view's process, the machine's busy and steal time, the kernel's UDP drops; a 1-s
:class:`Sampler` of those and of the server's latency windows; and a recording's completeness.

Linux only (``/proc``).
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
from local_server import LocalServer

POLL_S = 5.0  # /api/health poll period of the Sampler


def proc_usage(pid: int | str) -> tuple[float, float]:
    """(CPU seconds user+system, RSS MB) of a process (``"self"`` for this one), from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    with open(f"/proc/{pid}/status") as f:
        rss = next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024
    return cpu, rss


def child_pids(pid: int) -> list[int]:
    """The child processes of ``pid`` (the 3D view's process of ``imucap serve``), from /proc."""
    out = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def server_usage(pid: int) -> tuple[float, float, float]:
    """(CPU seconds of the server's process, CPU seconds of its children, RSS MB of all of them)."""
    cpu, rss = proc_usage(pid)
    kids_cpu = 0.0
    for c in child_pids(pid):
        try:
            c_cpu, c_rss = proc_usage(c)
        except (OSError, StopIteration):
            continue
        kids_cpu += c_cpu
        rss += c_rss
    return cpu, kids_cpu, rss


def machine_cpu() -> tuple[float, float, float]:
    """(busy, steal, total) CPU seconds of all cores since boot, from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    tick = os.sysconf("SC_CLK_TCK")
    idle = v[3] + v[4]  # idle + iowait
    steal = v[7] if len(v) > 7 else 0
    total = sum(v[:8])
    return (total - idle) / tick, steal / tick, total / tick


def udp_drops() -> int:
    """The kernel's UDP receive-buffer errors since boot, all sockets (``/proc/net/snmp``)."""
    with open("/proc/net/snmp") as f:
        rows = [line.split() for line in f if line.startswith("Udp:")]
    head, vals = rows[0], rows[1]
    return int(vals[head.index("RcvbufErrors")])


class Sampler:
    """Every second: server CPU and RSS, this process's CPU, the machine's busy and steal time;
    every :data:`POLL_S`: the server's latency windows from ``/api/health`` (arrival -> published,
    and the pipeline's own time per datagram). Rows in ``rows``."""

    def __init__(self, srv: LocalServer, t0: float):
        self.srv, self.t0 = srv, t0
        self.rows: list[dict] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)

    def _run(self) -> None:
        srv_cpu, view_cpu, _ = server_usage(self.srv.proc.pid)
        prev = (srv_cpu, proc_usage("self")[0], *machine_cpu(), time.monotonic(), view_cpu)
        next_poll = time.monotonic() + POLL_S
        while not self.stop.wait(1.0):
            try:
                srv_cpu, view_cpu, rss = server_usage(self.srv.proc.pid)
            except (OSError, StopIteration):
                return  # the server is gone; the main thread reports it
            own = proc_usage("self")[0]
            busy, steal, total = machine_cpu()
            now = time.monotonic()
            dt, dtot = now - prev[5], max(1e-9, total - prev[4])
            row = {
                "t": round(now - self.t0, 2),
                "server_cpu": (srv_cpu - prev[0]) / dt,
                "view_cpu": (view_cpu - prev[6]) / dt,
                "soak_cpu": (own - prev[1]) / dt,
                "machine_busy": (busy - prev[2]) / dtot,
                "machine_steal": (steal - prev[3]) / dtot,
                "rss_mb": rss,
            }
            prev = (srv_cpu, own, busy, steal, total, now, view_cpu)
            if now >= next_poll:
                next_poll += POLL_S
                try:
                    pipe = self.srv.get("/api/health")["pipeline"]
                    lat = pipe["latency"]
                    row.update(
                        window_p99_ms=lat["p99_ms"],
                        window_max_ms=lat["max_ms"],
                        poses=lat["count"],
                        window_process_p99_ms=pipe["process"]["p99_ms"],
                    )
                except OSError as exc:
                    row["health_error"] = repr(exc)
            self.rows.append(row)


def completeness(raw_path: Path) -> dict[tuple[int, int], tuple[int, int]]:
    """Per (gateway, node) in a raw recording: (distinct counters, counter span)."""
    from backend.ingest.hub import Ingest
    from backend.ingest.replay_source import replay_into

    ing = Ingest()
    got: dict = {}

    def on(b):
        for n, c in zip(b.node.tolist(), b.counter.tolist()):
            got.setdefault((b.gateway_id, n), set()).add(c)

    ing.add_sample_listener(on)
    replay_into(ing, raw_path)
    return {k: (len(c), max(c) - min(c) + 1) for k, c in got.items()}


def pct(v, q: float) -> float:
    return float(np.percentile(v, q)) if len(v) else float("nan")
