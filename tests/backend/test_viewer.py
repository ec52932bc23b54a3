"""The viser scene of the skeleton: instance layout, pose placement, live updates."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from backend.testing.viewer_helpers import random_pose
from backend.viewer import SkeletonViewer, ViewerParams
from backend.viewer import geometry as geo
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.kinematics import forward_kinematics
from fusion.skeleton.segments import HAND_SEGMENTS

Z = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def skel():
    return build_body(1.75, hands=True)


@pytest.fixture(scope="module")
def viewer(skel):
    v = SkeletonViewer(skel, ViewerParams(max_rate_hz=240.0)).start()
    yield v
    v.stop()


# ---- geometry (no viser) --------------------------------------------------------------------


def test_meshes_are_closed_and_outward():
    for v, f in (geo.bone_mesh(), geo.ball_mesh(1), geo.plate_mesh()):
        # closed: every edge is shared by exactly two faces, in opposite directions
        edges = {}
        for a, b, c in f:
            for e in ((a, b), (b, c), (c, a)):
                edges[e] = edges.get(e, 0) + 1
        assert all(edges.get((b, a)) == 1 for (a, b) in edges)
        # outward: positive signed volume
        vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
        assert vol > 0


def test_layout_draws_every_segment_and_both_hands(skel):
    L = geo.layout_for(skel)
    drawn = set(L.bone_segment.tolist()) | set(L.palm_segment.tolist())
    assert drawn == set(range(len(skel.segments)))
    fingers = [i for i, n in enumerate(skel.segments) if n in HAND_SEGMENTS]
    assert len(fingers) == 30 and set(fingers) <= set(L.bone_segment.tolist())
    assert sorted(L.palm_side) == ["l", "r"]
    # the hand stage has all 30 phalanges, both palms, and every finger joint
    stage_segs = set(L.bone_segment[L.hand_bones].tolist())
    assert set(fingers) == stage_segs
    assert len(L.hand_balls) >= 30 + 10 + 2  # joints, fingertips, wrists


def test_body_without_hands_has_no_stage():
    L = geo.layout_for(build_body(1.6))
    assert len(L.palm_segment) == 0 and len(L.hand_bones) == 0
    assert set(L.bone_segment.tolist()) == set(range(15))


def test_bones_span_joint_to_end(skel):
    rng = np.random.default_rng(0)
    q, joints, root = random_pose(skel, rng)
    pose = forward_kinematics(skel, q, root)
    L = geo.layout_for(skel)
    p = geo.place(L, q, joints, geo.stage_anchor(L, (0, 0, -40), 0.1), geo.stage_rotations(L))
    for r, i in enumerate(L.bone_segment):
        if L.bone_is_connector[r]:
            continue
        tip = p.bone_pos[r] + qt.rotate(p.bone_wxyz[r].astype(float), Z) * L.bone_scale[r, 2]
        np.testing.assert_allclose(p.bone_pos[r], pose.joints[i], atol=1e-5)
        np.testing.assert_allclose(tip, pose.ends[i], atol=1e-4)


def test_hand_stage_ignores_where_the_hand_is(skel):
    """The stage shows fingers in the palm frame: moving and turning the body changes nothing."""
    rng = np.random.default_rng(1)
    q, joints, root = random_pose(skel, rng)
    L = geo.layout_for(skel)
    anchor, rot = geo.stage_anchor(L, (0, 0, -40), 0.1), geo.stage_rotations(L)
    a = geo.place(L, q, joints, anchor, rot)
    turn = qt.from_axis_angle(np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]), 2.0)
    q2 = qt.mul(turn, q)
    root2 = np.array([3.0, -2.0, 0.5])
    b = geo.place(L, q2, forward_kinematics(skel, q2, root2).joints, anchor, rot)
    np.testing.assert_allclose(a.stage_bone_pos, b.stage_bone_pos, atol=1e-5)
    np.testing.assert_allclose(a.stage_ball_pos, b.stage_ball_pos, atol=1e-5)
    assert not np.allclose(a.bone_pos, b.bone_pos, atol=1e-3)
    # and the wrists sit on their anchors, left on +y
    for h in L.hand_segments.values():
        rows = np.flatnonzero((L.ball_segment[L.hand_balls] == h) & ~L.ball_offset[L.hand_balls].any(1))
        np.testing.assert_allclose(a.stage_ball_pos[rows[0]], anchor[h], atol=1e-5)
    assert anchor[L.hand_segments["l"]][1] > anchor[L.hand_segments["r"]][1]


def test_hand_stage_npose_palms_face_the_viewer_fingers_up(skel):
    L = geo.layout_for(skel)
    S = len(skel.segments)
    q = np.tile(qt.IDENTITY, (S, 1))
    p = geo.place(L, q, forward_kinematics(skel, q).joints, geo.stage_anchor(L, (0, 0, 0), 0.1),
                  geo.stage_rotations(L))  # fmt: skip
    for r, seg in zip(L.hand_bones, L.bone_segment[L.hand_bones]):
        name = skel.segments[seg]
        if name.startswith("middle"):
            k = list(L.hand_bones).index(r)
            d = qt.rotate(p.stage_bone_wxyz[k].astype(float), Z)
            assert d[2] > 0.99  # fingers point up on the stage
    for k, s in enumerate(L.palm_side):
        n = qt.rotate(p.stage_palm_wxyz[k].astype(float), np.array([0.0, -1.0 if s == "l" else 1.0, 0]))
        assert n[0] > 0.99  # palm normal towards +x, the viewer


def test_fast_fk_matches_fusion(skel):
    rng = np.random.default_rng(2)
    q = qt.random_quat(rng, (len(skel.segments),))
    np.testing.assert_allclose(geo.FastFK(skel).joints(q, [1, 2, 3]),
                               forward_kinematics(skel, q, [1, 2, 3]).joints, atol=1e-12)  # fmt: skip


# ---- the live viewer ------------------------------------------------------------------------


def _wait_idle(v: SkeletonViewer, timeout=5.0):
    assert v.wait_drawn(v.stats().drawn, timeout)


def test_publish_updates_batched_handles(viewer, skel):
    rng = np.random.default_rng(3)
    q, joints, root = random_pose(skel, rng, root=(0.4, -0.2, 0.95))
    n0 = viewer.stats().drawn
    assert viewer.publish(q, joints, root)
    assert viewer.wait_drawn(n0 + 1)
    h = viewer.handles()
    want = viewer.placed(q, joints)
    np.testing.assert_allclose(h["/body/bones"].batched_positions, want.bone_pos, atol=1e-6)
    np.testing.assert_allclose(h["/body/bones"].batched_wxyzs, want.bone_wxyz, atol=1e-6)
    np.testing.assert_allclose(h["/body/joints"].batched_positions, want.ball_pos, atol=1e-6)
    np.testing.assert_allclose(h["/hands/bones"].batched_positions, want.stage_bone_pos, atol=1e-6)
    np.testing.assert_allclose(h["/hands/palms"].batched_wxyzs, want.stage_palm_wxyz, atol=1e-6)
    assert h["/body/bones"].batched_positions.shape == (len(viewer.layout.bone_segment), 3)


def test_publish_without_joints_runs_fk(viewer, skel):
    rng = np.random.default_rng(4)
    q, joints, root = random_pose(skel, rng, root=(-0.3, 0.1, 1.2))  # high enough: no floor lift
    n0 = viewer.stats().drawn
    assert viewer.publish(q, p_world_root=root)
    assert viewer.wait_drawn(n0 + 1)
    want = viewer.placed(q, joints)
    np.testing.assert_allclose(viewer.handles()["/body/joints"].batched_positions, want.ball_pos, atol=1e-5)


def test_nan_poses_are_refused_and_never_drawn(viewer, skel):
    rng = np.random.default_rng(5)
    q, joints, root = random_pose(skel, rng)
    viewer.publish(q, joints, root)
    _wait_idle(viewer)
    before = viewer.handles()["/body/bones"].batched_positions.copy()
    s0 = viewer.stats()
    bad_q = q.copy()
    bad_q[7, 2] = np.nan
    bad_j = joints.copy()
    bad_j[3, 0] = np.inf
    assert viewer.publish(bad_q, joints, root) is False
    assert viewer.publish(q, bad_j, root) is False
    assert viewer.publish(q, joints, [0.0, np.nan, 1.0]) is False
    assert viewer.publish(np.zeros_like(q), joints, root) is False  # zero quaternions
    time.sleep(0.1)
    s1 = viewer.stats()
    assert s1.rejected == s0.rejected + 4
    assert s1.published == s0.published and s1.drawn == s0.drawn
    np.testing.assert_array_equal(viewer.handles()["/body/bones"].batched_positions, before)


def test_wrong_shapes_raise(viewer, skel):
    S = len(skel.segments)
    with pytest.raises(ValueError, match="q_world_segment"):
        viewer.publish(np.ones((S - 1, 4)))
    with pytest.raises(ValueError, match="p_world_joint"):
        viewer.publish(np.tile(qt.IDENTITY, (S, 1)), np.zeros((S, 2)))
    with pytest.raises(ValueError, match="p_world_root"):
        viewer.publish(np.tile(qt.IDENTITY, (S, 1)), None, [0.0, 1.0])


def test_publish_is_thread_safe_and_never_tears_a_pose(viewer, skel):
    """Four threads publish at once; every pose is drawn or coalesced, the scene shows one whole pose."""
    n_threads, n_each = 4, 150
    poses = {}
    rngs = [np.random.default_rng(100 + k) for k in range(n_threads)]
    for k in range(n_threads):
        for j in range(n_each):
            poses[(k, j)] = random_pose(skel, rngs[k], root=(0.01 * j, 0.1 * k, 0.95))
    s0 = viewer.stats()
    errors = []

    def run(k):
        try:
            for j in range(n_each):
                viewer.publish(*poses[(k, j)])
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    _wait_idle(viewer)
    s1 = viewer.stats()
    assert not errors and s1.errors == s0.errors
    published = s1.published - s0.published
    assert published == n_threads * n_each
    assert (s1.drawn - s0.drawn) + (s1.coalesced - s0.coalesced) == published
    shown = viewer.handles()["/body/bones"].batched_positions
    lasts = [poses[(k, n_each - 1)] for k in range(n_threads)]
    assert any(np.allclose(shown, viewer.placed(q, j).bone_pos, atol=1e-6) for q, j, _ in lasts)


def test_update_rate_measured(viewer, skel, record_property):
    """Full suit with hands (45 segments: 15 body, 30 phalanges): measure publish cost and scene updates per second.

    Reported, not asserted (shared CPUs); the test fails only if nothing is drawn."""
    rng = np.random.default_rng(6)
    poses = [random_pose(skel, rng, root=(0.005 * k, 0.0, 0.95)) for k in range(240)]
    s0 = viewer.stats()
    t0 = time.perf_counter()
    pub = 0.0
    for k, (q, j, r) in enumerate(poses):  # a 240 Hz source for one second
        a = time.perf_counter()
        viewer.publish(q, j, r)
        pub += time.perf_counter() - a
        time.sleep(max(0.0, t0 + (k + 1) / 240 - time.perf_counter()))
    _wait_idle(viewer)
    s1 = viewer.stats()
    # and flat out: how many updates a second the drawing thread makes
    q, j, r = poses[-1]
    s2 = viewer.stats()
    t_start = time.perf_counter()
    while time.perf_counter() - t_start < 1.0:
        viewer.publish(q, j, r)
        time.sleep(0.0005)
    _wait_idle(viewer)
    s3 = viewer.stats()
    elapsed = time.perf_counter() - t_start
    rate = (s3.drawn - s2.drawn) / elapsed
    record_property("publish_us", 1e6 * pub / len(poses))
    record_property("draw_ms_mean", 1e3 * s3.draw_s_mean)
    record_property("updates_per_s", rate)
    print(f"\npublish {1e6 * pub / len(poses):.0f} us; draw mean {1e3 * s3.draw_s_mean:.2f} ms, "
          f"max {1e3 * s3.draw_s_max:.2f} ms; {s1.drawn - s0.drawn} of {len(poses)} poses at 240 Hz drawn; "
          f"flat out {rate:.0f} updates/s (cap {viewer.params.max_rate_hz:.0f})")  # fmt: skip
    assert s3.drawn > s0.drawn


def test_trail_follows_the_root(viewer, skel):
    viewer.clear_trail()
    q = np.tile(qt.IDENTITY, (len(skel.segments), 1))
    for k in range(60):
        viewer.publish(q, None, [1.0 + 0.02 * k, 0.5, 0.95])
        _wait_idle(viewer)
    trail = viewer.handles()["/body/trail"]
    assert trail.visible
    pts = trail.points
    assert pts.shape[0] >= 30 and pts.shape[1:] == (2, 3)
    assert pts[-1, 1, 0] == pytest.approx(1.0 + 0.02 * 59, abs=0.03)
    np.testing.assert_allclose(pts[..., 2], viewer.params.floor_z_m + 0.003, atol=1e-6)
    viewer.clear_trail()
    assert not viewer.handles()["/body/trail"].visible


def test_axes_toggle(viewer, skel):
    assert not viewer.handles()["/body/axes"].visible
    viewer.show_axes = True
    rng = np.random.default_rng(7)
    q, j, r = random_pose(skel, rng)
    n0 = viewer.stats().drawn
    viewer.publish(q, j, r)
    assert viewer.wait_drawn(n0 + 1)
    ax = viewer.handles()["/body/axes"]
    assert ax.visible
    np.testing.assert_allclose(ax.batched_wxyzs, q, atol=1e-6)
    viewer.show_axes = False
    assert not viewer.handles()["/body/axes"].visible


def test_several_figures_share_the_batched_handles(skel):
    """Three figures: every handle holds their instances figure after figure, a pose moves its
    own figure only, each has its own trail; the hand stage shows figure 0."""
    v = SkeletonViewer(skel, ViewerParams(max_rate_hz=240.0)).start()
    try:
        rng = np.random.default_rng(11)
        v.set_figure_count(3)
        poses = [random_pose(skel, rng, root=(0.0, y, 0.95)) for y in (-1.0, 0.0, 1.0)]
        n0 = v.stats().drawn
        for k, pose in enumerate(poses):
            assert v.publish(*pose, figure=k)
        assert v.wait_drawn(n0 + 1)
        want = [v.placed(q, j) for q, j, _ in poses]
        h = v.handles()
        for name, field in (
            ("/body/bones", "bone_pos"),
            ("/body/joints", "ball_pos"),
            ("/body/palms", "palm_pos"),
        ):
            np.testing.assert_allclose(
                h[name].batched_positions, np.concatenate([getattr(w, field) for w in want]), atol=1e-6
            )
        np.testing.assert_allclose(h["/hands/bones"].batched_positions, want[0].stage_bone_pos, atol=1e-6)
        with pytest.raises(ValueError, match="figure"):
            v.publish(*poses[0], figure=3)
        q, j, r = random_pose(skel, rng, root=(0.5, 0.0, 0.95))
        n1 = v.stats().drawn
        v.publish(q, j, r, figure=1)
        assert v.wait_drawn(n1 + 1)
        B = len(v.layout.bone_segment)
        got = v.handles()["/body/bones"].batched_positions
        np.testing.assert_allclose(got[B : 2 * B], v.placed(q, j).bone_pos, atol=1e-6)
        np.testing.assert_allclose(got[:B], want[0].bone_pos, atol=1e-6)
        np.testing.assert_allclose(got[2 * B :], want[2].bone_pos, atol=1e-6)
        # trails: one per figure, the second restarted on request
        v.clear_trail()
        ident = np.tile(qt.IDENTITY, (len(skel.segments), 1))
        for k in range(20):
            v.publish(ident, None, [0.05 * k, -1.0, 0.95], figure=0)
            v.publish(ident, None, [0.05 * k, 1.0, 0.95], figure=2)
            _wait_idle(v)
        pts = v.handles()["/body/trail"].points
        assert pts.shape == (2 * 19, 2, 3)
        np.testing.assert_allclose(pts[:19, :, 1], -1.0, atol=1e-6)
        np.testing.assert_allclose(pts[19:, :, 1], 1.0, atol=1e-6)
        v.publish(ident, None, [2.0, 1.0, 0.95], figure=2, restart_trail=True)
        v.publish(ident, None, [1.0, -1.0, 0.95], figure=0)
        _wait_idle(v)
        pts = v.handles()["/body/trail"].points
        assert pts.shape == (19 + 1, 2, 3) and np.all(pts[:, :, 1] == -1.0)
        v.set_figure_count(1)
        _wait_idle(v)
        assert v.handles()["/body/bones"].batched_positions.shape == (B, 3)
        with pytest.raises(ValueError, match="figure"):
            v.publish(*poses[1], figure=1)
        with pytest.raises(ValueError, match="figure count"):
            v.set_figure_count(0)
    finally:
        v.stop()


def test_set_skeleton_rebuilds_the_scene():
    v = SkeletonViewer(build_body(1.75, hands=True)).start()
    try:
        small = build_body(1.5)
        v.set_skeleton(small)
        h = v.handles()
        assert "/hands/bones" not in h and "/body/palms" not in h
        assert h["/body/bones"].batched_positions.shape[0] == len(v.layout.bone_segment)
        with pytest.raises(ValueError):
            v.publish(np.tile(qt.IDENTITY, (75, 1)))
        n0 = v.stats().drawn
        assert v.publish(np.tile(qt.IDENTITY, (15, 1)), None, [0, 0, 0.8])
        assert v.wait_drawn(n0 + 1)
    finally:
        v.stop()
    assert not v.running
    v.stop()  # twice is fine


def test_viewer_needs_start_for_port():
    v = SkeletonViewer(build_body(1.75))
    with pytest.raises(RuntimeError):
        _ = v.port
    with pytest.raises(TypeError):
        SkeletonViewer("not a skeleton")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ViewerParams(max_rate_hz=0)
    with pytest.raises(ValueError):
        v.camera("feet")
