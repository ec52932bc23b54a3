"""SlimeVR boards grouped into actors (real codec, real hub, real pipeline and wizard, no
sockets): several boards arrive as one actor, a board moved to another actor leaves its old one
at once, the grouping survives a restart and a reconnect from another address, a recording of a
grouped actor replays with it; the wizard calibrates an actor of several boards, and a mixed
actor (trackers next to nodes imucap fuses) skipping gyro bias and magnetometer for the
trackers only."""

import math

import numpy as np
import pytest

from backend.ingest import Ingest, RawWriter
from backend.ingest.samples import SampleBatch
from backend.ingest.slimevr_actors import DEFAULT_ACTOR, ActorFull, ActorTable
from backend.ingest.slimevr_feed import address_key
from backend.live.pipeline import LivePipeline
from backend.live.poses import PoseHub
from backend.live.wizard import CalibrationWizard
from backend.protocol import slimevr as sv
from backend.protocol.layout import NodeConfig, Status
from backend.sessions.processing import process_nodes, read_samples
from backend.sessions.tracker_assignments import (
    load_assignments,
    load_tracker_actors,
    save_assignments,
    save_tracker_actors,
)
from fusion.math import quaternion as qt
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.slimevr_helpers import board_packets
from tests.fusion.test_mounting_calibration import G, Suit

MACS = [bytes([0x10, 0x20, 0x30, 0x40, 0x50, k]) for k in range(4)]
TEXT = [sv.mac_text(m) for m in MACS]


def _yaw(deg: float) -> np.ndarray:
    return qt.from_axis_angle([0, 0, 1], math.radians(deg))


def _key(k: int, host: str = "192.168.1") -> tuple[int, int]:
    return address_key(f"{host}.{20 + k}", 6000 + k)


def _boards(ingest: Ingest, sensors=(0, 1), t0: float = 1000.0, host: str = "192.168.1", n: int = 4) -> None:
    """Each of ``n`` boards (two trackers each, as most SlimeVR boards) says hello and sends a
    bundle of its trackers' rotations, from its own address."""
    for k in range(n):
        ingest.slimevr.feed(board_packets(MACS[k], [])[0], t0, _key(k, host))
    for step in range(3):
        for k in range(n):
            rot = tuple(sv.Rotation(s, tuple(_yaw(10 * step + s))) for s in sensors)
            ingest.slimevr.feed(
                sv.encode_packet(sv.Bundle(rot), step + 1), t0 + 0.01 * (step + 1), _key(k, host)
            )


def _nodes(ingest: Ingest) -> dict[tuple[int, int], str | None]:
    return {k: c.segment for k, c in ingest.configs().items()}


def test_several_boards_arrive_as_one_actor_with_a_node_per_tracker():
    ingest = Ingest()
    pipe = LivePipeline(PoseHub(), ingest.configs)
    ingest.add_sample_listener(pipe.on_samples)
    ingest.add_expiry_listener(lambda e: pipe.forget(e.gateway_id, e.nodes))
    for k, seg in enumerate(("pelvis", "chest", "thigh_l", "thigh_r")):
        ingest.slimevr.assign(TEXT[k], 0, seg)
    _boards(ingest)
    nodes = _nodes(ingest)
    assert {g for g, _ in nodes} == {DEFAULT_ACTOR} and len(nodes) == 8  # one actor, 8 nodes
    assert ingest.n_gateways == 1
    status = ingest.slimevr.status()
    assert {b["actor"] for b in status} == {DEFAULT_ACTOR}
    first = next(b for b in status if b["mac"] == TEXT[0])
    assert [t["node"] for t in first["trackers"]] == [0, 1]  # the first board keeps node = sensor
    assert list(pipe.actors) == [DEFAULT_ACTOR]
    assert sorted(n["segment"] for n in pipe.nodes() if n["in_skeleton"]) == [
        "chest",
        "pelvis",
        "thigh_l",
        "thigh_r",
    ]
    assert ingest.slimevr.tracker_at(DEFAULT_ACTOR, first["trackers"][1]["node"]) == (TEXT[0], 1)


def test_a_board_moved_to_another_actor_leaves_its_actor_at_once_and_keeps_its_segments():
    ingest = Ingest()
    pipe = LivePipeline(PoseHub(), ingest.configs)
    ingest.add_sample_listener(pipe.on_samples)
    ingest.add_expiry_listener(lambda e: pipe.forget(e.gateway_id, e.nodes))
    ingest.slimevr.assign(TEXT[0], 0, "pelvis")
    ingest.slimevr.assign(TEXT[3], 0, "pelvis")  # a second person's pelvis: not in this actor yet
    _boards(ingest, n=3)
    assert sum(seg == "pelvis" for seg in _nodes(ingest).values()) == 1
    ingest.slimevr.move(TEXT[2], DEFAULT_ACTOR + 1)
    assert sorted(_nodes(ingest)) == [(DEFAULT_ACTOR, n) for n in range(4)]  # gone at once
    assert len(pipe.nodes()) == 4
    _boards(ingest, n=4, t0=1001.0)  # the next rotations: board 2 in the new actor, board 3 new
    new = sorted(n for g, n in _nodes(ingest) if g == DEFAULT_ACTOR + 1)
    assert new == [0, 1] and ingest.slimevr.actors.actor_of(TEXT[3]) == DEFAULT_ACTOR
    assert set(pipe.actors) == {DEFAULT_ACTOR, DEFAULT_ACTOR + 1}
    ingest.slimevr.move(TEXT[3], DEFAULT_ACTOR + 1)
    _boards(ingest, n=4, t0=1002.0)
    pelvises = [g for (g, _), seg in _nodes(ingest).items() if seg == "pelvis"]
    assert sorted(pelvises) == [DEFAULT_ACTOR, DEFAULT_ACTOR + 1]  # one per actor


def test_the_grouping_survives_a_restart_and_a_reconnect_from_another_address(tmp_path):
    ingest = Ingest()
    saved = []
    ingest.slimevr.on_actors_change = lambda: saved.append(ingest.slimevr.actors.to_json())
    _boards(ingest, n=3)
    ingest.slimevr.move(TEXT[1], DEFAULT_ACTOR + 5)
    _boards(ingest, n=3, t0=1001.0)
    before = _nodes(ingest)
    assert saved and saved[-1] == ingest.slimevr.actors.to_json()  # told on every change
    ingest.slimevr.assign(TEXT[1], 1, "head")
    save_assignments(tmp_path, ingest.slimevr.assignments)
    save_tracker_actors(tmp_path, ingest.slimevr.actors)
    save_assignments(tmp_path, ingest.slimevr.assignments)  # the segments' save keeps the actors
    # a restart: a new ingest with what was saved; the boards come back from other addresses,
    # in another order
    again = Ingest()
    again.slimevr.assignments = load_assignments(tmp_path)
    again.slimevr.actors = load_tracker_actors(tmp_path)
    for k in (2, 0, 1):
        again.slimevr.feed(board_packets(MACS[k], [])[0], 2000.0, _key(k, "10.0.0"))
        for number, s in enumerate((1, 0), 1):
            again.slimevr.feed(
                sv.encode_packet(sv.Rotation(s, tuple(_yaw(s))), number), 2000.1, _key(k, "10.0.0")
            )
    assert _nodes(again) == {
        **before,
        **{k: "head" for k, v in before.items() if k[0] == DEFAULT_ACTOR + 5 and k[1] == 1},
    }


def test_a_recording_of_a_grouped_actor_replays_with_its_grouping(tmp_path):
    ingest = Ingest()
    raw = tmp_path / "raw.bin"
    segs = ("pelvis", "thigh_l", "thigh_r", "chest")
    for k, seg in enumerate(segs):
        ingest.slimevr.assign(TEXT[k], 1, seg)
    ingest.slimevr.move(TEXT[3], DEFAULT_ACTOR + 1)
    with RawWriter(raw) as w:
        ingest.add_raw_listener(w)
        _boards(ingest)
        for t in range(30):
            for k in range(4):
                rot = tuple(sv.Rotation(s, tuple(_yaw(t + s))) for s in (0, 1))
                ingest.slimevr.feed(sv.encode_packet(sv.Bundle(rot), 10 + t), 1000.1 + 0.01 * t, _key(k))
    live = _nodes(ingest)
    recorded = ingest.slimevr.actors.to_json()
    nodes, _ = read_samples(raw, tracker_assignments=ingest.slimevr.assignments, tracker_actors=recorded)
    assert {(ns.gateway_id, ns.node): ns.segment for ns in nodes} == live
    p = process_nodes(nodes, actor=DEFAULT_ACTOR + 1)
    assert p.actors == (DEFAULT_ACTOR, DEFAULT_ACTOR + 1)
    assert np.isfinite(p.q_world_segment[:, p.segments.index("chest")]).all()
    # without the grouping (a session recorded before boards were grouped): all in one actor
    nodes, _ = read_samples(raw, tracker_assignments=ingest.slimevr.assignments)
    assert {ns.gateway_id for ns in nodes} == {DEFAULT_ACTOR} and len(nodes) == 8


def test_the_actor_table_allocates_stable_ids_and_refuses_a_full_actor():
    t = ActorTable()
    assert [t.allocate("a", s) for s in (0, 1)] == [0, 1]
    assert [t.allocate("b", s) for s in (0, 1, 5)] == [2, 3, 5]  # its sensor id if free
    assert t.allocate("a", 1) == 1  # kept
    t.move("c", 7, [0, 1], reserved={63})  # another suit's actor: from the top, not its own ids
    assert t.places["c"].nodes == {0: 62, 1: 61}
    assert ActorTable.from_json(t.to_json()).to_json() == t.to_json()
    full = ActorTable()
    for k in range(32):
        full.move(f"m{k}", 9, [0, 1])
    with pytest.raises(ActorFull):
        full.move("one more", 9, [0])
    assert "one more" not in full.places
    with pytest.raises(ValueError):
        t.move("a", 70000, [0])
    bad = {"x": {"actor": "nope"}, "y": {"actor": 5, "nodes": {"0": 3}}, "z": {"actor": 5, "nodes": {"1": 3}}}
    assert list(ActorTable.from_json(bad).places) == ["y"]  # a bad entry, a node id twice: left out


class _CleanSuit(Suit):
    """The test suit without the filter's jitter: what the sensors see (no tremor)."""

    def observe(self, q_world_segment, a_world, tilt_deg=0.0):
        q_ws = qt.mul(q_world_segment, self.q_seg_sensor)
        return qt.mul(qt.from_heading(self.delta), q_ws), qt.rotate(qt.conj(q_ws), a_world + G)


def _calibrate(ingest: Ingest, suit: Suit, trackers: list[int], fused: dict[int, int], gyro_bias: float):
    """Run the wizard (still, N-pose, walk) over the suit: segments ``trackers`` (indices into
    BODY_SEGMENTS) sent as SlimeVR bundles of two trackers a board, segment ``j`` of ``fused``
    as node ``fused[j]`` of gateway 1 with gyro, accelerometer and magnetometer (imucap fuses)."""
    q_np, acc_np = suit.npose(T=500, tremor_deg=0.0)
    q_w, acc_w = suit.walk()
    q, acc = np.concatenate([q_np, q_w]), np.concatenate([acc_np, acc_w])
    lin = acc - qt.rotate(qt.conj(q), G)
    b_world = np.array([0.0, 20.0, -40.0])
    gyr = np.zeros_like(acc)
    gyr[1:] = qt.to_rotvec(qt.mul(qt.conj(q[:-1]), q[1:])) * 100.0
    rng = np.random.default_rng(3)
    wizard = CalibrationWizard()
    ingest.add_sample_listener(wizard.on_samples)
    boards = [trackers[i : i + 2] for i in range(0, len(trackers), 2)]
    for b, segs in enumerate(boards):
        for s, j in enumerate(segs):
            ingest.slimevr.assign(TEXT[0][:-2] + f"{b:02x}", s, BODY_SEGMENTS[j])
    t0 = 1000.0
    gw = ingest.gateway_state(1, t0)
    for j, n in fused.items():
        ingest.set_node_config(gw, NodeConfig(n, BODY_SEGMENTS[j], 100))
    for b in range(len(boards)):
        mac = bytes([0x10, 0x20, 0x30, 0x40, 0x50, b])
        ingest.slimevr.feed(board_packets(mac, [])[0], t0, _key(b))
    wizard.begin("calibration", None, actor=ingest.slimevr.actors.actor_of(TEXT[0]))
    fj = np.array(sorted(fused))
    for k in range(len(q)):
        now = t0 + 0.01 * (k + 1)
        if k in (1, 240, 500):
            wizard.set_configs(ingest.configs())
            wizard.start_step(
                *{1: ("still", 2.2), 240: ("npose", 1.5), 500: ("walk", (len(q) - 502) / 100.0)}[k]
            )
        for b, segs in enumerate(boards):
            items = []
            for s, j in enumerate(segs):
                items += [sv.Rotation(s, tuple(q[k, j])), sv.Acceleration(s, tuple(lin[k, j]))]
            ingest.slimevr.feed(sv.encode_packet(sv.Bundle(tuple(items)), k + 1), now, _key(b))
        if len(fj):
            K = len(fj)
            g = gyr[k, fj] + gyro_bias + rng.normal(0, 0.002, (K, 3))
            m = qt.rotate(qt.conj(q[k, fj]), b_world) + rng.normal(0, 0.2, (K, 3))
            a = acc[k, fj] + rng.normal(0, 0.02, (K, 3))
            nodes = np.array([fused[j] for j in fj], np.uint8)
            status = np.full(K, int(Status.MAG_VALID), np.uint8)
            ingest.publish(
                SampleBatch(
                    "udp", 1, now, nodes, np.full(K, k), np.full(K, now), g, a, m, status, np.zeros(K, bool)
                ),
                now,
            )
    wizard.set_configs(ingest.configs())
    return wizard, wizard.compute()


def test_the_wizard_calibrates_an_actor_made_of_several_boards():
    """15 trackers on 8 boards (one actor): the mountings from their own orientations."""
    suit = _CleanSuit(3)
    wizard, res = _calibrate(Ingest(), suit, list(range(len(BODY_SEGMENTS))), {}, 0.0)
    assert wizard.steps["still"]["quality"] == {
        "skipped": "the trackers fuse on board: no gyro bias or magnetometer to fit"
    }
    assert res.quality["heading"]["mode"] == "per_node" and len(res.segments) == len(BODY_SEGMENTS)
    err = np.degrees(
        qt.angle_between(
            res.q_segment_sensor, suit.q_seg_sensor[[BODY_SEGMENTS.index(s) for s in res.segments]]
        )
    )
    print("several boards: mounting error, deg: max", err.max().round(3))
    assert err.max() < 2.0, err.round(2)


def test_the_wizard_calibrates_a_mixed_actor_skipping_only_the_trackers():
    """8 trackers on 4 boards moved into suit 1's actor, next to its 7 nodes imucap fuses (gyro
    bias 0.02 rad/s, magnetometer): the still step fits the suit's nodes' bias and names the
    trackers skipped; every mounting is found."""
    suit = _CleanSuit(4)
    trackers, fused = list(range(8)), {j: j - 8 for j in range(8, len(BODY_SEGMENTS))}
    suit.delta[8:] = 0.0  # imucap's nodes: in the magnetic world
    ingest = Ingest()
    for b in range(4):
        ingest.slimevr.move(TEXT[0][:-2] + f"{b:02x}", 1)
    wizard, res = _calibrate(ingest, suit, trackers, fused, 0.02)
    gws = {g for g, _ in ingest.configs()}
    assert gws == {1} and len(ingest.configs()) == len(BODY_SEGMENTS)  # one actor, mixed
    still = wizard.steps["still"]["quality"]
    assert sorted(still["skipped"]["nodes"]) == sorted(BODY_SEGMENTS[j] for j in trackers)
    assert res.quality["heading"]["mode"] == "per_node"
    order = [BODY_SEGMENTS.index(s) for s in res.segments]
    bias = np.asarray(res.gyro_bias)
    for i, j in enumerate(order):
        np.testing.assert_allclose(bias[i], 0.0 if j in trackers else 0.02, atol=0.005)
    err = np.degrees(qt.angle_between(res.q_segment_sensor, suit.q_seg_sensor[order]))
    print("mixed actor: mounting error, deg: trackers max", err[[i for i, j in enumerate(order) if j < 8]].max().round(3),
          "imucap's max", err[[i for i, j in enumerate(order) if j >= 8]].max().round(3))  # fmt: skip
    assert err.max() < 3.0, err.round(2)
