import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.joint_angles import ALL_JOINTS, euler_intrinsic, joint_angles
from fusion.skeleton.kinematics import npose_orientations

SK = build_body(1.75, hands=True)
D = np.deg2rad


def _pose(rel, facing=0.3):
    q = npose_orientations(SK, facing).copy()
    for i, name in enumerate(SK.segments):
        p = SK.parent_index[i]
        r = rel.get(name, qt.IDENTITY)
        q[i] = qt.mul(q[p], r) if p >= 0 else qt.mul(q[i], r)
    return q


def _rx(a):
    return qt.from_axis_angle([1, 0, 0], D(a))


def _ry(a):
    return qt.from_axis_angle([0, 1, 0], D(a))


def _rz(a):
    return qt.from_axis_angle([0, 0, 1], D(a))


def test_npose_is_zero_everywhere():
    ang = joint_angles(SK, _pose({}))
    assert len(ang) == len(ALL_JOINTS)
    for v in ang.values():
        np.testing.assert_allclose(v, 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "segment, rel, joint, expected",
    [
        ("forearm_l", _ry(-90), "elbow_l", (90, 0, 0)),  # forearm forward
        ("forearm_r", _ry(-45), "elbow_r", (45, 0, 0)),
        ("shank_l", _ry(60), "knee_l", (60, 0, 0)),  # shank backward
        ("thigh_r", _ry(-30), "hip_r", (30, 0, 0)),  # thigh forward
        ("thigh_l", _rx(20), "hip_l", (0, 20, 0)),  # left thigh outwards (+y)
        ("thigh_r", _rx(-20), "hip_r", (0, 20, 0)),  # right thigh outwards (-y)
        ("thigh_l", _rz(-15), "hip_l", (0, 0, 15)),  # knee turns to the right: internal
        ("upper_arm_r", _rx(-70), "shoulder_r", (0, 70, 0)),
        ("upper_arm_l", _ry(-40), "shoulder_l", (40, 0, 0)),
        ("foot_l", _ry(-10), "ankle_l", (10, 0, 0)),  # toes up: dorsiflexion
        ("chest", _ry(25), "spine", (25, 0, 0)),  # bending forward
        ("head", _ry(-15), "neck", (-15, 0, 0)),  # looking up: extension
        ("hand_l", _rx(-30), "wrist_l", (30, 0, 0)),  # left palm faces -y: flexion towards it
        ("hand_r", _rx(30), "wrist_r", (30, 0, 0)),
        ("index2_r", _rx(50), "index_pip_r", (50, 0, 0)),
        ("forearm_l", _rz(-40), "elbow_l", (0, 0, 40)),  # thumb turns inwards: pronation
    ],
)
def test_constructed_poses(segment, rel, joint, expected):
    ang = joint_angles(SK, _pose({segment: rel}))
    np.testing.assert_allclose(np.rad2deg(ang[joint]), expected, atol=1e-9)


def test_combined_hip_sequence_is_flexion_then_abduction_then_rotation():
    rel = qt.mul(qt.mul(_ry(-40), _rx(15)), _rz(-10))  # left: flex 40, abd 15, int rot 10
    ang = joint_angles(SK, _pose({"thigh_l": rel}))
    np.testing.assert_allclose(np.rad2deg(ang["hip_l"]), (40, 15, 10), atol=1e-9)


def _mirror(q):
    """Reflect a rotation through the sagittal (x-z) plane: y -> -y."""
    q = np.array(q, dtype=float)
    q[..., 1] *= -1
    q[..., 3] *= -1
    return q


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_left_and_right_agree_on_mirrored_poses(seed):
    rng = np.random.default_rng(seed)
    left = ["upper_arm_l", "forearm_l", "hand_l", "thigh_l", "shank_l", "foot_l", "index1_l"]
    rel = {s: qt.from_rotvec(rng.normal(0, 0.5, 3)) for s in left}
    rel.update({s[:-1] + "r": _mirror(v) for s, v in rel.items()})
    ang = joint_angles(SK, _pose(rel, facing=0.0))
    for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "index_mcp"):
        np.testing.assert_allclose(ang[f"{j}_l"], ang[f"{j}_r"], atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-2.5, 2.5), st.floats(-1.3, 1.3), st.floats(-2.5, 2.5),
    st.sampled_from(["yxz", "xyz", "zyx"]),
)  # fmt: skip
def test_euler_round_trip(a, b, c, seq):
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    q = qt.mul(qt.mul(qt.from_axis_angle(axes[seq[0]], a), qt.from_axis_angle(axes[seq[1]], b)),
               qt.from_axis_angle(axes[seq[2]], c))  # fmt: skip
    np.testing.assert_allclose(euler_intrinsic(q, seq), (a, b, c), atol=1e-9)


def test_the_compiled_angles_are_the_reference_bit_for_bit():
    """One compiled loop per sequence (the product, SciPy's normalisation and Euler formula)
    gives the bits of ``relative_rotation`` then SciPy, any leading shape, signed zeros and
    exact quarter turns included; a NaN segment goes to SciPy, which refuses it as before."""
    rng = np.random.default_rng(5)
    q = qt.random_quat(rng, (3000, len(SK.segments)))
    q[:50] = npose_orientations(SK, 0.0)  # exact rest: relative rotations (1, +-0, +-0, +-0)
    q[50:100, :, 1:3] = -0.0
    h = np.sqrt(0.5)
    q[100:150] = qt.mul(q[100:150], np.array([h, h, 0.0, 0.0]))  # quarter turns at the lock
    for shape in ((3000,), (30, 100)):
        qs = q.reshape(shape + q.shape[1:])
        fast, ref = joint_angles(SK, qs), joint_angles(SK, qs, reference=True)
        assert list(fast) == list(ref)
        for j in ref:
            assert fast[j].shape == shape + (3,)
            np.testing.assert_array_equal(fast[j].view(np.int64), ref[j].view(np.int64))
    q[7, 3] = np.nan
    with pytest.raises(ValueError, match="zero norm"):
        joint_angles(SK, q)
