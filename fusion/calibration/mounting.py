"""Sensor-to-segment alignment (calibration step 3): N-pose, facing, optional T-pose.

In the N-pose (standing upright, arms hanging, palms on the thighs, feet parallel,
looking ahead) every segment frame is the actor's facing frame: ``q_world_segment =
Rz(facing)`` (FLU, see ``docs/conventions.md``). So, for node ``i`` with orientation
``q_world_sensor`` averaged over the pose::

    q_segment_sensor[i] = conj(Rz(facing_i)) * q_world_sensor[i]

Gravity alone makes only the inclination part of that observable: which sensor
direction is the segment's up axis. The rotation about the vertical needs the facing
direction ``facing_i`` expressed in node ``i``'s own heading reference:

- with magnetometers (9D) every node shares magnetic north, so one facing serves all
  nodes (``mode="shared"``): take it from a few steps forward of the pelvis (or the
  mean of several nodes), or enter it;
- without magnetometers (6D) each node's heading reference is arbitrary, so each node
  needs its own facing (``mode="per_node"``): a few steps forward give it for every
  node, since every node travels forward with the body; a T-pose gives it for the arm
  nodes (they turn 90 deg about the segment's forward axis between N- and T-pose).
  :func:`heading_alignment` then rotates every node's reference onto the reference
  node's (``q_world_ref`` of :class:`fusion.calibration.result.CalibrationResult`).

Walking direction, per node, in two ways:

1. velocity: the node's acceleration in its reference frame, gravity removed, is
   integrated from standing; if the walk also ends standing, the velocity is made zero
   at both ends (which cancels any constant accelerometer or tilt error). The mean
   horizontal velocity points in the walking direction. General, but a tilt error of
   1 deg is a 0.17 m/s^2 acceleration error, so on a walk that does not end standing it
   is only good for the sign;
2. fore-aft axis: in walking, the low-passed horizontal acceleration of every segment
   swings mostly fore and aft (braking and propulsion, limb swing). Its principal axis
   is insensitive to slow tilt and bias errors. It is used, with the sign of (1), when it
   is clearly dominant (eigenvalue ratio >= ``pca_min_ratio``); otherwise (1) is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from fusion.calibration.result import CalibrationRefused
from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY

__all__ = [
    "MountingParams",
    "mean_orientation",
    "NPoseResult",
    "npose_mounting",
    "FacingResult",
    "facing_from_walk",
    "facing_from_tpose",
    "heading_alignment",
    "circular_mean",
    "HingeResult",
    "hinge_facing",
]


@dataclass(frozen=True)
class MountingParams:
    """Thresholds of the pose and walking steps.

    pose_motion_max : rad, largest deviation of a node from its mean orientation during
        a pose (default 3 deg)
    walk_min_distance : m, shortest accepted walk (default 1.0 m)
    walk_min_straightness : |mean horizontal velocity| / mean |horizontal velocity|
        (1 = perfectly straight; default 0.7)
    walk_lowpass_hz : Hz, low-pass cut-off before the fore-aft axis analysis (default 3 Hz)
    walk_open_end_s : s, without ``end_at_rest`` only this first part of the walk is
        integrated (errors grow with time; default 3 s)
    pca_min_ratio : least ratio of the fore-aft to the lateral acceleration variance for
        the axis to be used (default 4)
    tpose_min_angle : rad, least arm rotation between N- and T-pose (default 45 deg)
    tpose_max_axis_tilt : rad, largest tilt of that rotation's axis from horizontal
        (default 30 deg)
    """

    pose_motion_max: float = np.deg2rad(3.0)
    walk_min_distance: float = 1.0
    walk_min_straightness: float = 0.7
    walk_lowpass_hz: float = 3.0
    walk_open_end_s: float = 3.0
    pca_min_ratio: float = 4.0
    tpose_min_angle: float = np.deg2rad(45.0)
    tpose_max_axis_tilt: float = np.deg2rad(30.0)


def _names(node_names, N):
    names = list(node_names) if node_names is not None else [f"node {i}" for i in range(N)]
    if len(names) != N:
        raise ValueError(f"{len(names)} node names for {N} nodes")
    return names


def mean_orientation(q) -> np.ndarray:
    """Chordal mean over axis 0 of ``q (T, ..., 4)``: ``(..., 4)``, signs aligned first."""
    q = np.asarray(q, dtype=float)
    ref = q[0]
    s = np.sign(np.sum(q * ref, axis=-1, keepdims=True))
    s[s == 0] = 1.0
    return qt.positive_w(qt.normalize(np.mean(q * s, axis=0)))


def circular_mean(angles_rad) -> float:
    a = np.asarray(angles_rad, dtype=float)
    return float(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a))))


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class NPoseResult:
    """``q_segment_sensor (N, 4)``; quality: ``motion (N,)`` rad, the largest deviation of
    each node from its mean during the pose; ``tilt_correction (N,)`` rad, how far the
    accelerometer moved the filter's inclination (large values: the filter had not
    settled)."""

    q_segment_sensor: np.ndarray
    motion: np.ndarray
    tilt_correction: np.ndarray

    def quality(self) -> dict:
        return {
            "motion_deg": np.rad2deg(self.motion).tolist(),
            "tilt_correction_deg": np.rad2deg(self.tilt_correction).tolist(),
        }


def npose_mounting(
    q_world_sensor,
    facing_rad,
    *,
    acc=None,
    node_names=None,
    params: MountingParams = MountingParams(),
) -> NPoseResult:
    """Mounting ``q_segment_sensor`` of every node from a static N-pose.

    Parameters
    ----------
    q_world_sensor : (T, N, 4) array
        Filter output during the pose (each node in its own heading reference).
    facing_rad : float or (N,) array
        The actor's facing (heading of forward, ENU) in each node's reference; see
        :func:`heading_alignment`.
    acc : (T, N, 3) array, optional
        Specific force during the pose, m/s^2; if given, each node's inclination is taken
        from the mean accelerometer (gravity) instead of the filter's.

    Raises
    ------
    CalibrationRefused
        A node moved during the pose.
    """
    q = np.asarray(q_world_sensor, dtype=float)
    if q.ndim != 3 or q.shape[-1] != 4:
        raise ValueError(f"q_world_sensor must have shape (T, N, 4), got {q.shape}")
    T, N, _ = q.shape
    names = _names(node_names, N)
    facing = np.broadcast_to(np.asarray(facing_rad, dtype=float), (N,))
    qm = mean_orientation(q)
    motion = np.max(qt.angle_between(q, qm[None]), axis=0)
    for i in range(N):
        if motion[i] > params.pose_motion_max:
            raise CalibrationRefused(
                f"{names[i]} moved by {np.rad2deg(motion[i]):.1f} deg during the N-pose (limit "
                f"{np.rad2deg(params.pose_motion_max):.0f} deg): stand upright and still, arms "
                "hanging, palms on the thighs, feet parallel, and repeat",
                step="npose",
                node=names[i],
            )
    tilt_corr = np.zeros(N)
    if acc is not None:
        a = np.asarray(acc, dtype=float)
        if a.shape != (T, N, 3):
            raise ValueError(f"acc must have shape ({T}, {N}, 3), got {a.shape}")
        up_world = qt.rotate(qm, a.mean(axis=0))  # where the filter thinks gravity points
        fix = qt.from_two_vectors(up_world, np.array([0.0, 0.0, 1.0]))
        tilt_corr = qt.angle(fix)
        qm = qt.mul(fix, qm)
    q_seg_sensor = qt.positive_w(qt.mul(qt.conj(qt.from_heading(facing)), qm))
    return NPoseResult(q_seg_sensor, motion, tilt_corr)


@dataclass(frozen=True)
class FacingResult:
    """Walking direction per node: ``facing_rad (N,)`` in each node's reference.

    Quality: ``distance_m (N,)`` and ``straightness (N,)`` (0..1) of the integrated
    walk; ``axis_ratio (N,)`` the fore-aft axis's variance ratio (``facing_rad`` comes
    from that axis where it is >= ``pca_min_ratio``); ``velocity_facing_rad (N,)`` the
    velocity estimate, for comparison."""

    facing_rad: np.ndarray
    distance_m: np.ndarray
    straightness: np.ndarray
    axis_ratio: np.ndarray
    velocity_facing_rad: np.ndarray

    def quality(self) -> dict:
        d = _wrap(self.facing_rad - self.velocity_facing_rad)
        return {
            "walk_distance_m": self.distance_m.tolist(),
            "walk_straightness": self.straightness.tolist(),
            "walk_axis_ratio": self.axis_ratio.tolist(),
            "walk_axis_vs_velocity_deg": np.rad2deg(d).tolist(),
        }


def facing_from_walk(
    q_world_sensor,
    acc,
    *,
    rate_hz: float,
    end_at_rest: bool = True,
    node_names=None,
    check=None,
    params: MountingParams = MountingParams(),
) -> FacingResult:
    """Walking direction of every node from a few steps forward, starting from standing.

    Parameters
    ----------
    q_world_sensor : (T, N, 4) array
        Filter output during the walk.
    acc : (T, N, 3) array
        Specific force, m/s^2, sensor frame.
    end_at_rest : bool
        The walk also ends standing (recommended): enables the end-point correction.
        Otherwise only the first ``params.walk_open_end_s`` are integrated (distance and
        straightness refer to that part).
    check : sequence of int, optional
        Nodes whose walk must pass the distance and straightness tests (default: all).

    Raises
    ------
    CalibrationRefused
        The walk was too short or not straight.
    """
    q = np.asarray(q_world_sensor, dtype=float)
    a = np.asarray(acc, dtype=float)
    if q.ndim != 3 or q.shape[-1] != 4 or a.shape != q.shape[:2] + (3,):
        raise ValueError(f"q_world_sensor (T, N, 4) and acc (T, N, 3) expected, got {q.shape}, {a.shape}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    T, N, _ = q.shape
    names = _names(node_names, N)
    dt = 1.0 / rate_hz
    lin = qt.rotate(q, a) - np.array([0.0, 0.0, GRAVITY])
    Tv = T if end_at_rest else min(T, max(2, int(round(params.walk_open_end_s * rate_hz))))
    v = np.cumsum(lin[:Tv], axis=0) * dt
    if end_at_rest:
        ramp = np.linspace(0.0, 1.0, Tv)[:, None, None]
        v = v - ramp * v[-1:]  # zero velocity at both ends
    vh = v[..., :2]
    mean_v = vh.mean(axis=0)
    speed = np.linalg.norm(vh, axis=-1).mean(axis=0)
    distance = np.linalg.norm(mean_v, axis=-1) * Tv * dt
    straight = np.linalg.norm(mean_v, axis=-1) / np.maximum(speed, 1e-9)
    f_vel = np.arctan2(mean_v[:, 1], mean_v[:, 0])
    axis, ratio = _fore_aft_axis(lin[..., :2], rate_hz, params.walk_lowpass_hz)
    f_axis = np.arctan2(axis[:, 1], axis[:, 0])
    f_axis = np.where(np.cos(f_axis - f_vel) < 0, _wrap(f_axis + np.pi), f_axis)
    facing = np.where(ratio >= params.pca_min_ratio, f_axis, f_vel)
    for i in range(N) if check is None else check:
        if distance[i] < params.walk_min_distance:
            raise CalibrationRefused(
                f"the walk moved {names[i]} only {distance[i]:.2f} m (need "
                f"{params.walk_min_distance:.1f} m): stand still, walk at least four steps "
                "straight forward, stand still again, and repeat",
                step="facing",
                node=names[i],
            )
        if straight[i] < params.walk_min_straightness:
            raise CalibrationRefused(
                f"the walk of {names[i]} was not straight (straightness {straight[i]:.2f}, need "
                f"{params.walk_min_straightness:.2f}): walk straight forward without turning, "
                "and repeat",
                step="facing",
                node=names[i],
            )
    return FacingResult(facing, distance, straight, ratio, f_vel)


def _fore_aft_axis(a_h: np.ndarray, rate_hz: float, cutoff_hz: float):
    """Principal axis ``(N, 2)`` of low-passed horizontal accelerations ``(T, N, 2)``, and
    the ratio of its variance to the other axis's."""
    T = a_h.shape[0]
    if 0 < cutoff_hz < 0.5 * rate_hz and T > 15:
        b, a = butter(2, cutoff_hz / (0.5 * rate_hz))
        a_h = filtfilt(b, a, a_h, axis=0)
    x = a_h - a_h.mean(axis=0)
    C = np.einsum("tni,tnj->nij", x, x) / T
    w, V = np.linalg.eigh(C)
    return V[..., -1], w[:, 1] / np.maximum(w[:, 0], 1e-12)


def facing_from_tpose(
    q_world_sensor_npose,
    q_world_sensor_tpose,
    sides,
    *,
    node_names=None,
    params: MountingParams = MountingParams(),
) -> np.ndarray:
    """Facing (rad, in each node's reference) of arm nodes from an N-pose and a T-pose.

    Raising the arms sideways turns every arm segment by about 90 deg about the facing
    axis (left arm: +x, right arm: -x, see ``docs/joint_angles.md``), so the rotation axis
    between the two poses, seen in the node's reference, is the facing direction.

    Parameters
    ----------
    q_world_sensor_npose, q_world_sensor_tpose : (N, 4) arrays
        Mean orientation of each arm node in the two poses (:func:`mean_orientation`).
    sides : sequence of "l" / "r"
        The side of each node.
    """
    qn = np.asarray(q_world_sensor_npose, dtype=float)
    qtp = np.asarray(q_world_sensor_tpose, dtype=float)
    if qn.ndim != 2 or qn.shape[-1] != 4 or qtp.shape != qn.shape:
        raise ValueError(f"two (N, 4) arrays expected, got {qn.shape}, {qtp.shape}")
    N = qn.shape[0]
    names = _names(node_names, N)
    sides = list(sides)
    if len(sides) != N or set(sides) - {"l", "r"}:
        raise ValueError(f"sides must be {N} entries of 'l' or 'r'")
    rv = qt.to_rotvec(qt.mul(qtp, qt.conj(qn)))  # world-frame rotation N -> T
    ang = np.linalg.norm(rv, axis=-1)
    axis = rv / np.maximum(ang[:, None], 1e-12)
    out = np.empty(N)
    for i in range(N):
        tilt = np.arcsin(np.clip(abs(axis[i, 2]), 0, 1))
        if ang[i] < params.tpose_min_angle or tilt > params.tpose_max_axis_tilt:
            raise CalibrationRefused(
                f"{names[i]} turned {np.rad2deg(ang[i]):.0f} deg about an axis "
                f"{np.rad2deg(tilt):.0f} deg from horizontal between N- and T-pose (need at least "
                f"{np.rad2deg(params.tpose_min_angle):.0f} deg about a horizontal axis): raise "
                "both arms straight out sideways, palms down, and hold still",
                step="tpose",
                node=names[i],
            )
        f = axis[i] if sides[i] == "l" else -axis[i]
        out[i] = np.arctan2(f[1], f[0])
    return out


def heading_alignment(facing_rad, *, mode: str, reference: int | None = 0, use=None):
    """Per-node facing for :func:`npose_mounting` and ``q_world_ref`` for the result.

    Parameters
    ----------
    facing_rad : (N,) array
        Facing estimate of each node in its own reference (NaN where unknown).
    mode : "shared" or "per_node"
        ``"shared"``: the nodes share one heading reference (9D); the common facing is
        the circular mean of ``facing_rad[use]`` (default: ``[reference]``) and
        ``q_world_ref`` is the identity. ``"per_node"``: every node keeps its own facing
        and ``q_world_ref[i] = Rz(facing[reference] - facing[i])``.

    Returns
    -------
    facing_used : (N,) array
    q_world_ref : (N, 4) array
    spread_rad : float
        ``"shared"``: RMS deviation of the finite per-node facings from the common one
        (a quality figure: large means the nodes disagree on north); ``"per_node"``: 0.
    """
    f = np.asarray(facing_rad, dtype=float)
    if f.ndim != 1:
        raise ValueError(f"facing_rad must have shape (N,), got {f.shape}")
    N = f.size
    if mode == "shared":
        idx = [reference] if use is None else list(use)
        vals = f[idx]
        if not np.all(np.isfinite(vals)):
            raise ValueError("the facing of the nodes used for the shared heading is unknown")
        common = circular_mean(vals)
        fin = np.isfinite(f)
        spread = float(np.sqrt(np.mean(_wrap(f[fin] - common) ** 2))) if fin.any() else 0.0
        return np.full(N, common), np.tile(qt.IDENTITY, (N, 1)), spread
    if mode == "per_node":
        if not np.all(np.isfinite(f)):
            missing = np.flatnonzero(~np.isfinite(f)).tolist()
            raise ValueError(f"per-node heading needs a facing for every node; missing {missing}")
        if reference is None:
            ref = 0.0
        else:
            ref = f[reference]
        return f.copy(), qt.from_heading(ref - f), 0.0
    raise ValueError(f"mode must be 'shared' or 'per_node', got {mode!r}")


@dataclass(frozen=True)
class HingeResult:
    """Facing of a hinge joint's child node that makes the joint turn about its hinge.

    ``facing_rad``: the corrected facing (child node's reference); ``correction_rad``: the
    change from the facing it started from; ``off_axis``: RMS of the relative angular rate
    off the hinge axis over its RMS on it, after (``off_axis``) and before
    (``off_axis_before``) the correction (quality: small is a clean hinge).
    """

    facing_rad: float
    correction_rad: float
    off_axis: float
    off_axis_before: float


def _child_segment(q_world_sensor, q_npose_mean, facing, facing_ref):
    """``q_world_segment`` of a per-node-calibrated child for a trial facing (see module doc)."""
    return qt.mul(
        qt.mul(qt.from_heading(facing_ref - facing), q_world_sensor),
        qt.mul(qt.conj(q_npose_mean), qt.from_heading(facing)),
    )


def hinge_facing(
    q_world_parent,
    q_world_sensor_child,
    q_npose_child,
    facing_child: float,
    facing_ref: float,
    *,
    rate_hz: float,
    axis=(0.0, 1.0, 0.0),
    search_rad: float = np.deg2rad(60.0),
) -> HingeResult:
    """Refine the facing of a node below a hinge joint (knee, elbow) from motion.

    A hinge turns only about its axis (y, flexion, for the knee and the elbow), so the
    child's rotation relative to the parent, seen in the child's frame, has no angular
    rate off that axis. A wrong facing of the child node tilts that rate out of the axis;
    this searches the facing (a grid of 2 deg over ``+-search_rad``, then a local refine)
    that minimises the off-axis rate. A facing turned by 180 deg is a hinge too (about
    -y), so the search stays within ``search_rad`` (default 60 deg) of the given facing,
    which must come from the walk or the T-pose. Per-node heading mode (6D) only: the facing enters
    both the mounting and the heading reference of the node, as in
    :func:`heading_alignment`.

    Parameters
    ----------
    q_world_parent : (T, 4) array
        The parent segment's calibrated orientation over a motion with the joint moving
        (walking, arm swings).
    q_world_sensor_child : (T, 4) array
        The child node's filter output over the same samples.
    q_npose_child : (4,) array
        The child node's mean orientation in the N-pose (:func:`mean_orientation`).
    facing_child, facing_ref : float
        The child's current facing and the reference node's facing, rad.
    """
    qp = np.asarray(q_world_parent, dtype=float)
    qs = np.asarray(q_world_sensor_child, dtype=float)
    if qp.ndim != 2 or qp.shape[-1] != 4 or qs.shape != qp.shape:
        raise ValueError(f"two (T, 4) arrays expected, got {qp.shape}, {qs.shape}")
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    step = max(1, int(round(rate_hz / 50.0)))  # 50 Hz is plenty for the rate directions
    qp, qs = qp[::step], qs[::step]
    qpc_conj_parent = qt.conj(qp)

    def off_axis(f):
        qc = _child_segment(qs, q_npose_child, f, facing_ref)
        rel = qt.mul(qpc_conj_parent, qc)
        w = qt.to_rotvec(qt.mul(qt.conj(rel[:-1]), rel[1:]))  # child frame
        on = w @ a
        off = w - on[:, None] * a
        return float(np.sqrt(np.mean(np.sum(off**2, axis=1)) / max(np.mean(on**2), 1e-18)))

    grid = facing_child + np.arange(-search_rad, search_rad + 1e-9, np.deg2rad(2.0))
    costs = np.array([off_axis(f) for f in grid])
    best = grid[int(np.argmin(costs))]
    lo, hi = best - np.deg2rad(2.0), best + np.deg2rad(2.0)
    for _ in range(20):  # golden-section refine
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if off_axis(m1) < off_axis(m2):
            hi = m2
        else:
            lo = m1
    f = 0.5 * (lo + hi)
    return HingeResult(float(_wrap(f)), float(_wrap(f - facing_child)), off_axis(f), off_axis(facing_child))
