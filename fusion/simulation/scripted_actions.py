"""Scripted actions of a virtual actor as target kinematics: what the calibration wizard asks for.

The actions :class:`fusion.simulation.scripted_motion.MotionTimeline` performs, as segment
orientations (and root or joint positions) of the node segments:

- ``still`` and ``npose``: stand still in the N-pose (arms hanging, palms to the thighs);
- ``tpose``: arms straight out sideways, palms down (left arm turned +90 deg about the
  forward axis, right arm -90 deg, see ``docs/joint_angles.md``);
- ``rotate``: every node tumbles slowly about its own joint, so that its magnetometer sees
  the Earth's field from all directions: each segment spins about its forward axis (one
  turn every ``tumble_spin_s``) while that axis sweeps, in ``tumble_sweep_s``, through the
  vertical plane that contains the field, from along the field to against it; the field in
  the sensor frame then winds over the whole sphere (see :func:`tumble_orientations`);
- ``walk``: a few steps straight forward from standing, ending standing (the heading step),
  with the stance foot planted (two-link leg inverse kinematics) and the arms swinging;
- ``squat``: stand, then one squat down and up with the feet flat and planted, the pelvis and
  the chest bending forward (the mounting reset: thighs and shanks turn about their lateral axes).

:class:`NodeSkeleton` is the tree of the node segments with offsets measured from a captured
pose; :class:`ScriptParams` holds the settings of all actions.

Frames and units: world ENU z up, m, s, rad; quaternions ``wxyz``; segments FLU in the
N-pose. Pure numpy: no I/O, no threads, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as qt
from fusion.skeleton.segments import PARENT

__all__ = [
    "ScriptParams",
    "smoothstep",
    "NodeSkeleton",
    "pose_orientations",
    "tumble_orientations",
    "walk_kinematics",
    "squat_kinematics",
    "SQUAT_PITCH",
]

_X = np.array([1.0, 0.0, 0.0])
_Y = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class ScriptParams:
    """Settings of the scripted actions.

    transition_s : s, blend from the current pose into an action (default 1.0)
    tumble_spin_s : s, one turn of a node about its forward axis while tumbling (default 4)
    tumble_sweep_s : s, the forward axis goes from along the field to against it and back
        in twice this (default 24 s: most of the sphere is seen after 24 s)
    walk_steps : number of steps of the walk, the last one bringing the feet together (6)
    step_length_m : m, how far each step puts a foot ahead of the other (default 0.4)
    step_time_s : s, time per step (default 0.55 s: 0.9 m/s)
    pelvis_drop_m : m, pelvis lower while walking than standing, so the legs reach (0.06)
    foot_lift_m : m, ankle lift at mid-swing (default 0.06)
    arm_swing_rad : rad, amplitude of the upper arms' swing while walking (default 0.3)
    squat_stand_s : s, standing still before the squat (default 1.0)
    squat_s : s, down and up again (default 2.0)
    squat_depth_rad : rad, how far the thighs pitch forward at the bottom (default 60 deg)
    """

    transition_s: float = 1.0
    tumble_spin_s: float = 4.0
    tumble_sweep_s: float = 24.0
    walk_steps: int = 6
    step_length_m: float = 0.4
    step_time_s: float = 0.55
    pelvis_drop_m: float = 0.06
    foot_lift_m: float = 0.06
    arm_swing_rad: float = 0.3
    squat_stand_s: float = 1.0
    squat_s: float = 2.0
    squat_depth_rad: float = np.deg2rad(60.0)

    def __post_init__(self):
        for name in ("transition_s", "tumble_spin_s", "tumble_sweep_s", "step_length_m", "step_time_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.walk_steps < 2:
            raise ValueError(f"walk_steps must be at least 2, got {self.walk_steps}")


def smoothstep(x):
    """``3 x^2 - 2 x^3`` of ``x`` clipped to [0, 1] (elementwise): 0 below 0, 1 above 1, flat at
    both ends; the blend weight of the scripted actions."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# ---- the skeleton of the nodes ------------------------------------------------------------------


class NodeSkeleton:
    """Tree of the node segments with N-pose offsets taken from a captured pose.

    ``offset[i]``: segment ``i``'s joint in its parent's frame, m, measured at sample 0 of
    the motion (``p_parent_joint``; zeros for the root). Every node segment's parent must
    carry a node too (a full body suit, with or without finger nodes).
    """

    def __init__(self, segments, q_world_segment0, p_world_joint0):
        segs = tuple(segments)
        idx = {s: i for i, s in enumerate(segs)}
        parent = np.full(len(segs), -1)
        for i, s in enumerate(segs):
            if s not in PARENT:
                raise ValueError(f"unknown segment {s!r}")
            p = PARENT[s]
            if p is None:
                continue
            if p not in idx:
                raise ValueError(
                    f"scripted motion needs a node on every parent segment: {s!r} has none on {p!r}"
                )
            parent[i] = idx[p]
        roots = np.flatnonzero(parent < 0)
        if len(roots) != 1:
            raise ValueError(f"the node segments must form one tree, found {len(roots)} roots")
        q0 = np.asarray(q_world_segment0, dtype=float)
        p0 = np.asarray(p_world_joint0, dtype=float)
        off = np.zeros((len(segs), 3))
        nz = parent >= 0
        off[nz] = qt.rotate(qt.conj(q0[parent[nz]]), p0[nz] - p0[parent[nz]])
        depth = np.zeros(len(segs), int)
        order = []
        remaining = list(range(len(segs)))
        known = set()
        while remaining:  # parents before children, whatever the node order
            nxt = [i for i in remaining if parent[i] < 0 or parent[i] in known]
            for i in nxt:
                depth[i] = 0 if parent[i] < 0 else depth[parent[i]] + 1
                known.add(i)
            order += nxt
            remaining = [i for i in remaining if i not in known]
        self.segments = segs
        self.index = idx
        self.parent = parent
        self.offset = off
        self.root = int(roots[0])
        self.levels = [np.flatnonzero(depth == d) for d in range(1, int(depth.max()) + 1)]

    def joints(self, q_world_segment, p_world_root) -> np.ndarray:
        """Joint positions ``(..., N, 3)`` (m) from ``q_world_segment (..., N, 4)`` and the root."""
        q = np.asarray(q_world_segment, dtype=float)
        out = np.empty(q.shape[:-1] + (3,))
        out[..., self.root, :] = p_world_root
        for lv in self.levels:
            par = self.parent[lv]
            out[..., lv, :] = out[..., par, :] + qt.rotate(q[..., par, :], self.offset[lv])
        return out

    def has(self, *names) -> bool:
        return all(n in self.index for n in names)


# ---- actions as target kinematics -----------------------------------------------------------------


def _arm_members(sk: NodeSkeleton, side: str) -> np.ndarray:
    root = f"upper_arm_{side}"
    if root not in sk.index:
        return np.zeros(0, int)
    members = {sk.index[root]}
    changed = True
    while changed:
        changed = False
        for i, p in enumerate(sk.parent):
            if p in members and i not in members:
                members.add(i)
                changed = True
    return np.array(sorted(members))


def pose_orientations(sk: NodeSkeleton, facing: float, tpose: bool) -> np.ndarray:
    """``q_world_segment (N, 4)`` of the N-pose (or, with ``tpose``, the T-pose) facing ``facing``
    (rad, heading about world z): every segment turned to the facing, the arms with ``tpose``
    also turned +-90 deg about the forward axis (left +, right -), palms down."""
    q = np.tile(qt.from_heading(facing), (len(sk.segments), 1))
    if tpose:
        qf = qt.from_heading(facing)
        for side, sign in (("l", 1.0), ("r", -1.0)):
            rows = _arm_members(sk, side)
            if len(rows):
                q[rows] = qt.mul(qf, qt.from_axis_angle(_X, sign * np.pi / 2))
    return q


def tumble_orientations(t_s, n_nodes: int, field_world, params: ScriptParams = ScriptParams()) -> np.ndarray:
    """``q_world_segment (T, N, 4)`` of the tumble at times ``t_s (T,)`` s (see the module doc).

    Each segment spins about its x axis (``2 pi / tumble_spin_s``, a different phase per
    node) while that axis turns, about the horizontal axis perpendicular to the field's
    plane, between along and against the field direction (``field_world``, (3,), any unit).
    Periodic with ``2 tumble_sweep_s`` when that is a whole number of spins.
    """
    t = np.asarray(t_s, dtype=float)[:, None]
    m = np.asarray(field_world, dtype=float)
    m = m / np.linalg.norm(m)
    h = np.array([m[0], m[1], 0.0])
    e1 = np.array([-m[1], m[0], 0.0]) if np.linalg.norm(h) > 1e-6 else _X.copy()
    e1 /= np.linalg.norm(e1)  # horizontal, perpendicular to the field
    axis = np.cross(m, e1)  # x axis(beta) = cos(beta) axis' + ... sweeps the plane (m, m x e1)
    axis /= np.linalg.norm(axis)
    # x_world(beta) = rotate about e1 by beta of m: beta from 0 (along m) to pi (against)
    beta = 0.5 * np.pi * (1.0 - np.cos(np.pi * t / params.tumble_sweep_s))
    q_align = qt.from_two_vectors(_X, m)  # body x along the field at beta = 0
    q_sweep = qt.from_axis_angle(np.broadcast_to(e1, beta.shape + (3,)), beta)
    phase = 2 * np.pi * np.arange(n_nodes) / max(n_nodes, 1) * 0.618
    spin = 2 * np.pi * t / params.tumble_spin_s + phase[None, :]
    q_spin = qt.from_axis_angle(np.broadcast_to(_X, spin.shape + (3,)), spin)
    return qt.mul(qt.mul(q_sweep, q_align), q_spin)


def walk_kinematics(
    sk: NodeSkeleton,
    start_xy,
    facing: float,
    stand_z: float,
    ankle_z: float,
    rate_hz: float,
    params: ScriptParams = ScriptParams(),
):
    """A straight walk from standing to standing: ``q (T, N, 4)``, ``root (T, 3)`` at ``rate_hz``.

    Feet: the right foot steps first; each step puts the swing ankle ``step_length_m`` ahead
    of the other (the last one alongside), the stance ankle stays where it landed. Legs:
    two-link inverse kinematics in the sagittal plane; the pelvis follows the mean of the
    feet, smoothed over one step, ``pelvis_drop_m`` lower than standing. Arms swing against
    the legs.
    """
    need = ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
    if not sk.has(*need):
        raise ValueError(f"walking needs nodes on {', '.join(need)}")
    p = params
    n, Ls, Ts = p.walk_steps, p.step_length_m, p.step_time_s
    T_swing = 0.8 * Ts
    duration = (n + 1) * Ts
    t = np.arange(int(np.ceil(duration * rate_hz)) + 1) / rate_hz
    # foot positions along the walking direction (m) and lift (m)
    x = {"l": np.zeros_like(t), "r": np.zeros_like(t)}
    lift = {"l": np.zeros_like(t), "r": np.zeros_like(t)}
    pos = {"l": 0.0, "r": 0.0}
    for j in range(1, n + 1):
        side = "r" if j % 2 else "l"
        target = (j if j < n else n - 1) * Ls
        t0 = 0.25 * Ts + (j - 1) * Ts
        s = np.clip((t - t0) / T_swing, 0.0, 1.0)
        x[side] = np.where(t >= t0, pos[side] + smoothstep(s) * (target - pos[side]), x[side])
        lift[side] = lift[side] + np.where((s > 0) & (s < 1), p.foot_lift_m * np.sin(np.pi * s), 0.0)
        pos[side] = target
    mean_x = 0.5 * (x["l"] + x["r"])
    w = max(1, int(round(Ts * rate_hz)))
    pad = np.concatenate([np.full(w, mean_x[0]), mean_x, np.full(w, mean_x[-1])])
    pelvis_x = np.convolve(pad, np.ones(w) / w, mode="same")[w:-w]
    ramp = np.clip(np.minimum(t / (0.5 * Ts), (duration - t) / (0.5 * Ts)), 0.0, 1.0)
    bob = 0.012 * np.cos(4 * np.pi * t / (2 * Ts))
    pelvis_z = stand_z - smoothstep(ramp) * (p.pelvis_drop_m + bob)

    S = len(sk.segments)
    qf = qt.from_heading(facing)
    fwd = qt.rotate(qf, _X)
    q = np.tile(qf, (len(t), S, 1))
    root = np.empty((len(t), 3))
    root[:, :2] = np.asarray(start_xy, dtype=float)[None, :] + pelvis_x[:, None] * fwd[None, :2]
    root[:, 2] = pelvis_z
    pel = sk.index["pelvis"]
    for side in ("l", "r"):
        th, sh, ft = (sk.index[f"{seg}_{side}"] for seg in ("thigh", "shank", "foot"))
        hip = sk.offset[th]  # pelvis frame (= facing frame: the pelvis stays upright)
        b1, b2 = sk.offset[sh], sk.offset[ft]
        l1, l2 = np.linalg.norm(b1[[0, 2]]), np.linalg.norm(b2[[0, 2]])
        a1, a2 = np.arctan2(b1[0], -b1[2]), np.arctan2(b2[0], -b2[2])  # rest bone angles
        # hip and ankle in the sagittal plane (forward, up), relative to the start
        hip_f = pelvis_x + hip[0]
        hip_u = pelvis_z + hip[2]
        ank_f, ank_u = x[side], ankle_z + lift[side]
        dx, dz = ank_f - hip_f, ank_u - hip_u
        d = _soft_limit(np.hypot(dx, dz), l1 + l2)
        gamma = np.arctan2(dx, -dz)
        cos_d = np.clip((l1**2 + d**2 - l2**2) / (2 * l1 * d), -1.0, 1.0)
        alpha = gamma + np.arccos(cos_d)  # thigh angle from down, forward positive (knee ahead)
        knee_f = l1 * np.sin(alpha)
        knee_u = -l1 * np.cos(alpha)
        beta = np.arctan2(dx - knee_f, -(dz - knee_u))
        # pitch about the segment's y axis (left): a bone turning forward is a negative angle
        q[:, th] = qt.mul(qf, qt.from_axis_angle(np.broadcast_to(_Y, alpha.shape + (3,)), -(alpha - a1)))
        q[:, sh] = qt.mul(qf, qt.from_axis_angle(np.broadcast_to(_Y, beta.shape + (3,)), -(beta - a2)))
        s_phase = np.clip(lift[side] / max(p.foot_lift_m, 1e-9), 0.0, 1.0)
        toe = -0.25 * s_phase  # toes a little down while swinging
        q[:, ft] = qt.mul(qf, qt.from_axis_angle(np.broadcast_to(_Y, toe.shape + (3,)), -toe))
        # arms swing against the legs: the left arm forward when the right foot is ahead
        other = "r" if side == "l" else "l"
        arm = _arm_members(sk, side)
        if len(arm):
            swing = p.arm_swing_rad * np.clip((x[other] - x[side]) / Ls, -1.0, 1.0)
            q_arm = qt.mul(qf, qt.from_axis_angle(np.broadcast_to(_Y, swing.shape + (3,)), -swing))
            q[:, arm] = q_arm[:, None, :]
            fa = sk.index.get(f"forearm_{side}")
            if fa is not None:
                bend = 0.25 + 0.15 * np.clip((x[other] - x[side]) / Ls, 0.0, 1.0)
                q_fa = qt.mul(q_arm, qt.from_axis_angle(np.broadcast_to(_Y, bend.shape + (3,)), -bend))
                rows = [r for r in arm if r == fa or _descends(sk, r, fa)]
                q[:, rows] = q_fa[:, None, :]
    q[:, pel] = qf
    return q, root


def _soft_limit(d, reach):
    """``d`` unchanged below 0.95 ``reach``, then bending smoothly to 0.995 ``reach``: the knee
    never snaps straight."""
    lo, span = 0.95 * reach, 0.045 * reach
    return np.where(d < lo, d, lo + span * np.tanh((d - lo) / span))


def _descends(sk: NodeSkeleton, i: int, ancestor: int) -> bool:
    p = sk.parent[i]
    while p >= 0:
        if p == ancestor:
            return True
        p = sk.parent[p]
    return False


#: pitch (about the segment's lateral axis y, rad per rad of squat depth) of each segment in a
#: squat: thighs forward (knees up and ahead), shanks back over the planted feet, pelvis and
#: chest bending forward; segments not listed (feet, head, arms, fingers) keep the N-pose
SQUAT_PITCH = {"thigh_l": -1.0, "thigh_r": -1.0, "shank_l": 0.9, "shank_r": 0.9, "pelvis": 0.35, "chest": 0.3}


def squat_kinematics(sk: NodeSkeleton, start_xy, facing: float, stand_z: float, rate_hz: float,
                     params: ScriptParams = ScriptParams()):  # fmt: skip
    """Stand, squat once and stand up again: ``q (T, N, 4)``, ``root (T, 3)`` at ``rate_hz``.

    Depth follows ``sin^2`` from 0 to ``squat_depth_rad`` and back over ``squat_s``, after
    ``squat_stand_s`` of standing; each segment pitches by :data:`SQUAT_PITCH` times the depth
    about its lateral axis; the root moves so that the mean of the ankles stays where it stood.
    """
    need = ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
    if not sk.has(*need):
        raise ValueError(f"squatting needs nodes on {', '.join(need)}")
    p = params
    t = np.arange(int(np.ceil((p.squat_stand_s + p.squat_s + 0.5) * rate_hz)) + 1) / rate_hz
    u = np.clip((t - p.squat_stand_s) / p.squat_s, 0.0, 1.0)
    depth = p.squat_depth_rad * np.sin(np.pi * u) ** 2
    k = np.array([SQUAT_PITCH.get(s, 0.0) for s in sk.segments])
    a = depth[:, None] * k[None]
    pitch = np.stack([np.cos(a / 2), np.zeros_like(a), np.sin(a / 2), np.zeros_like(a)], -1)
    q = qt.mul(np.broadcast_to(qt.from_heading(facing), pitch.shape), pitch)
    root0 = np.array([start_xy[0], start_xy[1], stand_z])
    ankles = [sk.index["foot_l"], sk.index["foot_r"]]
    stand = sk.joints(q[:1], root0)[0, ankles].mean(axis=0)
    now = sk.joints(q, root0)[:, ankles].mean(axis=1)
    return q, root0 + (stand - now)
