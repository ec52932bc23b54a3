"""One live pose's compiled geometry (``Rig.pose_geometry``) against the reference functions: the
segment orientations of ``Rig.segment_orientations`` and the positions of ``forward_kinematics``
(its numpy reference) bit for bit (the same arithmetic), and ``Rig.pose_positions``' (rotation
matrices) within 1e-12 m."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.math import quaternion as qt
from fusion.skeleton.kinematics import forward_kinematics
from fusion.skeleton.rig import Rig
from fusion.skeleton.segments import BODY_SEGMENTS, HAND_SEGMENTS


@pytest.mark.parametrize(
    "segments",
    [
        BODY_SEGMENTS + HAND_SEGMENTS[:25],  # the soak's 40 nodes
        BODY_SEGMENTS,
        [s for s in BODY_SEGMENTS if s not in ("pelvis", "upper_arm_l", "shank_r")],  # a virtual root, gaps
    ],
)
def test_the_compiled_geometry_gives_the_reference_bits(segments):
    rig = Rig(segments, 1.80)
    rng = np.random.default_rng(len(segments))
    for _ in range(50):
        q_nodes = qt.normalize(rng.normal(size=(len(rig.node_segments), 4)))
        q_seg, joints, ends, sites = rig.pose_geometry(q_nodes)
        np.testing.assert_array_equal(q_seg, rig.segment_orientations(q_nodes))
        fk = forward_kinematics(rig.skeleton, q_seg[None], reference=True)  # numpy rotations
        np.testing.assert_array_equal(joints, fk.joints[0])
        np.testing.assert_array_equal(ends, fk.ends[0])
        np.testing.assert_array_equal(sites, fk.sites[0])
        for a, b in zip((joints, ends, sites), rig.pose_positions(q_seg)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_an_orientation_that_is_not_finite_gives_none():
    rig = Rig(BODY_SEGMENTS)
    q = np.tile(qt.IDENTITY, (len(rig.node_segments), 1))
    q[4, 2] = np.inf
    assert rig.pose_geometry(q) is None
    with pytest.raises(ValueError, match="must be"):
        rig.pose_geometry(q[:-1])
