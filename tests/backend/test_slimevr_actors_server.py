"""SlimeVR boards grouped into actors against a real ``imucap serve`` over real UDP: the
third-party emulator and two boards of our own arrive as one actor; a board moved to another
actor over the API (``PUT /api/trackers/{mac}``) with a segment once per actor (422 otherwise);
a recording of the grouped actor exports every tracker (CSV); the grouping survives a restart
and a reconnect from another address."""

from __future__ import annotations

import time
import urllib.error

import numpy as np

from backend.ingest.slimevr_actors import DEFAULT_ACTOR
from backend.protocol import slimevr as sv
from fusion.math import quaternion as qt
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import running_server, wait_until
from tests.backend.slimevr_helpers import EMULATOR_MAC, Emulator, SocketBoard

MAC_A, MAC_B = bytes([2, 0, 0, 0, 0, 0xA]), bytes([2, 0, 0, 0, 0, 0xB])
A, B = sv.mac_text(MAC_A), sv.mac_text(MAC_B)
SEGMENTS = {
    (EMULATOR_MAC, 0): "pelvis",
    (EMULATOR_MAC, 1): "chest",
    (A, 0): "thigh_l",
    (A, 1): "shank_l",
    (B, 0): "thigh_r",
    (B, 1): "shank_r",
}


def _actors(srv) -> dict[str, int]:
    return {b["mac"]: b["actor"] for b in srv.get("/api/trackers")["boards"]}


def _put(srv, path: str, body: dict) -> int:
    try:
        return srv.post(path, body, method="PUT")[0]
    except urllib.error.HTTPError as exc:
        return exc.code


def _send_all(emu, boards, t: float) -> None:
    emu.set(0, qt.from_axis_angle([0, 0, 1], 0.3 * t))
    emu.set(1, qt.from_axis_angle([0, 1, 0], 0.2 * t))
    for b in boards:
        b.send(qt.from_axis_angle([1, 0, 0], 0.4 * t))


def test_boards_arrive_as_one_actor_move_record_and_survive_a_restart(tmp_path):
    sessions = tmp_path / "sessions"
    with running_server(sessions, samples=False, demo=False) as srv:
        boards = [SocketBoard(srv.slimevr_port, m) for m in (MAC_A, MAC_B)]
        with Emulator(srv.slimevr_port, 2) as emu:
            for b in boards:
                b.hello()

            def all_in():
                for b in boards:
                    b.send()
                listing = srv.get("/api/trackers")
                n = sum(len(b["trackers"]) for b in listing["boards"])
                return n == 6 and listing

            listing = wait_until(all_in, "3 boards, 6 trackers")
            assert set(_actors(srv).values()) == {DEFAULT_ACTOR} == {listing["default_actor"]}
            nodes = [n for n in srv.get("/api/nodes") if n["mac"] is not None]
            assert {n["gateway_id"] for n in nodes} == {DEFAULT_ACTOR} and len(nodes) == 6
            for (mac, sensor), seg in SEGMENTS.items():
                assert _put(srv, f"/api/trackers/{mac}/{sensor}", {"segment": seg}) == 200
            # a segment once per actor: the pelvis is the emulator's
            assert _put(srv, f"/api/trackers/{B}/1", {"segment": "pelvis"}) == 422
            # board B moved to a new actor: there the pelvis is free; back, it is taken
            new = srv.get("/api/trackers")["new_actor"]
            assert new != DEFAULT_ACTOR
            assert _put(srv, f"/api/trackers/{B}", {"actor": new}) == 200
            assert _actors(srv)[B] == new
            assert {n["gateway_id"] for n in srv.get("/api/nodes") if n["mac"] == B} <= {new}
            assert _put(srv, f"/api/trackers/{B}/1", {"segment": "pelvis"}) == 200
            assert _put(srv, f"/api/trackers/{B}", {"actor": DEFAULT_ACTOR}) == 422
            assert _put(srv, f"/api/trackers/{B}/1", {"segment": "shank_r"}) == 200
            assert _put(srv, f"/api/trackers/{B}", {"actor": DEFAULT_ACTOR}) == 200
            assert _put(srv, "/api/trackers/0a:0b:0c:0d:0e:0f", {"actor": new}) == 404
            assert _put(srv, f"/api/trackers/{A}", {"actor": 70000}) == 422

            def back_in():
                _send_all(emu, boards, 0.0)
                nodes = [n for n in srv.get("/api/nodes") if n["mac"] is not None and n["in_skeleton"]]
                return len(nodes) == 6 and {n["gateway_id"] for n in nodes} == {DEFAULT_ACTOR} and nodes

            wait_until(back_in, "the 6 trackers in one actor's skeleton")
            # a recording of the grouped actor: the CSV has every tracker's segment turning
            _, meta = srv.post("/api/sessions", {"kind": "recording", "name": "grouped"})
            t0 = time.monotonic()
            while (t := time.monotonic() - t0) < 3.0:
                _send_all(emu, boards, t)
                time.sleep(0.05)
            _, meta = srv.post(f"/api/sessions/{meta['id']}/stop")
        assert {m: e["actor"] for m, e in meta["slimevr_actors"].items()} == {
            EMULATOR_MAC: DEFAULT_ACTOR,
            A: DEFAULT_ACTOR,
            B: DEFAULT_ACTOR,
        }
        body, _ = srv.get(f"/api/sessions/{meta['id']}/download/csv?actor={DEFAULT_ACTOR}", raw=True)
        header = body.decode().splitlines()[0].split(",")
        frames = numeric_frames(body.decode())
        for seg in SEGMENTS.values():
            q = frames[:, [header.index(f"{seg}.q{c}") for c in "wxyz"]]
            turned = np.degrees(qt.angle_between(q[0], q[-1]))
            print(f"{seg}: {len(q)} frames, turned {turned:.1f} deg")
            assert np.isfinite(q).all() and turned > 20.0, seg
        assert _put(srv, f"/api/trackers/{A}", {"actor": DEFAULT_ACTOR + 7}) == 200

        def a_moved():
            boards[0].send()
            found = [
                b for b in srv.get("/api/trackers")["boards"] if b["mac"] == A and len(b["trackers"]) == 2
            ]
            return found and found[0]

        moved = wait_until(a_moved, "board A in its new actor")
        assert moved["actor"] == DEFAULT_ACTOR + 7
        nodes_a = {t["sensor"]: t["node"] for t in moved["trackers"]}
        for b in boards:
            b.close()
    # a restart, and board A back from another address: in its actor, same node ids and segments
    with running_server(sessions, samples=False, demo=False) as srv:
        board = SocketBoard(srv.slimevr_port, MAC_A)
        board.hello()

        def a_back():
            board.send()
            found = [
                b for b in srv.get("/api/trackers")["boards"] if b["mac"] == A and len(b["trackers"]) == 2
            ]
            return found and found[0]

        got = wait_until(a_back, "board A back")
        board.close()
        assert got["actor"] == DEFAULT_ACTOR + 7
        assert {t["sensor"]: t["node"] for t in got["trackers"]} == nodes_a
        assert {t["sensor"]: t["segment"] for t in got["trackers"]} == {0: "thigh_l", 1: "shank_l"}
        assert srv.get("/api/trackers")["actors"][B] == DEFAULT_ACTOR  # known, not connected
