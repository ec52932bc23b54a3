"""Fast router-level tests through TestClient (with the lifespan): auth, bad input, recording
errors (injected ENOSPC, unwritable folder, a real full tmpfs where the machine allows it)."""

from __future__ import annotations

import errno
import logging
import os
import subprocess
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.commands.serve import build_settings, url_of
from backend.ingest.raw_file import read_raw
from backend.server.app import create_app
from backend.server.settings import Settings
from backend.suit.virtual_suit import SuitParams, VirtualSuit


@pytest.fixture(scope="module")
def suit_packets():
    suit = VirtualSuit.from_bvh(params=SuitParams(seed=3, loop=True))
    return [p.payload for p in suit.packets(duration_s=3.0)]


def _client(tmp_path, **kw):
    s = Settings(sessions_dir=tmp_path / "sessions", udp_port=0, port=0, **kw)
    return TestClient(create_app(s))


def _feed(client, packets, pace_s: float = 0.0):
    """Send datagrams to the app's UDP port (real UDP on 127.0.0.1), ``pace_s`` apart (0: bursts)."""
    import socket

    ctx = client.app.state.ctx
    n0 = ctx.ingest.stats.packets
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for i, p in enumerate(packets):
        sock.sendto(p, ctx.udp_address[:2])
        if pace_s:
            time.sleep(pace_s)
        elif i % 50 == 0:
            time.sleep(0.002)
    sock.close()
    t_end = time.monotonic() + 10
    while ctx.ingest.stats.packets < n0 + len(packets) and time.monotonic() < t_end:
        time.sleep(0.05)
    time.sleep(0.1)


def test_auth_off_on_loopback(tmp_path):
    with _client(tmp_path) as c:
        assert c.get("/api/health").status_code == 200
        assert (
            "access-control-allow-origin"
            not in c.get("/api/health", headers={"Origin": "http://evil"}).headers
        )


def test_token_required_everywhere(tmp_path, caplog):
    with _client(tmp_path, token="s3cret-token") as c:
        for path in ("/api/health", "/api/nodes", "/api/sessions", "/docs", "/", "/api/calibration"):
            r = c.get(path)
            assert r.status_code == 401, path
            assert "token" in r.json()["detail"]
        assert c.get("/api/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/health", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
        from starlette.websockets import WebSocketDisconnect

        with pytest.raises(WebSocketDisconnect):
            with c.websocket_connect("/api/live") as ws:
                ws.receive_json()
        with c.websocket_connect("/api/live?token=s3cret-token") as ws:
            assert ws.receive_json()["type"] == "hello"
    with _client(tmp_path, token="s3cret-token") as c2:
        r = c2.get("/api/health?token=s3cret-token")
        assert r.status_code == 200
        cookie = r.headers["set-cookie"]
        assert "s3cret-token" not in cookie and "HttpOnly" in cookie
        assert c2.get("/api/sessions").status_code == 200  # the cookie now
        with c2.websocket_connect("/api/live") as ws:
            assert ws.receive_json()["type"] == "hello"


def test_token_redacted_from_access_log():
    from backend.server.auth import RedactTokenFilter

    rec = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        "x",
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:1", "GET", "/api/health?token=s3cret&x=1", "1.1", 200),
        None,
    )
    RedactTokenFilter().filter(rec)
    assert "s3cret" not in rec.getMessage() and "token=***" in rec.getMessage()


def _serve_args(**given):
    """``imucap serve`` arguments as parsed: nothing given but ``given``."""
    import argparse

    parsed = dict(
        host=None,
        port=None,
        udp_port=None,
        udp_host=None,
        can=None,
        sessions=None,
        token=None,
        method=None,
        demo=False,
        hands=False,
    )
    return argparse.Namespace(**{**parsed, **given})


def test_beyond_loopback_generates_token():
    args = _serve_args(host="0.0.0.0", port=8123)
    s = build_settings(args)
    assert s.token_value and len(s.token_value) >= 24
    assert url_of(s).endswith(f"?token={s.token_value}")
    args.host = "127.0.0.1"
    assert build_settings(args).token_value is None


def test_jitter_buffer_is_a_setting(tmp_path):
    from pydantic import ValidationError

    args = _serve_args(jitter_buffer_ms=40.0)
    assert build_settings(args).jitter_buffer_ms == 40.0
    with pytest.raises(ValidationError, match="jitter_buffer_ms"):
        Settings(jitter_buffer_ms=-1)
    with _client(tmp_path, jitter_buffer_ms=40.0) as c:
        assert c.app.state.ctx.ingest.params.timing.jitter_buffer_s == pytest.approx(0.040)


def test_bad_input(tmp_path):
    with _client(tmp_path) as c:
        assert c.get("/api/sessions/20990101T000000-abcdef").status_code == 404
        assert c.get("/api/sessions/..").status_code == 404
        assert c.get("/api/sessions/../../etc/passwd").status_code == 404
        assert c.delete("/api/sessions/x%2F..%2F..").status_code == 404
        assert c.get("/api/sessions/20990101T000000-abcdef/download/exe").status_code == 400
        r = c.post("/api/sessions", json={"kind": "recording", "name": "../../../../tmp/evil\\x"})
        assert r.status_code == 201
        sid = r.json()["id"]
        assert c.post("/api/sessions", json={"kind": "recording", "name": "two"}).status_code == 409
        assert c.post("/api/sessions", json={"kind": "recording", "name": ""}).status_code in (409, 422)
        c.post(f"/api/sessions/{sid}/stop")
        assert c.post("/api/sessions", json={"kind": "recording", "name": "  "}).status_code == 422
        assert c.post("/api/sessions", json={"kind": "recording", "name": "a\x00b"}).status_code == 422
        root = tmp_path / "sessions"
        assert sorted(p.name for p in root.iterdir() if p.is_dir()) == [sid]
        assert not (tmp_path / "tmp").exists()
        r = c.get(f"/api/sessions/{sid}/download/json")
        assert r.headers["content-disposition"] == f'attachment; filename="tmp_evil_x_{sid}.json"'
        assert (
            c.post(
                "/api/sessions", content=b"x" * 2_000_000, headers={"content-type": "application/json"}
            ).status_code
            == 413
        )
        assert c.post(f"/api/sessions/{sid}/playback", json={"speed": 8}).status_code == 422
        assert c.post("/api/calibration/step/still", json={}).status_code == 409
        assert c.post("/api/calibration/step/jump", json={}).status_code == 404


def test_enospc_during_recording_keeps_what_was_written(tmp_path, suit_packets, monkeypatch):
    from backend.sessions import recorder as rec_mod

    calls = {"n": 0}
    real = rec_mod.Recorder._write

    def failing(self, data):
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self, data)

    with _client(tmp_path, recorder_flush_s=0.05) as c:
        monkeypatch.setattr(rec_mod.Recorder, "_write", failing)
        sid = c.post("/api/sessions", json={"kind": "recording", "name": "full"}).json()["id"]
        _feed(c, suit_packets[:200])
        time.sleep(0.3)
        _feed(c, suit_packets[200:400])
        meta = c.get(f"/api/sessions/{sid}").json()
        assert meta["state"] == "error" and "disk is full" in meta["error"]
        assert c.get("/api/health").json()["capture"]["active"] is False
        r = c.post("/api/sessions", json={"kind": "recording", "name": "next"})  # still full
        assert r.status_code == 507 and "disk is full" in r.json()["detail"]
        monkeypatch.setattr(rec_mod.Recorder, "_write", real)
        nxt = c.post("/api/sessions", json={"kind": "recording", "name": "next"})
        assert nxt.status_code == 201
        c.post(f"/api/sessions/{nxt.json()['id']}/stop")
        raw = tmp_path / "sessions" / sid / "raw.imucraw"
        info = {}
        pk = list(read_raw(raw, stats=info))
        assert len(pk) > 0
        assert c.get(f"/api/sessions/{sid}/download/raw").status_code == 200


def test_unwritable_sessions_folder(tmp_path):
    with _client(tmp_path) as c:
        root = tmp_path / "sessions"
        if os.geteuid() == 0:  # root ignores permissions: make the folder a file's child instead
            c.app.state.ctx.store.root = root / "index.sqlite3" / "nope"
        else:
            root.chmod(0o500)
        try:
            r = c.post("/api/sessions", json={"kind": "recording", "name": "x"})
            assert r.status_code == 507 and "cannot record" in r.json()["detail"]
        finally:
            root.chmod(0o755)


def _mount_tmpfs(path, size):
    if os.geteuid() != 0:
        return False
    path.mkdir()
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
        ).returncode
        == 0
    )


def test_real_full_disk_on_tmpfs(tmp_path, suit_packets):
    mnt = tmp_path / "small"
    if not _mount_tmpfs(mnt, "160k"):
        pytest.skip("cannot mount a small tmpfs here (needs root); the injected ENOSPC test covers it")
    try:
        s = Settings(sessions_dir=mnt, udp_port=0, port=0, recorder_flush_s=0.05)
        with TestClient(create_app(s)) as c:
            sid = c.post("/api/sessions", json={"kind": "recording", "name": "fills the disk"}).json()["id"]
            for k in range(0, 4 * len(suit_packets), 100):  # raw packets are recorded even when repeated
                _feed(c, (suit_packets * 4)[k : k + 100])
                if c.get("/api/health").json()["capture"]["active"] is False:
                    break
            st = c.get("/api/health").json()["capture"]
            assert st["active"] is False and "disk is full" in st["last_error"]["error"]
            info = {}
            pk = list(read_raw(mnt / sid / "raw.imucraw", stats=info))
            assert len(pk) > 50
            print(f"tmpfs 160k full after {len(pk)} packets; torn tail: {info['truncated']}")
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_reprocess_makes_a_derived_session_and_playback_controls(tmp_path, suit_packets):
    with _client(tmp_path) as c:
        sid = c.post("/api/sessions", json={"kind": "recording", "name": "take"}).json()["id"]
        _feed(c, suit_packets[:150], pace_s=0.01)
        r = c.post(f"/api/sessions/{sid}/markers", json={"label": "jump"})
        assert r.status_code == 201 and r.json()["t_s"] > 0.5
        _feed(c, suit_packets[150:250], pace_s=0.01)
        meta = c.post(f"/api/sessions/{sid}/stop").json()
        assert c.post(f"/api/sessions/{sid}/markers", json={"label": "late"}).status_code == 422
        assert c.post(f"/api/sessions/{sid}/markers", json={"label": "start", "t_s": 0.1}).status_code == 201
        meta = c.get(f"/api/sessions/{sid}").json()
        assert [m["label"] for m in meta["markers"]] == ["start", "jump"]
        ja = c.get(f"/api/sessions/{sid}/joint_angles", params={"max_points": 50}).json()
        assert len(ja["t"]) <= 50 and len(ja["joints"]["knee_l"]["flexion"]) == len(ja["t"])
        assert ja["markers"] == meta["markers"]
        assert meta["state"] == "complete" and meta["packets"] > 200
        root = tmp_path / "sessions"
        raw_before = (root / sid / "raw.imucraw").read_bytes()
        meta_before = (root / sid / "meta.json").read_text()
        r = c.post(f"/api/sessions/{sid}/reprocess", json={"method": "cf"})
        assert r.status_code == 201
        d = r.json()
        assert (
            d["kind"] == "derived" and d["parent"] == sid and d["fusion"]["method"] == "cf" and d["id"] != sid
        )
        assert (root / sid / "raw.imucraw").read_bytes() == raw_before
        assert (root / sid / "meta.json").read_text() == meta_before
        assert c.post(f"/api/sessions/{sid}/reprocess", json={"method": "nope"}).status_code == 422
        assert c.post(f"/api/sessions/{sid}/reprocess", json={"calibration_session": sid}).status_code == 409
        b1 = c.get(f"/api/sessions/{sid}/download/bvh").text
        b2 = c.get(f"/api/sessions/{d['id']}/download/bvh").text
        assert b1.split("MOTION")[0] == b2.split("MOTION")[0] and b1 != b2  # same skeleton, other fusion
        # playback: start, change speed, seek, pause, stop
        assert c.patch("/api/playback", json={"speed": 2}).status_code == 409
        st = c.post(f"/api/sessions/{sid}/playback", json={"speed": 0.25}).json()
        assert st["active"] and st["speed"] == 0.25 and st["duration_s"] > 1.5
        assert c.patch("/api/playback", json={"speed": 4.0}).json()["speed"] == 4.0
        assert c.patch("/api/playback", json={"speed": 5.0}).status_code == 422
        st = c.patch("/api/playback", json={"position_s": 1.0, "paused": True}).json()
        assert st["paused"] and abs(st["position_s"] - 1.0) < 0.05
        time.sleep(0.3)
        assert abs(c.get("/api/playback").json()["position_s"] - 1.0) < 0.05  # paused: it stays
        ctx = c.app.state.ctx
        got = []
        unsub = ctx.poses.subscribe(lambda p: got.append(p) if p.source == "playback" else None)
        c.patch("/api/playback", json={"paused": False})
        time.sleep(0.5)
        unsub()
        assert got and all(p.playback_position_s >= 0.99 for p in got)
        assert c.post("/api/playback/stop").json()["active"] is False
        assert c.get("/api/playback").json() == {"active": False}
        assert c.delete(f"/api/sessions/{d['id']}").status_code == 204
        assert c.get(f"/api/sessions/{d['id']}").status_code == 404
        assert (root / sid / "raw.imucraw").is_file()  # a hard link: the original keeps its data


def test_can_source_from_settings(tmp_path):
    import can

    from backend.protocol import can_codec
    from backend.protocol.layout import NodeConfig

    with _client(tmp_path, can="virtual:imucap-test-bus") as c:
        bus = can.Bus(interface="virtual", channel="imucap-test-bus")
        try:
            f = can_codec.encode_config(NodeConfig(3, "pelvis", 100))
            bus.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
            t_end = time.monotonic() + 5
            while time.monotonic() < t_end and not c.get("/api/nodes").json():
                time.sleep(0.05)
            nodes = c.get("/api/nodes").json()
            assert nodes and nodes[0]["node"] == 3 and nodes[0]["segment"] == "pelvis"
        finally:
            bus.shutdown()


class FakeViewer:
    """What the viewer plugs in: routes at create_app time, pose subscription in start."""

    def __init__(self):
        self.poses, self.started, self.stopped = [], False, False

    def attach(self, app, ctx):
        @app.get("/viewer/ping")
        def ping():
            return {"poses": len(self.poses)}

    async def start(self, ctx):
        self.started = True
        self._unsub = ctx.poses.subscribe(self.poses.append)

    async def stop(self):
        self.stopped = True
        self._unsub()


def test_viewer_seam(tmp_path, suit_packets):
    v = FakeViewer()
    s = Settings(sessions_dir=tmp_path / "s", udp_port=0, port=0, token="tk")
    with TestClient(create_app(s, viewer=v)) as c:
        assert v.started
        assert c.get("/viewer/ping").status_code == 401  # the viewer's routes are behind the token too
        _feed(c, suit_packets[:100])
        r = c.get("/viewer/ping", headers={"Authorization": "Bearer tk"})
        assert r.status_code == 200 and r.json()["poses"] > 50
        assert v.poses[-1].source == "live" and v.poses[-1].q_world_segment.shape == (15, 4)
    assert v.stopped


def test_live_samples_of_one_node(tmp_path, suit_packets):
    import threading

    with _client(tmp_path) as c:
        with c.websocket_connect("/api/live/samples?gateway=1&node=11&rate=20") as ws:
            th = threading.Thread(target=_feed, args=(c, suit_packets[:60]), kwargs={"pace_s": 0.005})
            th.start()
            m = ws.receive_json()
            th.join()
        assert m["type"] == "samples" and m["node"] == 11 and len(m["t"]) >= 1
        assert abs(np.linalg.norm(m["acc"][0]) - 9.81) < 20 and len(m["gyr"][0]) == 3
        t_end = time.monotonic() + 3
        while len(c.app.state.ctx.ingest._sample_listeners) != 2 and time.monotonic() < t_end:
            time.sleep(0.05)
        assert len(c.app.state.ctx.ingest._sample_listeners) == 2  # the WebSocket's listener is gone
        from starlette.websockets import WebSocketDisconnect

        with pytest.raises(WebSocketDisconnect):
            with c.websocket_connect("/api/live/samples?node=x") as ws:
                ws.receive_json()


def test_every_json_route_documents_its_answer(tmp_path):
    """``/docs``: each route that answers JSON names its response model (downloads and 204s excepted)."""
    app = create_app(Settings(sessions_dir=tmp_path / "sessions", udp_port=0, port=0))
    missing = []
    for path, ops in app.openapi()["paths"].items():
        for method, op in ops.items():
            for status, r in op["responses"].items():
                if not status.startswith("2") or status == "204":
                    continue
                content = r.get("content", {})
                if list(content) != ["application/json"]:  # a download (or no body)
                    continue
                schema = content["application/json"].get("schema", {})
                if "$ref" not in schema and "$ref" not in schema.get("items", {}):  # a bare object
                    missing.append(f"{method.upper()} {path} {status}")
    assert not missing, f"routes without a response schema: {missing}"


def test_quick_reset_refuses_what_it_cannot_do(tmp_path, suit_packets):
    with _client(tmp_path) as c:
        r = c.post("/api/calibration/reset", json={"kind": "heading"})
        assert r.status_code == 409 and "no suit is sending" in r.json()["detail"]
        assert c.post("/api/calibration/reset", json={"kind": "yaw"}).status_code == 422
        assert c.post("/api/calibration/reset", json={"kind": "heading", "duration_s": 99}).status_code == 422
        _feed(c, suit_packets[:100])
        r = c.post("/api/calibration/reset", json={"kind": "mounting", "actor": 7})
        assert r.status_code == 404 and "actor 7 is not sending" in r.json()["detail"]
        r = c.post("/api/calibration/reset", json={"kind": "full", "actor": 1})
        assert r.status_code == 409 and "calibrate it first" in r.json()["detail"]


def test_demo_faults_are_serve_options():
    from backend.cli import build_parser

    args = build_parser().parse_args(
        ["serve", "--demo", "--demo-yaw-drift", "1.5", "--demo-strap-slip", "thigh_l:30@60"]
    )
    s = build_settings(args)
    assert s.demo_yaw_drift_deg_s == 1.5 and s.demo_strap_slip == ("thigh_l", 30.0, 60.0)
    args = build_parser().parse_args(
        ["simulate", "--udp", "127.0.0.1:9", "--yaw-drift", "2", "--strap-slip", "shank_r:-20@5"]
    )
    assert args.yaw_drift == 2.0 and args.strap_slip == ("shank_r", -20.0, 5.0)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["simulate", "--udp", "127.0.0.1:9", "--strap-slip", "thigh_l:30@-1"])
