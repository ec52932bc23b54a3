"""Actors with their own proportions, against a real ``imucap serve`` and two virtual suits.

Two suits (gateways 1 and 2) send over real UDP; each actor gets its own height and a measured
segment length with ``PUT /api/actors/{id}``. The live figures take them at once, a recording's
BVH exports of the two actors have them (the OFFSETs), bad values get 422 naming the field, the
actors survive a restart, a recording (its exports and its playback) keeps the proportions it was
recorded with when the actor changes later, and a reprocess with ``proportions`` gives a derived session with the new ones.
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from tests.backend.conftest import sessions_calibrated_for, suits_sharing_mountings
from tests.backend.server_harness import Server, live_messages, parse_bvh, wait_until

GATEWAYS = (1, 2)
NODES = 15
#: actor -> (name, height m, given lengths m)
ASKED = {
    1: ("Ana", 1.60, {"thigh": 0.45, "upper_arm": 0.33}),
    2: ("Bo", 1.95, {"forearm": 0.25}),
}
MODEL = {"thigh": 0.245, "shank": 0.246, "upper_arm": 0.186, "forearm": 0.146}  # x height


def _expected(actor: int, name: str) -> float:
    _, height, given = ASKED[actor]
    return given.get(name, MODEL[name] * height)


def _put(srv: Server, actor, body) -> tuple[int, dict]:
    try:
        return srv.post(f"/api/actors/{actor}", body, method="PUT")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def _bvh_lengths(srv: Server, sid: str, actor: int) -> dict[str, float]:
    """Segment lengths (m) from the BVH OFFSETs: a segment's length is its child joint's offset."""
    body, _ = srv.get(f"/api/sessions/{sid}/download/bvh?actor={actor}", raw=True)
    joints = {j["name"]: j for j in parse_bvh(body.decode())["joints"]}
    child = {"thigh": "shank_l", "shank": "foot_l", "upper_arm": "forearm_l", "forearm": "hand_l"}
    return {seg: float(np.linalg.norm(joints[c]["offset"])) for seg, c in child.items()}


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    suits, cal = suits_sharing_mountings(GATEWAYS)
    sessions = sessions_calibrated_for(tmp_path_factory.mktemp("actors"), cal)
    srv = Server(sessions, demo=False)
    runners = []
    try:
        srv.wait_ready(samples=False)
        runners = [suit.start_udp("127.0.0.1", srv.udp_port) for suit in suits]
        wait_until(lambda: len(srv.get("/api/nodes")) >= len(GATEWAYS) * NODES, "both suits' nodes")
        yield {"server": srv, "sessions": sessions}
    finally:
        for r in runners:
            r.stop()
        srv.stop()


def test_actors_are_listed_and_take_their_own_proportions(studio):
    srv = studio["server"]
    listed = srv.get("/api/actors")["actors"]
    assert [a["id"] for a in listed] == list(GATEWAYS)
    assert all(a["live"] and a["height_m"] == 1.75 and a["segment_lengths_m"] == {} for a in listed)
    for actor, (name, height, lengths) in ASKED.items():
        status, got = _put(srv, actor, {"name": name, "height_m": height, "segment_lengths_m": lengths})
        assert status == 200, got
        assert (got["name"], got["height_m"], got["segment_lengths_m"]) == (name, height, lengths)
        assert got["all_segment_lengths_m"]["shank"] == pytest.approx(MODEL["shank"] * height)
        assert srv.get(f"/api/actors/{actor}") == got
    # a name alone keeps the proportions
    status, got = _put(srv, 2, {"name": "Bo"})
    assert status == 200 and got["height_m"] == 1.95 and got["segment_lengths_m"] == {"forearm": 0.25}


def test_the_live_figures_have_their_proportions_at_once(studio):
    msgs = live_messages(studio["server"].base, "rate=30&source=live", 1.5)
    segments = {m["actor"]: m["segments"] for m in msgs if m["type"] == "skeleton"}
    last = {m["actor"]: m for m in msgs if m["type"] == "pose"}
    for actor in GATEWAYS:
        seg = segments[actor]
        joints = np.array(last[actor]["p_world_joint"]).reshape(-1, 3)
        thigh = np.linalg.norm(joints[seg.index("shank_l")] - joints[seg.index("thigh_l")])
        forearm = np.linalg.norm(joints[seg.index("hand_r")] - joints[seg.index("forearm_r")])
        assert thigh == pytest.approx(_expected(actor, "thigh"), abs=1e-4)
        assert forearm == pytest.approx(_expected(actor, "forearm"), abs=1e-4)


def test_two_actors_export_their_own_segment_lengths(studio):
    srv = studio["server"]
    _, meta = srv.post("/api/sessions", {"kind": "recording", "name": "two actors"})
    time.sleep(2.0)
    _, stopped = srv.post(f"/api/sessions/{meta['id']}/stop")
    studio["session"] = stopped["id"]
    lengths = {a: _bvh_lengths(srv, stopped["id"], a) for a in GATEWAYS}
    for actor in GATEWAYS:
        for seg, got in lengths[actor].items():
            assert got == pytest.approx(_expected(actor, seg), abs=1e-5), (actor, seg)
    assert lengths[1]["thigh"] != pytest.approx(lengths[2]["thigh"], abs=0.01)


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"height_m": 3.0}, ["body", "height_m"]),
        ({"height_m": 0.3}, ["body", "height_m"]),
        ({"height_m": -1.0}, ["body", "height_m"]),
        ({"height_m": "NaN"}, ["body", "height_m"]),
        ({"segment_lengths_m": {"thigh": 5.0}}, ["body", "segment_lengths_m", "thigh"]),
        ({"segment_lengths_m": {"thigh": 0.05}}, ["body", "segment_lengths_m", "thigh"]),
        ({"segment_lengths_m": {"thigh": 0.0}}, ["body", "segment_lengths_m", "thigh"]),
        ({"segment_lengths_m": {"tail": 0.3}}, ["body", "segment_lengths_m", "tail"]),
        ({"segment_lengths_m": {"thigh": "inf"}}, ["body", "segment_lengths_m", "thigh"]),
        ({"segment_lengths_m": {"thigh": 0.6}, "height_m": 1.0}, ["body", "segment_lengths_m", "thigh"]),
    ],
)
def test_bad_values_are_refused_naming_the_field(studio, body, loc):
    srv = studio["server"]
    before = srv.get("/api/actors/1")
    status, got = _put(srv, 1, body)
    assert status == 422, got
    assert any(e["loc"] == loc for e in got["detail"]), got
    assert srv.get("/api/actors/1") == before


def test_a_non_finite_token_and_an_unknown_actor_are_refused(studio):
    srv = studio["server"]
    req = urllib.request.Request(
        srv.base + "/api/actors/1",
        data=b'{"height_m": NaN}',
        method="PUT",
        headers={"Content-Type": "application/json"},
    )
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=10)
    assert e.value.code == 422 and json.loads(e.value.read())["detail"][0]["loc"] == ["body", "height_m"]
    for path in ("/api/actors/9",):
        with pytest.raises(urllib.error.HTTPError) as e:
            srv.get(path)
        assert e.value.code == 404 and "GET /api/actors" in json.loads(e.value.read())["detail"]
    status, got = _put(srv, 9, {"height_m": 1.7})
    assert status == 404, got


def test_actors_survive_a_restart_and_recordings_keep_their_proportions(studio):
    srv, sid = studio["server"], studio["session"]
    srv.stop()
    again = Server(studio["sessions"], demo=False)
    try:
        again.wait_ready(samples=False)
        for actor, (name, height, lengths) in ASKED.items():
            got = again.get(f"/api/actors/{actor}")
            assert (got["name"], got["height_m"], got["segment_lengths_m"]) == (name, height, lengths)
            assert not got["live"]
        # changing the actor now leaves the recording with the proportions it was recorded with
        status, _ = _put(again, 1, {"segment_lengths_m": {"thigh": 0.40}})
        assert status == 200
        assert _bvh_lengths(again, sid, 1)["thigh"] == pytest.approx(0.45, abs=1e-5)
        # and so does its playback
        again.post(f"/api/sessions/{sid}/playback", {"loop": True})
        msgs = live_messages(again.base, "rate=30&source=playback&actor=1", 1.5)
        seg = next(m["segments"] for m in msgs if m["type"] == "skeleton")
        joints = np.array([m for m in msgs if m["type"] == "pose"][-1]["p_world_joint"]).reshape(-1, 3)
        thigh = np.linalg.norm(joints[seg.index("shank_l")] - joints[seg.index("thigh_l")])
        assert thigh == pytest.approx(0.45, abs=1e-4)
        again.post("/api/playback/stop")
        # a reprocess with new proportions: a derived session with them, the others as recorded
        status, new = again.post(
            f"/api/sessions/{sid}/reprocess",
            {"proportions": {"1": {"height_m": 1.6, "segment_lengths_m": {"thigh": 0.50}}}},
        )
        assert status == 201
        assert _bvh_lengths(again, new["id"], 1)["thigh"] == pytest.approx(0.50, abs=1e-5)
        assert _bvh_lengths(again, new["id"], 2)["forearm"] == pytest.approx(0.25, abs=1e-5)
        assert _bvh_lengths(again, sid, 1)["thigh"] == pytest.approx(0.45, abs=1e-5)
        with pytest.raises(urllib.error.HTTPError) as e:
            again.post(
                f"/api/sessions/{sid}/reprocess",
                {"proportions": {"1": {"height_m": 1.6, "segment_lengths_m": {"thigh": 9}}}},
            )
        assert e.value.code == 422
        assert json.loads(e.value.read())["detail"][0]["loc"] == [
            "body",
            "proportions",
            "1",
            "segment_lengths_m",
            "thigh",
        ]
    finally:
        again.stop()
