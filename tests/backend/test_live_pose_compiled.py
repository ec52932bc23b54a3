"""The live pose compiled (``Rig.pose_geometry`` and ``CompiledLiveRoot``) against its reference
(``Rig.segment_orientations``, ``Rig.pose_positions`` and ``LiveRoot``, in Python and numpy).

The stream: a virtual suit's walk (CMU, 40 nodes) through the real ingest and pipeline, the inputs
of each ``Actor.pose`` kept, then played into a reference actor and a compiled one with a jump (a
push-off, a free fall, a landing: the flight rules), a pose that is not finite (NaN: the last pose
again), one whose root comes out non-finite (huge quaternions: the root stays where it was and its
filters start afresh), a gap longer than ``MAX_STEP_S``, a pose turned about (the root jumps
and comes back) and a foot node that goes silent. (The root's velocity clip is not reached in a way
that changes a later pose here: with the pelvis node's motion the velocity filter, not the clipped
velocity, carries the root between pins.)

The compiled pose must give the reference's stance flags and segment orientations exactly and its
positions within 1e-9 m: the norms (CPython's ``math.hypot`` against ``sqrt`` of the sum of
squares) and the reference's rotation matrices against forward kinematics' quaternion rotations
differ in the last bit at times, nothing more (the largest difference on this stream: ~2e-15 m).
"""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from backend.ingest import Ingest
from backend.live.actor import Actor
from backend.live.pipeline import LivePipeline
from backend.live.poses import PoseHub
from backend.testing.suit_load import build_suit
from fusion.math import quaternion as qt
from fusion.skeleton.live_root import MAX_STEP_S

POS_TOL_M = 1e-9
YAW_180 = np.array([0.0, 0.0, 0.0, 1.0])


def _recorded_inputs(seconds: float = 7.0):
    """Each ``Actor.pose`` call's arguments over a virtual suit's walk, and the actor's rebuild slots."""
    suit = build_suit(1, 40)
    ing, hub = Ingest(), PoseHub()
    pipe = LivePipeline(hub, ing.configs)
    ing.add_sample_listener(pipe.on_samples)
    calls, rebuilds = [], []
    real_pose, real_rebuild = Actor.pose, Actor.rebuild

    def pose(self, t, recv_time, q, feet, fresh, pos):
        calls.append((len(rebuilds), t, np.array(q), np.array(feet)))
        return real_pose(self, t, recv_time, q, feet, fresh, pos)

    def rebuild(self, slots):
        rebuilds.append(list(slots))
        return real_rebuild(self, slots)

    Actor.pose, Actor.rebuild = pose, rebuild
    try:
        for p in heapq.merge(suit.packets(duration_s=seconds)):
            ing.feed_datagram(p.payload)
    finally:
        Actor.pose, Actor.rebuild = real_pose, real_rebuild
    return calls, rebuilds, pipe.actors[1].body


def _with_events(calls):
    """The walk with a jump, a NaN pose, a pose whose root overflows, a gap, a pose turned about and a
    silent foot."""
    out, shift = [], 0.0
    for n, (rb, t, q, feet) in enumerate(calls):
        q, feet = q.copy(), feet.copy()
        if 300 <= n < 310:  # push-off: about 2 g on the pelvis and the feet
            feet[:, 5:8] *= 2.0
        elif 310 <= n < 335:  # free fall
            feet[:, 5:8] *= 0.0
        elif 335 <= n < 340:  # landing
            feet[:, 5:8] *= 2.5
        if n == 400:
            q[3] = np.nan  # a pose that is not finite
        if n == 450:
            q *= 1e160  # finite orientations whose positions overflow: a bad root
        if n == 500:
            shift += 3 * MAX_STEP_S  # a gap in the suit's clock
        if n == 520:
            q = qt.mul(YAW_180, q)  # the whole figure turned about for one pose: its root jumps
        if 550 <= n < 600:
            feet[1] = 0.0  # the right foot's node silent: that foot assumed standing
        out.append((rb, t + shift, q, feet))
    return out


@pytest.fixture(scope="module")
def stream():
    calls, rebuilds, body = _recorded_inputs()
    assert len(calls) > 600
    return _with_events(calls), rebuilds, body


def _play(stream, reference: bool):
    events, rebuilds, body = stream
    actor = Actor(1, body, "live", reference=reference)
    done, poses, stances = 0, [], []
    for rb, t, q, feet in events:
        while done < rb:
            actor.rebuild(rebuilds[done])
            done += 1
        poses.append(actor.pose(t, 0.0, q, feet, (), None))
        stances.append(dict(actor.stance))
    return actor, poses, stances


def test_the_compiled_live_pose_gives_the_reference_pose(stream):
    ref, ref_poses, ref_stances = _play(stream, reference=True)
    fast, fast_poses, fast_stances = _play(stream, reference=False)
    assert fast_stances == ref_stances
    assert (fast.nan_replaced, fast.seq) == (ref.nan_replaced, ref.seq)
    worst = 0.0
    for n, (a, b) in enumerate(zip(ref_poses, fast_poses)):
        assert (a is None) == (b is None), n
        if a is None:
            continue
        assert (a.seq, a.t, a.stance) == (b.seq, b.t, b.stance), n
        np.testing.assert_array_equal(b.q_world_segment, a.q_world_segment, err_msg=f"pose {n}")
        for name in ("p_world_joint", "p_world_end", "p_world_root"):
            x, y = getattr(a, name), getattr(b, name)
            worst = max(worst, float(np.max(np.abs(x - y))))
            np.testing.assert_allclose(y, x, rtol=0, atol=POS_TOL_M, err_msg=f"pose {n}: {name}")
    # the stream took the rules it is meant to: both bad poses replaced, feet in the air, a walk
    assert ref.nan_replaced == 2
    free_fall = ref_stances[315:335]
    assert any(not (s["l"] or s["r"]) for s in free_fall)
    assert any(s["l"] and not s["r"] for s in ref_stances) and any(s["r"] and not s["l"] for s in ref_stances)
    roots = np.array([p.p_world_root for p in ref_poses if p is not None])
    assert np.ptp(roots[:, 0]) + np.ptp(roots[:, 1]) > 1.0  # it walked
    assert np.max(np.abs(np.diff(roots, axis=0))) > 0.1  # the turned pose's jump
    print(f"largest position difference {worst:.2e} m")
