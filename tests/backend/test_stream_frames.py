"""The conversion of imucap's frames to Unity's and the humanoid bones streams send (closed form)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.streams.humanoid import HUMAN_BONES, humanoid_pose
from backend.streams.unity import M_UNITY_IMUCAP, euler_zxy_deg, to_unity
from fusion.math import quaternion as qm
from fusion.skeleton.body_model import build_body
from fusion.skeleton.kinematics import forward_kinematics, npose_orientations

RNG = np.random.default_rng(20)


def test_the_matrix_is_a_handedness_flip_that_keeps_forward_and_up():
    assert np.linalg.det(M_UNITY_IMUCAP) == pytest.approx(-1.0)
    np.testing.assert_allclose(to_unity(p=[1.0, 0, 0]), [0, 0, 1])  # forward stays forward (+z)
    np.testing.assert_allclose(to_unity(p=[0, 1.0, 0]), [-1, 0, 0])  # left is Unity's -x
    np.testing.assert_allclose(to_unity(p=[0, 0, 1.0]), [0, 1, 0])  # up is Unity's +y
    p = RNG.normal(size=(10, 3))
    np.testing.assert_allclose(to_unity(p=p), p @ M_UNITY_IMUCAP.T)


def test_a_turn_about_up_is_the_opposite_turn_about_unity_y():
    a = np.radians(30.0)
    q_u = to_unity(q=qm.from_heading(a))  # 30 deg to the left, counter-clockwise from above
    np.testing.assert_allclose(q_u, [np.cos(a / 2), 0, -np.sin(a / 2), 0], atol=1e-12)  # -30 deg about y
    # Unity's positive angles about y turn forward (+z) towards right (+x): -30 deg turns it left (-x)
    fwd = qm.rotate(q_u, [0, 0, 1.0])
    assert fwd[0] < 0 and fwd[2] > 0


def test_rotating_then_converting_equals_converting_then_rotating():
    q = qm.random_quat(RNG, (50,))
    v = RNG.normal(size=(50, 3))
    np.testing.assert_allclose(
        qm.rotate(to_unity(q=q), to_unity(p=v)), to_unity(p=qm.rotate(q, v)), atol=1e-12
    )
    # a homomorphism: products convert factor by factor
    p = qm.random_quat(RNG, (50,))
    np.testing.assert_allclose(to_unity(q=qm.mul(q, p)), qm.mul(to_unity(q=q), to_unity(q=p)), atol=1e-12)


def _quat_euler_unity(x, y, z):
    """Unity's ``Quaternion.Euler(x, y, z)`` = AngleAxis(y, up) * AngleAxis(x, right) * AngleAxis(z, fwd)."""
    r = np.radians
    qx = qm.from_axis_angle([1.0, 0, 0], r(x))
    qy = qm.from_axis_angle([0, 1.0, 0], r(y))
    qz = qm.from_axis_angle([0, 0, 1.0], r(z))
    return qm.mul(qy, qm.mul(qx, qz))


@pytest.mark.parametrize("xyz", [(10, 0, 0), (0, 20, 0), (0, 0, 30), (15, -40, 70), (-60, 170, -120)])
def test_euler_zxy_gives_back_unity_euler(xyz):
    np.testing.assert_allclose(euler_zxy_deg(_quat_euler_unity(*xyz)), xyz, atol=1e-9)


def _pose(q, hands=True, root=(0.3, -0.2, 0.95)):
    sk = build_body(1.75, hands=hands)
    fk = forward_kinematics(sk, q, np.array(root))
    return sk, fk


def test_the_npose_is_arms_down_and_the_tpose_is_the_identity():
    sk = build_body(1.75, hands=True)
    q = npose_orientations(sk)
    fk = forward_kinematics(sk, q, np.array([0, 0, 0.95]))
    hp = humanoid_pose(sk.segments, q, fk.joints, fk.ends)
    i = hp.names.index("LeftUpperArm")
    # N-pose: the left arm's bone (Unity: its rest points left, -x) hangs down
    np.testing.assert_allclose(qm.rotate(hp.q_world[i], [-1.0, 0, 0]), [0, -1, 0], atol=1e-12)
    # T-pose: arms out sideways are the identity for every bone
    t = q.copy()
    for s, sign in (("l", 1), ("r", -1)):
        for name in sk.segments:
            if name.endswith("_" + s) and not name.startswith(("thigh", "shank", "foot")):
                t[sk.index(name)] = qm.from_axis_angle([1.0, 0, 0], sign * np.pi / 2)
    fk = forward_kinematics(sk, t, np.array([0, 0, 0.95]))
    hp = humanoid_pose(sk.segments, t, fk.joints, fk.ends)
    np.testing.assert_allclose(np.abs(hp.q_local[:, 0]), 1.0, atol=1e-12)
    assert len(hp.names) == len(HUMAN_BONES)  # fingers too


@pytest.mark.parametrize("mirror", [False, True])
def test_local_rotations_and_positions_compose_to_the_world_pose(mirror):
    sk = build_body(1.75, hands=True)
    q = qm.random_quat(RNG, (len(sk.segments),))
    fk = forward_kinematics(sk, q, np.array([0.3, -0.2, 0.95]))
    hp = humanoid_pose(sk.segments, q, fk.joints, fk.ends, mirror=mirror)
    qw = np.zeros_like(hp.q_local)
    pw = np.zeros_like(hp.p_local)
    for i, p in enumerate(hp.parents):
        qp = np.array([1.0, 0, 0, 0]) if p < 0 else qw[p]
        pp = hp.p_root if p < 0 else pw[p]
        qw[i] = qm.mul(qp, hp.q_local[i])
        pw[i] = pp + qm.rotate(qp, hp.p_local[i])
    np.testing.assert_allclose(qw, hp.q_world, atol=1e-9)
    np.testing.assert_allclose(pw, hp.p_world, atol=1e-9)
    sign = np.array([-1.0, 1, 1]) if mirror else np.ones(3)
    # the pelvis at its place, Hips over the root on the floor
    np.testing.assert_allclose(pw[0], sign * to_unity(p=fk.joints[0]), atol=1e-12)
    assert hp.p_root[1] == 0.0
    # bones that take all of their segment have its world orientation (converted, T-pose rest)
    side_l, side_r = ("Right", "Left") if mirror else ("Left", "Right")
    for bone, seg, rest in [
        ("Hips", "pelvis", None),
        ("Chest", "chest", None),
        ("Head", "head", None),
        (f"{side_l}Foot", "foot_l", None),
        (f"{side_r}LowerLeg", "shank_r", None),
        (f"{side_l}UpperArm", "upper_arm_l", -1),
        (f"{side_r}UpperArm", "upper_arm_r", 1),
        (f"{side_l}LowerArm", "forearm_l", -1),
        (f"{side_r}Hand", "hand_r", 1),
        (f"{side_l}IndexDistal", "index3_l", -1),
    ]:
        qs = q[sk.index(seg)]
        if rest is not None:
            qs = qm.mul(qs, qm.from_axis_angle([1.0, 0, 0], rest * np.pi / 2))
        want = to_unity(q=qs)
        if mirror:
            want = want * np.array([1.0, 1, -1, -1])
        got = qw[hp.names.index(bone)]
        assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-9, bone


def test_a_body_without_hands_sends_no_fingers_and_a_missing_parent_is_skipped():
    sk = build_body(1.75)
    q = npose_orientations(sk)
    fk = forward_kinematics(sk, q)
    hp = humanoid_pose(sk.segments, q, fk.joints, fk.ends)
    assert "LeftIndexProximal" not in hp.names and "RightHand" in hp.names
    keep = [i for i, s in enumerate(sk.segments) if s != "forearm_l"]
    segs = [sk.segments[i] for i in keep]
    hp = humanoid_pose(segs, q[keep], fk.joints[keep], fk.ends[keep])
    assert hp.parents[hp.names.index("LeftHand")] == hp.names.index("LeftUpperArm")


def _arm_overhead_pose(hands: bool = True):
    """A body whose chest leans and twists, head nods, left arm is raised overhead (160 deg
    sideways) and right arm hangs: ``(skeleton, q_world_segment (S, 4))``."""
    sk = build_body(1.75, hands=hands)
    local = {s: np.array([1.0, 0, 0, 0]) for s in sk.segments}
    local["pelvis"] = qm.from_axis_angle([0, 0, 1.0], 0.4)
    local["chest"] = qm.from_rotvec([0.1, 0.2, 0.3])
    local["head"] = qm.from_axis_angle([0, 1.0, 0], 0.3)
    local["upper_arm_l"] = qm.from_axis_angle([1.0, 0, 0], np.radians(160))
    local["forearm_l"] = qm.from_axis_angle([0, 1.0, 0], -0.5)
    q = np.empty((len(sk.segments), 4))
    for i, (s, par) in enumerate(zip(sk.segments, sk.parents)):
        q[i] = local[s] if par is None else qm.mul(q[sk.index(par)], local[s])
    return sk, q


def test_neck_and_shoulders_are_the_3d_view_s_coupled_joints():
    """Neck and the Shoulders: the coupled neck and clavicles of the 3D view (and the BVH's extra
    joints), rotations and positions; the raised arm's shoulder rises, the hanging one's does not."""
    from backend.export.bvh_rig import BvhOptions, bone_orientations, rig_bones
    from fusion.skeleton.coupled_joints import coupled_pose, coupled_skeleton

    sk, q = _arm_overhead_pose()
    root = np.array([0.3, -0.2, 0.95])
    fk = forward_kinematics(sk, q, root)
    hp = humanoid_pose(sk.segments, q, fk.joints, fk.ends)
    assert {"Neck", "LeftShoulder", "RightShoulder"} <= set(hp.names)
    assert hp.parents[hp.names.index("LeftUpperArm")] == hp.names.index("LeftShoulder")
    assert hp.parents[hp.names.index("LeftShoulder")] == hp.names.index("Chest")
    view = coupled_skeleton(sk)
    q_view, pose = coupled_pose(view, sk.segments, q, root)
    for bone, seg in [("Neck", "neck"), ("LeftShoulder", "clavicle_l"), ("RightShoulder", "clavicle_r")]:
        want = to_unity(q=q_view[view.index(seg)])
        got = hp.q_world[hp.names.index(bone)]
        assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-9, bone
    for bone, seg in [
        ("Neck", "neck"),
        ("Head", "head"),
        ("LeftShoulder", "clavicle_l"),
        ("RightShoulder", "clavicle_r"),
        ("LeftUpperArm", "upper_arm_l"),
        ("LeftLowerArm", "forearm_l"),
        ("LeftHand", "hand_l"),
        ("LeftIndexProximal", "index1_l"),
        ("RightLowerArm", "forearm_r"),
    ]:
        np.testing.assert_allclose(
            hp.p_world[hp.names.index(bone)],
            to_unity(p=pose.joints[view.index(seg)]),
            atol=1e-9,
            err_msg=bone,
        )
    # the left clavicle is raised relative to the chest, the right one is not
    chest = hp.q_world[hp.names.index("Chest")]
    for bone, raised in (("LeftShoulder", True), ("RightShoulder", False)):
        rel = qm.mul(qm.conj(chest), hp.q_world[hp.names.index(bone)])
        angle = 2 * np.arccos(min(1.0, abs(rel[0])))
        assert (angle > np.radians(15)) == raised, (bone, np.degrees(angle))
    # the BVH's extra clavicles and neck (same coupling, same code)
    parents = [-1 if par is None else sk.index(par) for par in sk.parents]
    bones = rig_bones(
        sk.segments, parents, sk.p_parent_joint, sk.p_segment_end, BvhOptions(extra=("neck", "clavicle"))
    )
    q_bvh = bone_orientations(bones, parents, q[None])[0]
    for b in bones:
        if b.coupling:
            want = to_unity(q=q_bvh[bones.index(b)])
            got = hp.q_world[
                hp.names.index(
                    {"neck": "Neck", "clavicle_l": "LeftShoulder"}.get(b.coupling, "RightShoulder")
                )
            ]
            assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-9, b.name
