"""The whole calibration of a suit from one recording with marked phases.

The wizard (or ``imucap evaluate``, or an offline script) records the phases and passes
their sample ranges here:

- ``still``: everything still (>= 2 s; may be the N-pose itself): gyro bias;
- ``mag``: a slow tumble of each node (optional, 9D suits): hard and soft iron;
- ``npose``: the N-pose (>= 1 s): inclination of every sensor on its segment;
- ``walk``: standing, a few steps straight forward (and standing again, if
  ``walk_ends_at_rest``): the facing direction of every node;
- ``tpose``: optional, arms out sideways: the facing of the arm nodes (used instead of
  the walk for them).

Without magnetometers, the walk also refines the facing of the nodes below the knees and
elbows: those joints are nearly hinges, so the child's facing is the one that makes the
joint turn about its flexion axis.

Without magnetometer data every node keeps its own heading reference (``per_node``);
with it all nodes share north (``shared``) and the facing comes from the pelvis walk
(or ``facing_rad`` if given, then no walk is needed). Nodes that bring their own orientation
(trackers that fuse on board, next to nodes imucap fuses in a mixed actor) have no shared north:
then every node keeps its own heading reference too.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from fusion.calibration.gyro_bias import GyroBiasParams, estimate_gyro_bias
from fusion.calibration.magnetometer import MagParams, fit_magnetometer
from fusion.calibration.mounting import (
    MountingParams,
    facing_from_tpose,
    facing_from_walk,
    heading_alignment,
    hinge_facing,
    mean_orientation,
    npose_mounting,
)
from fusion.calibration.result import CalibrationRefused, CalibrationResult

__all__ = ["ARM_SEGMENTS", "HINGES", "calibrate_recording"]

#: (parent, child) joints that are hinges enough to refine the child's facing (knee, elbow)
HINGES = (
    ("thigh_l", "shank_l"),
    ("thigh_r", "shank_r"),
    ("upper_arm_l", "forearm_l"),
    ("upper_arm_r", "forearm_r"),
)

#: segments whose facing a T-pose gives (they turn about the forward axis)
ARM_SEGMENTS = {f"{s}_{side}": side for s in ("upper_arm", "forearm", "hand") for side in ("l", "r")}


def _check3(name, x, T=None, N=None):
    x = np.asarray(x, dtype=float)
    if x.ndim != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (T, N, 3), got {x.shape}")
    if T is not None and x.shape[:2] != (T, N):
        raise ValueError(f"{name} must have shape ({T}, {N}, 3), got {x.shape}")
    return x


def calibrate_recording(
    gyr,
    acc,
    mag=None,
    *,
    rate_hz: float,
    segments,
    npose: slice,
    still: slice | None = None,
    walk: slice | None = None,
    walk_ends_at_rest: bool = True,
    tpose: slice | None = None,
    mag_windows: Mapping[int, slice] | slice | None = None,
    mag_kept=None,
    facing_rad: float | None = None,
    reference: str = "pelvis",
    hinges=HINGES,
    q_world_sensor=None,
    method: str = "imucap",
    bias_params: GyroBiasParams = GyroBiasParams(),
    mag_params: MagParams = MagParams(),
    mounting_params: MountingParams = MountingParams(),
) -> tuple[CalibrationResult, np.ndarray]:
    """Calibrate every node; returns the result and the corrected ``q_world_sensor``.

    Parameters
    ----------
    gyr, acc : (T, N, 3) arrays
        rad/s and m/s^2, sensor frames, the whole recording.
    mag : (T, N, 3) array, optional
        uT. Enables the shared (9D) heading.
    segments : sequence of str
        The segment of each node (also used as node names).
    npose, still, walk, tpose : slice
        Sample ranges of the phases (``still`` defaults to ``npose``).
    mag_windows : slice or {node index: slice}, optional
        Where each node was tumbled for the magnetometer fit; None (default) skips the
        fit (hard iron zero, soft iron identity, or ``mag_kept``), e.g. for a suit calibrated before.
    mag_kept : (hard_iron (N, 3) uT, soft_iron (N, 3, 3)), optional
        Without ``mag_windows``: a magnetometer calibration kept from before (the quick
        wizard keeps the one in force); the signals are corrected with it and the result holds it.
    facing_rad : float, optional
        The actor's facing (heading of forward, ENU) if known (shared mode only).
    reference : str
        The node whose heading defines the world in per-node mode, and whose walk gives
        the facing in shared mode.
    hinges : sequence of (parent, child)
        Per-node mode with a walk: refine the child's facing so that the joint turns
        about its hinge axis during the walk (:func:`fusion.calibration.mounting.hinge_facing`).
    q_world_sensor : (T, N, 4) array, optional
        Orientations already estimated from the corrected signals, or brought by the nodes
        (trackers that fuse on board); a node whose column is NaN throughout is estimated here
        (``fusion.estimate_orientation(method=method)``, as every node is without this). With
        such a mixed set the heading is per node (mode ``per_node``, from the walk or the
        T-pose): the trackers' worlds share no magnetic north with imucap's.

    Raises
    ------
    CalibrationRefused
        From any step, or if the phases given cannot determine the heading.
    """
    gyr = _check3("gyr", gyr)
    T, N, _ = gyr.shape
    acc = _check3("acc", acc, T, N)
    if mag is not None:
        mag = _check3("mag", mag, T, N)
    segments = tuple(segments)
    if len(segments) != N:
        raise ValueError(f"{len(segments)} segments for {N} nodes")
    if reference not in segments:
        raise ValueError(f"reference node {reference!r} is not among the segments")
    ref = segments.index(reference)
    quality: dict = {}

    # 1. gyro bias
    st = npose if still is None else still
    bias = estimate_gyro_bias(gyr[st], acc[st], rate_hz=rate_hz, node_names=segments, params=bias_params)
    quality["gyro_bias"] = bias.quality()

    # 2. magnetometer
    hard = np.zeros((N, 3))
    soft = np.tile(np.eye(3), (N, 1, 1))
    if mag is not None and mag_windows is not None:
        cov, res = [], []
        for i in range(N):
            if isinstance(mag_windows, Mapping):
                if i not in mag_windows:
                    continue
                w = mag_windows[i]
            else:
                w = mag_windows
            cal = fit_magnetometer(mag[w, i], node_name=segments[i], params=mag_params)
            hard[i], soft[i] = cal.hard_iron, cal.soft_iron
            cov.append(round(cal.coverage, 3))
            res.append(round(cal.residual, 4))
        quality["magnetometer"] = {"coverage": cov, "residual": res}
    elif mag_kept is not None:
        hard = np.array(mag_kept[0], dtype=float).reshape(N, 3)
        soft = np.array(mag_kept[1], dtype=float).reshape(N, 3, 3)
        quality["magnetometer"] = {"kept": True}

    result = CalibrationResult.identity(segments).replace(
        gyro_bias=bias.bias, mag_hard_iron=hard, mag_soft_iron=soft
    )
    g_c, _, m_c = result.correct_imu(gyr, None, mag)

    # 3. orientations
    own = np.zeros(N, bool)  # the nodes that bring their own orientation
    if q_world_sensor is None:
        from fusion.orientation import estimate_orientation

        q = estimate_orientation(g_c, acc, m_c, rate_hz=rate_hz, method=method)
    else:
        q = np.array(q_world_sensor, dtype=float)
        if q.shape != (T, N, 4):
            raise ValueError(f"q_world_sensor must have shape ({T}, {N}, 4), got {q.shape}")
        fuse = np.isnan(q).all(axis=(0, 2))  # the nodes imucap fuses here
        own = ~fuse
        if fuse.any():
            from fusion.orientation import estimate_orientation

            m_f = None if m_c is None else m_c[:, fuse]
            q[:, fuse] = estimate_orientation(g_c[:, fuse], acc[:, fuse], m_f, rate_hz=rate_hz, method=method)
        if not np.isfinite(q).all():
            raise ValueError("q_world_sensor has non-finite values in a node that brings its own")

    # 4. facing of every node, 5. heading alignment
    mode = "shared" if mag is not None and not own.any() else "per_node"
    facing = np.full(N, np.nan)
    if walk is not None:
        fr = facing_from_walk(
            q[walk], acc[walk], rate_hz=rate_hz, end_at_rest=walk_ends_at_rest,
            node_names=segments, check=[ref] if mode == "shared" else None, params=mounting_params,
        )  # fmt: skip
        facing = fr.facing_rad.copy()
        quality["facing"] = fr.quality()
    if tpose is not None:
        arms = [i for i, s in enumerate(segments) if s in ARM_SEGMENTS]
        if arms:
            qn = mean_orientation(q[npose][:, arms])
            qtp = mean_orientation(q[tpose][:, arms])
            facing[arms] = facing_from_tpose(
                qn, qtp, [ARM_SEGMENTS[segments[i]] for i in arms],
                node_names=[segments[i] for i in arms], params=mounting_params,
            )  # fmt: skip
    if mode == "shared" and facing_rad is not None:
        facing[ref] = float(facing_rad)
    if mode == "shared" and not np.isfinite(facing[ref]):
        raise CalibrationRefused(
            "the facing direction is unknown: after the N-pose, walk a few steps straight "
            "forward (or enter the direction the actor faces)",
            step="facing",
        )
    if mode == "per_node" and not np.all(np.isfinite(facing)):
        missing = [segments[i] for i in np.flatnonzero(~np.isfinite(facing))]
        raise CalibrationRefused(
            "without magnetometers every node needs its own heading: after the N-pose, walk a "
            f"few steps straight forward (no heading yet for {', '.join(missing)})",
            step="facing",
        )
    used, q_ref, spread = heading_alignment(facing, mode=mode, reference=ref)
    # facing_deg: the actor's forward in the common world (what the quick resets turn to)
    quality["heading"] = {
        "mode": mode,
        "spread_deg": float(np.rad2deg(spread)),
        "facing_deg": float(np.rad2deg(used[ref])),
    }

    # 6. N-pose mounting
    npr = npose_mounting(q[npose], used, acc=acc[npose], node_names=segments, params=mounting_params)
    quality["npose"] = npr.quality()
    result = result.replace(q_segment_sensor=npr.q_segment_sensor, q_world_ref=q_ref, quality=quality)

    # 7. hinge refinement of the children's facing (per-node mode, from the walk)
    todo = [(segments.index(p), segments.index(c)) for p, c in hinges if p in segments and c in segments]
    if mode == "per_node" and walk is not None and todo:
        q_seg = result.segment_orientations(q[walk])
        q_np_mean = mean_orientation(q[npose])
        hq = {}
        for ip, ic in todo:
            h = hinge_facing(q_seg[:, ip], q[walk][:, ic], q_np_mean[ic], float(used[ic]), float(used[ref]),
                             rate_hz=rate_hz)  # fmt: skip
            used[ic] = h.facing_rad
            hq[segments[ic]] = {"correction_deg": round(float(np.rad2deg(h.correction_rad)), 2),
                                "off_axis_before": round(h.off_axis_before, 3), "off_axis": round(h.off_axis, 3)}  # fmt: skip
        _, q_ref, _ = heading_alignment(used, mode=mode, reference=ref)
        npr = npose_mounting(q[npose], used, acc=acc[npose], node_names=segments, params=mounting_params)
        result = result.replace(
            q_segment_sensor=npr.q_segment_sensor, q_world_ref=q_ref, quality={"hinges": hq}
        )
    return result, q
