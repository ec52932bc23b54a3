"""Assigning an imucap suit's nodes to other segments than they announce, against a real
``imucap serve``: a virtual suit (one gateway, 15 nodes, standing still in the N-pose, no
calibration in force so a segment's orientation is its node's) over real UDP on 127.0.0.1; its
two hand nodes are swapped over ``PUT /api/nodes/{gateway}/{node}``, the live pose follows at
once, a recorded take's export has the swapped segments, the assignment survives a restart
(and the hellos the suit sends every second), ``DELETE`` gives the announced segments back while
the take's playback and reprocessing keep the swap it was recorded with; bad requests are
refused first and change nothing."""

from __future__ import annotations

import json
import time
import urllib.error

import numpy as np
import pytest

from fusion.math import quaternion as qt
from tests.backend.conftest import suits_sharing_mountings
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import Server, live_messages, wait_until

GW = 7


def _start(sessions, suit):
    srv = Server(sessions, demo=False)
    srv.wait_ready(samples=False)
    runner = suit.start_udp("127.0.0.1", srv.udp_port)
    wait_until(
        lambda: sum(n["in_skeleton"] for n in srv.get("/api/nodes") if n["gateway_id"] == GW) == suit.n_nodes,
        "the suit's nodes in the skeleton",
    )
    return srv, runner


def _hands(srv, source: str = "live") -> dict[str, np.ndarray]:
    """The orientation (wxyz) of the actor's hands: its last pose of 1 s of ``/api/live`` (live
    or playback)."""
    msgs = live_messages(srv.base, f"rate=20&source={source}", 1.0)
    segments = next(m["segments"] for m in msgs if m["type"] == "skeleton" and m["actor"] == GW)
    pose = [m for m in msgs if m["type"] == "pose" and m["actor"] == GW][-1]
    q = np.array(pose["q_world_segment"]).reshape(-1, 4)
    return {s: q[segments.index(s)] for s in ("hand_l", "hand_r")}


def _deg(a, b) -> float:
    return float(np.degrees(qt.angle_between(np.asarray(a), np.asarray(b))).max())


def _put(srv, node, body, gw=GW):
    return srv.post(f"/api/nodes/{gw}/{node}", body, method="PUT")


def _refused(srv, node, body, gw=GW) -> tuple[int, str]:
    with pytest.raises(urllib.error.HTTPError) as exc:
        _put(srv, node, body, gw)
    return exc.value.code, json.loads(exc.value.read())["detail"]


def _csv_hands(srv, sid: str) -> dict[str, np.ndarray]:
    """The hands' orientations (wxyz, per frame) in session ``sid``'s frames CSV."""
    body, _ = srv.get(f"/api/sessions/{sid}/download/csv", raw=True)
    text = body.decode()
    header = text.splitlines()[0].split(",")
    frames = numeric_frames(text)  # a column's index in the header is its index here
    return {s: frames[:, [header.index(f"{s}.q{c}") for c in "wxyz"]] for s in ("hand_l", "hand_r")}


def _node(srv, node) -> dict:
    return next(n for n in srv.get("/api/nodes") if n["gateway_id"] == GW and n["node"] == node)


def _bad_requests_are_refused_and_change_nothing(srv, suit) -> None:
    head = suit.motion.segments.index("head")
    code, detail = _refused(srv, head, {"segment": "tail"})
    assert code == 422 and "unknown segment 'tail'" in json.dumps(detail)
    code, detail = _refused(srv, head, {"segment": "pelvis"})  # the pelvis node is on it
    assert code == 422 and "taken by node" in json.dumps(detail)
    assert _refused(srv, head, {"segment": 3})[0] == 422
    assert _refused(srv, "x", {"segment": "head"})[0] == 422
    code, detail = _refused(srv, 63, {"segment": "head"})
    assert code == 404 and "GET /api/nodes" in detail
    assert _refused(srv, 0, {"segment": "head"}, gw=GW + 1)[0] == 404
    assert _node(srv, head)["segment"] == "head" and not _node(srv, head)["segment_assigned"]
    assert not (srv.sessions / "node_segments.json").exists()


def test_swapped_hand_nodes_drive_each_others_segment_live_in_a_take_and_after_a_restart(tmp_path):
    suits, _ = suits_sharing_mountings([GW])
    suit = suits[0]
    suit.perform("npose")  # standing still: every node's orientation stays put
    sessions = tmp_path / "sessions"
    left, right = suit.motion.segments.index("hand_l"), suit.motion.segments.index("hand_r")
    srv, runner = _start(sessions, suit)
    try:
        _bad_requests_are_refused_and_change_nothing(srv, suit)
        before = _hands(srv)
        apart = _deg(before["hand_l"], before["hand_r"])
        assert apart > 20.0, apart  # the swap shows

        # hand_r is taken by the right hand's node: that one comes off first
        code, detail = _refused(srv, left, {"segment": "hand_r"})
        assert code == 422 and f"taken by node {right}" in json.dumps(detail), detail
        _put(srv, right, {"segment": None})
        _put(srv, left, {"segment": "hand_r"})
        status, nodes = _put(srv, right, {"segment": "hand_l"})
        assert status == 200
        mine = {n["node"]: n for n in nodes if n["gateway_id"] == GW}
        assert (mine[left]["segment"], mine[left]["segment_announced"], mine[left]["segment_assigned"]) == (
            "hand_r",
            "hand_l",
            True,
        )
        assert mine[right]["segment"] == "hand_l" and mine[0]["segment_assigned"] is False
        saved = json.loads((sessions / "node_segments.json").read_text())
        assert saved == {"gateways": {str(GW): {str(left): "hand_r", str(right): "hand_l"}}}

        # live: at once, each hand shows the other node's orientation
        live = _hands(srv)
        print(f"hands {apart:.1f} deg apart; swapped live: {_deg(live['hand_l'], before['hand_r']):.2f} deg")
        assert _deg(live["hand_l"], before["hand_r"]) < 5.0 and _deg(live["hand_r"], before["hand_l"]) < 5.0

        # a take recorded now exports with the swapped segments
        _, meta = srv.post("/api/sessions", {"kind": "recording", "name": "swapped hands"})
        time.sleep(1.5)
        _, meta = srv.post(f"/api/sessions/{meta['id']}/stop")
        assert meta["node_segments"] == {str(GW): {str(left): "hand_r", str(right): "hand_l"}}
        recorded = {(n["node"], n["segment"]) for n in meta["nodes"]}
        assert {(left, "hand_r"), (right, "hand_l")} <= recorded
        q = _csv_hands(srv, meta["id"])
        print(f"export: {len(q['hand_l'])} frames, hand_l {_deg(q['hand_l'], before['hand_r']):.2f} deg off")
        assert len(q["hand_l"]) > 50
        assert _deg(q["hand_l"], before["hand_r"]) < 5.0 and _deg(q["hand_r"], before["hand_l"]) < 5.0
    finally:
        runner.stop()
        srv.stop()

    # a restart: the saved assignment is in force again as the nodes say hello
    srv, runner = _start(sessions, suit)
    try:
        assert (_node(srv, left)["segment"], _node(srv, right)["segment"]) == ("hand_r", "hand_l")
        live = _hands(srv)
        assert _deg(live["hand_l"], before["hand_r"]) < 5.0
        # DELETE: back to what they announce
        for n in (left, right):
            with_delete = srv.post(f"/api/nodes/{GW}/{n}", method="DELETE")
            assert with_delete[0] == 200
        assert (_node(srv, left)["segment"], _node(srv, right)["segment"]) == ("hand_l", "hand_r")
        assert not _node(srv, left)["segment_assigned"]
        assert json.loads((sessions / "node_segments.json").read_text()) == {"gateways": {}}
        live = _hands(srv)
        assert _deg(live["hand_l"], before["hand_l"]) < 5.0

        # the take keeps the segments it was recorded with: its playback and a reprocessing
        # (from 0.4 s: warmed up from the packets, not from the filter state saved at the start,
        # which names the segments too)
        status, _ = srv.post(f"/api/sessions/{meta['id']}/playback", {"speed": 1.0, "position_s": 0.4})
        assert status == 200
        played = _hands(srv, "playback")
        srv.post("/api/playback/stop")
        assert (
            _deg(played["hand_l"], before["hand_r"]) < 5.0 and _deg(played["hand_r"], before["hand_l"]) < 5.0
        )
        status, derived = srv.post(f"/api/sessions/{meta['id']}/reprocess", {"method": "imucap"})
        assert status == 201 and derived["node_segments"] == meta["node_segments"]
    finally:
        runner.stop()
        srv.stop()
