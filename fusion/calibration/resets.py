"""Quick resets of a calibration in force (as SlimeVR has them): heading, full, mounting.

A calibration maps each node's filter output to its segment (:mod:`fusion.calibration.result`)::

    q_world_segment = q_world_ref * q_world_sensor * conj(q_segment_sensor)

Over a session two things go wrong: a node's heading reference drifts (a rotation about the
vertical, on the left: ``q_world_ref`` is stale), and a strap slips (``q_segment_sensor`` is
stale). The resets correct them from a moment the actor is asked for, without the whole wizard:

- :func:`heading_reset`, the actor standing and facing forward: each node's ``q_world_ref`` is
  turned about the vertical so that its segment's forward axis points along the calibration's
  facing (:func:`calibration_facing`). Left-multiplying by a rotation about the vertical leaves
  every segment's pitch and roll as they were.
- :func:`full_reset`, the actor standing in the N-pose: the heading reset, then each node's
  mounting is re-levelled so that its segment is exactly its N-pose orientation ``Rz(facing)``
  (the mounting's tilt part re-estimated from gravity, as :func:`~fusion.calibration.mounting.npose_mounting`).
- :func:`mounting_reset`, the actor standing, then squatting or bending (a few seconds): a
  segment that rotates about one axis during the motion (thighs and shanks in a squat, the
  pelvis and the torso in a bend) turns about its lateral axis ``y``, so the principal axis of
  its rotation, seen from the sensor, is the segment's ``y`` in sensor coordinates; gravity while
  standing gives its ``z``. The two give the whole mounting (a slip about the segment's long
  axis, which standing cannot show, is recovered too), then the heading reset follows from the
  standing part. Segments that hardly rotate (feet, arms in a squat) are re-levelled as by the
  full reset. The sign of the axis is the one nearer the old mounting's ``y`` (slips under
  90 deg).

Inputs are filter outputs ``q_world_sensor (T, N, 4)`` (wxyz) in the calibration's node order;
a node whose rows are NaN (no data) keeps its calibration. Every reset returns a new
:class:`~fusion.calibration.result.CalibrationResult` with ``quality["reset"]`` saying what it did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.calibration.mounting import MountingParams, mean_orientation, npose_mounting
from fusion.calibration.result import CalibrationRefused, CalibrationResult
from fusion.math import quaternion as qt

__all__ = [
    "RESET_KINDS",
    "ResetParams",
    "calibration_facing",
    "heading_reset",
    "full_reset",
    "mounting_reset",
]

#: the resets this module offers
RESET_KINDS = ("heading", "full", "mounting")

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ResetParams:
    """Thresholds of the resets.

    Attributes
    ----------
    min_rotation_rad : float
        A node must turn at least this far during the mounting reset's motion for its axis to
        count (default 15 deg); less and it is re-levelled only.
    min_planarity : float
        Share of the rotation on its principal axis (0..1) for the axis to count (default 0.8).
    max_axis_tilt_rad : float
        The axis must be within this of horizontal while standing (default 35 deg).
    still_motion_rad : float
        A node may move this much while standing (default 8 deg), as in the N-pose.
    """

    min_rotation_rad: float = np.deg2rad(15.0)
    min_planarity: float = 0.8
    max_axis_tilt_rad: float = np.deg2rad(35.0)
    still_motion_rad: float = np.deg2rad(8.0)


def calibration_facing(cal: CalibrationResult) -> float | None:
    """The actor's facing (heading of forward, ENU, rad) the calibration was made with, if it
    says (``quality["heading"]["facing_deg"]``); None otherwise."""
    f = cal.quality.get("heading", {}).get("facing_deg") if isinstance(cal.quality, dict) else None
    return None if f is None else float(np.deg2rad(f))


def _window(cal: CalibrationResult, q_world_sensor) -> np.ndarray:
    q = np.asarray(q_world_sensor, dtype=float)
    if q.ndim == 2:
        q = q[None]
    N = len(cal.nodes)
    if q.ndim != 3 or q.shape[1:] != (N, 4) or q.shape[0] < 1:
        raise ValueError(
            f"q_world_sensor must have shape (T, {N}, 4) in the calibration's node order, got {q.shape}"
        )
    return q


def _present(q: np.ndarray) -> np.ndarray:
    """Nodes with finite data in every sample of the window."""
    return np.all(np.isfinite(q), axis=(0, 2))


def _check_facing(facing_rad) -> float:
    f = float(facing_rad)
    if not np.isfinite(f):
        raise ValueError(f"facing_rad must be finite, got {facing_rad}")
    return f


def _still(q: np.ndarray, use: np.ndarray, names, limit: float, what: str) -> np.ndarray:
    """Mean orientation ``(N, 4)`` of the window; CalibrationRefused if a used node moved."""
    qm = np.tile(qt.IDENTITY, (q.shape[1], 1))
    if use.any():
        qm[use] = mean_orientation(q[:, use])
        motion = np.max(qt.angle_between(q[:, use], qm[None, use]), axis=0)
        for j, i in enumerate(np.flatnonzero(use)):
            if motion[j] > limit:
                raise CalibrationRefused(
                    f"{names[i]} moved by {np.rad2deg(motion[j]):.1f} deg while the actor should "
                    f"stand still (limit {np.rad2deg(limit):.0f} deg): {what}, and reset again",
                    step="reset",
                    node=names[i],
                )
    return qm


def _heading_fix(cal: CalibrationResult, q_stand: np.ndarray, use: np.ndarray, facing: float):
    """``q_world_ref (N, 4)`` turned so each used node's segment heads along ``facing``, and the
    turn of each node, rad."""
    q_seg = cal.segment_orientations(q_stand[None])[0]
    turn = np.zeros(len(cal.nodes))
    turn[use] = np.angle(np.exp(1j * (facing - qt.heading(q_seg[use]))))
    q_ref = qt.positive_w(qt.mul(qt.from_heading(turn), cal.q_world_ref))
    return q_ref, turn


def _reset_quality(kind: str, cal: CalibrationResult, turn, per_node=None, facing=0.0) -> dict:
    q = {
        "kind": kind,
        "facing_deg": round(float(np.rad2deg(facing)), 3),
        "heading_change_deg": {s: round(float(np.rad2deg(t)), 3) for s, t in zip(cal.segments, turn)},
    }
    if per_node is not None:
        q["nodes"] = per_node
    # the forward it turned to is the calibration's from now on (the next reset's default)
    heading = {**cal.quality.get("heading", {}), "facing_deg": float(np.rad2deg(facing))}
    return {"reset": q, "heading": heading}


def heading_reset(
    cal: CalibrationResult,
    q_world_sensor,
    facing_rad: float,
    *,
    params: ResetParams = ResetParams(),
) -> CalibrationResult:
    """Re-zero every node's heading with the actor standing, facing ``facing_rad``.

    Parameters
    ----------
    cal : CalibrationResult
        The calibration in force.
    q_world_sensor : (T, N, 4) or (N, 4) array
        Filter output while the actor stands facing forward, in ``cal``'s node order (NaN: no
        data, the node is left alone).
    facing_rad : float
        The forward direction (heading, ENU), usually :func:`calibration_facing`.

    Raises
    ------
    CalibrationRefused
        A node moved during the window.
    """
    q = _window(cal, q_world_sensor)
    f = _check_facing(facing_rad)
    use = _present(q)
    qm = _still(q, use, cal.segments, params.still_motion_rad, "stand still facing forward")
    q_ref, turn = _heading_fix(cal, qm, use, f)
    return cal.replace(q_world_ref=q_ref, quality=_reset_quality("heading", cal, turn, facing=f))


def _level(cal: CalibrationResult, q_ref, qm, acc, use, f) -> np.ndarray:
    """Mountings ``(N, 4)`` that make each used node's segment ``Rz(f)`` in the standing pose."""
    q_ss = cal.q_segment_sensor.copy()
    if use.any():
        q_common = qt.mul(q_ref[use], qm[use])[None]  # the standing pose in the common world
        a = None if acc is None else np.nanmean(acc[:, use], axis=0)[None]
        q_ss[use] = npose_mounting(
            q_common, f, acc=a, node_names=[cal.segments[i] for i in np.flatnonzero(use)],
            params=MountingParams(pose_motion_max=np.pi),
        ).q_segment_sensor  # fmt: skip
    return q_ss


def _acc_window(cal, acc, T):
    if acc is None:
        return None
    a = np.asarray(acc, dtype=float)
    if a.ndim == 2:
        a = a[None]
    if a.shape != (T, len(cal.nodes), 3):
        raise ValueError(f"acc must have shape ({T}, {len(cal.nodes)}, 3), got {a.shape}")
    return a


def full_reset(
    cal: CalibrationResult,
    q_world_sensor,
    facing_rad: float,
    *,
    acc=None,
    params: ResetParams = ResetParams(),
) -> CalibrationResult:
    """Heading reset, then re-level every node's mounting, the actor standing in the N-pose.

    ``acc (T, N, 3)`` m/s^2 (sensor frame), optional: the inclination is then taken from the
    mean accelerometer (gravity) rather than the filter's. Otherwise as :func:`heading_reset`.
    """
    q = _window(cal, q_world_sensor)
    f = _check_facing(facing_rad)
    a = _acc_window(cal, acc, q.shape[0])
    use = _present(q)
    qm = _still(q, use, cal.segments, params.still_motion_rad, "stand still in the N-pose facing forward")
    q_ref, turn = _heading_fix(cal, qm, use, f)
    q_ss = _level(cal, q_ref, qm, a, use, f)
    return cal.replace(
        q_world_ref=q_ref, q_segment_sensor=q_ss, quality=_reset_quality("full", cal, turn, facing=f)
    )


def _rotation_axis(q0: np.ndarray, q_motion: np.ndarray):
    """Principal rotation axis (sensor frame, at ``q0``) of one node over ``q_motion (T, 4)``,
    the largest angle from ``q0`` (rad) and the share of the rotation on the axis."""
    rv = qt.to_rotvec(qt.mul(qt.conj(q0)[None], q_motion))
    rv = rv[np.all(np.isfinite(rv), axis=1)]
    if not len(rv):
        return None, 0.0, 0.0
    ang = np.linalg.norm(rv, axis=1)
    w, V = np.linalg.eigh(rv.T @ rv)
    return V[:, -1], float(ang.max()), float(w[-1] / max(w.sum(), 1e-18))


def mounting_reset(
    cal: CalibrationResult,
    q_world_sensor,
    facing_rad: float,
    *,
    stand: slice,
    acc=None,
    params: ResetParams = ResetParams(),
) -> CalibrationResult:
    """Re-estimate every node's mounting from standing (``q_world_sensor[stand]``) and then a
    squat or bend (the rest of the window); see the module docstring.

    Parameters
    ----------
    q_world_sensor : (T, N, 4) array
        Filter output over the whole capture, in ``cal``'s node order.
    facing_rad : float
        The forward direction while standing (heading, ENU).
    stand : slice
        The standing samples at the start of the capture.
    acc : (T, N, 3) array, optional
        Specific force, m/s^2, for the re-levelling of the nodes that did not turn.

    ``quality["reset"]["nodes"]`` gives, per segment, ``method`` (``"axis"``: from the motion,
    ``"level"``: re-levelled only, ``"unchanged"``: no data), the largest angle turned
    (``rotation_deg``) and the share of it on one axis (``planarity``).
    """
    q = _window(cal, q_world_sensor)
    f = _check_facing(facing_rad)
    a = _acc_window(cal, acc, q.shape[0])
    T = q.shape[0]
    idx = np.arange(T)[stand]
    if len(idx) < 1 or len(idx) >= T - 1:
        raise ValueError(
            f"stand must select the first samples of the capture and leave a motion after it (T={T})"
        )
    q_st, q_mo = q[idx], q[idx[-1] + 1 :]
    use = _present(q_st)
    qm = _still(q_st, use, cal.segments, params.still_motion_rad, "stand still before you squat")
    q_ss = cal.q_segment_sensor.copy()
    per_node, axis_nodes = {}, np.zeros(len(cal.nodes), bool)
    for i, seg in enumerate(cal.segments):
        if not use[i]:
            per_node[seg] = {"method": "unchanged", "rotation_deg": 0.0, "planarity": 0.0}
            continue
        axis, ang, planar = _rotation_axis(qm[i], q_mo[:, i])
        z_s = qt.rotate(qt.conj(qm[i]), _UP)  # up, in sensor coordinates, while standing
        info = {"rotation_deg": round(float(np.rad2deg(ang)), 2), "planarity": round(planar, 3)}
        if axis is not None and ang >= params.min_rotation_rad and planar >= params.min_planarity:
            y_s = axis - (axis @ z_s) * z_s
            if np.linalg.norm(y_s) >= np.cos(params.max_axis_tilt_rad):
                y_s /= np.linalg.norm(y_s)
                y_old = qt.rotate(qt.conj(cal.q_segment_sensor[i]), np.array([0.0, 1.0, 0.0]))
                if y_s @ y_old < 0:
                    y_s = -y_s
                q_ss[i] = qt.positive_w(qt.from_matrix(np.stack([np.cross(y_s, z_s), y_s, z_s])))
                axis_nodes[i] = True
                per_node[seg] = {"method": "axis", **info}
                continue
        per_node[seg] = {"method": "level", **info}
    moved = cal.replace(q_segment_sensor=q_ss)
    q_ref, _ = _heading_fix(moved, qm, use, f)
    level = use & ~axis_nodes
    q_ss = np.where(level[:, None], _level(moved, q_ref, qm, None if a is None else a[idx], level, f), q_ss)
    turn = np.angle(np.exp(1j * (qt.heading(q_ref) - qt.heading(cal.q_world_ref))))
    return cal.replace(
        q_world_ref=q_ref,
        q_segment_sensor=q_ss,
        quality=_reset_quality("mounting", cal, turn, per_node, facing=f),
    )
