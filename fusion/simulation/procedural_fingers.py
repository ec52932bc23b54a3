"""Procedural finger motion for a suit with nodes on the phalanges but a BVH without fingers.

Each hand gets a grasp cycle (one random frequency per hand in ``rate_range_hz``, a phase
offset per finger) with coupled joints: DIP = 2/3 PIP. The phalanges hang from the hand's
node segment: rest geometry in the hand frame (N-pose: fingers along -z, x forward), flexion
about the axis across the finger. Used by :func:`fusion.simulation.motion_imu.suit_motion`.

Frames and units: world ENU, m, s, rad; quaternions wxyz. Randomness through the ``rng``
passed in.
"""

from __future__ import annotations

import numpy as np

from fusion.math import quaternion as quat
from fusion.skeleton.segments import FINGERS, SIDES, finger_segment

__all__ = ["add_fingers"]

_PHALANX_M = {
    "thumb": (0.040, 0.032, 0.025),
    "index": (0.045, 0.025, 0.020),
    "middle": (0.050, 0.030, 0.022),
    "ring": (0.045, 0.028, 0.020),
    "little": (0.035, 0.020, 0.018),
}
# base of each finger in the hand frame (N-pose: fingers hang along -z, x forward), m
_BASE_X = {"thumb": 0.030, "index": 0.030, "middle": 0.010, "ring": -0.010, "little": -0.028}


def _finger_chain(hand_len: float, side: str):
    """Rest geometry of one hand: per finger the base (3,), rest direction (3,), flex axis (3,)."""
    medial = np.array([0.0, -1.0, 0.0]) if side == "l" else np.array([0.0, 1.0, 0.0])
    out = {}
    for f in FINGERS:
        if f == "thumb":  # from the base of the palm, pointing forward and down, on the palm side
            base = np.array([_BASE_X[f], 0.01 * medial[1], -0.3 * hand_len])
            d0 = np.array([0.6, 0.0, -1.0]) / np.linalg.norm([0.6, 0.0, -1.0])
        else:
            base = np.array([_BASE_X[f], 0.0, -hand_len])
            d0 = np.array([0.0, 0.0, -1.0])
        axis = np.cross(d0, medial)
        out[f] = (base, d0, axis / np.linalg.norm(axis))
    return out


def _finger_angles(t: np.ndarray, period: float | None, rng: np.random.Generator, lo_hi) -> dict:
    """Flexion angles (T,) in rad per (finger, joint 1..3) for one hand."""
    f = rng.uniform(*lo_hi)
    if period:  # a whole number of grasp cycles per loop period
        f = max(1, round(f * period)) / period
    phase0 = rng.uniform(0, 2 * np.pi)
    out = {}
    for i, fg in enumerate(FINGERS):
        g = 0.5 - 0.5 * np.cos(2 * np.pi * f * t + phase0 + 0.35 * i)
        amp = rng.uniform(0.6, 1.0)
        if fg == "thumb":
            mcp, pip = np.deg2rad(25.0) * amp * g, np.deg2rad(35.0) * amp * g
        else:
            mcp, pip = np.deg2rad(65.0) * amp * g, np.deg2rad(85.0) * amp * g
        out[(fg, 1)], out[(fg, 2)], out[(fg, 3)] = mcp, pip, pip * 2.0 / 3.0  # coupled DIP
    return out


def _finger_envelope(t: np.ndarray, period: float | None, still_s: float, blend_s: float) -> np.ndarray:
    """0..1 gain of the procedural finger motion: 0 (relaxed, straight) during the still phase,
    smoothstep up over the blend into the motion and, when looping, back down over the blend to
    the still pose at the end of the period. 1 everywhere without a still phase."""
    if still_s <= 0:
        return np.ones_like(t)
    blend = max(blend_s, 1e-3)

    def ramp(x):
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3 - 2 * x)

    tm = np.mod(t, period) if period else t
    env = ramp((tm - still_s) / blend)
    if period:
        env = env * ramp((period - tm) / blend)
    return env


def add_fingers(
    q_seg, p_joint, bone_s, names, procedural, t, period, *, rate_range_hz, still_s, blend_s, rng
):
    """Append procedural phalanges (orientation, proximal joint position, bone) to the arrays.

    Parameters
    ----------
    q_seg : (T, S, 4) ndarray
        ``q_world_segment`` of the segments made so far (wxyz); must include ``hand_l`` /
        ``hand_r`` for the sides asked for.
    p_joint : (T, S, 3) ndarray
        Their proximal joint positions, m, world ENU.
    bone_s : (S, 3) ndarray
        Their bones in the segment frame (rest pose), m.
    names : list of str
        Their segment names (S).
    procedural : list of str
        Phalanx segments to make (``finger_segment`` names).
    t : (T,) ndarray
        Sample times, s.
    period : float or None
        Loop period, s (a whole number of grasp cycles per period), None if not looping.
    rate_range_hz : tuple of 2 floats
        Range of the grasp frequency, Hz (``MotionImuParams.finger_rate_hz``).
    still_s, blend_s : float
        The still phase and the blend out of it, s (the fingers rest straight while still).
    rng : numpy.random.Generator

    Returns
    -------
    q_seg, p_joint, bone_s, names
        The inputs with the new phalanges appended (in ``SIDES``, ``FINGERS``, joint order).
    """
    new_q, new_p, new_b, new_n = [], [], [], []
    for side in SIDES:
        want = [s for s in procedural if s.endswith(f"_{side}")]
        if not want:
            continue
        h = names.index(f"hand_{side}")
        q_hand, p_hand = q_seg[:, h], p_joint[:, h]
        hand_len = float(np.clip(np.linalg.norm(bone_s[h]) * 1.6, 0.07, 0.11))
        chain = _finger_chain(hand_len, side)
        ang = _finger_angles(t, period, rng, rate_range_hz)
        env = _finger_envelope(t, period, still_s, blend_s)
        ang = {key: a * env for key, a in ang.items()}
        for f in FINGERS:
            base, d0, axis = chain[f]
            q = q_hand
            p = p_hand + quat.rotate(q_hand, base)
            for k, length in zip((1, 2, 3), _PHALANX_M[f]):
                q = quat.mul(q, quat.from_axis_angle(axis, ang[(f, k)]))
                name = finger_segment(f, k, side)
                new_q.append(q)
                new_p.append(p)
                new_b.append(length * d0)
                new_n.append(name)
                p = p + quat.rotate(q, length * d0)
    if not new_n:
        return q_seg, p_joint, bone_s, names
    q_seg = np.concatenate([q_seg, np.stack(new_q, 1)], 1)
    p_joint = np.concatenate([p_joint, np.stack(new_p, 1)], 1)
    bone_s = np.concatenate([bone_s, np.array(new_b)])
    return q_seg, p_joint, bone_s, names + new_n
