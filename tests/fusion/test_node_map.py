import numpy as np
import pytest

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.joint_angles import joint_angles
from fusion.skeleton.kinematics import npose_orientations
from fusion.skeleton.node_map import Coupling, NodeMap, default_node_map, segment_orientations, twist_angle
from fusion.skeleton.segments import BODY_SEGMENTS

SK = build_body(1.75, hands=True)


def test_default_is_the_15_node_body():
    nm = default_node_map()
    assert nm.node_segments == BODY_SEGMENTS
    assert default_node_map("two").n_nodes == 15 + 2 * 10
    assert default_node_map("full").n_nodes == 15 + 2 * 15


def test_distal_joint_follows_two_thirds_of_the_intermediate():
    nm = default_node_map("two")
    q_nodes = npose_orientations(SK)[[SK.index(s) for s in nm.node_segments]].copy()
    i2 = nm.node_segments.index("middle2_r")
    q_nodes[i2] = qt.mul(q_nodes[i2], qt.from_axis_angle([1, 0, 0], np.deg2rad(60)))  # PIP 60
    q = segment_orientations(nm, SK, q_nodes)
    ang = joint_angles(SK, q)
    assert np.rad2deg(ang["middle_pip_r"][0]) == pytest.approx(60)
    assert np.rad2deg(ang["middle_dip_r"][0]) == pytest.approx(40)
    assert np.rad2deg(ang["middle_dip_l"][0]) == pytest.approx(0)


def test_one_node_per_finger_curls_the_whole_finger():
    nm = default_node_map("one")
    q_nodes = npose_orientations(SK, 0.0, (5,))[:, [SK.index(s) for s in nm.node_segments]].copy()
    i1 = nm.node_segments.index("index1_l")
    q_nodes[:, i1] = qt.mul(q_nodes[:, i1], qt.from_axis_angle([1, 0, 0], np.deg2rad(-30)))  # MCP 30 (left)
    ang = joint_angles(SK, segment_orientations(nm, SK, q_nodes))
    np.testing.assert_allclose(np.rad2deg(ang["index_mcp_l"][:, 0]), 30)
    np.testing.assert_allclose(np.rad2deg(ang["index_pip_l"][:, 0]), 30)
    np.testing.assert_allclose(np.rad2deg(ang["index_dip_l"][:, 0]), 20)


def test_segment_without_node_is_rigid_on_its_parent():
    nm = NodeMap(tuple(s for s in BODY_SEGMENTS if s != "head"))
    sk = build_body(1.75)
    rng = np.random.default_rng(1)
    q_nodes = qt.random_quat(rng, (nm.n_nodes,))
    q = segment_orientations(nm, sk, q_nodes)
    np.testing.assert_allclose(q[sk.index("head")], q[sk.index("chest")])


def test_twist_angle_extracts_rotation_about_axis():
    q = qt.mul(qt.from_axis_angle([1, 0, 0], 0.7), qt.from_axis_angle([0, 1, 0], 0.0))
    assert twist_angle(q, [1, 0, 0]) == pytest.approx(0.7)


def test_invalid_maps_are_refused():
    with pytest.raises(ValueError, match="at most one node"):
        NodeMap(("pelvis", "pelvis"))
    with pytest.raises(ValueError, match="cannot also be coupled"):
        NodeMap(("pelvis", "index3_l"), (Coupling("index3_l", "index2_l", 0.5),))
    with pytest.raises(ValueError, match="root segment"):
        segment_orientations(NodeMap(("chest",)), build_body(), np.array([qt.IDENTITY]))
