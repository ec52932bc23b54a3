"""SlimeVR trackers against a real ``imucap serve``: the third-party ``slimevr-tracker-emulator``
(PyPI) as the client over real UDP; its trackers appear as nodes with their own orientation,
are assigned over the API, recorded and exported, and the exported segment orientations are the
ones it sent; malformed datagrams are counted by reason and change nothing else."""

from __future__ import annotations

import json
import math
import socket
import time
import urllib.error

import numpy as np
import pytest

from backend.protocol import slimevr as sv
from fusion.math import quaternion as qt
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import live_messages, parse_bvh, running_server, wait_until
from tests.backend.slimevr_helpers import EMULATOR_MAC, Emulator, board_packets


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("slimevr") / "sessions", samples=False, demo=False) as srv:
        yield srv


def _board(server, mac: str):
    return next((b for b in server.get("/api/trackers")["boards"] if b["mac"] == mac), None)


@pytest.fixture(scope="module")
def take(server):
    """The emulator's two trackers assigned over the API and recorded for 4 s while they turn:
    ``(session meta, {sensor: quaternions sent})``."""
    assert server.get("/api/health")["slimevr"]["port"] == server.slimevr_port
    with Emulator(server.slimevr_port, 2) as emu:
        board = wait_until(
            lambda: (b := _board(server, EMULATOR_MAC)) and len(b["trackers"]) == 2 and b, "2 trackers"
        )
        for sensor, segment in ((0, "pelvis"), (1, "thigh_l")):
            status, _ = server.post(
                f"/api/trackers/{EMULATOR_MAC}/{sensor}", {"segment": segment}, method="PUT"
            )
            assert status == 200
        emu.set(0, qt.from_axis_angle([0, 0, 1], 0.1))
        nodes = wait_until(
            lambda: [
                n
                for n in server.get("/api/nodes")
                if n["gateway_id"] == board["gateway_id"] and n["in_skeleton"]
            ],
            "the trackers in the skeleton",
        )
        assert {n["segment"] for n in nodes} == {"pelvis", "thigh_l"}
        assert all(n["orientation"] == "tracker" for n in nodes)
        _, meta = server.post("/api/sessions", {"kind": "recording", "name": "slimevr take"})
        t0 = time.monotonic()
        while (t := time.monotonic() - t0) < 4.0:  # the pelvis turns about z, the thigh about y
            emu.set(0, qt.from_axis_angle([0, 0, 1], 0.1 + 0.4 * t))
            emu.set(1, qt.from_axis_angle([0, 1, 0], -0.3 * t))
            time.sleep(0.1)
        _, meta = server.post(f"/api/sessions/{meta['id']}/stop")
    return meta, {s: np.array(q) for s, q in emu.sent.items()}


def _assert_follows(server, sid: str, sent: dict) -> int:
    """The session's frames CSV holds, per segment, only orientations the emulator sent (no
    calibration in force: identity mounting), turning as they did; its BVH as many frames."""
    body, _ = server.get(f"/api/sessions/{sid}/download/csv", raw=True)
    header = body.decode().splitlines()[0].split(",")
    frames = numeric_frames(body.decode())
    for sensor, segment in ((0, "pelvis"), (1, "thigh_l")):
        q = frames[:, [header.index(f"{segment}.q{c}") for c in "wxyz"]]
        nearest = np.degrees(qt.angle_between(q[:, None, :], sent[sensor][None, :, :])).min(axis=1)
        turned = np.degrees(qt.angle_between(q[0], q[-1]))
        print(
            f"{segment}: {len(q)} frames, {nearest.max():.2e} deg from what was sent, turned {turned:.1f} deg"
        )
        assert nearest.max() < 1.0, f"{segment}: {nearest.max():.2f} deg from anything sent"
        assert turned > 45.0
    bvh = parse_bvh(server.get(f"/api/sessions/{sid}/download/bvh", raw=True)[0].decode())
    assert bvh["frames"] == len(frames)
    return len(frames)


def test_emulated_trackers_are_recorded_and_the_exports_follow_what_they_sent(server, take):
    meta, sent = take
    assert meta["slimevr_trackers"] == {EMULATOR_MAC: {"0": "pelvis", "1": "thigh_l"}}
    _assert_follows(server, meta["id"], sent)
    # the assignment is kept: used again when the board reconnects, also after a restart
    assert server.get("/api/trackers")["assignments"][EMULATOR_MAC] == {"0": "pelvis", "1": "thigh_l"}
    assert json.loads((server.sessions / "slimevr_trackers.json").read_text())["boards"] == {
        EMULATOR_MAC: {"0": "pelvis", "1": "thigh_l"}
    }


def test_a_slimevr_take_plays_back_and_reprocesses(server, take):
    meta, sent = take
    gid = _board(server, EMULATOR_MAC)["gateway_id"]
    status, _ = server.post(f"/api/sessions/{meta['id']}/playback", {"speed": 1.0})
    assert status == 200
    poses = [
        m
        for m in live_messages(server.base, "source=playback", 2.0)
        if m["type"] == "pose" and m["actor"] == gid
    ]
    server.post("/api/playback/stop")
    assert len(poses) > 5 and all(np.isfinite(p["q_world_segment"]).all() for p in poses)
    status, derived = server.post(f"/api/sessions/{meta['id']}/reprocess", {"method": "cf"})
    assert status == 201 and derived["slimevr_trackers"] == meta["slimevr_trackers"]
    _assert_follows(server, derived["id"], sent)  # the trackers' own orientation, whatever the method


def test_an_unknown_segment_is_refused(server):
    with pytest.raises(urllib.error.HTTPError) as exc:
        server.post(f"/api/trackers/{EMULATOR_MAC}/0", {"segment": "tail"}, method="PUT")
    assert exc.value.code == 422


def test_malformed_datagrams_are_counted_by_reason_and_nothing_else_changes(server):
    before = server.get("/api/health")
    addr = ("127.0.0.1", server.slimevr_port)
    q_nan = bytearray(sv.encode_packet(sv.Rotation(0, (1.0, 0.0, 0.0, 0.0)), 2))
    q_nan[14:18] = b"\x7f\xc0\x00\x00"
    q_long = sv.encode_packet(sv.Rotation(0, (math.sqrt(2), math.sqrt(2), 0.0, 0.0)), 3)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5)
        for data in board_packets(bytes([2, 4, 6, 8, 10, 12]), [(1.0, 0.0, 0.0, 0.0)]):
            s.sendto(data, addr)
        assert s.recv(64) == sv.HANDSHAKE_REPLY  # answered as SlimeVR-Server does
        for data in (b"\xde\xad", struct_of_unknown_type(), bytes(q_nan), q_long, b"\x00" * 2000):
            s.sendto(data, addr)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.sendto(sv.encode_packet(sv.Rotation(0, (1.0, 0.0, 0.0, 0.0)), 7), addr)

    def counted():
        bad = server.get("/api/health")["ingest"]["bad_by_reason"]
        return bad.get("slimevr_no_handshake", 0) >= 1 and bad

    bad = wait_until(counted, "the bad datagrams counted")
    was = before["ingest"]["bad_by_reason"]
    for reason, n in (
        ("slimevr_too_short", 1),
        ("slimevr_unknown_type", 1),
        ("slimevr_bad_quaternion", 2),
        ("slimevr_no_handshake", 1),
    ):
        assert bad.get(reason, 0) - was.get(reason, 0) == n, reason
    health = server.get("/api/health")
    assert health["status"] == "ok" and health["pipeline"]["nan_replaced"] == 0
    assert health["ingest"]["listener_errors"] == 0  # the pipeline, wizard and recorder took every batch


def struct_of_unknown_type() -> bytes:
    return (12345).to_bytes(4, "big") + (4).to_bytes(8, "big")


def test_a_slimevr_port_in_use_is_reported_and_the_server_runs(tmp_path):
    from fastapi.testclient import TestClient

    from backend.server.app import create_app
    from backend.server.settings import Settings

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:  # SlimeVR-Server, say
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        settings = Settings(sessions_dir=tmp_path / "s", udp_port=0, port=0, slimevr_port=port)
        with TestClient(create_app(settings)) as c:
            h = c.get("/api/health").json()
    assert h["status"] == "ok" and h["slimevr"]["port"] is None
    assert f"127.0.0.1:{port}" in h["slimevr"]["error"] and "--slimevr-port" in h["slimevr"]["error"]


def test_the_tracker_being_shaken_reports_the_largest_angular_rate(server):
    """``GET /api/trackers`` gives each tracker its recent peak angular rate: of three emulated
    trackers, the one turned back and forth (about 10 rad/s) has the largest, the still ones none."""
    with Emulator(server.slimevr_port, 3) as emu:
        wait_until(lambda: (b := _board(server, EMULATOR_MAC)) and len(b["trackers"]) == 3, "3 trackers")
        t0, seen = time.monotonic(), None
        while time.monotonic() - t0 < 10.0 and seen is None:
            for k in range(4):  # 0.5 rad one way, then the other, every 0.05 s
                emu.set(1, qt.from_axis_angle([1, 0, 0], 0.5 * (k % 2)))
                time.sleep(0.05)
            rates = {t["sensor"]: t["rate_rad_s"] for t in _board(server, EMULATOR_MAC)["trackers"]}
            if rates[1] > 1.0:
                seen = rates
        assert seen is not None, "the shaken tracker never reported a rate"
        print("rate_rad_s by sensor:", seen)
        assert max(seen, key=seen.get) == 1
        assert seen[0] < 0.1 and seen[2] < 0.1
