"""One calibration per actor, in a real server.

A real ``imucap serve`` (no demo) gets two virtual suits whose sensors are mounted differently
(gateways 1 and 2, 15 nodes, 100 Hz) over real UDP on 127.0.0.1. The calibration in force at the
start is an old ``calibration_current.json`` holding one calibration only: suit 1's mountings.
Actor 1 walks; actor 2 stands in the N-pose, so its legs must point straight down. The wizard
calibrates actor 2 (``actor: 2``): actor 1's calibration (the default) is unchanged and actor 2's
figure stands upright, where before its legs pointed anywhere. A 3-s recording holds both
calibrations and exports (and plays back) actor 2 with its own; after a restart actor 2's own is
back in force; dropping it makes actor 2 fall back to the default.
"""

from __future__ import annotations

import json
import time
import urllib.error

import numpy as np
import pytest

from tests.backend.conftest import suits_with_own_mountings
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import Server, live_messages

NODES = 15
RECORD_S = 3.0
#: each leg segment runs from its joint to the next one's: hip -> knee -> ankle
LEGS = (("thigh_l", "shank_l"), ("shank_l", "foot_l"), ("thigh_r", "shank_r"), ("shank_r", "foot_r"))
UPRIGHT_DEG = 15.0  # a leg segment of a figure standing in the N-pose is within this of straight down


def _leg_tilt_deg(segments, p_world_joint: np.ndarray) -> np.ndarray:
    """Angle of each leg segment of :data:`LEGS` from straight down, deg ``(..., 4)``; joints
    ``(..., S, 3)`` m, world ENU (z up)."""
    idx = list(segments).index
    out = []
    for a, b in LEGS:
        d = p_world_joint[..., idx(b), :] - p_world_joint[..., idx(a), :]
        out.append(np.rad2deg(np.arccos(np.clip(-d[..., 2] / np.linalg.norm(d, axis=-1), -1, 1))))
    return np.stack(out, axis=-1)


def _live(srv: Server, actor: int, seconds: float = 1.5, source: str = "live") -> dict:
    """``actor``'s poses from ``/api/live`` over ``seconds``: ``segments``, ``t`` (P,) s (its gateway
    clock), ``q`` (P, S, 4) wxyz, ``joints`` (P, S, 3) m."""
    segments, poses = None, []
    for m in live_messages(srv.base, f"rate=30&source={source}&actor={actor}", seconds):
        if m["type"] == "skeleton":
            segments = m["segments"]
        elif m["type"] == "pose" and segments is not None:
            poses.append(m)
    assert poses, f"no {source} poses of actor {actor}"
    return {
        "segments": segments,
        "t": np.array([m["t"] for m in poses]),
        "q": np.array([np.reshape(m["q_world_segment"], (-1, 4)) for m in poses]),
        "joints": np.array([np.reshape(m["p_world_joint"], (-1, 3)) for m in poses]),
    }


def _live_both(srv: Server) -> dict:
    """:func:`_live` of actors 1 and 2 over the same 1.5 s (two WebSockets at once)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        got = {a: pool.submit(_live, srv, a) for a in (1, 2)}
        return {a: f.result() for a, f in got.items()}


def _tilt(poses: dict) -> np.ndarray:
    """Median leg tilts of :func:`_live` poses or :func:`_frames`, deg (4,)."""
    return np.median(_leg_tilt_deg(poses["segments"], poses["joints"]), axis=0)


def _error_deg(poses: dict, suit) -> float:
    """Median angle between the segments' orientations and the walking ``suit``'s truth, deg
    (its jitter-free gateway clock gives each pose's tick exactly)."""
    from fusion.math import quaternion as qt

    m = suit.motion
    k = np.round((poses["t"] - suit.gateway_t0_us * 1e-6) * suit.params.rate_hz).astype(int)
    idx = [poses["segments"].index(s) for s in m.segments]
    return float(
        np.median(np.rad2deg(qt.angle_between(poses["q"][:, idx], m.q_world_segment[k % m.n_samples])))
    )


def _wait(pred, timeout: float = 30.0, what: str = "") -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return
        time.sleep(0.2)
    raise TimeoutError(what)


def _frames(csv_text: str) -> dict:
    """A frames CSV as :func:`_live` poses (``t`` from ``t_gateway``)."""
    head = csv_text.splitlines()[0].split(",")
    data = numeric_frames(csv_text)
    segments = [h[: -len(".qw")] for h in head if h.endswith(".qw")]
    q = [[head.index(f"{s}.q{c}") for c in "wxyz"] for s in segments]
    joints = [[head.index(f"{s}.joint_{c}_m") for c in "xyz"] for s in segments]
    return {
        "segments": segments,
        "t": data[:, head.index("t_gateway")],
        "q": data[:, q],
        "joints": data[:, joints],
    }


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    suits, cals = suits_with_own_mountings((1, 2))
    suits[1].perform("npose")  # actor 2 stands in the N-pose from its first second on
    sessions = tmp_path_factory.mktemp("peractor") / "sessions"
    sessions.mkdir()
    (sessions / "calibration_current.json").write_text(  # the old format: one calibration, no "actors"
        json.dumps({"source": "test: suit 1's mountings", "calibration": cals[1].to_dict()})
    )
    out = {"cals": cals, "sessions": sessions, "suit_1": suits[0]}
    srv = Server(sessions, demo=False)
    runners = []
    try:
        srv.wait_ready(samples=False)
        runners = [s.start_udp("127.0.0.1", srv.udp_port) for s in suits]
        _wait(lambda: len(srv.get("/api/nodes")) == 2 * NODES, what="both suits' nodes")
        time.sleep(1.5)  # actor 2 has blended into the N-pose (1 s) and its filters settled
        out["health_before"] = srv.get("/api/health")["calibration"]
        out["live_before"] = _live_both(srv)
        # the wizard calibrates actor 2: an N-pose, facing given
        status, _ = srv.post("/api/calibration/start", {"name": "actor 2", "facing_deg": 0, "actor": 2})
        assert status == 201
        _wait(lambda: srv.get("/api/calibration")["captured_s"] > 0.5, what="the wizard's first samples")
        status, _ = srv.post("/api/calibration/step/npose", {"duration_s": 2})
        assert status == 202
        _wait(
            lambda: srv.get("/api/calibration/step/npose")["state"] != "capturing", what="the N-pose window"
        )
        status, out["result"] = srv.post("/api/calibration/result")
        assert status == 200, out["result"]
        status, out["accept"] = srv.post("/api/calibration/accept")
        assert status == 200
        out["health_after"] = srv.get("/api/health")["calibration"]
        out["current"] = json.loads((sessions / "calibration_current.json").read_text())
        out["live_after"] = _live_both(srv)
        # a recording of both actors, its exports and its playback
        _, meta = srv.post("/api/sessions", {"kind": "recording", "name": "two actors"})
        time.sleep(RECORD_S)
        _, out["recording"] = srv.post(f"/api/sessions/{meta['id']}/stop")
        sid = meta["id"]
        out["frames"] = {
            a: _frames(srv.get(f"/api/sessions/{sid}/download/csv?actor={a}", raw=True)[0].decode())
            for a in (1, 2)
        }
        out["json"] = json.loads(srv.get(f"/api/sessions/{sid}/download/json", raw=True)[0])
        # reprocessed with the calibration session: its result is actor 2's own
        status, out["derived"] = srv.post(
            f"/api/sessions/{sid}/reprocess", {"calibration_session": out["accept"]["session_id"]}
        )
        assert status == 201, out["derived"]
        out["derived_frames"] = _frames(
            srv.get(f"/api/sessions/{out['derived']['id']}/download/csv?actor=2", raw=True)[0].decode()
        )
        srv.post(f"/api/sessions/{sid}/playback", {"speed": 1.0})
        out["playback"] = _live(srv, 2, source="playback")
        srv.post("/api/playback/stop")
        for r in runners:
            r.stop()
        srv.stop()
        # a restart: actor 2's own calibration is back in force
        srv = Server(sessions, demo=False)
        srv.wait_ready(samples=False)
        runners = [s.start_udp("127.0.0.1", srv.udp_port) for s in suits]
        _wait(lambda: len(srv.get("/api/nodes")) == 2 * NODES, what="both suits' nodes after the restart")
        time.sleep(1.0)
        out["health_restart"] = srv.get("/api/health")["calibration"]
        out["live_restart"] = _live(srv, 2)
        # dropping actor 2's own: back to the default
        req = urllib.request.Request(srv.base + "/api/calibration/actors/2", method="DELETE")
        with urllib.request.urlopen(req, timeout=30) as r:
            out["dropped"] = json.loads(r.read())
        time.sleep(0.3)
        out["live_dropped"] = _live(srv, 2)
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=30)
        out["drop_again"] = (e.value.code, json.loads(e.value.read())["detail"])
        yield out
    finally:
        for r in runners:
            r.stop()
        srv.stop()


def test_the_default_alone_leaves_actor_2_with_the_wrong_mountings(run):
    assert run["health_before"]["in_force"] and run["health_before"]["actors"] == []
    assert run["health_before"]["source"] == "test: suit 1's mountings"  # the old file is read
    tilt, err_1 = _tilt(run["live_before"][2]), _error_deg(run["live_before"][1], run["suit_1"])
    print(
        f"with suit 1's calibration for both: actor 2's leg tilt median {tilt.round(1)} deg; "
        f"actor 1's segment error median {err_1:.1f} deg"
    )
    assert tilt.max() > 2 * UPRIGHT_DEG and err_1 < 10


def test_calibrating_actor_2_leaves_actor_1_and_the_default_alone(run):
    cals = run["cals"]
    assert run["accept"]["actor"] == 2 and run["accept"]["default"] is False
    h = run["health_after"]
    assert h["in_force"] and h["actors"] == [2] and h["source"] == "test: suit 1's mountings"
    assert h["actor_sources"]["2"].startswith("calibration session")
    cur = run["current"]
    assert np.allclose(cur["calibration"]["q_segment_sensor_wxyz"], cals[1].q_segment_sensor)  # the default
    assert list(cur["actors"]) == ["2"]
    assert cur["actors"]["2"]["calibration"] == run["result"]["calibration"]
    tilt, err_1 = _tilt(run["live_after"][2]), _error_deg(run["live_after"][1], run["suit_1"])
    print(
        f"after calibrating actor 2: its leg tilt median {tilt.round(1)} deg; "
        f"actor 1's segment error median {err_1:.1f} deg"
    )
    assert np.all(tilt < UPRIGHT_DEG) and err_1 < 10  # actor 2 stands upright, actor 1 as before


def test_a_recording_holds_and_exports_each_actors_own_calibration(run):
    from backend.sessions.processing import process_nodes, read_samples
    from fusion.calibration.result import CalibrationResult

    rec = run["recording"]
    folder = run["sessions"] / rec["id"]
    assert rec["state"] == "complete" and rec["calibration_actors"] == [2]
    default = CalibrationResult.from_dict(json.loads((folder / "calibration.json").read_text()))
    own = CalibrationResult.from_dict(json.loads((folder / "calibration_actor_2.json").read_text()))
    assert np.allclose(default.q_segment_sensor, run["cals"][1].q_segment_sensor)
    accepted = CalibrationResult.from_dict(run["result"]["calibration"])
    assert np.allclose(own.q_segment_sensor, accepted.q_segment_sensor) and own.segments == accepted.segments
    assert run["json"]["calibration_actors"]["2"] == own.to_dict()
    exported = _tilt(run["frames"][2])
    # what the default would give actor 2 (the same raw data, processed here)
    nodes, _ = read_samples(folder / "raw.imucraw")
    p = process_nodes(nodes, actor=2, calibration=default)
    with_default = _tilt({"segments": list(p.segments), "joints": p.p_world_joint})
    err_1 = _error_deg(run["frames"][1], run["suit_1"])
    played = _tilt(run["playback"])
    print(
        f"actor 2's leg tilt median: export {exported.round(1)} deg, with the default {with_default.round(1)} "
        f"deg, playback {played.round(1)} deg; actor 1's export: segment error median {err_1:.1f} deg"
    )
    assert np.all(exported < UPRIGHT_DEG) and with_default.max() > 2 * UPRIGHT_DEG
    assert err_1 < 10  # actor 1: the default, as before
    assert np.all(played < UPRIGHT_DEG)


def test_the_calibration_session_and_a_reprocessed_recording_keep_it_actor_2s(run):
    from fusion.calibration.result import CalibrationResult

    cal_sid = run["accept"]["session_id"]
    cal_folder = run["sessions"] / cal_sid
    meta = json.loads((cal_folder / "meta.json").read_text())
    assert meta["actor"] == 2 and meta["accepted"] and meta["accepted_as_default"] is False
    assert (cal_folder / "calibration_actor_2.json").is_file()
    d = run["derived"]
    assert d["calibration_from"] == cal_sid and d["calibration_actors"] == [2]
    folder = run["sessions"] / d["id"]
    default = CalibrationResult.from_dict(json.loads((folder / "calibration.json").read_text()))
    own = CalibrationResult.from_dict(json.loads((folder / "calibration_actor_2.json").read_text()))
    accepted = CalibrationResult.from_dict(run["result"]["calibration"])
    assert np.allclose(default.q_segment_sensor, run["cals"][1].q_segment_sensor)  # the recording's default
    assert np.allclose(own.q_segment_sensor, accepted.q_segment_sensor)
    assert np.all(_tilt(run["derived_frames"]) < UPRIGHT_DEG)


def test_a_restart_puts_actor_2s_own_back_in_force_and_it_can_be_dropped(run):
    h = run["health_restart"]
    assert h["actors"] == [2] and h["in_force"] and h["source"] == "test: suit 1's mountings"
    assert h["actor_sources"]["2"].startswith("calibration session")
    restarted, dropped = _tilt(run["live_restart"]), _tilt(run["live_dropped"])
    print(
        f"actor 2's leg tilt median after the restart {restarted.round(1)} deg, its own dropped "
        f"{dropped.round(1)} deg"
    )
    assert np.all(restarted < UPRIGHT_DEG)
    assert run["dropped"]["actors"] == [] and run["dropped"]["in_force"]
    assert dropped.max() > 2 * UPRIGHT_DEG  # the default again: wrong
    code, detail = run["drop_again"]
    assert code == 404 and "actor 2 has no calibration of its own" in detail
