"""A real uvicorn server in a subprocess with the demo suit over real UDP (127.0.0.1 only):
record ~10 s, download every format and check it, play back and compare with the live poses,
SIGKILL during a recording, index rebuilt after deleting the database."""

from __future__ import annotations

import csv
import io
import json
import threading
import time
import urllib.request
import zipfile

import numpy as np
import pytest
from websockets.exceptions import WebSocketException
from websockets.sync.client import connect

from backend.ingest.raw_file import read_raw
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import (
    Server,
    bvh_joint_positions,
    parse_bvh,
    run_wizard_steps,
    running_server,
)

RECORD_S = 10.0


def _quat_angle_deg(p, q):
    d = np.abs(np.sum(p * q, axis=-1))
    return np.rad2deg(2 * np.arccos(np.clip(d, 0, 1)))


class PoseCollector(threading.Thread):
    def __init__(self, url, source):
        super().__init__(daemon=True)
        self.url, self.source = url, source
        self.poses, self.statuses, self.skeleton = [], [], None
        self.stop_flag = threading.Event()
        self.ready = threading.Event()
        self.start()

    def run(self):
        with connect(f"{self.url}/api/live?rate=240&source={self.source}", max_size=2**22) as ws:
            while not self.stop_flag.is_set():
                try:
                    m = json.loads(ws.recv(timeout=0.5))
                except TimeoutError:
                    continue
                self.ready.set()
                if m["type"] == "pose":
                    self.poses.append(m)
                elif m["type"] == "skeleton":
                    self.skeleton = m
                elif m["type"] == "status":
                    self.statuses.append(m)

    def finish(self):
        self.stop_flag.set()
        self.join(5)
        return self.poses


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("srv")
    with running_server(d / "sessions") as srv:
        yield srv


@pytest.fixture(scope="module")
def recording(server):
    ws_url = server.base.replace("http", "ws")
    live = PoseCollector(ws_url, "live")
    live.ready.wait(10)
    status, meta = server.post("/api/sessions", {"kind": "recording", "name": "walk/../../take 1"})
    assert status == 201
    sid = meta["id"]
    time.sleep(RECORD_S)
    status, stopped = server.post(f"/api/sessions/{sid}/stop")
    time.sleep(0.3)
    live_poses = live.finish()
    return {
        "id": sid,
        "meta": stopped,
        "live": live_poses,
        "skeleton": live.skeleton,
        "statuses": live.statuses,
    }


def test_health_and_nodes(server):
    h = server.get("/api/health")
    assert h["demo"] and h["ingest"]["samples"] > 0 and h["ingest"]["bad_packets"] == 0
    lat = h["pipeline"]["latency"]
    assert lat["count"] > 0 and lat["median_ms"] is not None
    assert h["pipeline"]["nan_replaced"] == 0
    nodes = server.get("/api/nodes")
    assert len(nodes) == 15 and all(n["in_skeleton"] and not n["quiet"] for n in nodes)
    print("pose latency (ms):", lat)


def test_recording_lists_and_live_poses_are_finite(server, recording):
    meta = recording["meta"]
    assert meta["state"] == "complete" and meta["name"] == "walk/../../take 1"
    assert abs(meta["duration_s"] - RECORD_S) < 1.0
    assert len(meta["nodes"]) == 15 and meta["fusion"]["method"] == "imucap"
    assert meta["software"]["name"] == "imucap"
    ids = [s["id"] for s in server.get("/api/sessions")]
    assert recording["id"] in ids
    # the name never became a path: only the id folder exists
    assert sorted(p.name for p in server.sessions.iterdir() if p.is_dir()) == [recording["id"]]
    poses = recording["live"]
    assert len(poses) > RECORD_S * 50
    for p in poses:
        assert np.all(np.isfinite(p["q_world_segment"])) and np.all(np.isfinite(p["p_world_joint"]))
    assert any(s["capture"]["active"] for s in recording["statuses"])


def test_downloads(server, recording):
    sid = recording["id"]
    meta = recording["meta"]
    stem = f"walk_take_1_{sid}"
    raw, h = server.get(f"/api/sessions/{sid}/download/raw", raw=True)
    assert h["content-disposition"] == f'attachment; filename="{stem}.imucraw"'
    p = server.sessions.parent / "x.imucraw"
    p.write_bytes(raw)
    info = {}
    pk = list(read_raw(p, stats=info))
    assert not info["truncated"] and len(pk) > RECORD_S * 90

    js, h = server.get(f"/api/sessions/{sid}/download/json", raw=True)
    assert h["content-disposition"].endswith(f'{stem}.json"')
    d = json.loads(js)
    assert d["session"]["id"] == sid and d["calibration"]["format"] == "imucap-calibration"

    body, h = server.get(f"/api/sessions/{sid}/download/csv", raw=True)
    assert h["content-disposition"].endswith(f'{stem}.csv"')
    rows = list(csv.reader(io.StringIO(body.decode())))
    head, data = rows[0], numeric_frames(body.decode())
    assert head[:5] == ["t", "t_gateway", "root_x_m", "root_y_m", "root_z_m"] and "knee_l.flexion_rad" in head
    assert np.all(np.isfinite(data))
    frames = len(data)
    rate = 100.0
    assert abs(frames - meta["duration_s"] * rate) <= 0.03 * meta["duration_s"] * rate + 5
    assert np.allclose(np.diff(data[:, 0]), 1 / rate, atol=1e-5)

    # the exported orientations are the live ones (same filters, continued from the saved state)
    live = recording["live"]
    t_live = np.array([p["t"] for p in live])
    segs = recording["skeleton"]["segments"]
    qcols = [head.index(f"{s}.q{c}") for s in segs for c in "wxyz"]
    diffs = []
    for row in data[::10]:
        k = int(np.argmin(np.abs(t_live - row[1])))
        if abs(t_live[k] - row[1]) < 0.002:
            diffs.append(
                np.median(
                    _quat_angle_deg(
                        row[qcols].reshape(-1, 4), np.reshape(live[k]["q_world_segment"], (-1, 4))
                    )
                )
            )
    assert len(diffs) > 20
    print(
        f"CSV export vs live poses: median {np.median(diffs):.3f} deg, max {np.max(diffs):.3f} deg "
        f"over {len(diffs)} frames"
    )
    assert np.median(diffs) < 0.5

    body, _ = server.get(f"/api/sessions/{sid}/download/csv?table=samples", raw=True)
    srows = list(csv.reader(io.StringIO(body.decode())))
    assert srows[0][:5] == ["t", "gateway", "node", "segment", "counter"]
    assert len(srows) - 1 > 15 * RECORD_S * 95
    acc = np.array([[float(x) for x in r[8:11]] for r in srows[1:200]])
    assert np.all(np.abs(np.linalg.norm(acc, axis=1) - 9.81) < 30)

    body, h = server.get(f"/api/sessions/{sid}/download/bvh", raw=True)
    assert h["content-disposition"].endswith(f'{stem}.bvh"')
    b = parse_bvh(body.decode())
    assert b["frames"] == frames and abs(b["frame_time"] - 1 / rate) < 1e-6
    assert b["joints"][0]["name"] == "pelvis" and len(b["joints"][0]["channels"]) == 6
    assert len(b["joints"]) == 15 and all(len(j["channels"]) == 3 for j in b["joints"][1:])
    # the BVH, read independently, puts every joint where the CSV does (BVH axes: X left, Y up, Z forward)
    pos_bvh = bvh_joint_positions(b)
    names = [j["name"] for j in b["joints"]]
    csv_pos = np.stack([data[:, [head.index(f"{n}.joint_{a}_m") for a in "xyz"]] for n in names], axis=1)
    enu_from_bvh = pos_bvh[..., [2, 0, 1]]
    assert np.max(np.abs(enu_from_bvh - csv_pos)) < 2e-3
    # the figure stands: head above pelvis above the feet, most of the time
    z = csv_pos[..., 2]
    up = (z[:, names.index("head")] > z[:, names.index("pelvis")]) & (
        z[:, names.index("pelvis")] > z[:, names.index("foot_l")]
    )
    assert up.mean() > 0.95

    # and a common third-party reader (PyPI ``bvh``, the 20tab parser) reads the same
    bvh_mod = pytest.importorskip("bvh")
    other = bvh_mod.Bvh(body.decode())
    assert other.nframes == frames and abs(other.frame_time - 1 / rate) < 1e-6
    assert other.get_joints_names() == names
    assert other.joint_channels("pelvis")[:3] == ["Xposition", "Yposition", "Zposition"]
    assert np.allclose(
        other.frame_joint_channels(frames - 1, "shank_l", ["Zrotation", "Xrotation", "Yrotation"]),
        b["motion"][frames - 1, 6 + 3 * names.index("shank_l") - 3 : 6 + 3 * names.index("shank_l")],
    )

    body, h = server.get(f"/api/sessions/{sid}/download/zip", raw=True)
    assert h["content-disposition"].endswith(f'{stem}.zip"')
    z = zipfile.ZipFile(io.BytesIO(body))
    got = sorted(n.split("/")[-1] for n in z.namelist())
    assert got == sorted(
        [f"{stem}.imucraw", f"{stem}.json", f"{stem}.csv", f"{stem}_samples.csv", f"{stem}.bvh", "README.txt"]
        + [f"{stem}.glb", f"{stem}.c3d", f"{stem}_imu.sto", f"{stem}_angles.mot"]  # every format in the zip
    )


def test_playback_matches_live(server, recording):
    sid = recording["id"]
    ws_url = server.base.replace("http", "ws")
    col = PoseCollector(ws_url, "playback")
    col.ready.wait(10)
    status, st = server.post(f"/api/sessions/{sid}/playback", {"speed": 4.0})
    assert status == 200 and st["speed"] == 4.0
    t_end = time.monotonic() + RECORD_S / 4 + 10
    while time.monotonic() < t_end:
        if server.get("/api/playback").get("done"):
            break
        time.sleep(0.2)
    assert server.get("/api/playback")["done"]
    pb = col.finish()
    # seek back to 6 s: the filters restart from the checkpoint before it, so poses are live-exact again
    col2 = PoseCollector(ws_url, "playback")
    col2.ready.wait(10)
    req = urllib.request.Request(
        server.base + "/api/playback",
        data=json.dumps({"position_s": 6.0}).encode(),
        method="PATCH",
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=30) as r:
        assert abs(json.loads(r.read())["position_s"] - 6.0) < 0.3
    time.sleep(1.5)
    after_seek = col2.finish()
    server.post("/api/playback/stop")
    assert len(after_seek) > 20
    assert len(pb) > 20
    live = recording["live"]
    t_live = np.array([p["t"] for p in live])
    diffs = []
    for p in pb:
        k = int(np.argmin(np.abs(t_live - p["t"])))
        if abs(t_live[k] - p["t"]) < 0.003:
            q1 = np.reshape(p["q_world_segment"], (-1, 4))
            q2 = np.reshape(live[k]["q_world_segment"], (-1, 4))
            diffs.append((p["t"], np.median(_quat_angle_deg(q1, q2))))
    assert len(diffs) > 20, "playback and live poses should share sample times"
    d = np.array(diffs)
    seek_diffs = []
    for p in after_seek:
        k = int(np.argmin(np.abs(t_live - p["t"])))
        if abs(t_live[k] - p["t"]) < 0.003:
            seek_diffs.append(
                np.median(
                    _quat_angle_deg(
                        np.reshape(p["q_world_segment"], (-1, 4)),
                        np.reshape(live[k]["q_world_segment"], (-1, 4)),
                    )
                )
            )
    assert len(seek_diffs) > 10
    print(f"after a seek to 6 s: median {np.median(seek_diffs):.3f} deg, max {np.max(seek_diffs):.3f} deg")
    assert np.median(seek_diffs) < 0.5
    # the same samples through the same pipeline, starting from the filter state saved when the
    # recording started: the playback poses are the live ones
    print(
        f"playback vs live: median {np.median(d[:, 1]):.3f} deg, max {d[:, 1].max():.3f} deg "
        f"over {len(d)} matched poses"
    )
    assert np.median(d[:, 1]) < 0.5 and np.percentile(d[:, 1], 90) < 1.0


def test_bad_input_over_http(server, recording):
    import urllib.error

    for path, code in [
        ("/api/sessions/20990101T000000-abcdef", 404),
        ("/api/sessions/..%2F..%2Fetc", 404),
        (f"/api/sessions/{recording['id']}/download/exe", 400),
    ]:
        with pytest.raises(urllib.error.HTTPError) as e:
            server.get(path)
        assert e.value.code == code
    status, meta = server.post("/api/sessions", {"kind": "recording", "name": "first"})
    try:
        with pytest.raises(urllib.error.HTTPError) as e:
            server.post("/api/sessions", {"kind": "recording", "name": "second"})
        assert e.value.code == 409 and "stop it first" in json.loads(e.value.read())["detail"]
    finally:
        server.post(f"/api/sessions/{meta['id']}/stop")


def test_sigkill_during_recording_then_index_rebuilt(tmp_path):
    """SIGKILL while recording, restart (index deleted too): the take is listed as
    interrupted, and all but at most its last second replays and exports."""
    sessions = tmp_path / "sessions"
    srv = Server(sessions)
    try:
        srv.wait_ready()
        _, done = srv.post("/api/sessions", {"kind": "recording", "name": "kept"})
        time.sleep(1.5)
        srv.post(f"/api/sessions/{done['id']}/stop")
        _, meta = srv.post("/api/sessions", {"kind": "recording", "name": "killed"})
        t0 = time.monotonic()
        time.sleep(4.0)
        recorded_s = time.monotonic() - t0  # at least this long was recorded when the kill lands
        srv.stop(kill=True)
    finally:
        srv.stop()
    (sessions / "index.sqlite3").unlink()
    srv2 = Server(sessions, demo=False)
    try:
        srv2.wait_ready(samples=False)
        listed = {s["id"]: s for s in srv2.get("/api/sessions")}
        assert set(listed) == {done["id"], meta["id"]}
        s = listed[meta["id"]]
        assert s["state"] == "interrupted" and "killed" in s["error"] or "stopped" in s["error"]
        assert s["duration_s"] >= recorded_s - 1.0, "more than the last second was lost"
        assert listed[done["id"]]["state"] == "complete"
        body, _ = srv2.get(f"/api/sessions/{meta['id']}/download/bvh", raw=True)
        b = parse_bvh(body.decode())
        assert b["frames"] >= (recorded_s - 1.0) * 100
        csv_body, _ = srv2.get(f"/api/sessions/{meta['id']}/download/csv", raw=True)
        assert csv_body.count(b"\n") >= (recorded_s - 1.0) * 100
        # it replays: the playback runs to the end of what the raw file holds
        srv2.post(f"/api/sessions/{meta['id']}/playback", {"speed": 4})
        deadline = time.monotonic() + 10
        pb = srv2.get("/api/playback")
        while not pb.get("done") and time.monotonic() < deadline:
            time.sleep(0.1)
            pb = srv2.get("/api/playback")
        assert pb["done"] and pb["duration_s"] >= recorded_s - 1.0
        print(
            f"SIGKILL after {recorded_s:.2f} s of recording: {s['duration_s']:.2f} s kept, "
            f"{b['frames']} BVH frames, played back {pb['duration_s']:.2f} s"
        )
    finally:
        srv2.stop()


def test_auth_on_a_real_server_and_no_token_in_logs(tmp_path):
    import urllib.error

    token = "tok-" + "x7" * 12
    srv = Server(tmp_path / "sessions", demo=False, token=token)
    try:
        srv.wait_ready(samples=False)
        bare = Server.__new__(Server)
        bare.base, bare.token = srv.base, None
        for path in ("/api/health", "/api/sessions", "/docs", "/"):
            with pytest.raises(urllib.error.HTTPError) as e:
                bare.get(path, raw=True)
            assert e.value.code == 401
        assert srv.get("/api/health")["auth"] is True
        body, h = bare.get(f"/api/nodes?token={token}", raw=True)
        cookie = h["set-cookie"].split(";")[0]
        assert token not in cookie
        assert bare.get("/api/sessions", headers={"Cookie": cookie}) == []
        ws_url = srv.base.replace("http", "ws") + "/api/live"
        with pytest.raises(WebSocketException):
            with connect(ws_url) as ws:
                ws.recv(timeout=2)
        with connect(ws_url + f"?token={token}") as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "hello"
        with connect(ws_url, additional_headers={"Cookie": cookie}) as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "hello"
    finally:
        srv.stop()
    out = srv.output()
    assert "token=***" in out  # the access log line of the ?token= request, redacted
    assert (
        out.count(token) == 1 and f"open http://127.0.0.1:{srv.port}/?token={token}" in out
    )  # the start-up URL only


def test_3d_view_through_the_app_behind_the_token(tmp_path):
    import urllib.error

    token = "view-token-123456"
    srv = Server(tmp_path / "sessions", token=token, view=True)
    try:
        srv.wait_ready()
        bare = Server.__new__(Server)
        bare.base, bare.token = srv.base, None
        with pytest.raises(urllib.error.HTTPError) as e:
            bare.get("/view/body", raw=True)
        assert e.value.code == 401
        page, hdr = srv.get("/view/body", raw=True)  # redirected once to the view's camera, then viser's page
        assert b"<html" in page.lower() or b"<!doctype" in page.lower()
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end:
            v = srv.get("/api/health")["view"]
            if v["drawn"] > 20:
                break
            time.sleep(0.3)
        assert v["running"] and v["source"] == "live" and v["drawn"] > 20 and v["rejected"] == 0
        print(
            f"3D view: {v['published']} poses published, {v['drawn']} drawn, mean update {1e3 * v['draw_s_mean']:.2f} ms"
        )
        with pytest.raises(WebSocketException):  # the relay's WebSocket needs the token too
            with connect(srv.base.replace("http", "ws") + "/view/body", subprotocols=["viser-v1.1.1"]) as ws:
                ws.recv(timeout=2)
    finally:
        srv.stop()
    out = srv.output()
    assert f"3D view: http://127.0.0.1:{srv.port}/view/body?token={token}" in out


def test_calibration_wizard_with_the_demo_suit_performing(tmp_path):
    """The demo actor performs each step the wizard asks for; still + N-pose with the facing given
    find every node's mounting (the suit knows the truth)."""
    srv = Server(tmp_path / "sessions")
    try:
        srv.wait_ready()
        res = run_wizard_steps(srv)
        from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit
        from fusion.calibration.result import CalibrationResult
        from fusion.math import quaternion as qt

        suit = VirtualSuit.from_bvh(
            DEMO_MOTION, SuitParams(rate_hz=100, loop=True, seed=1)
        )  # the server's demo suit
        cal = CalibrationResult.from_dict(res["calibration"])
        truth = dict(zip(suit.motion.segments, suit.motion.q_segment_sensor))
        err = np.rad2deg(
            [qt.angle_between(cal.q_segment_sensor[i], truth[s]) for i, s in enumerate(cal.segments)]
        )
        print(
            f"demo wizard (still + N-pose, facing given): mounting error median {np.median(err):.2f} deg, "
            f"max {np.max(err):.2f} deg"
        )
        assert np.median(err) < 5.0
        status, acc = srv.post("/api/calibration/accept")
        assert status == 200 and acc["state"] == "accepted"
        assert srv.get("/api/health")["calibration"]["source"].startswith("calibration session")
    finally:
        srv.stop()
