"""A synthetic walker with true segment motion and true IMU signals, for pipeline tests and
``benchmarks/root_variants.py``.

N-pose (2 s), a step out, straight-legged steps with knee flexion in swing and arm swing,
a step back into the N-pose, standing (1 s). The truth root comes from pinning the true
stance foot (fusion.skeleton.root_motion with the true stance flags), so no foot slides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.skeleton.body_model import build_body
from fusion.skeleton.kinematics import forward_kinematics, npose_orientations
from fusion.skeleton.root_motion import root_from_feet
from fusion.skeleton.segments import BODY_SEGMENTS

FIELD = np.array([0.0, 19.5, -46.0])  # uT, ENU


@dataclass
class WalkTruth:
    rate_hz: float
    segments: tuple
    q_world_segment: np.ndarray
    p_world_joint: np.ndarray
    q_segment_sensor: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    npose: slice
    stance: tuple


def _ry(a):
    return qt.from_axis_angle(np.array([0, 1.0, 0]), a)


def walk_truth(seed=0, steps=8, rate=100.0, step_s=0.55, theta0=np.deg2rad(18), facing=0.0) -> WalkTruth:
    sk = build_body(1.75)
    n = int(step_s * rate)
    lead, blend, tail = int(2 * rate), int(0.5 * rate), int(1 * rate)
    poses = []  # relative rotations per sample: dict segment -> (4,)
    st_l, st_r = [], []

    def gait(k, s):  # step k, phase s in [0, 1)
        stance, swing = ("l", "r") if k % 2 == 0 else ("r", "l")
        th = theta0 * (1 - 2 * s)
        rel = {f"thigh_{stance}": _ry(-th), f"thigh_{swing}": _ry(th),
               f"shank_{swing}": _ry(np.deg2rad(45) * np.sin(np.pi * s)),
               f"foot_{stance}": _ry(th), f"foot_{swing}": _ry(-th - np.deg2rad(45) * np.sin(np.pi * s))}  # fmt: skip
        arm = np.deg2rad(15) * (1 - 2 * s) * (1 if stance == "l" else -1)
        rel["upper_arm_l"], rel["upper_arm_r"] = _ry(-arm), _ry(arm)
        rel["forearm_l"] = rel["forearm_r"] = _ry(np.deg2rad(-20))
        return rel, stance

    def blend_rel(a, b, w):
        keys = set(a) | set(b)
        return {kk: qt.slerp(a.get(kk, qt.IDENTITY), b.get(kk, qt.IDENTITY), w) for kk in keys}

    for _ in range(lead):
        poses.append({}), st_l.append(True), st_r.append(True)
    first, _ = gait(0, 0.0)
    for i in range(blend):  # step out: the right leg goes back
        w = 0.5 - 0.5 * np.cos(np.pi * (i + 1) / blend)
        poses.append(blend_rel({}, first, w)), st_l.append(True), st_r.append(False)
    for k in range(steps):
        for i in range(n):
            rel, stance = gait(k, i / n)
            poses.append(rel), st_l.append(stance == "l"), st_r.append(stance == "r")
    last, stance = gait(steps - 1, 1.0)
    for i in range(blend):
        w = 0.5 - 0.5 * np.cos(np.pi * (i + 1) / blend)
        poses.append(blend_rel(last, {}, w))
        st_l.append(stance == "r"), st_r.append(stance == "l")  # the new stance foot after the last step
    for _ in range(tail):
        poses.append({}), st_l.append(True), st_r.append(True)
    T = len(poses)
    q = npose_orientations(sk, facing, (T,)).copy()
    for t, rel in enumerate(poses):
        for i, name in enumerate(sk.segments):
            p = sk.parent_index[i]
            r = rel.get(name, qt.IDENTITY)
            q[t, i] = qt.mul(q[t, p], r) if p >= 0 else qt.mul(q[t, i], r)
    stance = (np.array(st_l), np.array(st_r))
    root = root_from_feet(sk, q, stance[0], stance[1], rate_hz=rate)
    # pinning holds the root for the one sample where the anchor changes (the new foot is
    # pinned where it is); a body does not stop there: that sample keeps the velocity before it
    for t in np.flatnonzero(np.all(root[1:] == root[:-1], axis=1) & (np.arange(1, T) > 1)) + 1:
        root[t:] += root[t - 1] - root[t - 2]
    joints = forward_kinematics(sk, q, root).joints
    rng = np.random.default_rng(seed)
    q_ss = qt.random_quat(rng, (len(sk.segments),))
    q_ws = qt.mul(q, q_ss)
    gyr = np.empty((T, len(sk.segments), 3))
    gyr[1:] = qt.to_rotvec(qt.mul(qt.conj(q_ws[:-1]), q_ws[1:])) * rate
    gyr[0] = 0.0
    a = np.zeros_like(joints)
    a[1:-1] = (joints[2:] - 2 * joints[1:-1] + joints[:-2]) * rate**2
    acc = qt.rotate(qt.conj(q_ws), a + np.array([0, 0, GRAVITY]))
    mag = qt.rotate(qt.conj(q_ws), FIELD)
    assert tuple(sk.segments) == BODY_SEGMENTS
    return WalkTruth(rate, BODY_SEGMENTS, q, joints, q_ss, gyr, acc, mag, slice(0, lead), stance)
