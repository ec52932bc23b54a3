"""Session time per gateway epoch, against a real ``imucap serve`` on 127.0.0.1 with the virtual
suit over real UDP: a gateway that reboots mid-take, a clock that jumps, and ``imucap simulate``
stopped and started between two takes keep every part of the take in every export (frames CSV,
BVH, samples CSV), within 2 % of the recorded (receive-time) duration."""

from __future__ import annotations

import io
import time

import numpy as np
import pytest

from backend.suit.virtual_suit import SuitParams, VirtualSuit
from tests.backend.server_harness import Server, parse_bvh, running_server

TAKE_S = 6.0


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


def record(server: Server, seconds: float, during=None) -> dict:
    """A take of ``seconds`` (``during(t)`` called every 50 ms with the time since the start)."""
    _, meta = server.post("/api/sessions", {"kind": "recording", "name": "take"})
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds:
        if during is not None:
            during(t)
        time.sleep(0.05)
    _, meta = server.post(f"/api/sessions/{meta['id']}/stop")
    return meta


def export_durations(server: Server, sid: str) -> dict:
    """Seconds covered by the frames CSV, the BVH and the samples CSV (per node, the shortest)."""
    body, _ = server.get(f"/api/sessions/{sid}/download/csv", raw=True)
    frames = np.loadtxt(io.StringIO(body.decode()), delimiter=",", skiprows=1, ndmin=2)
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
        assert abs(d[k] - rec) <= 0.02 * rec, f"{k} covers {d[k]:.3f} s of a {rec:.3f}-s take"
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


def test_simulate_stopped_and_started_between_takes(server):
    take1 = take_with(server, suit(seed=11))
    second = suit(seed=12).start_udp("127.0.0.1", server.udp_port)  # looks like a rebooted gateway
    try:
        time.sleep(1.0)
        take2 = record(server, TAKE_S)
    finally:
        second.stop()
    assert_whole(server, take1)
    assert_whole(server, take2)
