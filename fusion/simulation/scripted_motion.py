"""Scripted motion of a virtual actor: the captured motion, then one scripted action after another.

So that the whole calibration wizard runs without hardware, the virtual suit can switch
from its captured motion to a scripted action at any moment (``still``, ``npose``, ``tpose``,
``rotate``, ``walk``, ``squat``: see :mod:`fusion.simulation.scripted_actions` for what each one does).

Every action starts from wherever the actor is (position, facing, pose) and blends into the
action over ``ScriptParams.transition_s`` (smoothstep slerp), so signals never jump.

:class:`MotionTimeline` is the result: the captured motion up to the first switch, then one
scripted action after another. It offers the time-indexed arrays of
:class:`fusion.simulation.motion_imu.SuitMotion` (``q_world_segment``, ``p_world_joint``,
``q_world_sensor``, ``p_world_sensor``, ``gyr``, ``acc``, ``mag``, indexed by sample), evaluated
lazily, with the same signal conventions as :mod:`fusion.simulation.motion_imu` (gyro: mean rate over the
preceding interval; specific force by central differences; field ``R^T m_world``), and it is
endless (``n_samples`` is huge and ``loop`` True), so the virtual suit can play it unchanged.

Frames and units: world ENU z up, m, s, rad/s, m/s^2, uT; quaternions ``wxyz``; segments
FLU in the N-pose. Pure numpy: no I/O, no threads, no clock.
"""

from __future__ import annotations

import numpy as np

from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.simulation.scripted_actions import (
    NodeSkeleton,
    ScriptParams,
    pose_orientations,
    smoothstep,
    squat_kinematics,
    tumble_orientations,
    walk_kinematics,
)

__all__ = ["ACTIONS", "MotionTimeline"]

#: the actions :meth:`MotionTimeline.perform` knows
ACTIONS = ("still", "npose", "tpose", "rotate", "walk", "squat", "captured")

_G = np.array([0.0, 0.0, -GRAVITY])
_HUGE = 2**62


# ---- the timeline -------------------------------------------------------------------------------


class _Entry:
    """One scripted action from global sample ``k0``: a blend from the start pose into a target."""

    def __init__(self, k0, action, start_q, start_p, target, n_blend, joints_fn, stand_root):
        self.k0 = k0
        self.action = action
        self.start_q = start_q  # (N, 4) at k0 - 1
        self.start_p = start_p  # (N, 3) at k0 - 1
        self.target = target  # j (M,) -> (q (M, N, 4), root (M, 3) or fixed joints (M, N, 3))
        self.n_blend = n_blend
        self.joints_fn = joints_fn
        # FK of the start pose vs its true joints: the mismatch fades out during the blend
        self.mismatch = start_p - joints_fn(start_q, start_p[stand_root])
        # the captured motion's target turns through any angle (a hand in the capture spins): a
        # slerp to it would flip arcs, so the start's offset from it fades instead (N, 4)
        self.q_offset = None
        if action == "captured":
            self.q_offset = qt.mul(qt.conj(target(np.zeros(1, dtype=np.int64))[0][0]), start_q)

    def kinematics(self, j: np.ndarray):
        """``q_world_segment (M, N, 4)``, ``p_world_joint (M, N, 3)`` at local samples ``j >= -1``."""
        j = np.asarray(j)
        q_t, p_t = self.target(np.maximum(j, 0))
        w = smoothstep((j + 1) / max(self.n_blend, 1))[:, None]
        if self.q_offset is not None:
            fade = np.broadcast_to(1.0 - w, q_t.shape[:-1])
            identity = np.broadcast_to(qt.IDENTITY, q_t.shape)
            q = qt.normalize(qt.mul(q_t, qt.slerp(identity, self.q_offset, fade)))
        else:
            q0 = np.broadcast_to(self.start_q, q_t.shape)
            q = qt.normalize(qt.slerp(q0, q_t, np.broadcast_to(w, q_t.shape[:-1])))
        if self.action == "rotate":  # nodes turn about their own joints, which stay put
            return q, self.start_p + w[..., None] * (p_t - self.start_p)
        # a jointed figure: positions from the blended pose, the start mismatch fading out
        r = self.joints_fn.root
        root = self.start_p[r] + w * (p_t[:, r] - self.start_p[r])
        return q, self.joints_fn(q, root) + (1.0 - w[..., None]) * self.mismatch


class _JointsFn:
    def __init__(self, sk: NodeSkeleton):
        self.sk = sk
        self.root = sk.root

    def __call__(self, q, root):
        return self.sk.joints(q, root)


class _Field:
    """A lazily evaluated time-indexed array of the timeline (``timeline.gyr[i]``)."""

    def __init__(self, timeline: MotionTimeline, name: str):
        self._tl = timeline
        self._name = name

    def __getitem__(self, i):
        return self._tl._fields(np.atleast_1d(np.asarray(i, dtype=np.int64)))[self._name]

    def __len__(self) -> int:
        return _HUGE


class _Endless:
    def __len__(self) -> int:
        return _HUGE


class MotionTimeline:
    """A :class:`~fusion.simulation.motion_imu.SuitMotion` look-alike: the captured motion, then actions.

    Parameters
    ----------
    base : SuitMotion
        The captured motion (played, looping if ``base.loop``, until the first action; a
        non-looping one holds its last pose at the end).
    params : ScriptParams

    Attributes ``segments``, ``rate_hz``, ``q_segment_sensor``, ``p_segment_sensor`` come from
    ``base``; ``q_world_segment``, ``p_world_joint``, ``q_world_sensor``, ``p_world_sensor``,
    ``gyr``, ``acc``, ``mag`` are indexed by global sample (``arr[k]``, ``k`` an int array) and
    computed on demand; ``n_samples`` is huge, ``loop`` True and ``loop_shift`` zero, so that
    ``k % n_samples == k``.
    """

    loop = True

    def __init__(self, base, params: ScriptParams = ScriptParams()):
        self.base = base
        self.params = params
        self.segments = tuple(base.segments)
        self.rate_hz = float(base.rate_hz)
        self.q_segment_sensor = np.asarray(base.q_segment_sensor, dtype=float)
        self.p_segment_sensor = np.asarray(base.p_segment_sensor, dtype=float)
        self.loop_shift = np.zeros(3)
        self.t = _Endless()
        self.skeleton = NodeSkeleton(self.segments, base.q_world_segment[0], base.p_world_joint[0])
        self._joints = _JointsFn(self.skeleton)
        # the Earth's field in the world, from the first sample (median over nodes), uT
        m_w = qt.rotate(base.q_world_sensor[0], base.mag[0])
        self.field_world = np.median(m_w, axis=0)
        sk = self.skeleton
        feet = [sk.index[f] for f in ("foot_l", "foot_r") if f in sk.index]
        if feet:
            self.ankle_z = float(np.min(base.p_world_joint[:, feet, 2]))
            rest = sk.joints(np.tile(qt.IDENTITY, (len(self.segments), 1)), np.zeros(3))
            self.stand_z = self.ankle_z - float(rest[feet, 2].min())
        else:
            self.ankle_z = 0.0
            self.stand_z = float(base.p_world_joint[0, sk.root, 2])
        self._entries: list[_Entry] = []
        self._served = -1
        self._cache_key = None
        self._cache = None
        for name in (
            "q_world_segment",
            "p_world_joint",
            "q_world_sensor",
            "p_world_sensor",
            "gyr",
            "acc",
            "mag",
        ):
            setattr(self, name, _Field(self, name))

    @property
    def n_samples(self) -> int:
        return _HUGE

    @property
    def action(self) -> str | None:
        """The action being performed (None while the captured motion plays)."""
        return self._entries[-1].action if self._entries else None

    # ---- switching ----------------------------------------------------------------------------
    def perform(self, action: str, k0: int, facing: float | None = None) -> int:
        """Start ``action`` at global sample ``k0`` (or right after the last sample handed out,
        if that is later); returns the sample it starts at. ``k0`` may lie ahead: the action is
        then scheduled, and an action that starts earlier (or at the same sample) cancels it.
        ``facing``: the heading (rad, world) the actor turns to during the blend, as an actor
        told which way to face does (None: the one it has; the captured motion keeps its own)."""
        if action not in ACTIONS:
            raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
        for _ in range(3):  # a sample may be handed out meanwhile: start after it
            k = max(int(k0), self._served + 1)
            self._entries = [e for e in self._entries if e.k0 < k]  # scheduled ones it replaces
            entry = self._make_entry(action, k, facing)
            if self._served < k:
                self._entries.append(entry)
                self._cache_key = None
                return k
        k = max(int(k0), self._served + 1)
        self._entries = [e for e in self._entries if e.k0 < k]
        self._entries.append(self._make_entry(action, k, facing))
        self._cache_key = None
        return self._entries[-1].k0

    def _make_entry(self, action: str, k0: int, told: float | None = None) -> _Entry:
        sk, p = self.skeleton, self.params
        if k0 > 0:
            f = self._raw_kinematics(np.array([k0 - 1]))
            q0, p0 = f[0][0], f[1][0]
        else:
            q0, p0 = np.asarray(self.base.q_world_segment[0]), np.asarray(self.base.p_world_joint[0])
        prev = self._entries[-1] if self._entries else None
        if prev is not None and prev.action == "rotate" and k0 > prev.k0:
            facing = prev.facing  # a tumbling pelvis has no facing: keep the one before
        else:
            facing = float(qt.heading(q0[sk.root]))
        if told is not None and action != "captured":
            if not np.isfinite(told):
                raise ValueError(f"facing must be a finite heading in rad, got {told!r}")
            facing = float(told)
        xy = p0[sk.root, :2].copy()
        root_stand = np.array([xy[0], xy[1], self.stand_z])
        n_blend = max(1, int(round(p.transition_s * self.rate_hz)))
        N = len(self.segments)
        if action in ("still", "npose", "tpose"):
            q_pose = pose_orientations(sk, facing, action == "tpose")
            p_pose = sk.joints(q_pose, root_stand)

            def target(j):
                M = len(j)
                return np.broadcast_to(q_pose, (M, N, 4)), np.broadcast_to(p_pose, (M, N, 3))

        elif action == "rotate":
            p_pose = sk.joints(pose_orientations(sk, facing, False), root_stand)
            field = self.field_world

            ramp = p.transition_s

            def target(j):  # the tumble's clock starts after the blend, speeding up over ``ramp``
                t = np.maximum(j - n_blend, 0) / self.rate_hz
                tau = np.where(t < ramp, t * t / (2 * ramp), t - 0.5 * ramp)
                q = tumble_orientations(tau, N, field, p)
                return q, np.broadcast_to(p_pose, q.shape[:-1] + (3,))

        elif action == "captured":
            target = self._captured_target(k0, facing, xy)

        else:  # walk, squat
            if action == "walk":
                q_w, root_w = walk_kinematics(sk, xy, facing, self.stand_z, self.ankle_z, self.rate_hz, p)
            else:
                q_w, root_w = squat_kinematics(sk, xy, facing, self.stand_z, self.rate_hz, p)
            p_w = sk.joints(q_w, root_w)

            def target(j):  # stand first (the blend), then walk
                jj = np.clip(j - n_blend, 0, len(q_w) - 1)
                return q_w[jj], p_w[jj]

        entry = _Entry(k0, action, q0, p0, target, n_blend, self._joints, sk.root)
        entry.facing = facing
        return entry

    def _captured_target(self, k0: int, facing: float, xy: np.ndarray):
        """The captured motion from global sample ``k0`` on (its clock never stopped), turned
        about z and moved so that its root starts at ``xy`` (m, world) facing ``facing`` (rad)."""
        r = self.skeleton.root
        q_b0, p_b0 = self._base_kinematics(np.array([k0]))
        q_turn = qt.from_heading(facing - float(qt.heading(q_b0[0, r])))
        origin = np.array([p_b0[0, r, 0], p_b0[0, r, 1], 0.0])
        to = np.array([xy[0], xy[1], 0.0])

        def target(j):
            q_b, p_b = self._base_kinematics(k0 + np.asarray(j, dtype=np.int64))
            q = qt.normalize(qt.mul(np.broadcast_to(q_turn, q_b.shape), q_b))
            return q, qt.rotate(np.broadcast_to(q_turn, p_b.shape[:-1] + (4,)), p_b - origin) + to

        return target

    # ---- evaluation ---------------------------------------------------------------------------
    def _raw_kinematics(self, k: np.ndarray):
        """``q_world_segment``, ``p_world_joint`` at global samples ``k >= -1`` (no caching)."""
        k = np.asarray(k, dtype=np.int64)
        N = len(self.segments)
        q = np.empty((len(k), N, 4))
        p = np.empty((len(k), N, 3))
        starts = np.array([e.k0 for e in self._entries], dtype=np.int64)
        which = np.searchsorted(starts, k, side="right") - 1  # -1: the captured motion
        for e_idx in np.unique(which):
            sel = which == e_idx
            kk = k[sel]
            if e_idx < 0:
                q[sel], p[sel] = self._base_kinematics(kk)
            else:
                e = self._entries[e_idx]
                q[sel], p[sel] = e.kinematics(kk - e.k0)
        return q, p

    def _base_kinematics(self, k: np.ndarray):
        b = self.base
        T = b.n_samples
        k = np.maximum(k, 0)
        if b.loop:
            i, cycle = k % T, k // T
            return b.q_world_segment[i], b.p_world_joint[i] + cycle[:, None, None] * b.loop_shift
        i = np.minimum(k, T - 1)
        return b.q_world_segment[i], b.p_world_joint[i]

    def _fields(self, k: np.ndarray) -> dict:
        key = (len(k), int(k[0]) if len(k) else 0, int(k[-1]) if len(k) else 0, len(self._entries))
        if self._cache_key == key and self._cache is not None and np.array_equal(self._cache["k"], k):
            return self._cache
        if len(k):
            self._served = max(self._served, int(k.max()))
        out = self._compute(k)
        out["k"] = k.copy()
        self._cache_key, self._cache = key, out
        return out

    def _compute(self, k: np.ndarray) -> dict:
        """All fields at global samples ``k``: the base motion's own arrays where it plays,
        else signals from the kinematics at ``k - 1``, ``k``, ``k + 1``."""
        b = self.base
        N = len(self.segments)
        out = {name: np.empty((len(k), N, 4 if name.startswith("q_") else 3))
               for name in ("q_world_segment", "p_world_joint", "q_world_sensor", "p_world_sensor",
                            "gyr", "acc", "mag")}  # fmt: skip
        first = self._entries[0].k0 if self._entries else _HUGE
        in_base = k < first
        if b.loop:
            base_live = in_base
        else:
            base_live = in_base & (k < b.n_samples)
        if np.any(base_live):
            kk = k[base_live]
            i, cycle = kk % b.n_samples, kk // b.n_samples
            shift = cycle[:, None, None] * b.loop_shift
            for name in ("q_world_segment", "q_world_sensor", "gyr", "acc", "mag"):
                out[name][base_live] = getattr(b, name)[i]
            out["p_world_joint"][base_live] = b.p_world_joint[i] + shift
            out["p_world_sensor"][base_live] = b.p_world_sensor[i] + shift
        rest = ~base_live
        if np.any(rest):
            kk = k[rest]
            dt = 1.0 / self.rate_hz
            q3, p3 = self._raw_kinematics(np.concatenate([kk - 1, kk, kk + 1]))
            M = len(kk)
            q_prev, q_now = q3[:M], q3[M : 2 * M]
            p_prev, p_now, p_next = p3[:M], p3[M : 2 * M], p3[2 * M :]
            qss, pss = self.q_segment_sensor, self.p_segment_sensor
            qs_prev = qt.normalize(qt.mul(q_prev, qss))
            qs_now = qt.normalize(qt.mul(q_now, qss))
            ps = [
                pj + qt.rotate(qq, pss)
                for pj, qq in ((p_prev, q_prev), (p_now, q_now), (p_next, q3[2 * M :]))
            ]
            gyr = qt.to_rotvec(qt.mul(qt.conj(qs_prev), qs_now)) / dt
            accel_w = (ps[2] - 2 * ps[1] + ps[0]) / dt**2
            out["q_world_segment"][rest] = q_now
            out["p_world_joint"][rest] = p_now
            out["q_world_sensor"][rest] = qs_now
            out["p_world_sensor"][rest] = ps[1]
            out["gyr"][rest] = gyr
            out["acc"][rest] = qt.rotate(qt.conj(qs_now), accel_w - _G)
            out["mag"][rest] = qt.rotate(qt.conj(qs_now), np.broadcast_to(self.field_world, ps[1].shape))
        return out
