"""Accuracy of the whole chain against a motion's own truth (``imucap evaluate``).

The virtual suit (``fusion.simulation.motion_imu``) turns a BVH motion into true segment motion and
sensor signals; noise, bias and random mountings are added (``fusion.simulation.signal_model``);
then the chain runs exactly as on a real suit: calibration from the N-pose that the suit
holds first, orientation filter, segment orientations, skeleton, root motion from the
feet. The figures (the skeleton targets of ``docs/skeleton.md``):

- joint-angle RMSE per joint and angle, degrees (heading-free: relative rotations); the first
  and third angles leave out the samples near the decomposition's gimbal lock (the truth's middle
  angle within ``LOCK_MARGIN_DEG`` of +-90 deg), where those two angles are not separable;
- joint rotation RMSE per joint, degrees: the angle of the rotation between the true and the
  estimated relative rotations (no Euler angles, defined everywhere);
- root horizontal drift, m: the largest horizontal distance between the estimated and
  the true root over the clip, both starting at the same place;
- foot sliding during stance, cm: how far the lowest contact point of a foot that truly
  stands (stance from the truth) moves horizontally in the estimate (the largest per
  stance phase; median and maximum over phases). The figure is absolute: a foot that slides in
  the truth itself (a skating foot of the recording, a real slide) counts as sliding in an
  estimate that follows it exactly; ``truth_foot_sliding_cm`` is the truth's own figure, scored
  the same way (its own contact points over the same phases), to read the estimate's against;
- the calibration's quality figures.

Pure numpy: the caller (``backend`` CLI) reads the BVH file and builds the truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fusion.calibration.procedure import calibrate_recording
from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.skeleton.body_model import Skeleton, build_body
from fusion.skeleton.joint_angles import BODY_JOINTS, HAND_JOINTS, joint_angles, relative_rotation
from fusion.skeleton.kinematics import forward_kinematics
from fusion.skeleton.node_map import NodeMap, segment_orientations
from fusion.skeleton.root_motion import FOOT_SITES, detect_stance, detect_support, root_from_feet
from fusion.skeleton.root_velocity import foot_motion, pelvis_motion
from fusion.skeleton.segments import HAND_SEGMENTS, PARENT

__all__ = [
    "Truth",
    "LeadIn",
    "prepend_npose",
    "true_signals",
    "EvaluationResult",
    "fit_skeleton",
    "LOCK_MARGIN_DEG",
    "joint_angle_rmse_deg",
    "near_lock",
    "joint_rotation_rmse_deg",
    "root_drift_m",
    "foot_sliding_cm",
    "true_stance",
    "evaluate",
]


class Truth(Protocol):
    """What the evaluation needs of the virtual suit's output (``SuitMotion``)."""

    rate_hz: float
    segments: tuple[str, ...]
    q_world_segment: np.ndarray  # (T, N, 4)
    p_world_joint: np.ndarray  # (T, N, 3)


@dataclass(frozen=True)
class LeadIn:
    """A motion with an N-pose hold in front: the truth, its true signals and the phases.

    ``npose``: the samples of the hold; ``clip``: the samples of the original motion (the
    blend from the N-pose into the clip's first pose lies between them); ``facing_rad``:
    the heading the N-pose faces (the clip's first pelvis heading).
    """

    rate_hz: float
    segments: tuple[str, ...]
    q_world_segment: np.ndarray
    p_world_joint: np.ndarray
    q_segment_sensor: np.ndarray
    p_segment_sensor: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    npose: slice
    clip: slice
    facing_rad: float


def true_signals(
    q_world_segment,
    p_world_joint,
    q_segment_sensor,
    p_segment_sensor,
    rate_hz: float,
    field_ut=(0.0, 19.5, -46.0),
):
    """Error-free gyro, accelerometer and magnetometer ``(T, N, 3)`` of nodes on the segments.

    Same conventions as :mod:`fusion.simulation.motion_imu`: the gyro is the mean rate over the
    preceding interval (``gyr[0] = gyr[1]``), the specific force comes from central second
    differences of the node's own position (lever arm included), the field is uniform.
    """
    q = np.asarray(q_world_segment, dtype=float)
    q_ws = qt.mul(q, q_segment_sensor)
    ps = np.asarray(p_world_joint, dtype=float) + qt.rotate(q, p_segment_sensor)
    T = q.shape[0]
    if T < 3:
        raise ValueError("need at least 3 samples")
    gyr = np.empty(q.shape[:-1] + (3,))
    gyr[1:] = qt.to_rotvec(qt.mul(qt.conj(q_ws[:-1]), q_ws[1:])) * rate_hz
    gyr[0] = gyr[1]
    a = np.empty_like(ps)
    a[1:-1] = (ps[2:] - 2 * ps[1:-1] + ps[:-2]) * rate_hz**2
    a[0], a[-1] = a[1], a[-2]
    acc = qt.rotate(qt.conj(q_ws), a + np.array([0.0, 0.0, GRAVITY]))
    mag = qt.rotate(qt.conj(q_ws), np.asarray(field_ut, dtype=float))
    return gyr, acc, mag


def prepend_npose(
    motion, *, lead_s: float = 2.0, blend_s: float = 1.0, field_ut=(0.0, 19.5, -46.0)
) -> LeadIn:
    """Put an N-pose hold (``lead_s``) and a smooth blend (``blend_s``) before a motion.

    The suit "holds an N-pose first", as a calibrating actor would: every segment at the
    clip's first pelvis heading, standing where the clip starts, feet on the clip's floor;
    then it blends (slerp of orientations, smoothstep of positions) into the clip's first
    pose. ``motion`` is a :class:`fusion.simulation.motion_imu.SuitMotion` (or anything with its
    ``rate_hz, segments, q_world_segment, p_world_joint, q_segment_sensor,
    p_segment_sensor``). Signals are recomputed with :func:`true_signals` over the whole.
    """
    r = float(motion.rate_hz)
    segs = tuple(motion.segments)
    q_clip = np.asarray(motion.q_world_segment, dtype=float)
    p_clip = np.asarray(motion.p_world_joint, dtype=float)
    nl, nb = int(round(lead_s * r)), int(round(blend_s * r))
    if nl < 1:
        raise ValueError("lead_s must give at least one sample")
    if "pelvis" not in segs:
        raise ValueError("the motion needs a pelvis segment")
    ip = segs.index("pelvis")
    h0 = float(qt.heading(q_clip[0, ip]))
    sk = fit_skeleton(segs, q_clip, p_clip)
    q_n = qt.from_heading(np.full(len(sk.segments), h0))
    order = [sk.segments.index(s) for s in segs]
    pj = forward_kinematics(sk, q_n).joints[order]
    pj = pj - pj[ip] + p_clip[0, ip]
    feet = [segs.index(f) for f in ("foot_l", "foot_r") if f in segs]
    if feet:
        pj[:, 2] += p_clip[0, feet, 2].min() - pj[feet, 2].min()
    qn = q_n[order]
    w = np.arange(1, nb + 1) / (nb + 1)
    w = w * w * (3 - 2 * w)
    q_bl = qt.slerp(
        np.broadcast_to(qn, (nb,) + qn.shape), np.broadcast_to(q_clip[0], (nb,) + qn.shape), w[:, None]
    )
    p_bl = pj + w[:, None, None] * (p_clip[0] - pj)
    q = np.concatenate([np.broadcast_to(qn, (nl,) + qn.shape), q_bl, q_clip])
    p = np.concatenate([np.broadcast_to(pj, (nl,) + pj.shape), p_bl, p_clip])
    q_ss = np.asarray(motion.q_segment_sensor, dtype=float)
    p_ss = np.asarray(motion.p_segment_sensor, dtype=float)
    gyr, acc, mag = true_signals(q, p, q_ss, p_ss, r, field_ut)
    return LeadIn(r, segs, q, p, q_ss, p_ss, gyr, acc, mag, slice(0, nl), slice(nl + nb, len(q)), h0)


def fit_skeleton(segments, q_world_segment, p_world_joint, height_m: float | None = None) -> Skeleton:
    """A skeleton whose joint offsets are measured from true segment motion ("entered").

    Parent-to-child offsets are the mean of ``conj(q_parent) (p_child - p_parent)`` over
    time; the segment ends, foot and head sites come from :func:`build_body` scaled to
    ``height_m`` (default: estimated from the leg length, Winter's 0.491 H).
    """
    segments = tuple(segments)
    q = np.asarray(q_world_segment, dtype=float)
    p = np.asarray(p_world_joint, dtype=float)
    idx = {s: i for i, s in enumerate(segments)}
    if height_m is None:
        leg = []
        for side in "lr":
            a, b, c = (idx.get(f"{n}_{side}") for n in ("thigh", "shank", "foot"))
            if None not in (a, b, c):
                leg.append(
                    np.linalg.norm(p[:, b] - p[:, a], axis=-1).mean()
                    + np.linalg.norm(p[:, c] - p[:, b], axis=-1).mean()
                )
        height_m = float(np.clip(np.mean(leg) / 0.491, 0.5, 2.5)) if leg else 1.75
    base = build_body(height_m, hands=any(s in HAND_SEGMENTS for s in segments))
    order = [s for s in base.segments if s in idx] + [s for s in segments if s not in base.segments]
    parents, pj, pe = [], [], []
    for s in order:
        par = PARENT.get(s)
        parents.append(par)
        if par is None or par not in idx:
            pj.append(np.zeros(3))
        else:
            rel = qt.rotate(qt.conj(q[:, idx[par]]), p[:, idx[s]] - p[:, idx[par]])
            pj.append(rel.mean(axis=0))
        pe.append(base.p_segment_end[base.index(s)] if s in base else np.zeros(3))
    # a measured segment end where a child joint is known
    for k, s in enumerate(order):
        kids = [c for c in order if PARENT.get(c) == s]
        if len(kids) == 1:
            pe[k] = pj[order.index(kids[0])]
    sites = tuple(x for x in base.sites if x.segment in order)
    return Skeleton(tuple(order), tuple(parents), np.array(pj), np.array(pe), sites)


#: deg: a joint's first and third angles are not scored where the truth's middle angle is within
#: this of +-90 deg. There the first and third rotation axes nearly coincide, and a rotation error
#: of delta splits into the two as up to delta / sin(margin) with opposite signs (3.9 delta at
#: the margin, unbounded at the lock): a 3-deg error of a raised arm reads 26 deg of flexion and
#: of internal rotation. The middle angle and the joint rotation RMSE are scored everywhere.
LOCK_MARGIN_DEG = 15.0


def near_lock(angles, margin_deg: float = LOCK_MARGIN_DEG) -> np.ndarray:
    """``(...)`` bool: the middle Euler angle of ``angles (..., 3)`` (rad) is within
    ``margin_deg`` of +-90 deg (every sequence of the joints is asymmetric, ``yxz``/``xyz``)."""
    return np.abs(np.pi / 2 - np.abs(np.asarray(angles)[..., 1])) < np.deg2rad(margin_deg)


def joint_angle_rmse_deg(
    segments, q_true, q_est, joints=BODY_JOINTS, mask=None, lock_margin_deg: float = LOCK_MARGIN_DEG
) -> dict[str, np.ndarray]:
    """RMSE (deg) of every joint's three angles, ``{joint: (3,)}``; angle differences wrapped.

    The first and third angles leave out the samples :func:`near_lock` in the truth (NaN if
    none is left); ``lock_margin_deg=0`` scores every sample.
    """
    a_t = joint_angles(segments, q_true, joints)
    a_e = joint_angles(segments, q_est, joints)
    out = {}
    for j in a_t:
        d = (a_e[j] - a_t[j] + np.pi) % (2 * np.pi) - np.pi
        lock = near_lock(a_t[j], lock_margin_deg)
        if mask is not None:
            d, lock = d[mask], lock[mask]
        sq = d**2
        sq[lock, 0] = sq[lock, 2] = np.nan
        with np.errstate(invalid="ignore"):
            out[j] = np.rad2deg(np.sqrt([np.nanmean(c) if np.any(~np.isnan(c)) else np.nan for c in sq.T]))
    return out


def joint_rotation_rmse_deg(segments, q_true, q_est, joints=BODY_JOINTS, mask=None) -> dict[str, float]:
    """RMS (deg) of the angle between each joint's true and estimated relative rotations
    (``conj(q_parent_child_true) q_parent_child_est``), ``{joint: float}``: the joint's error
    without any Euler decomposition."""
    names = tuple(getattr(segments, "segments", segments))
    qt_, qe = np.asarray(q_true, dtype=float), np.asarray(q_est, dtype=float)
    idx = {n: i for i, n in enumerate(names)}
    out = {}
    for j in joints:
        if j.parent not in idx or j.child not in idx:
            continue
        i, k = idx[j.parent], idx[j.child]
        r_t = relative_rotation(qt_[:, i], qt_[:, k])
        r_e = relative_rotation(qe[:, i], qe[:, k])
        ang = np.linalg.norm(qt.to_rotvec(qt.mul(qt.conj(r_t), r_e)), axis=-1)
        if mask is not None:
            ang = ang[mask]
        out[j.name] = float(np.rad2deg(np.sqrt(np.mean(ang**2))))
    return out


def root_drift_m(p_root_true, p_root_est) -> float:
    """Largest horizontal distance (m) between two root tracks started at the same place."""
    t = np.asarray(p_root_true, dtype=float)[:, :2]
    e = np.asarray(p_root_est, dtype=float)[:, :2]
    e = e - e[0] + t[0]
    return float(np.max(np.linalg.norm(e - t, axis=1)))


def true_stance(
    skeleton: Skeleton,
    q_world_segment,
    p_world_root,
    rate_hz: float,
    speed_max: float = 0.15,
    height_tol: float = 0.03,
):
    """Stance flags ``(stance_l, stance_r)`` of a true motion: the foot's lowest contact
    point moves slower than ``speed_max`` (m/s) horizontally and is within ``height_tol``
    (m) of that foot's floor, the 5th percentile of its lowest point's height over the clip.

    The speed is that of the same contact point between samples (a switch from heel to ball
    is no motion), and each foot has its own floor: in CMU clips one foot's contact points
    often stand 2-4 cm higher than the other's (marker placement), which a shared floor
    took for a foot in the air.
    """
    pose = forward_kinematics(skeleton, q_world_segment, p_world_root)
    names = [s.name for s in skeleton.sites]
    out = []
    for side in "lr":
        pts = pose.sites[:, [names.index(n) for n in FOOT_SITES[side]]]
        k = np.argmin(pts[..., 2], axis=1)
        i = np.arange(len(k))
        low = pts[i, k]
        v = np.zeros(len(k))
        v[1:] = np.linalg.norm(pts[i[1:], k[1:], :2] - pts[i[:-1], k[1:], :2], axis=1) * rate_hz
        floor = np.percentile(low[:, 2], 5.0) if len(k) else 0.0
        out.append((v < speed_max) & (low[:, 2] < floor + height_tol))
    return tuple(out)


def foot_sliding_cm(skeleton: Skeleton, q_world_segment, p_world_root, stance_l, stance_r) -> dict:
    """Horizontal movement (cm) of the lowest contact point of each standing foot.

    For every stance phase the contact point (heel or ball, whichever is lower at each
    sample) is followed; its sliding is the largest horizontal distance from where that
    point was when it became the lowest. Returns ``{"median": .., "max": .., "phases": n}``.
    """
    pose = forward_kinematics(skeleton, q_world_segment, p_world_root)
    names = [s.name for s in skeleton.sites]
    worst = []
    for side, st in (("l", stance_l), ("r", stance_r)):
        pts = pose.sites[:, [names.index(n) for n in FOOT_SITES[side]]]
        d = np.diff(np.concatenate([[0], np.asarray(st, dtype=int), [0]]))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            k_prev, ref, m = -1, None, 0.0
            for t in range(a, b):
                k = int(np.argmin(pts[t, :, 2]))
                if k != k_prev:
                    ref = pts[t, k, :2]
                    k_prev = k
                m = max(m, float(np.linalg.norm(pts[t, k, :2] - ref)))
            worst.append(m)
    if not worst:
        return {"median": 0.0, "max": 0.0, "phases": 0}
    w = 100.0 * np.array(worst)
    return {"median": float(np.median(w)), "max": float(np.max(w)), "phases": int(len(w))}


@dataclass(frozen=True)
class EvaluationResult:
    """All figures; :meth:`to_dict` is the ``--json`` output."""

    joint_rmse_deg: dict
    root_drift_m: float
    foot_sliding_cm: dict
    calibration_quality: dict
    orientation_method: str
    q_world_segment_true: np.ndarray | None = None
    q_world_segment_est: np.ndarray | None = None
    skeleton: Skeleton | None = None
    joint_rotation_rmse_deg: dict | None = None
    near_lock_fraction: dict | None = None  # joint -> fraction of samples left out of angles 1 and 3
    truth_foot_sliding_cm: dict | None = None  # the truth's own foot sliding, scored the same way

    def to_dict(self) -> dict:
        def r2(x):
            return None if np.isnan(x) else round(float(x), 2)

        return {
            "joint_rmse_deg": {k: [r2(x) for x in v] for k, v in self.joint_rmse_deg.items()},
            "joint_rotation_rmse_deg": {k: r2(v) for k, v in (self.joint_rotation_rmse_deg or {}).items()},
            "near_lock_fraction": {k: round(v, 4) for k, v in (self.near_lock_fraction or {}).items()},
            "root_drift_m": round(self.root_drift_m, 4),
            "foot_sliding_cm": self.foot_sliding_cm,
            "truth_foot_sliding_cm": self.truth_foot_sliding_cm,
            "calibration_quality": self.calibration_quality,
            "orientation_method": self.orientation_method,
        }


def evaluate(
    truth: Truth,
    gyr,
    acc,
    mag,
    *,
    npose: slice,
    facing_rad: float | None = 0.0,
    walk: slice | None = None,
    method: str = "imucap",
    stance=None,
    skeleton: Skeleton | None = None,
    clip: slice | None = None,
    joints=None,
    node_map: NodeMap | None = None,
) -> EvaluationResult:
    """Run the chain on measured signals of the virtual suit and compare with the truth.

    Parameters
    ----------
    truth : Truth
        The suit's true motion; its first ``npose`` samples must be an N-pose facing
        ``facing_rad``.
    gyr, acc, mag : (T, N, 3) arrays
        Measured signals (noise, bias and mountings applied); ``mag`` may be None (6D,
        then ``walk`` is needed for the headings).
    stance : (stance_l, stance_r), optional
        Stance flags (default: :func:`fusion.skeleton.root_motion.detect_support` on the feet nodes).
    clip : slice, optional
        The samples the figures are computed over (default: all): joint RMSE there, the
        root track started at the clip's first sample, foot sliding in its stance phases.
    joints : sequence of JointDef, optional
        Default: the body joints, plus the finger joints if the suit has finger nodes.
    node_map : NodeMap, optional
        Default: one node per segment of ``truth.segments``.
    """
    segs = tuple(truth.segments)
    rate = float(truth.rate_hz)
    res, q_ws = calibrate_recording(
        gyr, acc, mag, rate_hz=rate, segments=segs, npose=npose, walk=walk,
        facing_rad=facing_rad if mag is not None else None, method=method,
    )  # fmt: skip
    q_nodes = res.segment_orientations(q_ws)
    sk = skeleton if skeleton is not None else fit_skeleton(segs, truth.q_world_segment, truth.p_world_joint)
    nm = node_map if node_map is not None else NodeMap(segs)
    c = slice(None) if clip is None else clip
    q_est = segment_orientations(nm, sk, q_nodes)[c]
    q_tru = segment_orientations(NodeMap(segs), sk, np.asarray(truth.q_world_segment, dtype=float))[c]
    if joints is None:
        joints = BODY_JOINTS + (HAND_JOINTS if any(s in HAND_SEGMENTS for s in sk.segments) else ())
    rmse = joint_angle_rmse_deg(sk, q_tru, q_est, joints)
    rot_rmse = joint_rotation_rmse_deg(sk, q_tru, q_est, joints)
    lock = {j: float(np.mean(near_lock(a))) for j, a in joint_angles(sk, q_tru, joints).items()}
    lock = {j: f for j, f in lock.items() if f > 0}
    g_c = np.asarray(gyr) - res.gyro_bias
    a = np.asarray(acc)
    fi = [segs.index("foot_l"), segs.index("foot_r")]
    sure = None
    if stance is None:
        sure = tuple(detect_stance(g_c[:, i], a[:, i], rate)[c] for i in fi)  # the zero-velocity test's own
        pelvis = a[:, segs.index("pelvis")] if "pelvis" in segs else None
        stance = detect_support(
            g_c[:, fi[0]], a[:, fi[0]], g_c[:, fi[1]], a[:, fi[1]], rate, acc_pelvis=pelvis
        )
    stance = tuple(np.asarray(f, dtype=bool)[c] for f in stance)
    p_root_true = np.asarray(truth.p_world_joint, dtype=float)[c, segs.index(sk.segments[0])]
    pelvis_m = foot_rate = foot_accel = None
    if "pelvis" in segs and "pelvis" in sk.segments:  # the pelvis node's acceleration helps the pin
        q_world_sensor = qt.mul(res.q_world_ref, np.asarray(q_ws))[
            c
        ]  # (T, N, 4): each node's, calibrated world
        i = segs.index("pelvis")
        pelvis_m = pelvis_motion(q_est[:, sk.index("pelvis")], q_world_sensor[:, i], g_c[c, i], a[c, i])
        foot_rate, foot_accel = foot_motion(q_world_sensor[:, fi], g_c[c][:, fi], a[c][:, fi])
    root = root_from_feet(
        sk,
        q_est,
        stance[0],
        stance[1],
        rate_hz=rate,
        p_world_root0=p_root_true[0],
        pelvis=pelvis_m,
        foot_rate=foot_rate,
        foot_accel=foot_accel,
        stance_sure=sure,
    )
    drift = root_drift_m(p_root_true, root)
    # sliding is judged in the true stance phases (the estimate pins its own stance exactly)
    st_true = true_stance(sk, q_tru, p_root_true, rate)
    slide = foot_sliding_cm(sk, q_est, root, st_true[0], st_true[1])
    slide_true = foot_sliding_cm(sk, q_tru, p_root_true, st_true[0], st_true[1])
    return EvaluationResult(
        rmse, drift, slide, res.quality, method, q_tru, q_est, sk,
        joint_rotation_rmse_deg=rot_rmse, near_lock_fraction=lock, truth_foot_sliding_cm=slide_true,
    )  # fmt: skip
