import numpy as np
import pytest

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.coupled_joints import (
    COUPLED_SEGMENTS,
    CoupledJointParams,
    clavicle_orientation,
    clavicle_points,
    coupled_pose,
    coupled_skeleton,
)
from fusion.skeleton.kinematics import forward_kinematics

SK = build_body(1.75)
CK = coupled_skeleton(SK)


def _q(**world):
    """World orientations of the body's segments: identity (N-pose facing +x) but those given."""
    q = np.tile(qt.IDENTITY, (len(SK.segments), 1))
    for name, rot in world.items():
        q[SK.index(name)] = rot
    return q


def _rx(a):
    return qt.from_axis_angle([1.0, 0.0, 0.0], a)


def _ry(a):
    return qt.from_axis_angle([0.0, 1.0, 0.0], a)


def test_the_coupled_skeleton_puts_the_neck_under_the_head_and_the_clavicles_under_the_arms():
    for name in COUPLED_SEGMENTS:
        assert name in CK
    assert CK.parents[CK.index("head")] == "neck" and CK.parents[CK.index("neck")] == "chest"
    for s in "lr":
        assert CK.parents[CK.index(f"upper_arm_{s}")] == f"clavicle_{s}"
        assert CK.parents[CK.index(f"clavicle_{s}")] == "chest"
        assert CK.length(f"clavicle_{s}") == pytest.approx(
            0.8 * SK.p_parent_joint[SK.index(f"upper_arm_{s}")][1] * (1 if s == "l" else -1)
        )
    assert CK.length("neck") + CK.length("head") == pytest.approx(SK.length("head"))


@pytest.mark.parametrize("arms", ["npose", "tpose"])
def test_with_arms_hanging_or_horizontal_every_point_is_where_the_plain_body_puts_it(arms):
    q = _q() if arms == "npose" else _q(upper_arm_l=_rx(np.pi / 2), upper_arm_r=_rx(-np.pi / 2),
                                         forearm_l=_rx(np.pi / 2), forearm_r=_rx(-np.pi / 2))  # fmt: skip
    root = np.array([0.3, -0.2, 0.95])
    plain = forward_kinematics(SK, q, root)
    qc, pose = coupled_pose(CK, SK.segments, q, root)
    for name in SK.segments:
        i, j = SK.index(name), CK.index(name)
        np.testing.assert_allclose(pose.ends[j], plain.ends[i], atol=1e-12, err_msg=name)
        if name != "head":  # the head now starts at the neck's end
            np.testing.assert_allclose(pose.joints[j], plain.joints[i], atol=1e-12, err_msg=name)
    np.testing.assert_allclose(pose.sites, plain.sites, atol=1e-12)
    for name in COUPLED_SEGMENTS:
        np.testing.assert_allclose(qc[CK.index(name)], qt.IDENTITY, atol=1e-12)


def test_a_raised_arm_lifts_its_shoulder_by_the_clavicle_fraction_of_its_elevation():
    p = CoupledJointParams()
    q = _q(upper_arm_l=_rx(np.pi))  # the left arm straight up: 90 deg above the horizontal
    _, pose = coupled_pose(CK, SK.segments, q)
    chest_top = SK.p_parent_joint[SK.index("chest")] + [0.0, 0.0, SK.length("chest")]
    half = SK.p_parent_joint[SK.index("upper_arm_l")][1]
    theta = min(p.clavicle_elevation_fraction * np.pi / 2, p.clavicle_max_elevation_rad)
    start = chest_top + [0.0, p.clavicle_from_middle * half, 0.0]
    shoulder = start + (1 - p.clavicle_from_middle) * half * np.array([0.0, np.cos(theta), np.sin(theta)])
    np.testing.assert_allclose(pose.joints[CK.index("upper_arm_l")], shoulder, atol=1e-12)
    # the hanging right arm keeps its shoulder where the plain body has it
    plain = forward_kinematics(SK, q)
    np.testing.assert_allclose(
        pose.joints[CK.index("upper_arm_r")], plain.joints[SK.index("upper_arm_r")], atol=1e-12
    )
    assert pose.joints[CK.index("upper_arm_l")][2] > plain.joints[SK.index("upper_arm_l")][2] + 0.03


def test_the_neck_takes_half_the_head_rotation_relative_to_the_chest():
    chest, head = _ry(0.2), _ry(0.2 + 0.8)
    qc, pose = coupled_pose(CK, SK.segments, _q(chest=chest, head=head))
    np.testing.assert_allclose(qt.angle_between(qc[CK.index("neck")], _ry(0.6)), 0.0, atol=1e-9)
    base = pose.joints[CK.index("neck")]
    lh = SK.length("head")
    top = base + qt.rotate(_ry(0.6), [0.0, 0.0, 0.25 * lh]) + qt.rotate(head, [0.0, 0.0, 0.75 * lh])
    np.testing.assert_allclose(pose.sites[[s.name for s in CK.sites].index("head_top")], top, atol=1e-12)


def test_coupled_orientations_work_over_time_and_refuse_a_wrong_shape():
    q = np.stack([_q(), _q(upper_arm_r=_rx(-np.pi))])
    qc, pose = coupled_pose(CK, SK.segments, q)
    assert qc.shape == (2, len(CK.segments), 4) and pose.joints.shape == (2, len(CK.segments), 3)
    assert pose.joints[1, CK.index("upper_arm_r"), 2] > pose.joints[0, CK.index("upper_arm_r"), 2]
    with pytest.raises(ValueError, match="shape"):
        coupled_pose(CK, SK.segments, q[:, :-1])
    with pytest.raises(ValueError, match="already has"):
        coupled_skeleton(CK)


def test_clavicle_points_from_the_plain_body_are_the_coupled_skeleton_s():
    """What the VMC stream uses (the plain body's joints and the coupled clavicle) gives the
    coupled skeleton's clavicle start and raised shoulder, in any pose."""
    rng = np.random.default_rng(4)
    q = qt.random_quat(rng, (20, len(SK.segments)))
    root = rng.normal(size=(20, 3))
    plain = forward_kinematics(SK, q, root)
    q_c, pose = coupled_pose(CK, SK.segments, q, root)
    chest = SK.index("chest")
    for s in "lr":
        arm = SK.index(f"upper_arm_{s}")
        q_clav = clavicle_orientation(q[:, chest], q[:, arm], s)
        np.testing.assert_allclose(q_clav, q_c[:, CK.index(f"clavicle_{s}")], atol=1e-12)
        p_clav, p_shoulder = clavicle_points(
            q[:, chest], q_clav, plain.joints[:, chest], plain.joints[:, arm]
        )
        np.testing.assert_allclose(p_clav, pose.joints[:, CK.index(f"clavicle_{s}")], atol=1e-12)
        np.testing.assert_allclose(p_shoulder, pose.joints[:, CK.index(f"upper_arm_{s}")], atol=1e-12)
    with pytest.raises(ValueError, match="side"):
        clavicle_orientation(q[:, chest], q[:, chest], "left")
