"""Live VMC and VRChat OSC streams from a real ``imucap serve --demo``, received by an independent
python-osc server on loopback: rate, bones, quaternions, the /api/streams routes."""

from __future__ import annotations

import math
import socket
import time

import httpx
import numpy as np
import pytest

from tests.backend.osc_receiver import Receiver
from tests.backend.server_harness import free_port, running_server

#: the humanoid bones the demo's 15 body segments drive (Neck and the Shoulders coupled; no toes)
BODY_BONES = {
    "Hips", "Spine", "Chest", "Neck", "Head",
    *(f"{s}{b}" for s in ("Left", "Right")
      for b in ("UpperLeg", "LowerLeg", "Foot", "Shoulder", "UpperArm", "LowerArm", "Hand")),
}  # fmt: skip


def _rate(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0])


@pytest.fixture(scope="module")
def vmc_server(tmp_path_factory):
    with Receiver() as rx:
        sessions = tmp_path_factory.mktemp("vmc") / "sessions"
        with running_server(sessions, demo=True, extra=["--vmc", f"127.0.0.1:{rx.port}"]) as srv:
            yield srv, rx


def test_serve_vmc_sends_bundles_at_60_hz_with_every_bone(vmc_server):
    srv, rx = vmc_server
    rx.wait_for("/VMC/Ext/T", 1)
    t0 = time.monotonic()
    time.sleep(3.0)
    got = [(t, args[0]) for t, _, args in rx.taken("/VMC/Ext/T") if t >= t0]
    wall = _rate([t for t, _ in got])
    sample_dt = sorted(b - a for (_, a), (_, b) in zip(got, got[1:]))
    median_dt = sample_dt[len(sample_dt) // 2]
    print(
        f"VMC bundles received: {wall:.1f} Hz wall clock over {got[-1][0] - got[0][0]:.2f} s; "
        f"their poses {median_dt * 1000:.1f} ms apart in sample time (median)"
    )
    # 60 Hz +- 15 %, what a receiver gets: the stream's thread keeps its deadlines while the server's
    # event loop is busy (an event-loop task sent 31-34 Hz with the machine's load average at 7 on
    # 2 cores; the thread 59-61 Hz under the same load)
    assert 51.0 <= wall <= 69.0, wall
    measured = srv.get("/api/streams")["streams"][0]["rate_measured_hz"]
    assert 51.0 <= measured <= 69.0, measured
    assert rx.taken("/VMC/Ext/OK") and rx.taken("/VMC/Ext/OK")[-1][2] == (1,)
    roots = rx.taken("/VMC/Ext/Root/Pos")
    assert roots and all(m[2][0] == "root" and all(math.isfinite(v) for v in m[2][1:]) for m in roots[-50:])
    last: dict[str, tuple] = {}
    for _, _, args in rx.taken("/VMC/Ext/Bone/Pos")[-60 * len(BODY_BONES) :]:
        last[args[0]] = args[1:]
    assert BODY_BONES <= set(last), BODY_BONES - set(last)
    for name, v in last.items():
        assert len(v) == 7 and all(math.isfinite(x) for x in v), name
        assert abs(math.sqrt(sum(x * x for x in v[3:])) - 1.0) < 1e-5, (name, v)  # float32 on the wire
    # the demo walks: the legs move, so not every rotation is the T-pose identity
    assert abs(last["LeftUpperLeg"][6]) < 0.99999 or abs(last["RightUpperLeg"][6]) < 0.99999
    streams = srv.get("/api/streams")["streams"]
    assert len(streams) == 1 and streams[0]["kind"] == "vmc" and streams[0]["sent"] > 100
    assert streams[0]["port"] == rx.port and streams[0]["errors"] == 0


def test_streams_api_starts_lists_and_stops_a_vrchat_stream(vmc_server):
    srv, _ = vmc_server
    with Receiver() as rx, httpx.Client(base_url=srv.base, timeout=10) as c:
        r = c.post(
            "/api/streams", json={"kind": "vrchat", "host": "127.0.0.1", "port": rx.port, "rate_hz": 30}
        )
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        rx.wait_for("/tracking/trackers/8/rotation", 10)
        t0 = time.monotonic()
        time.sleep(2.0)
        listed = {s["id"]: s for s in c.get("/api/streams").json()["streams"]}
        assert listed[sid]["sent"] > 10 and listed[sid]["errors"] == 0
        assert c.delete(f"/api/streams/{sid}").status_code == 200
        assert sid not in {s["id"] for s in c.get("/api/streams").json()["streams"]}
        assert c.delete(f"/api/streams/{sid}").status_code == 404
    rate = _rate([t for t, _, _ in rx.taken("/tracking/trackers/1/position") if t >= t0])
    print(f"VRChat tracker frames received: {rate:.1f} Hz wall clock (asked 30)")
    # 30 Hz asked: never more than 15 % over it; a host kept busy by other work delays the sender's
    # timer (24 Hz seen with two other test workers and benchmarks on 2 vCPUs), so down to 70 %
    assert 21.0 <= rate <= 34.5, rate
    for k in range(1, 9):
        for what in ("position", "rotation"):
            got = rx.taken(f"/tracking/trackers/{k}/{what}")
            assert got, (k, what)
            v = got[-1][2]
            assert len(v) == 3 and all(math.isfinite(x) for x in v), (k, what, v)
    # Unity's y is up: the hip well above the feet (the demo's motion bends the knees: its pelvis
    # is 0.4-0.9 m high; a single message's 0.7-1.2 m failed on some runs)
    hip_y = np.median([m[2][1] for m in rx.taken("/tracking/trackers/1/position")[-60:]])
    foot_y = np.median([m[2][1] for m in rx.taken("/tracking/trackers/3/position")[-60:]])
    print(f"VRChat hip tracker {hip_y:.2f} m high, left foot {foot_y:.2f} m (medians of the last 2 s)")
    assert 0.3 < hip_y < 1.2 and foot_y < hip_y - 0.25, (hip_y, foot_y)
    rot = rx.taken("/tracking/trackers/1/rotation")[-1][2]
    assert all(-180.0 <= x <= 180.0 for x in rot)


@pytest.mark.parametrize(
    "body, field",
    [
        ({"kind": "bvh", "host": "127.0.0.1", "port": 39539}, "kind"),
        ({"kind": "vmc", "host": "127.0.0.1", "port": 0}, "port"),
        ({"kind": "vmc", "host": "127.0.0.1", "port": 70000}, "port"),
        ({"kind": "vmc", "host": "no-such-host.invalid", "port": 39539}, "host"),
        ({"kind": "vmc", "host": "", "port": 39539}, "host"),
        ({"kind": "vmc", "host": "127.0.0.1", "port": 39539, "rate_hz": 0}, "rate_hz"),
        ({"kind": "vmc", "host": "127.0.0.1", "port": 39539, "extra": 1}, None),
    ],
)
def test_a_bad_stream_request_is_422_with_its_field(vmc_server, body, field):
    srv, _ = vmc_server
    r = httpx.post(srv.base + "/api/streams", json=body, timeout=10)
    if field is None:  # unknown keys are ignored like elsewhere, the stream starts
        assert r.status_code == 201
        httpx.delete(srv.base + f"/api/streams/{r.json()['id']}", timeout=10)
        return
    assert r.status_code == 422, r.text
    assert field in {e["loc"][-1] for e in r.json()["detail"]}, r.text


def test_a_receiver_that_is_not_there_is_counted_and_the_server_carries_on(vmc_server):
    srv, rx = vmc_server
    port = free_port(socket.SOCK_DGRAM)  # nothing listens: loopback answers ICMP port unreachable
    with httpx.Client(base_url=srv.base, timeout=10) as c:
        sid = c.post("/api/streams", json={"kind": "vmc", "host": "127.0.0.1", "port": port}).json()["id"]
        time.sleep(1.5)
        s = {s["id"]: s for s in c.get("/api/streams").json()["streams"]}[sid]
        print(f"to a closed port: sent {s['sent']}, errors {s['errors']} ({s['last_error']})")
        assert s["errors"] > 10 and "Refused" in (s["last_error"] or "")
        assert c.get("/api/health").status_code == 200
        assert c.delete(f"/api/streams/{sid}").status_code == 200
    n = len(rx.taken("/VMC/Ext/T"))
    time.sleep(0.5)
    assert len(rx.taken("/VMC/Ext/T")) > n  # the --vmc stream is still sending
    assert srv.proc.poll() is None
