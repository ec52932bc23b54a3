import json

import numpy as np
import pytest

from fusion.skeleton.body_model import (
    BODY_LENGTH_NAMES,
    BodyLengthError,
    Skeleton,
    body_lengths,
    build_body,
    check_body_lengths,
    skeleton_from_offsets,
)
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


def _measures(sk):
    """Every named length of the body, measured on the skeleton (m)."""
    site = {s.name: np.array(s.p_segment) for s in sk.sites}
    pj = {n: sk.p_parent_joint[i] for i, n in enumerate(sk.segments)}
    out = {}
    for s in "lr":
        for seg in ("upper_arm", "forearm", "hand", "thigh", "shank"):
            out[f"{seg}_{s}"] = sk.length(f"{seg}_{s}")
        out[f"foot_{s}"] = site[f"toe_{s}"][0] - site[f"heel_{s}"][0]
        out[f"ankle_height_{s}"] = -site[f"heel_{s}"][2]
    out["pelvis"], out["chest"], out["head"] = sk.length("pelvis"), sk.length("chest"), sk.length("head")
    out["hip_width"] = pj["thigh_l"][1] - pj["thigh_r"][1]
    out["shoulder_width"] = pj["upper_arm_l"][1] - pj["upper_arm_r"][1]
    return out


@pytest.mark.parametrize("name", BODY_LENGTH_NAMES)
def test_an_override_changes_exactly_the_named_length(name):
    base = build_body(1.8)
    asked = body_lengths(1.8)[name] * 1.2
    sk = build_body(1.8, lengths={name: asked})
    before, after = _measures(base), _measures(sk)
    for k in before:
        if k == name or k.rsplit("_", 1)[0] == name:
            assert after[k] == pytest.approx(asked, abs=1e-12), k
        else:
            assert after[k] == pytest.approx(before[k], abs=1e-12), k


def test_no_override_gives_the_same_body():
    a = build_body(1.8, hands=True)
    for b in (
        build_body(1.8, lengths={}, hands=True),
        build_body(1.8, lengths=body_lengths(1.8), hands=True),
    ):
        assert a.segments == b.segments and a.sites == b.sites
        np.testing.assert_array_equal(a.p_parent_joint, b.p_parent_joint)
        np.testing.assert_array_equal(a.p_segment_end, b.p_segment_end)


def test_implausible_lengths_are_refused_naming_the_length():
    assert check_body_lengths(1.8, {"thigh": 0.5}) == {"thigh": 0.5}
    for height, lengths, name in [
        (1.8, {"thigh": 0.1}, "thigh"),
        (1.8, {"thigh": 1.5}, "thigh"),
        (1.8, {"tail": 0.3}, "tail"),
        (1.8, {"forearm": float("nan")}, "forearm"),
        (1.8, {"forearm": -0.3}, "forearm"),
        (3.0, {}, "height_m"),
        (float("inf"), {}, "height_m"),
    ]:
        with pytest.raises(BodyLengthError) as e:
            check_body_lengths(height, lengths)
        assert e.value.name == name
