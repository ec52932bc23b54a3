"""The live pipeline (fusion -> calibration -> skeleton -> poses) and the calibration wizard,
without a server: the virtual suit's packets fed straight into an Ingest; a synthetic still suit."""

from __future__ import annotations

import heapq
import time
from types import SimpleNamespace

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.ingest import Ingest
from backend.ingest.samples import SampleBatch
from backend.live.pipeline import LivePipeline
from backend.live.poses import PoseHub
from backend.live.wizard import CalibrationWizard
from backend.protocol.layout import NodeConfig, Status
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.calibration.result import CalibrationResult
from fusion.math import quaternion as qt
from fusion.skeleton.live_root import MAX_STEP_S, LiveRoot
from fusion.skeleton.rig import Rig
from fusion.skeleton.segments import ALL_SEGMENTS, BODY_SEGMENTS


def test_fast_pose_positions_match_forward_kinematics():
    rig = Rig(BODY_SEGMENTS)
    q = qt.random_quat(np.random.default_rng(0), (len(rig.segments),))
    j, e, s = rig.pose_positions(q)
    fk = rig.forward_kinematics(q[None])
    assert np.allclose(j, fk.joints[0]) and np.allclose(e, fk.ends[0]) and np.allclose(s, fk.sites[0])


def test_pipeline_follows_the_suit_and_never_emits_nan(small_suit_factory):
    suit = small_suit_factory(seed=2)
    ing, hub = Ingest(), PoseHub()
    cal = CalibrationResult.identity(suit.motion.segments).replace(
        q_segment_sensor=suit.motion.q_segment_sensor
    )
    pipe = LivePipeline(hub, ing.configs, calibration=cal)
    ing.add_sample_listener(pipe.on_samples)
    poses = []
    hub.subscribe(poses.append)
    for p in suit.packets(duration_s=8.0):
        ing.feed_datagram(p.payload)
    ing.flush(force=True)
    assert len(poses) > 500 and pipe.nan_replaced == 0
    for p in poses:
        assert np.all(np.isfinite(p.q_world_segment)) and np.all(np.isfinite(p.p_world_joint))
    truth = suit.truth()
    t_true = truth["t"] + (poses[0].t - truth["t"][0])  # gateway-clock offset (approximately)
    errs = []
    for p in poses[len(poses) // 2 :]:
        k = int(np.argmin(np.abs(t_true - p.t)))
        errs.append(np.rad2deg(qt.angle_between(p.q_world_segment[:15], truth["q_world_segment"][k])))
    med = np.median(np.array(errs), axis=0)
    print("live segment orientation error, median deg:", np.round(med, 1))
    assert np.all(med < 15.0)
    # the figure stands on the floor: never sinks through it, the pelvis well above it
    z = np.array([p.p_world_joint[:, 2] for p in poses])
    assert np.all(z.min(axis=1) > -0.1) and np.all(z[:, 0] > 0.3)


def test_three_suits_are_three_actors_on_their_own_clocks():
    """Three 40-node suits (gateways 1-3, uncalibrated, as in the soak) into one pipeline: three
    actors, each posed from its own nodes on its own clock, each root where a walk takes it.
    Before: consecutive poses carried the three gateways' clocks, the one figure (the first
    suit's nodes) coasted by the clocks' differences, kilometres within seconds."""
    suits = [
        VirtualSuit.from_bvh(
            params=SuitParams(gateway_id=g, seed=g, hands=True, loop=True, jitter_s=0.0),
            segments=ALL_SEGMENTS[:40],
        )
        for g in (1, 2, 3)
    ]
    ing, hub = Ingest(), PoseHub()
    pipe = LivePipeline(hub, ing.configs)
    ing.add_sample_listener(pipe.on_samples)
    poses = []
    hub.subscribe(poses.append)
    for p in heapq.merge(*[s.packets(duration_s=10.0) for s in suits]):
        ing.feed_datagram(p.payload)
    by_actor: dict = {}
    for p in poses:
        by_actor.setdefault(getattr(p, "actor", None), []).append(p)
    for actor, ps in by_actor.items():
        t = np.array([p.t for p in ps])
        root = np.array([p.p_world_root for p in ps])
        moved = np.linalg.norm(root[:, :2] - root[0, :2], axis=1).max()
        print(
            f"actor {actor}: {len(ps)} poses, dt {np.diff(t).min():.3f}..{np.diff(t).max():.3f} s, "
            f"root moved at most {moved:.1f} m"
        )
        assert np.allclose(np.diff(t), 0.01, atol=1e-6), actor  # one clock, one tick per pose
        assert moved < 10.0, actor
        assert len(ps[-1].segments) == 45 and [p.seq for p in ps] == list(range(1, len(ps) + 1))
    assert sorted(by_actor) == [1, 2, 3] and all(len(ps) == 1000 for ps in by_actor.values())
    assert len(pipe.nodes()) == 120 and all(n["in_skeleton"] for n in pipe.nodes())
    assert [(a["actor"], a["segments"]) for a in pipe.stats()["actors"]] == [(1, 40), (2, 40), (3, 40)]


def _segment_errors_deg(poses, suit, ticks) -> np.ndarray:
    """Per pose of ``suit``'s actor whose newest sample is one of ``ticks`` (a range of suit ticks),
    the angle between each segment's orientation and the suit's truth, deg ``(P, 15)``."""
    m = suit.motion
    ps = [p for p in poses if p.actor == suit.params.gateway_id]
    idx = [ps[0].segments.index(seg) for seg in m.segments]
    out = []
    for p in ps:
        k = int(round((p.t - suit.gateway_t0_us * 1e-6) * suit.params.rate_hz))  # jitter-free suits: exact
        if k in ticks:
            out.append(
                np.rad2deg(qt.angle_between(p.q_world_segment[idx], m.q_world_segment[k % m.n_samples]))
            )
    return np.array(out)


def test_two_suits_mounted_differently_each_follow_their_own_calibration():
    """Two suits whose sensors are mounted differently (gateways 1 and 2, 40-170 deg apart per
    node) into one pipeline whose default calibration is suit 1's. With that one calibration for
    every actor (the behaviour before per-actor calibrations) actor 2's segments are off by
    about 130 deg; with actor 2's own calibration both figures follow their suits within a few
    degrees; dropping actor 2's own makes it fall back to the default (wrong again)."""
    from tests.backend.conftest import suits_with_own_mountings

    suits, cals = suits_with_own_mountings((1, 2))
    packets = list(heapq.merge(*[s.packets(duration_s=6.0) for s in suits]))
    runs = {}
    for name in ("one calibration", "per actor"):
        ing, hub = Ingest(), PoseHub()
        pipe = LivePipeline(hub, ing.configs, calibration=cals[1])
        if name == "per actor":
            pipe.set_calibration(cals[2], actor=2)  # before the actor's first sample
        ing.add_sample_listener(pipe.on_samples)
        poses = []
        hub.subscribe(poses.append)
        runs[name] = (ing, pipe, poses)
    for pkt in packets:
        if pkt.send_time >= 4.0 and runs["per actor"][1].actor_calibrations:
            runs["per actor"][1].set_calibration(None, actor=2)  # from 4 s on: back to the default
        for ing, _, _ in runs.values():
            ing.feed_datagram(pkt.payload)
    for ing, _, _ in runs.values():
        ing.flush(force=True)
    converged, dropped = range(200, 400), range(420, 600)  # ticks: 2-4 s, and after the drop
    med = {
        name: {g: float(np.median(_segment_errors_deg(poses, suits[g - 1], converged))) for g in (1, 2)}
        for name, (_, _, poses) in runs.items()
    }
    after_drop = float(np.median(_segment_errors_deg(runs["per actor"][2], suits[1], dropped)))
    print(
        "segment orientation error, median deg:", med, "actor 2 after dropping its own:", round(after_drop, 1)
    )
    assert med["one calibration"][1] < 10 and med["one calibration"][2] > 60  # one for all: actor 2 wrong
    assert med["per actor"][1] < 10 and med["per actor"][2] < 10  # each its own: both right
    assert after_drop > 60
    pipe = runs["per actor"][1]
    assert pipe.actor_calibrations == {} and pipe.calibration_of(2) is cals[1] is pipe.calibration
    pipe.set_calibration(cals[2], actor=2)
    assert pipe.calibration_of(2) is cals[2] and pipe.calibration_of(1) is cals[1]
    assert all(n["calibrated"] for n in pipe.nodes()) and len(pipe.nodes()) == 30
    for bad in (-1, 70000, "2", 2.5):
        with pytest.raises(ValueError, match="gateway id"):
            pipe.set_calibration(cals[2], actor=bad)


def test_a_long_gap_does_not_carry_the_coasting_root_away():
    """A root that coasts (no foot standing) across a long gap between two poses (a silent suit,
    a clock jump) moves at most MAX_STEP_S at its last speed."""
    rig = Rig(BODY_SEGMENTS)
    sites = rig.pose_positions(np.tile(qt.IDENTITY, (len(rig.segments), 1)))[2]
    root = LiveRoot([site.name for site in rig.skeleton.sites])
    standing, flying = {"l": True, "r": True}, {"l": False, "r": False}
    for k in range(20):  # the feet pinned while the body moves on at 1 m/s
        r = root.step(sites - [0.01 * k, 0.0, 0.0], standing, 0.01)
    assert root.vel[0] == pytest.approx(1.0, abs=0.01)
    r_gap = root.step(sites - [0.2, 0.0, 0.0], flying, 300.0)
    assert np.linalg.norm(r_gap - r) == pytest.approx(MAX_STEP_S * 1.0, abs=0.01)


def test_a_bad_pose_leaves_the_live_root_where_it_was():
    """Sites with a NaN (a node that sent garbage): the root stays, at rest, and the next good
    pose carries on from there."""
    rig = Rig(BODY_SEGMENTS)
    sites = rig.pose_positions(np.tile(qt.IDENTITY, (len(rig.segments), 1)))[2]
    root = LiveRoot([site.name for site in rig.skeleton.sites])
    standing = {"l": True, "r": True}
    for k in range(10):  # the feet pinned while the body moves on at 1 m/s
        r = root.step(sites - [0.01 * k, 0.0, 0.0], standing, 0.01)
    bad = sites - [0.09, 0.0, 0.0]
    bad[[s.name for s in rig.skeleton.sites].index("heel_l")] = np.nan
    r_bad = root.step(bad, standing, 0.01)
    np.testing.assert_array_equal(r_bad, r)
    assert np.all(root.vel == 0.0)
    r_next = root.step(sites - [0.1, 0.0, 0.0], standing, 0.01)
    assert np.all(np.isfinite(r_next)) and np.linalg.norm(r_next - r) < 0.05


def test_live_support_matches_the_batch_rule_between_stances():
    """The live root's stance (``LiveRoot.support``) fills the gaps as the offline
    ``fusion.skeleton.root_motion.detect_support`` does: the calmer foot, none in flight."""
    from fusion.skeleton.root_motion import detect_support
    from tests.fusion.test_root_motion import RATE, _pivot_and_swing

    g_l, a_l, g_r, a_r = _pivot_and_swing(60)
    pelvis = np.tile([0.0, 0.0, 9.81], (60, 1))
    pelvis[30:] = [0.0, 0.0, 0.2]  # flight from sample 30
    batch = detect_support(g_l, a_l, g_r, a_r, RATE, acc_pelvis=pelvis)
    root = LiveRoot([site.name for site in Rig(BODY_SEGMENTS).skeleton.sites])
    live = np.array(
        [
            [
                v
                for v in root.support(
                    {"l": (g_l[t], a_l[t]), "r": (g_r[t], a_r[t]), "pelvis": (None, pelvis[t])}
                ).values()
            ]
            for t in range(60)
        ]
    )
    assert live[:28, 0].all() and not live[:, 1].any() and not live[36:, 0].any()
    # same flags as the batch rule away from the flight's edges (the live windows look back only)
    keep = np.r_[0:28, 36:60]
    assert np.array_equal(live[keep, 0], batch[0][keep]) and np.array_equal(live[keep, 1], batch[1][keep])
    # without a pelvis node there is no flight test: the calmer foot carries on
    root = LiveRoot([site.name for site in Rig(BODY_SEGMENTS).skeleton.sites])
    assert all(root.support({"l": (g_l[t], a_l[t]), "r": (g_r[t], a_r[t])})["l"] for t in range(60))


def test_the_wizard_calibrates_one_actor_on_its_own_clock():
    """Two suits feed the wizard: it captures the one given (or the first that delivers) and
    places the step windows on that suit's clock, whatever the other suit's clock says."""
    rng = np.random.default_rng(2)
    cfgs = {(gw, i): NodeConfig(i, s, 100) for gw in (1, 2) for i, s in enumerate(BODY_SEGMENTS)}
    for actor in (None, 2):
        w = CalibrationWizard()
        w.begin("cal", facing_deg=0.0, actor=actor)
        w.set_configs(cfgs)
        suits = {gw: _still_suit(rng, 0, 800, gw=gw, t0=500.0 * (gw - 1)) for gw in (2, 1)}  # gateway 2 first
        mount = suits[actor or 2][1]
        for k in range(800):
            for gw in (2, 1):
                w.on_samples(suits[gw][0][k])
            if k == 100:
                w.start_step("still", 2.0)
            elif k == 400:
                assert w.steps["still"]["state"] == "done", w.steps["still"]
                w.start_step("npose", 2.0)
        assert w.actor == (actor or 2) and w.status()["actor"] == w.actor
        assert w.steps["npose"]["state"] == "done", w.steps["npose"]
        res = w.compute()
        assert np.all(np.rad2deg(qt.angle_between(res.q_segment_sensor, mount)) < 5.0)


def test_the_quick_wizard_keeps_the_magnetometer_calibration_in_force():
    """Still + N-pose, no rotate step: the hard and soft iron of the calibration in force stay
    (segment by segment), and the signals are corrected with them; with none in force, none."""
    rng = np.random.default_rng(5)
    cfgs = {(1, i): NodeConfig(i, s, 100) for i, s in enumerate(BODY_SEGMENTS)}
    batches, mount = _still_suit(rng, 0, 800)
    hard = rng.normal(0, 15, (len(BODY_SEGMENTS), 3))
    for b in batches:  # the suit's magnetometers have that hard iron
        b.mag[:] = b.mag + hard[b.node]
    in_force = CalibrationResult.identity(BODY_SEGMENTS).replace(mag_hard_iron=hard)
    results = []
    for keep in (in_force, None):
        w = CalibrationWizard()
        w.begin("cal", facing_deg=0.0)
        w.set_configs(cfgs)
        for k, b in enumerate(batches):
            w.on_samples(b)
            if k == 100:
                w.start_step("still", 2.0)
            elif k == 400:
                w.start_step("npose", 2.0)
        results.append(w.compute(keep))
    kept, fresh = results
    np.testing.assert_allclose(kept.mag_hard_iron, hard)
    assert kept.quality["magnetometer"] == {"kept": True}
    np.testing.assert_allclose(fresh.mag_hard_iron, 0.0)
    assert np.all(np.rad2deg(qt.angle_between(kept.q_segment_sensor, mount)) < 5.0)


def test_pipeline_without_pelvis_node_still_poses():
    hub = PoseHub()
    cfgs = {(1, 0): NodeConfig(0, "forearm_l", 100)}
    pipe = LivePipeline(hub, lambda: cfgs)
    out = []
    hub.subscribe(out.append)
    for k in range(20):
        pipe.on_samples(
            _batch([0], k, np.array([[0.1, 0, 0]]), np.array([[0, 0, 9.81]]), np.array([[20.0, 0, -40]]))
        )
    assert out and np.all(np.isfinite(out[-1].q_world_segment)) and out[-1].segments[0] == "pelvis"


def _batch(nodes, k, gyr, acc, mag, rate=100.0, gw=1, t0=0.0):
    n = len(nodes)
    return SampleBatch(
        "udp",
        gw,
        time.time(),
        np.array(nodes, np.uint8),
        np.full(n, k, np.int64),
        np.full(n, t0 + k / rate),
        gyr,
        acc,
        mag,
        np.full(n, int(Status.MAG_VALID), np.uint8),
        np.zeros(n, bool),
    )


def _still_suit(rng, T0, T, moving=False, gw=1, t0=0.0):
    """Static N-pose facing east (x): q_world_sensor = q_segment_sensor (random mountings, one
    set per gateway ``gw``, whose clock reads ``t0`` at sample 0)."""
    N = len(BODY_SEGMENTS)
    mount = qt.random_quat(np.random.default_rng(4 + gw), (N,))
    m_world = np.array([0.0, 20.0, -40.0])
    g_world = np.array([0.0, 0.0, 9.80665])
    out = []
    for k in range(T0, T0 + T):
        q = mount
        if moving:
            q = qt.mul(qt.from_axis_angle(np.array([0, 0, 1.0]), np.full(N, 0.5 * np.sin(k / 10))), mount)
        acc = qt.rotate(qt.conj(q), g_world) + rng.normal(0, 0.02, (N, 3))
        mag = qt.rotate(qt.conj(q), m_world) + rng.normal(0, 0.2, (N, 3))
        gyr = np.full((N, 3), 0.01) + rng.normal(0, 0.002, (N, 3)) + (5 * np.cos(k / 10) if moving else 0)
        out.append(_batch(range(N), k, gyr, acc, mag, gw=gw, t0=t0))
    return out, mount


def test_calibration_wizard_over_http(tmp_path):
    from backend.server.app import create_app
    from backend.server.settings import Settings

    rng = np.random.default_rng(1)
    cfgs = {(1, i): NodeConfig(i, s, 100) for i, s in enumerate(BODY_SEGMENTS)}
    with TestClient(create_app(Settings(sessions_dir=tmp_path / "s", udp_port=0, port=0))) as c:
        ctx = c.app.state.ctx
        assert c.post("/api/calibration/result").status_code == 409
        r = c.post("/api/calibration/start", json={"name": "cal", "facing_deg": 0})
        assert r.status_code == 201, r.text
        w = ctx.wizard
        assert c.post("/api/calibration/step/still", json={}).status_code == 409  # no data yet
        w.set_configs(cfgs)
        k = 0
        moving, _ = _still_suit(rng, k, 100, moving=True)
        for b in moving:
            w.on_samples(b)
        k += 100
        # a still step while the actor moves is refused, with an instruction
        assert c.post("/api/calibration/step/still", json={"duration_s": 2.5}).status_code == 202
        moving, _ = _still_suit(rng, k, 300, moving=True)
        for b in moving:
            w.on_samples(b)
        k += 300
        st = c.get("/api/calibration").json()["steps"]["still"]
        assert st["state"] == "refused" and "still" in st["refused"]["message"]
        assert c.post("/api/calibration/result").status_code == 409  # refused step first
        assert c.post("/api/calibration/redo", params={"step": "still"}).status_code == 200
        assert c.get("/api/calibration").json()["steps"] == {}
        # start again (the synthetic motion above is not physically consistent; a fresh capture)
        assert c.post("/api/calibration/cancel").json()["state"] == "idle"
        assert c.post("/api/calibration/start", json={"name": "cal", "facing_deg": 0}).status_code == 201
        w.set_configs(cfgs)
        still, mount = _still_suit(rng, k, 100)
        for b in still:
            w.on_samples(b)
        k += 100
        assert c.post("/api/calibration/step/still", json={"duration_s": 3}).status_code == 202
        assert c.post("/api/calibration/step/npose", json={}).status_code == 409  # still capturing
        for b in _still_suit(rng, k, 350)[0]:
            w.on_samples(b)
        k += 350
        st = c.get("/api/calibration/step/still").json()
        assert st["state"] == "done" and st["progress"] == 1.0 and st["quality"]
        assert c.post("/api/calibration/step/npose", json={"duration_s": 3}).status_code == 202
        for b in _still_suit(rng, k, 350)[0]:
            w.on_samples(b)
        r = c.post("/api/calibration/result")
        assert r.status_code == 200, r.text
        res = CalibrationResult.from_dict(r.json()["calibration"])
        err = np.rad2deg(qt.angle_between(res.q_segment_sensor, mount))
        print(f"wizard mounting error, deg: median {np.median(err):.2f} max {err.max():.2f}")
        assert np.all(err < 5.0)
        assert np.allclose(res.gyro_bias, 0.01, atol=0.003)
        r = c.post("/api/calibration/accept")
        assert r.status_code == 200 and r.json()["state"] == "accepted"
        assert r.json()["actor"] == 1 and r.json()["default"]  # the first suit that sent; the only one
        h = c.get("/api/health").json()
        assert h["calibration"]["in_force"] and h["calibration"]["source"].startswith("calibration session")
        assert (
            h["calibration"]["actors"] == [1] and ctx.pipeline.calibration_of(1) is ctx.pipeline.calibration
        )
        sess = [s for s in c.get("/api/sessions").json() if s["kind"] == "calibration"]
        assert len(sess) == 2 and sess[0]["accepted"] and sess[0]["state"] == "complete"
        assert not sess[1]["accepted"]  # the cancelled one
        assert sess[0]["steps"]["npose"]["state"] == "done" and sess[0]["steps"]["still"]["quality"]
        assert (tmp_path / "s" / sess[0]["id"] / "calibration.json").is_file()
    # a restart keeps the accepted calibration (the default and actor 1's own)
    with TestClient(create_app(Settings(sessions_dir=tmp_path / "s", udp_port=0, port=0))) as c:
        h = c.get("/api/health").json()["calibration"]
        assert h["in_force"] and h["actors"] == [1] and h["actor_sources"]["1"] == h["source"]
        assert c.delete("/api/calibration/actors/7").status_code == 404


def test_node_re_announced_on_another_segment_moves_in_the_figure():
    hub = PoseHub()
    cfgs = {(1, 0): NodeConfig(0, "pelvis", 100), (1, 1): NodeConfig(1, "thigh_l", 100)}
    pipe = LivePipeline(hub, lambda: cfgs)
    g, a, m = np.zeros((2, 3)), np.tile([0, 0, 9.81], (2, 1)), np.tile([20.0, 0, -40], (2, 1))
    for k in range(10):
        pipe.on_samples(_batch([0, 1], k, g, a, m))
    assert pipe.actors[1].rig.node_segments == ("pelvis", "thigh_l")
    cfgs[(1, 1)] = NodeConfig(1, "thigh_r", 100)
    for k in range(10, 400):
        pipe.on_samples(_batch([0, 1], k, g, a, m))
    assert pipe.actors[1].rig.node_segments == ("pelvis", "thigh_r")
    assert [n["segment"] for n in pipe.nodes()] == ["pelvis", "thigh_r"]


def test_the_live_root_gets_the_pelvis_nodes_acceleration_in_the_world(monkeypatch):
    """The pipeline hands the actor's root the pelvis node's orientation in the calibrated world
    (not its segment's): the specific force the root's velocity filter sees is the node's true
    one in the world, whatever the node's mounting."""
    from backend.live.actor import Actor, feet_dict
    from fusion.skeleton.root_velocity import foot_motion
    from tests.backend.conftest import suits_with_own_mountings

    (suit,), cals = suits_with_own_mountings((2,))
    seen = []
    pose = Actor.pose

    def spy_pose(self, t, recv_time, q_nodes, feet, *a, **k):
        rows = feet_dict(feet)  # what the root is handed: each node's gyr, acc and q_world_sensor
        gyr, acc, q_ws = rows["pelvis"]
        accel = tuple(foot_motion(rows[s][2], rows[s][0], rows[s][1])[1] for s in "lr")
        seen.append([t, SimpleNamespace(f_world=qt.rotate(q_ws, acc)), accel])
        return pose(self, t, recv_time, q_nodes, feet, *a, **k)

    monkeypatch.setattr(Actor, "pose", spy_pose)
    ing, hub = Ingest(), PoseHub()
    pipe = LivePipeline(hub, ing.configs, calibration=cals[2])
    ing.add_sample_listener(pipe.on_samples)
    for pkt in suit.packets(duration_s=4.0):
        ing.feed_datagram(pkt.payload)
    ing.flush(force=True)
    m = suit.motion
    j = list(m.segments).index("pelvis")
    f_true = qt.rotate(m.q_world_sensor[:, j], m.acc[:, j])  # the node's specific force, world
    f_seg = qt.rotate(m.q_world_segment[:, j], m.acc[:, j])  # what taking the segment's would give
    err, err_seg = [], []
    for t, p, _ in seen[100:]:
        k = int(round((t - suit.gateway_t0_us * 1e-6) * suit.params.rate_hz)) % m.n_samples
        err.append(np.linalg.norm(p.f_world - f_true[k]))
        err_seg.append(np.linalg.norm(f_seg[k] - f_true[k]))
    assert len(err) == 300  # 4 s at 100 Hz, the first second left out
    assert np.median(err) < 0.3, np.median(err)  # sensor noise and the filter's tilt error
    assert np.median(err_seg) > 3.0  # the mounting matters: the check can fail
    # and each foot node's horizontal acceleration, which doubts its pin, is the node's own
    feet = [list(m.segments).index(s) for s in ("foot_l", "foot_r")]
    f_feet = qt.rotate(m.q_world_sensor[:, feet], m.acc[:, feet])
    a_true = np.hypot(f_feet[..., 0], f_feet[..., 1])
    err_feet = []
    for t, _, accel in seen[100:]:
        k = int(round((t - suit.gateway_t0_us * 1e-6) * suit.params.rate_hz)) % m.n_samples
        err_feet.append(np.abs(np.array(accel) - a_true[k]))
    assert np.median(err_feet) < 0.3, np.median(err_feet)
    assert np.percentile(a_true, 90) > 2.0  # the feet do accelerate: the check can fail
