"""Several suits into one server: every gateway is one actor, with its own clock, root and figure.

A real ``imucap serve`` (no demo, the 3D view on) gets three virtual suits (gateways 1-3, 15
nodes, 100 Hz, each with its own gateway clock and sensor noise, all with the same mountings so
that the one calibration in force fits them all) over real UDP on 127.0.0.1, a WebSocket client
on ``/api/live`` and a recording; the poses, nodes, the 3D view's counters and the exports are
checked per actor. Before the fix the poses alternated between the three gateways' clocks, the
one figure's root ran off by kilometres and only the first suit's nodes were in it.
"""

from __future__ import annotations

import io
import time
import urllib.error
import zipfile

import numpy as np
import pytest

from tests.backend.conftest import sessions_calibrated_for, suits_sharing_mountings
from tests.backend.server_harness import Server, live_messages, parse_bvh

GATEWAYS = (1, 2, 3)
NODES = 15
LIVE_S = 4.0
RECORD_S = 3.0


def _poses(base: str, seconds: float) -> tuple[list[dict], list[dict]]:
    """Pose and skeleton messages of ``/api/live`` (live source, 240 Hz asked) for ``seconds``."""
    msgs = live_messages(base, "rate=240&source=live", seconds)
    return [m for m in msgs if m["type"] == "pose"], [m for m in msgs if m["type"] == "skeleton"]


@pytest.fixture(scope="module")
def suits(tmp_path_factory):
    suits, cal = suits_sharing_mountings(GATEWAYS)
    sessions = sessions_calibrated_for(tmp_path_factory.mktemp("suits"), cal)
    srv = Server(sessions, demo=False, view=True)
    runners = []
    try:
        srv.wait_ready(samples=False)
        for suit in suits:  # every suit has its own gateway clock (its seed sets the clock's start)
            runners.append(suit.start_udp("127.0.0.1", srv.udp_port))
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and len(srv.get("/api/nodes")) < len(GATEWAYS) * NODES:
            time.sleep(0.2)
        time.sleep(1.0)
        poses, skeletons = _poses(srv.base, LIVE_S)
        _, meta = srv.post("/api/sessions", {"kind": "recording", "name": "three actors"})
        time.sleep(RECORD_S)
        _, stopped = srv.post(f"/api/sessions/{meta['id']}/stop")
        yield {
            "server": srv,
            "poses": poses,
            "skeletons": skeletons,
            "session": stopped,
            "health": srv.get("/api/health"),
            "nodes": srv.get("/api/nodes"),
        }
    finally:
        for r in runners:
            r.stop()
        srv.stop()


def _by_actor(poses: list[dict]) -> dict[int | None, list[dict]]:
    out: dict[int | None, list[dict]] = {}
    for p in poses:
        out.setdefault(p.get("actor"), []).append(p)
    return out


def test_every_suit_is_an_actor_whose_poses_keep_its_own_clock(suits):
    by_actor = _by_actor(suits["poses"])
    starts = []
    for actor, poses in by_actor.items():
        t = np.array([p["t"] for p in poses])
        dt = np.diff(t)
        # one clock: each pose a little after the previous (100 Hz suits; a busy server sends
        # the client the newest pose only, so some are skipped)
        assert len(poses) > 0.25 * 100 * LIVE_S, (actor, len(poses))
        assert np.all(dt > 0) and np.all(dt < 0.5), (actor, dt.min(), dt.max())
        assert dt.min() == pytest.approx(0.01, abs=0.001)  # the step of one tick (100 Hz) is there
        assert [p["seq"] for p in poses] == sorted(p["seq"] for p in poses)
        starts.append(t[0])
    assert sorted(by_actor) == list(GATEWAYS)
    assert np.min(np.diff(np.sort(starts))) > 1.0  # three different gateway clocks, never mixed
    # each actor's skeleton is announced (with its id) before its first pose
    assert sorted(s["actor"] for s in suits["skeletons"]) == list(GATEWAYS)


def test_every_actors_root_stays_near_where_it_started(suits):
    for actor, poses in _by_actor(suits["poses"]).items():
        root = np.array([p["p_world_root"] for p in poses])
        moved = np.linalg.norm(root[:, :2] - root[0, :2], axis=1).max()
        print(
            f"actor {actor}: root moved at most {moved:.2f} m in {LIVE_S:.0f} s; height "
            f"{root[:, 2].min():.2f}-{root[:, 2].max():.2f} m"
        )
        assert moved < 10.0  # a walk, not kilometres
        assert np.all((root[:, 2] > 0.3) & (root[:, 2] < 2.0))


def test_every_node_drives_its_actors_figure(suits):
    nodes = suits["nodes"]
    assert len(nodes) == len(GATEWAYS) * NODES, [(n["gateway_id"], n["node"]) for n in nodes]
    assert all(n["in_skeleton"] for n in nodes), [
        (n["gateway_id"], n["node"]) for n in nodes if not n["in_skeleton"]
    ]
    actors = suits["health"]["pipeline"]["actors"]
    assert sorted(a["actor"] for a in actors) == list(GATEWAYS)  # in the order they came
    assert all(a["segments"] == NODES and a["poses"] > 0 for a in actors), actors
    assert suits["health"]["pipeline"]["nan_replaced"] == 0


def test_every_actor_is_drawn_in_the_3d_view(suits):
    view = suits["health"]["view"]
    assert view["running"] and view["source"] == "live" and view["drawn"] > 0 and view["rejected"] == 0
    assert sorted(view["actors"]) == list(GATEWAYS) and view["feed_errors"] == 0


def test_exports_have_every_actor_on_its_own_clock(suits):
    srv, sid = suits["server"], suits["session"]["id"]
    assert suits["session"]["state"] == "complete"
    body, headers = srv.get(f"/api/sessions/{sid}/download/bvh?actor=2", raw=True)
    assert headers["content-disposition"].endswith(f'_{sid}_actor2.bvh"')
    b = parse_bvh(body.decode())
    assert abs(b["frames"] * b["frame_time"] - RECORD_S) < 1.0
    with pytest.raises(urllib.error.HTTPError) as e:
        srv.get(f"/api/sessions/{sid}/download/bvh?actor=9", raw=True)
    assert e.value.code == 404
    ja = srv.get(f"/api/sessions/{sid}/joint_angles?actor=3")
    assert ja["actor"] == 3 and ja["actors"] == list(GATEWAYS)
    body, _ = srv.get(f"/api/sessions/{sid}/download/zip", raw=True)
    names = zipfile.ZipFile(io.BytesIO(body)).namelist()
    for g in GATEWAYS:
        assert sum(n.endswith(f"_actor{g}.bvh") for n in names) == 1
        assert sum(n.endswith(f"_actor{g}.csv") for n in names) == 1
    # each actor's frames CSV is on its own clock: its t_gateway starts where its poses' times are
    frames = {}
    z = zipfile.ZipFile(io.BytesIO(body))
    for g in GATEWAYS:
        (name,) = [n for n in names if n.endswith(f"_actor{g}.csv")]
        rows = z.read(name).decode().splitlines()
        head = rows[0].split(",")
        frames[g] = float(rows[1].split(",")[head.index("t_gateway")])
    live_t = {a: ps[-1]["t"] for a, ps in _by_actor(suits["poses"]).items()}
    for g in GATEWAYS:  # the recording started after the live window, within seconds
        assert 0 < frames[g] - live_t[g] < 10, (g, frames[g], live_t[g])
