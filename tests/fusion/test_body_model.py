import json

import numpy as np
import pytest

from fusion.skeleton.body_model import Skeleton, build_body, skeleton_from_offsets
from fusion.skeleton.kinematics import forward_kinematics, npose_orientations
from fusion.skeleton.segments import BODY_SEGMENTS, HAND_SEGMENTS


def test_body_has_the_15_segments_and_stands_on_the_floor():
    sk = build_body(1.80)
    assert sk.segments == BODY_SEGMENTS
    pose = forward_kinematics(sk, npose_orientations(sk), p_world_root=[0, 0, 0.530 * 1.80])
    z = {s.name: pose.sites[k, 2] for k, s in enumerate(sk.sites)}
    for side in "lr":
        for p in ("heel", "ball", "toe"):
            assert z[f"{p}_{side}"] == pytest.approx(0.0, abs=1e-9)
    assert z["head_top"] == pytest.approx(1.80, abs=1e-9)


def test_lengths_scale_with_height_and_can_be_entered():
    a, b = build_body(1.5), build_body(1.8)
    assert b.length("thigh_l") / a.length("thigh_l") == pytest.approx(1.8 / 1.5)
    c = build_body(1.8, lengths={"forearm": 0.31})
    assert c.length("forearm_l") == pytest.approx(0.31)
    assert c.length("forearm_r") == pytest.approx(0.31)
    assert c.p_parent_joint[c.index("hand_l")][2] == pytest.approx(-0.31)
    with pytest.raises(ValueError, match="unknown length"):
        build_body(1.8, lengths={"tail": 0.3})
    with pytest.raises(ValueError, match="height_m"):
        build_body(4.0)


def test_hand_model_has_three_phalanges_per_finger():
    sk = build_body(1.75, hands=True)
    assert set(HAND_SEGMENTS) <= set(sk.segments)
    pose = forward_kinematics(sk, npose_orientations(sk))
    # in the N-pose the left palm faces -y: the thumb tip is medial of (and ahead of) the wrist
    wrist = pose.joints[sk.index("hand_l")]
    tip = pose.sites[[s.name for s in sk.sites].index("thumb_tip_l")]
    assert tip[0] > wrist[0] and tip[1] < wrist[1]
    # the middle fingertip is about one hand length below the wrist
    mid = pose.ends[sk.index("middle3_l")]
    assert wrist[2] - mid[2] == pytest.approx(0.108 * 1.75, rel=0.05)


def test_skeleton_round_trips_through_json():
    sk = build_body(1.7, hands=True)
    d = json.loads(json.dumps(sk.to_dict()))
    sk2 = Skeleton.from_dict(d)
    assert sk2.segments == sk.segments
    np.testing.assert_allclose(sk2.p_parent_joint, sk.p_parent_joint)
    assert sk2.sites == sk.sites


def test_parents_must_come_first():
    with pytest.raises(ValueError, match="must come before"):
        skeleton_from_offsets(["a", "b"], ["b", None], np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="exactly one root"):
        skeleton_from_offsets(["a", "b"], [None, None], np.zeros((2, 3)), np.zeros((2, 3)))
