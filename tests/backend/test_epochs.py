"""Session time per gateway epoch, against a real ``imucap serve`` on 127.0.0.1 with the virtual
suit over real UDP: a gateway that reboots mid-take, a clock that jumps, and ``imucap simulate``
stopped and started between two takes keep every part of the take in every export (frames CSV,
BVH, samples CSV), within 2 % of the recorded (receive-time) duration."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from backend.suit.virtual_suit import SuitParams, VirtualSuit
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import ROOT, Server, parse_bvh, running_server

TAKE_S = 6.0
#: how far before the take's first datagram its samples may reach, s (a datagram's samples, and a
#: loaded machine delaying it)
SAMPLES_BEFORE_FIRST_DATAGRAM_S = 0.3


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("epochs") / "sessions", demo=False, samples=False) as srv:
        yield srv


def suit(**kw) -> VirtualSuit:
    return VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=kw.pop("seed", 3), jitter_s=0.0005, **kw))


def wait_for_samples(server: Server, gateway: int = 1, timeout: float = 20.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if server.get("/api/health")["ingest"]["samples"] > 500:
            return
        time.sleep(0.2)
    raise TimeoutError("no samples from the virtual suit")


def record(server: Server, seconds: float, during=None, stop_when=None) -> dict:
    """A take of ``seconds`` (``during(t)`` called every 50 ms with the time since the start),
    or shorter if ``stop_when(t)`` turns true."""
    _, meta = server.post("/api/sessions", {"kind": "recording", "name": "take"})
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds:
        if during is not None:
            during(t)
        if stop_when is not None and stop_when(t):
            break
        time.sleep(0.05)
    _, meta = server.post(f"/api/sessions/{meta['id']}/stop")
    return meta


def export_durations(server: Server, sid: str) -> dict:
    """Seconds covered by the frames CSV, the BVH and the samples CSV (per node, the shortest)."""
    body, _ = server.get(f"/api/sessions/{sid}/download/csv", raw=True)
    frames = numeric_frames(body.decode())
    bvh, _ = server.get(f"/api/sessions/{sid}/download/bvh", raw=True)
    b = parse_bvh(bvh.decode())
    body, _ = server.get(f"/api/sessions/{sid}/download/csv?table=samples", raw=True)
    rows = [r.split(",") for r in body.decode().splitlines()[1:]]
    t = np.array([float(r[0]) for r in rows])
    node = np.array([int(r[2]) for r in rows])
    spans = [np.ptp(t[node == n]) for n in np.unique(node)]
    return {
        "frames_csv": float(frames[-1, 0] - frames[0, 0]),
        "bvh": (b["frames"] - 1) * b["frame_time"],
        "samples_csv": float(min(spans)),
        "frames": len(frames),
    }


def assert_whole(server: Server, meta: dict) -> dict:
    d = export_durations(server, meta["id"])
    rec = float(server.get(f"/api/sessions/{meta['id']}")["duration_s"])
    print(f"recorded {rec:.3f} s, exports {d}")
    for k in ("frames_csv", "bvh", "samples_csv"):
        assert d[k] >= 0.98 * rec, f"{k} covers {d[k]:.3f} s of a {rec:.3f}-s take"
        # the frames are bounded by the take's receive times; the samples table lists every sample
        # received, and the take's first datagram holds samples taken before it arrived
        late = SAMPLES_BEFORE_FIRST_DATAGRAM_S if k == "samples_csv" else 0.0
        assert d[k] <= 1.02 * rec + late, f"{k} covers {d[k]:.3f} s of a {rec:.3f}-s take"
    return d


def take_with(server: Server, vsuit: VirtualSuit) -> dict:
    """Start ``vsuit`` over UDP, record a take once samples flow, stop the suit; the take's meta."""
    runner = vsuit.start_udp("127.0.0.1", server.udp_port)
    try:
        wait_for_samples(server)
        return record(server, TAKE_S)
    finally:
        runner.stop()


def test_a_gateway_reboot_mid_take_keeps_both_parts(server):
    # the suit reboots 4 s after its start, i.e. about 2-3 s into the take
    meta = take_with(server, suit(restart_at_s=4.0))
    assert_whole(server, meta)
    assert server.get("/api/health")["ingest"]["gateway_restarts"] >= 1


@pytest.mark.parametrize("jump", [(300.0, 4.0), (-2.0, 4.0)])
def test_a_clock_jump_mid_take_neither_stretches_nor_cuts_it(server, jump):
    assert_whole(server, take_with(server, suit(clock_jump=jump, seed=5)))


def simulate(server: Server) -> subprocess.Popen:
    """A real ``imucap simulate`` process sending to the server (it takes seconds to start)."""
    args = [
        sys.executable,
        "-m",
        "backend.cli",
        "simulate",
        "--udp",
        f"127.0.0.1:{server.udp_port}",
        "--loop",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def sending_for(server: Server, seconds: float):
    """A ``stop_when(t)`` that turns true ``seconds`` after new samples started arriving."""
    n0 = server.get("/api/health")["ingest"]["samples"]
    since: list[float] = []

    def stop_when(t: float) -> bool:
        if not since and server.get("/api/health")["ingest"]["samples"] > n0:
            since.append(t)
        return bool(since) and t - since[0] >= seconds

    return stop_when


def test_simulate_stopped_and_started_between_takes(server):
    """As a user does it: ``imucap simulate`` stopped after a take and started again, and the next
    take started at once (the new process looks like a rebooted gateway, and sends nothing for the
    seconds it takes to start, while the take already holds the nodes' configurations)."""
    takes = []
    for _ in range(2):
        proc = simulate(server)
        try:
            if not takes:
                wait_for_samples(server)
                takes.append(record(server, TAKE_S))
            else:  # recording from before the new process sends until TAKE_S after it does
                takes.append(record(server, 60.0, stop_when=sending_for(server, TAKE_S)))
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    for meta in takes:
        assert_whole(server, meta)
