import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.kinematics import forward_kinematics, npose_orientations

SK = build_body(1.75)


def _pose(**rel):
    """World orientations from relative rotations per segment (N-pose elsewhere)."""
    q = npose_orientations(SK).copy()
    for i, name in enumerate(SK.segments):
        p = SK.parent_index[i]
        q_rel = rel.get(name, qt.IDENTITY)
        q[i] = qt.mul(q[p], q_rel) if p >= 0 else qt.mul(q[i], q_rel)
    return q


def test_elbow_flexed_90_puts_the_wrist_in_front_of_the_elbow():
    q = _pose(forearm_l=qt.from_axis_angle([0, 1, 0], -np.pi / 2))
    pose = forward_kinematics(SK, q, p_world_root=[1.0, 2.0, 3.0])
    shoulder = (
        np.array([1.0, 2.0, 3.0])
        + SK.p_parent_joint[SK.index("chest")]
        + SK.p_parent_joint[SK.index("upper_arm_l")]
    )
    L_ua, L_fa = SK.length("upper_arm_l"), SK.length("forearm_l")
    wrist = pose.joints[SK.index("hand_l")]
    np.testing.assert_allclose(wrist, shoulder + [L_fa, 0, -L_ua], atol=1e-12)


def test_knee_flexion_moves_the_ankle_backwards_and_facing_rotates_everything():
    q = _pose(shank_r=qt.from_axis_angle([0, 1, 0], np.pi / 2))
    pose = forward_kinematics(SK, q)
    knee = pose.joints[SK.index("shank_r")]
    ankle = pose.joints[SK.index("foot_r")]
    np.testing.assert_allclose(ankle - knee, [-SK.length("shank_r"), 0, 0], atol=1e-12)
    # turning the whole figure by 90 deg about z turns every position with it
    turn = qt.from_heading(np.pi / 2)
    pose2 = forward_kinematics(SK, qt.mul(turn, q))
    np.testing.assert_allclose(pose2.joints, qt.rotate(turn, pose.joints), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_bone_lengths_are_kept_for_any_orientations(seed):
    rng = np.random.default_rng(seed)
    q = qt.random_quat(rng, (3, len(SK.segments)))
    pose = forward_kinematics(SK, q, p_world_root=rng.normal(size=(3, 3)))
    for i, p in enumerate(SK.parent_index):
        if p >= 0:
            d = np.linalg.norm(pose.joints[:, i] - pose.joints[:, p], axis=-1)
            np.testing.assert_allclose(d, np.linalg.norm(SK.p_parent_joint[i]), atol=1e-12)
        d = np.linalg.norm(pose.ends[:, i] - pose.joints[:, i], axis=-1)
        np.testing.assert_allclose(d, SK.length(SK.segments[i]), atol=1e-12)


def test_shape_is_checked():
    with pytest.raises(ValueError, match="q_world_segment"):
        forward_kinematics(SK, np.zeros((10, 3, 4)))


@pytest.mark.parametrize("lead", [(), (1,), (300,), (7, 40)])
def test_the_compiled_forward_kinematics_is_the_reference_bit_for_bit(lead):
    rng = np.random.default_rng(len(lead))
    sk = build_body(1.75)
    q = qt.random_quat(rng, lead + (len(sk.segments),))
    for root in (None, rng.standard_normal(lead + (3,)), [0.3, -1.0, 0.9]):
        fast = forward_kinematics(sk, q, root)
        ref = forward_kinematics(sk, q, root, reference=True)
        for name in ("joints", "ends", "sites"):
            assert getattr(fast, name).shape == getattr(ref, name).shape
            np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))
