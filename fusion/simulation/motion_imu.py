"""From captured human motion (BVH) to what a suit of IMU nodes would feel: the truth signals.

For a node on each chosen segment this computes, at the suit's sample rate,

- the true orientation ``q_world_sensor = q_world_segment * q_segment_sensor`` (wxyz);
- the angular rate in the sensor frame, rad/s: the mean rate over the preceding sample
  interval, ``gyr[k] = to_rotvec(conj(q[k-1]) q[k]) / dt``, so that gyro integration in the
  convention of :mod:`fusion.orientation.gyro_integration` reproduces the truth exactly;
- the specific force in the sensor frame, ``f = R^T (d2p/dt2 - g)`` with ``g = (0, 0, -9.80665)``
  m/s^2 in the ENU world (at rest it reads +9.81 on the sensor axis that points up), where
  ``p`` is the sensor's own position (lever arm from the joint included), differentiated twice
  by central differences after a zero-phase low-pass (``smoothing_hz``) that keeps mocap noise
  from exploding;
- the magnetic field in the sensor frame, ``R^T m_world`` plus optional disturbances attached
  to chosen segments (a dipole-like ``(r0 / r)^3`` fall-off), uT.

World: ENU z up; the BVH figure faces world +x at heading 0 (see :mod:`fusion.simulation.bvh`). Each node
gets a random mounting rotation ``q_segment_sensor`` (uniform on SO(3) by default). Without
finger data in the BVH, ``hands=True`` adds procedural finger motion (grasp cycles with coupled
joints: DIP = 2/3 PIP; :mod:`fusion.simulation.procedural_fingers`). With ``loop=True`` the clip
is made periodic: a ``loop_blend_s`` transition slerps the last pose back to the first, shifted
horizontally so the figure does not jump; then ``p(t + period) = p(t) + loop_shift`` and all
signals repeat exactly.

Pure numpy/scipy; randomness through the ``rng`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt

from fusion.math import quaternion as quat
from fusion.sensor import GRAVITY
from fusion.simulation.bvh import (
    Q_ENU_BVH,
    Bvh,
    bone_vector,
    forward_kinematics,
    guess_unit_m,
    local_rotations,
    map_segments,
    segment_rest_corrections,
    to_enu,
)
from fusion.simulation.procedural_fingers import add_fingers
from fusion.skeleton.segments import BODY_SEGMENTS, FINGERS, HAND_SEGMENTS

_R_ENU_BVH = quat.to_matrix(Q_ENU_BVH)  # BVH axes -> ENU

__all__ = ["MagDisturbance", "MotionImuParams", "SuitMotion", "suit_motion", "EARTH_FIELD_UT"]

#: Earth's field in ENU, uT: 50 uT total, 67 deg inclination (central Europe), declination 0
EARTH_FIELD_UT = (0.0, 50.0 * np.cos(np.deg2rad(67.0)), -50.0 * np.sin(np.deg2rad(67.0)))


@dataclass(frozen=True)
class MagDisturbance:
    """A magnetic disturbance carried by a segment (a phone in a pocket, a watch, a tool).

    Attributes
    ----------
    segment : str
        Segment that carries the source; the source sits at that segment's node.
    field_ut : tuple of 3 floats
        Disturbance field at distance ``radius_m`` or closer, uT, in the segment frame.
    radius_m : float
        Full strength within this distance; beyond it falls off as ``(radius_m / r)^3``.
    """

    segment: str
    field_ut: tuple[float, float, float] = (20.0, 0.0, 0.0)
    radius_m: float = 0.1


@dataclass(frozen=True)
class MotionImuParams:
    """Settings of the motion-to-IMU computation.

    Attributes
    ----------
    rate_hz : float
        Output sample rate, Hz (default 100).
    segments : tuple of str or None
        Segments that carry a node, in node order. None: the 15 body segments, plus the 30
        phalanges when ``hands``.
    hands : bool
        Put nodes on the phalanges too (procedural finger motion if the BVH has none).
    loop : bool
        Make the motion periodic (see module docstring).
    loop_blend_s : float
        Length of the transition from the last pose back to the first, s (default 1.0).
    still_s : float
        Stand still in the skeleton's rest pose for this long before the motion (then blend into
        it over ``loop_blend_s``; every period when looping), s (default 0). The rest pose of the
        shipped CMU skeleton is an N-pose for the arms (hanging) but splays the legs 20 deg; the
        still pose turns the segments whose frames the BVH reading corrects
        (:func:`fusion.simulation.bvh.segment_rest_corrections`: T-pose arms down, splayed legs
        straight) into the N-pose: every segment's frame the pelvis's, what a calibration's
        static step needs.
    heading_rad : float
        Rotation of the whole capture about world z; 0 faces the figure's rest pose along +x.
    unit_m : float or None
        Metres per BVH unit; None guesses it (:func:`fusion.simulation.bvh.guess_unit_m`).
    smoothing_hz : float
        Cut-off of the zero-phase low-pass applied to positions and orientations before
        differentiation, Hz (default 12; 0 disables it).
    earth_field_ut : tuple of 3 floats
        Earth's magnetic field in the ENU world, uT.
    disturbances : tuple of MagDisturbance
        Optional magnetic disturbances.
    max_joint_rate_dps : float
        Rate limit on every joint's local rotation, deg/s (default 600; 0 disables). Mocap
        solvers leave occasional Euler flips (CMU 131_01's right wrist turns 55 deg in one
        1/120 s frame, 6600 deg/s); the limit spreads such a flip over a plausible time
        (forward and backward rate-limited tracking, averaged, so no lag is added).
    random_mounting : bool
        Draw a uniform random ``q_segment_sensor`` per node (default True); else identity.
    finger_rate_hz : tuple of 2 floats
        Range of the procedural grasp frequency, Hz.
    """

    rate_hz: float = 100.0
    segments: tuple[str, ...] | None = None
    hands: bool = False
    loop: bool = False
    loop_blend_s: float = 1.0
    still_s: float = 0.0
    heading_rad: float = 0.0
    unit_m: float | None = None
    smoothing_hz: float = 12.0
    earth_field_ut: tuple[float, float, float] = EARTH_FIELD_UT
    disturbances: tuple[MagDisturbance, ...] = ()
    max_joint_rate_dps: float = 600.0
    random_mounting: bool = True
    finger_rate_hz: tuple[float, float] = (0.2, 0.5)

    def __post_init__(self):
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        if min(self.loop_blend_s, self.smoothing_hz, self.max_joint_rate_dps, self.still_s) < 0:
            raise ValueError("loop_blend_s, still_s, smoothing_hz and max_joint_rate_dps must be >= 0")
        lo, hi = self.finger_rate_hz
        if not 0 < lo <= hi:
            raise ValueError(f"finger_rate_hz must be 0 < low <= high, got {self.finger_rate_hz}")

    def node_segments(self) -> tuple[str, ...]:
        if self.segments is not None:
            return tuple(self.segments)
        return BODY_SEGMENTS + (HAND_SEGMENTS if self.hands else ())


@dataclass(frozen=True)
class SuitMotion:
    """True motion and true (error-free) signals of every node, time first.

    Attributes
    ----------
    t : (T,) float
        Sample times, s (``k / rate_hz``).
    rate_hz : float
    segments : tuple of str
        Segment of each node (node order, N).
    q_world_segment : (T, N, 4)
    p_world_joint : (T, N, 3)
        Position of the segment's proximal joint, m, ENU.
    q_segment_sensor : (N, 4)
        Mounting rotation of each node.
    p_segment_sensor : (N, 3)
        Node position in the segment frame (from the proximal joint), m.
    q_world_sensor : (T, N, 4)
    p_world_sensor : (T, N, 3)
        m, ENU.
    gyr : (T, N, 3)
        rad/s, sensor frame.
    acc : (T, N, 3)
        Specific force, m/s^2, sensor frame.
    mag : (T, N, 3)
        uT, sensor frame (Earth's field plus disturbances).
    loop : bool
        True if the signals are periodic with period ``T / rate_hz``.
    loop_shift : (3,) float
        Horizontal displacement per period, m (positions of period ``c`` are ``p + c * shift``).
    """

    t: np.ndarray
    rate_hz: float
    segments: tuple[str, ...]
    q_world_segment: np.ndarray
    p_world_joint: np.ndarray
    q_segment_sensor: np.ndarray
    p_segment_sensor: np.ndarray
    q_world_sensor: np.ndarray
    p_world_sensor: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    loop: bool = False
    loop_shift: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def n_samples(self) -> int:
        return len(self.t)


# ---- BVH sequence preparation -------------------------------------------------------------


def _smoothstep_blend(r0, q0, r1, q1, n: int):
    """``n`` frames strictly between two poses (root position, local rotations), smoothstep."""
    s = np.arange(1, n + 1) / (n + 1)
    s = s * s * (3 - 2 * s)
    r = r0 + s[:, None] * (r1 - r0)
    q = quat.slerp(np.broadcast_to(q0, (n,) + q0.shape), np.broadcast_to(q1, (n,) + q1.shape), s[:, None])
    return r, q


def _rest_pose(ql0: np.ndarray, parents=None, q_joint_segment: dict | None = None) -> np.ndarray:
    """Local rotations of the rest pose facing like frame 0: every joint at identity, the root
    turned only about the vertical (BVH y) to the first frame's heading. With
    ``q_joint_segment`` (joint index -> the segment frame in that joint's, BVH axes) and the
    joints' ``parents``, those joints are turned so that their segments' frames are all the
    root's (the N-pose: legs hanging straight where the file splays them); the others keep
    their world rotation, the root's."""
    fwd = quat.rotate(ql0[0], np.array([0.0, 0.0, 1.0]))
    rest = np.tile(quat.IDENTITY, (len(ql0), 1))
    rest[0] = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.arctan2(fwd[0], fwd[2]))
    if q_joint_segment:
        world = np.empty_like(rest)
        for j in range(len(rest)):  # parents come before their children in a BVH
            world[j] = quat.mul(rest[0], quat.conj(q_joint_segment[j])) if j in q_joint_segment else rest[0]
            if j > 0:
                rest[j] = quat.mul(quat.conj(world[parents[j]]), world[j])
        if 0 in q_joint_segment:
            rest[0] = world[0]
    return rest


def _padded_local(
    bvh: Bvh,
    loop: bool,
    blend_frames: int,
    pad: int,
    max_step_rad: float,
    still_frames: int = 0,
    q_joint_segment: dict | None = None,
):
    """Root positions and local rotations extended for periodicity / edge padding.

    Returns ``root (M, 3)``, ``q_local (M, J, 4)``, ``first`` (index of cycle frame 0),
    ``n_cycle`` frames and the per-cycle root shift (BVH units, BVH axes)."""
    root, ql = local_rotations(bvh)
    if max_step_rad > 0:
        steps = quat.angle(quat.mul(quat.conj(ql[:-1]), ql[1:]))
        bad = np.flatnonzero((steps > max_step_rad).any(axis=0))
        if len(bad):
            ql = ql.copy()
            ql[:, bad] = _rate_limit(ql[:, bad], max_step_rad)
    if still_frames > 0:  # stand still in the rest pose, then blend into the motion
        rest = _rest_pose(ql[0], bvh.parents, q_joint_segment)
        nb = max(1, blend_frames)
        r_b, q_b = _smoothstep_blend(root[0], rest, root[0], ql[0], nb)
        root = np.concatenate([np.repeat(root[:1], still_frames, 0), r_b, root])
        ql = np.concatenate([np.repeat(rest[None], still_frames, 0), q_b, ql])
    F = len(root)
    if not loop:
        root_p = np.concatenate([np.repeat(root[:1], pad, 0), root, np.repeat(root[-1:], pad, 0)])
        ql_p = np.concatenate([np.repeat(ql[:1], pad, 0), ql, np.repeat(ql[-1:], pad, 0)])
        return root_p, ql_p, pad, F, np.zeros(3)
    shift = root[-1] - root[0]
    shift[1] = 0.0  # keep the height; shift only horizontally (BVH y is up)
    if blend_frames > 0:
        r_tr, q_tr = _smoothstep_blend(root[-1], ql[-1], root[0] + shift, ql[0], blend_frames)
        cyc_root = np.concatenate([root, r_tr])
        cyc_q = np.concatenate([ql, q_tr])
    else:
        cyc_root, cyc_q = root, ql
    n = len(cyc_root)
    pad = min(pad, n)
    root_p = np.concatenate([cyc_root[n - pad :] - shift, cyc_root, cyc_root[:pad] + shift])
    ql_p = np.concatenate([cyc_q[n - pad :], cyc_q, cyc_q[:pad]])
    return root_p, ql_p, pad, n, shift


def _rate_limit(q: np.ndarray, max_step_rad: float) -> np.ndarray:
    """Rate-limited tracking of a rotation sequence ``(F, ..., 4)`` along axis 0, run forward and
    backward and averaged (slerp 1/2); steps below ``max_step_rad`` pass unchanged."""

    def track(seq):
        out = np.empty_like(seq)
        out[0] = seq[0]
        for k in range(1, len(seq)):
            step = quat.to_rotvec(quat.mul(quat.conj(out[k - 1]), seq[k]))
            n = np.linalg.norm(step, axis=-1, keepdims=True)
            step = np.where(n > max_step_rad, step * (max_step_rad / np.maximum(n, 1e-12)), step)
            out[k] = quat.normalize(quat.mul(out[k - 1], quat.from_rotvec(step)))
        return out

    fwd = track(q)
    bwd = track(q[::-1])[::-1]
    return quat.normalize(quat.slerp(fwd, bwd, 0.5))


def _continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs along time (axis 0) so consecutive samples are in one hemisphere."""
    q = q.copy()
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return q


def _lowpass(x: np.ndarray, cutoff_hz: float, fs: float) -> np.ndarray:
    if cutoff_hz <= 0:
        return x
    if cutoff_hz >= 0.45 * fs:
        raise ValueError(f"smoothing_hz {cutoff_hz} must be below 0.45 x the BVH rate {fs:.1f} Hz")
    sos = butter(2, cutoff_hz, fs=fs, output="sos")
    return sosfiltfilt(sos, x, axis=0)


# ---- main ---------------------------------------------------------------------------------


def _sensor_offset(seg: str, bone_s: np.ndarray) -> np.ndarray:
    """Where the node sits in the segment frame (from the proximal joint), m."""
    if seg == "pelvis":
        return np.array([-0.10, 0.0, 0.05])  # on the sacrum
    if seg == "chest":
        return 0.6 * bone_s + np.array([0.10, 0.0, 0.0])  # on the sternum
    if seg == "head":
        return 0.5 * bone_s + np.array([0.0, 0.0, 0.08])  # on top of the head
    if seg.startswith("foot"):
        return 0.4 * bone_s + np.array([0.0, 0.0, 0.04])  # on the instep
    if seg.startswith("hand"):
        return 0.5 * bone_s  # on the back of the hand (no lever arm added)
    if seg[:-2] in [f"{f}{k}" for f in FINGERS for k in (1, 2, 3)]:
        return 0.5 * bone_s
    return 0.5 * bone_s + np.array([0.04, 0.0, 0.0])  # limbs: mid-bone, front surface


def suit_motion(
    bvh: Bvh, params: MotionImuParams = MotionImuParams(), *, rng: np.random.Generator
) -> SuitMotion:
    """Compute the true motion and signals of a node on each segment (see module docstring).

    Raises ValueError if a requested segment is neither in the BVH nor a phalanx that can be
    made procedurally.
    """
    segs = params.node_segments()
    seg_joint = map_segments(bvh)
    fingers_in_bvh = all(s in seg_joint for s in HAND_SEGMENTS)
    for s in segs:
        if s not in seg_joint and not (s in HAND_SEGMENTS and not fingers_in_bvh):
            raise ValueError(f"segment {s!r} is not in the BVH and cannot be made procedurally")
    body = [s for s in segs if s in seg_joint]
    procedural = [s for s in segs if s not in seg_joint]
    unit = params.unit_m if params.unit_m is not None else guess_unit_m(bvh)
    fs_b = bvh.rate_hz
    blend = int(round(params.loop_blend_s * fs_b)) if (params.loop or params.still_s > 0) else 0
    pad = int(round(1.0 * fs_b))
    # hands needed for procedural fingers even if not among the nodes
    need = list(dict.fromkeys(body + [f"hand_{s[-1]}" for s in procedural]))
    idx = np.array([seg_joint[s] for s in need])
    corr = segment_rest_corrections(bvh, {s: seg_joint[s] for s in need})
    root_p, ql_p, first, n_cycle, shift_b = _padded_local(
        bvh,
        params.loop,
        blend,
        pad,
        np.deg2rad(params.max_joint_rate_dps) / fs_b,
        int(round(params.still_s * fs_b)),
        {seg_joint[s]: corr[s] for s in need},
    )
    qj, pj = forward_kinematics(bvh, root_p, ql_p)
    q_corr = np.stack([corr[s] for s in need])  # q_joint_segment, BVH axes
    q_bvh_seg = quat.mul(qj[:, idx], q_corr)
    q_w_seg, p_w_joint = to_enu(q_bvh_seg, pj[:, idx], unit)
    q_head = quat.from_axis_angle(np.array([0.0, 0, 1]), params.heading_rad)
    q_w_seg = quat.mul(q_head, q_w_seg)
    p_w_joint = quat.rotate(q_head, p_w_joint)
    shift = quat.rotate(q_head, unit * (_R_ENU_BVH @ shift_b))
    # bones in the segment frame (rest pose)
    bone_s = []
    for s, qc in zip(need, q_corr):
        b_bvh = bone_vector(bvh, seg_joint[s])
        b_seg_bvh = quat.rotate(quat.conj(qc), b_bvh)
        bone_s.append(unit * (_R_ENU_BVH @ b_seg_bvh))
    bone_s = np.array(bone_s)
    # time grids: BVH frames (padded) and output samples (with 2 extra either side)
    period = n_cycle / fs_b
    if params.loop:
        n_out = max(2, int(round(period * params.rate_hz)))
        scale = (n_out / params.rate_hz) / period  # stretch the clip by ~1e-4 so the period is whole samples
    else:
        n_out = int(np.floor((n_cycle - 1) / fs_b * params.rate_hz)) + 1
        scale = 1.0
    tb = (np.arange(len(root_p)) - first) / fs_b * scale
    k = np.arange(-2, n_out + 2)
    t_out = k / params.rate_hz
    # smooth, then resample orientation (components of a sign-continuous quaternion) and
    # joint positions with cubic splines
    qs = _continuous(q_w_seg)
    qs = _lowpass(qs, params.smoothing_hz, fs_b)
    pjs = _lowpass(p_w_joint, params.smoothing_hz, fs_b)
    q_seg = quat.normalize(CubicSpline(tb, qs, axis=0)(t_out))
    p_joint = CubicSpline(tb, pjs, axis=0)(t_out)
    names = list(need)
    if procedural:
        q_seg, p_joint, bone_s, names = add_fingers(
            q_seg,
            p_joint,
            bone_s,
            names,
            procedural,
            t_out,
            period * scale if params.loop else None,
            rate_range_hz=params.finger_rate_hz,
            still_s=params.still_s,
            blend_s=params.loop_blend_s,
            rng=rng,
        )
    order = [names.index(s) for s in segs]
    q_seg, p_joint, bone_s = q_seg[:, order], p_joint[:, order], bone_s[order]
    N = len(segs)
    q_s_sensor = quat.random_quat(rng, (N,)) if params.random_mounting else np.tile(quat.IDENTITY, (N, 1))
    p_s_sensor = np.array([_sensor_offset(s, b) for s, b in zip(segs, bone_s)])
    q_w_sensor = quat.normalize(quat.mul(q_seg, q_s_sensor))
    p_w_sensor = p_joint + quat.rotate(q_seg, p_s_sensor)
    dt = 1.0 / params.rate_hz
    # gyro: mean rate over the preceding interval (exact for right-multiplied integration)
    gyr = quat.to_rotvec(quat.mul(quat.conj(q_w_sensor[:-1]), q_w_sensor[1:])) / dt  # gyr[k] for k+1
    accel_w = (p_w_sensor[2:] - 2 * p_w_sensor[1:-1] + p_w_sensor[:-2]) / dt**2  # at k = -1 .. n_out
    g = np.array([0.0, 0.0, -GRAVITY])
    sl = slice(2, 2 + n_out)  # output samples 0 .. n_out-1 within the padded grid
    q_out = q_w_sensor[sl]
    acc = quat.rotate(quat.conj(q_out), accel_w[1 : 1 + n_out] - g)
    m_w = np.broadcast_to(np.asarray(params.earth_field_ut, float), p_w_sensor[sl].shape).copy()
    for d in params.disturbances:
        if d.segment not in segs:
            raise ValueError(f"disturbance segment {d.segment!r} carries no node")
        j = segs.index(d.segment)
        src = p_w_sensor[sl, j]
        b_w = quat.rotate(q_seg[sl, j], np.asarray(d.field_ut, float))
        r = np.linalg.norm(p_w_sensor[sl] - src[:, None], axis=-1)
        fall = (d.radius_m / np.maximum(r, d.radius_m)) ** 3
        m_w += fall[..., None] * b_w[:, None]
    mag = quat.rotate(quat.conj(q_out), m_w)
    return SuitMotion(
        t=np.arange(n_out) * dt,
        rate_hz=float(params.rate_hz),
        segments=tuple(segs),
        q_world_segment=q_seg[sl],
        p_world_joint=p_joint[sl],
        q_segment_sensor=q_s_sensor,
        p_segment_sensor=p_s_sensor,
        q_world_sensor=q_out,
        p_world_sensor=p_w_sensor[sl],
        gyr=gyr[1 : 1 + n_out],
        acc=acc,
        mag=mag,
        loop=params.loop,
        loop_shift=shift if params.loop else np.zeros(3),
    )
