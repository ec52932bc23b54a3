"""The server's 3D-view feed (``backend.viewer.feed.ViewFeed``) draws every actor: three suits'
poses from the live pipeline into a running viewer, one figure each, side by side."""

from __future__ import annotations

import asyncio
import heapq
from types import SimpleNamespace

import numpy as np
import pytest

from backend.ingest import Ingest
from backend.live.pipeline import LivePipeline
from backend.live.poses import Pose, PoseHub
from backend.viewer.feed import ViewFeed
from fusion.skeleton.body_model import build_body
from tests.backend.conftest import suits_sharing_mountings


def test_the_view_draws_every_actor_side_by_side():
    hub = PoseHub()
    feed = ViewFeed(max_rate_hz=240.0)
    ctx = SimpleNamespace(playback=None, poses=hub)
    asyncio.run(feed.start(ctx))
    try:
        suits, cal = suits_sharing_mountings((7, 3, 5))
        ing = Ingest()
        pipe = LivePipeline(hub, ing.configs, calibration=cal)
        ing.add_sample_listener(pipe.on_samples)
        for p in heapq.merge(*[s.packets(duration_s=3.0) for s in suits]):
            ing.feed_datagram(p.payload)
        v = feed.viewer
        assert v.wait_drawn(v.stats().drawn)
        st = feed.stats()
        assert st["actors"] == [7, 3, 5] and st["feed_errors"] == 0 and st["rejected"] == 0
        assert v.figure_count == 3
        B = len(v.layout.bone_segment)
        bones = v.handles()["/body/bones"].batched_positions
        assert bones.shape == (3 * B, 3)
        # the actors stand side by side in the order they came, 1 m apart, each within the
        # recentring distance (1.5 m) of its place
        y = [float(np.mean(bones[k * B : (k + 1) * B, 1])) for k in range(3)]
        print("figures' mean y, m:", np.round(y, 2))
        for k in range(3):
            assert abs(y[k] - (k - 1) * feed.figure_spacing_m) < 1.5 + 0.5
            assert np.all(bones[k * B : (k + 1) * B, 2] > -0.2)  # on the floor, not sunk through it
        assert len({round(v, 3) for v in y}) == 3
    finally:
        asyncio.run(feed.stop())


def _pose(skeleton, actor: int = 1) -> Pose:
    """A standing pose (every segment in the N-pose) of ``skeleton``'s segments."""
    S = len(skeleton.segments)
    parents = tuple(-1 if p is None else skeleton.index(p) for p in skeleton.parents)
    return Pose(
        seq=0, source="live", t=0.0, recv_time=0.0, segments=tuple(skeleton.segments), parents=parents,
        q_world_segment=np.tile([1.0, 0.0, 0.0, 0.0], (S, 1)), p_world_joint=np.zeros((S, 3)),
        p_world_end=np.zeros((S, 3)), p_world_root=np.array([0.0, 0.0, 0.95]), nodes_fresh=(), actor=actor,
    )  # fmt: skip


def test_the_hand_view_says_when_no_finger_nodes_are_present():
    """A suit without finger nodes: the hand stage shows the note (and how to get fingers); a
    suit with them: the note is hidden. The scene's label is read in this process."""
    feed = ViewFeed(max_rate_hz=240.0)
    asyncio.run(feed.start(SimpleNamespace(playback=None, poses=PoseHub())))
    try:
        feed.on_pose(_pose(build_body(1.75, hands=False)))
        note = feed.feed.finger_note
        assert note.shown and "No finger nodes" in note.text
        assert "imucap serve --demo --hands" in note.text and "imucap simulate --hands" in note.text
        assert feed.stats()["finger_nodes"] is False
        stage_z = feed.viewer.params.hand_stage_origin[2]
        assert abs(note.position[2] - stage_z) < 0.5  # at the hand stage, in the hand view
        feed.on_pose(_pose(build_body(1.75, hands=True)))
        assert not note.shown and feed.stats()["finger_nodes"] is True
        feed.on_pose(_pose(build_body(1.75, hands=False)))
        assert note.shown
    finally:
        asyncio.run(feed.stop())


def test_over_the_demo_walk_feet_stay_on_the_floor_stances_show_and_each_actor_has_its_own_proportions():
    """Two suits walk the shipped clip through the live pipeline; actor 7 has its own proportions.
    Every pose of actor 7 is drawn as it comes: its lowest sole point is never below the floor,
    its stance feet get contact markers, and its figure has its thighs and the coupled clavicles."""
    from backend.viewer.figure_state import CONTACT_RADIUS_M, FigureBody
    from fusion.skeleton.body_model import BodyProportions

    hub = PoseHub()
    feed = ViewFeed(max_rate_hz=1000.0)
    asyncio.run(feed.start(SimpleNamespace(playback=None, poses=hub)))
    own = BodyProportions(1.6, {"thigh": 0.43})
    try:
        suits, cal = suits_sharing_mountings((7, 3))
        ing = Ingest()
        pipe = LivePipeline(hub, ing.configs, calibration=cal, actor_bodies={7: own})
        ing.add_sample_listener(pipe.on_samples)
        v = feed.viewer
        seen = {"poses": 0, "lowest_drawn": np.inf, "lowest_given": np.inf, "markers": 0, "stances": 0}

        def check(pose):
            if pose.actor != 7:
                return
            assert pose.body == own
            assert v.wait_drawn(v.stats().drawn + 1, 2.0)
            k = feed.stats()["actors"].index(7)
            q, joints, skeleton = v.drawn(k)
            seen["poses"] += 1
            seen["lowest_drawn"] = min(
                seen["lowest_drawn"], FigureBody.of(skeleton).sole_points(q, joints)[:, 2].min()
            )
            feet = [pose.segments.index(f"foot_{s}") for s in "lr"]
            seen["lowest_given"] = min(seen["lowest_given"], pose.p_world_end[feet, 2].min())
            scales = np.asarray(v.handles()["/body/contacts"].batched_scales)[2 * k : 2 * k + 2, 0]
            assert list(scales > 0.5 * CONTACT_RADIUS_M) == [s in pose.stance for s in "lr"]
            seen["markers"] += int(np.sum(scales > 0.5 * CONTACT_RADIUS_M))
            seen["stances"] += len(pose.stance)

        hub.subscribe(check)
        for p in heapq.merge(*[s.packets(duration_s=2.0) for s in suits]):
            ing.feed_datagram(p.payload)
        print({k: round(float(x), 4) for k, x in seen.items()})
        assert seen["poses"] > 100 and feed.stats()["feed_errors"] == 0
        assert seen["lowest_drawn"] >= -1e-9  # never below the floor
        assert seen["markers"] > 0 and seen["markers"] == seen["stances"]
        k = feed.stats()["actors"].index(7)
        sk7 = v.drawn(k)[2]
        assert "clavicle_l" in sk7 and "neck" in sk7
        assert sk7.length("thigh_l") == pytest.approx(0.43) and sk7.length("shank_l") == pytest.approx(
            0.246 * 1.6
        )
        other = v.drawn(feed.stats()["actors"].index(3))[2]
        assert other.length("thigh_l") == pytest.approx(0.245 * 1.75)
    finally:
        asyncio.run(feed.stop())


def test_a_walking_figure_is_put_back_on_its_place_later_while_the_camera_follows():
    """With the follow camera the figure may walk 5 m before it is put back (1.5 m without)."""
    feed = ViewFeed(max_rate_hz=1000.0)
    asyncio.run(feed.start(SimpleNamespace(playback=None, poses=PoseHub())))
    sk = build_body(1.75, hands=True)
    v = feed.viewer

    def walk_to(x):
        p = _pose(sk)
        p.p_world_root[0] = x
        n = v.stats().drawn
        feed.on_pose(p)
        assert v.wait_drawn(n + 1)
        return v.drawn(0)[1][0, 0]  # the drawn root's x

    try:
        assert v.follow
        assert walk_to(0.0) == pytest.approx(0.0)
        assert walk_to(2.0) == pytest.approx(2.0)  # followed, not put back
        assert walk_to(5.5) == pytest.approx(0.0)  # 5.5 m away: back on its place
        v.follow = False
        assert walk_to(6.5) == pytest.approx(1.0)
        assert walk_to(7.6) == pytest.approx(0.0)  # 2.1 m: put back without the follow camera
    finally:
        asyncio.run(feed.stop())
