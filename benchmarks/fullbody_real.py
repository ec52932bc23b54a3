"""Calibrate and animate the real 16-IMU full-body recording (../shared/data/fullbody/).

No magnetometer, unknown sensor mounting, no optical truth. Nothing is tuned to this
recording: the phases are found automatically (the first still period is the N-pose,
the first walk, from the still period before it, gives every node's facing), and the
standard calibration runs (gyro bias, per-node heading, N-pose mounting).

How the result is judged (no truth):

1. joint angles inside physiological ranges (``fusion.evaluation.plausibility``), over the whole
   recording and during walking;
2. no segment flips: thighs and shanks point down while standing and walking, the trunk
   and head point up;
3. every segment's forward axis agrees with the pelvis's in the second walk (after a turn,
   about 20 s after the calibration): this is where heading drift of a 6D suit shows;
4. the knee flexion pattern of walking (about 0-20 deg in stance, 55-70 deg in swing);
5. a picture: ``docs/img/fullbody_real.png``.

Run: ``python benchmarks/fullbody_real.py [path/to/full_body_example_data.mat]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.io

from fusion.calibration.phases import periods, still_mask, walking_mask
from fusion.calibration.procedure import calibrate_recording
from fusion.evaluation.plausibility import check_ranges
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.joint_angles import joint_angles
from fusion.skeleton.kinematics import forward_kinematics
from fusion.skeleton.node_map import default_node_map, segment_orientations
from fusion.skeleton.root_motion import detect_support, root_from_feet
from fusion.skeleton.root_velocity import foot_motion, pelvis_motion
from fusion.skeleton.segments import BODY_SEGMENTS

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT.parent / "shared" / "data" / "fullbody" / "full_body_example_data.mat"
if not DEFAULT.exists():
    DEFAULT = Path("/work/shared/data/fullbody/full_body_example_data.mat")

#: the recording's IMU names -> our segments (lower_back is a 16th IMU our 15-node body does not use)
NAMES = {
    "hip": "pelvis", "upper_back": "chest", "head": "head",
    "upper_arm_left": "upper_arm_l", "forearm_left": "forearm_l", "hand_left": "hand_l",
    "upper_arm_right": "upper_arm_r", "forearm_right": "forearm_r", "hand_right": "hand_r",
    "upper_leg_left": "thigh_l", "lower_leg_left": "shank_l", "foot_left": "foot_l",
    "upper_leg_right": "thigh_r", "lower_leg_right": "shank_r", "foot_right": "foot_r",
}  # fmt: skip


def load(path: Path):
    d = scipy.io.loadmat(path, simplify_cells=True)
    inv = {v: k for k, v in NAMES.items()}
    gyr = np.stack([d[inv[s]]["gyr"] for s in BODY_SEGMENTS], 1)
    acc = np.stack([d[inv[s]]["acc"] for s in BODY_SEGMENTS], 1)
    t = d["t"] - d["t"][0]
    return t, gyr, acc


def main(path: Path = DEFAULT, picture: Path = ROOT / "docs" / "img" / "fullbody_real.png") -> dict:
    t, gyr, acc = load(path)
    rate = float(np.round(1.0 / np.median(np.diff(t))))
    feet = [BODY_SEGMENTS.index("foot_l"), BODY_SEGMENTS.index("foot_r")]
    still = periods(still_mask(gyr, rate), int(2 * rate))
    walks = periods(walking_mask(gyr[:, feet], rate), int(4 * rate))
    npose = slice(*still[0])
    w0 = walks[0][0]
    lower = [
        BODY_SEGMENTS.index(s)
        for s in ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
    ]
    before = [p for p in periods(still_mask(gyr[:, lower], rate), int(0.5 * rate)) if p[1] <= w0 + rate]
    start = before[-1][1] - int(0.5 * rate) if before else w0
    walk = slice(start, walks[0][1])
    print(f"rate {rate:.0f} Hz; N-pose {npose.start / rate:.1f}-{npose.stop / rate:.1f} s; walk "
          f"{walk.start / rate:.1f}-{walk.stop / rate:.1f} s; walks found {[(a / rate, b / rate) for a, b in walks]}")  # fmt: skip

    res, q_ws = calibrate_recording(
        gyr, acc, rate_hz=rate, segments=BODY_SEGMENTS, npose=npose, walk=walk, walk_ends_at_rest=False
    )
    sk = build_body(1.75)
    q_seg = segment_orientations(default_node_map(), sk, res.segment_orientations(q_ws))
    ang = joint_angles(sk, q_seg)
    g_c = gyr - res.gyro_bias
    stance = detect_support(
        g_c[:, feet[0]],
        acc[:, feet[0]],
        g_c[:, feet[1]],
        acc[:, feet[1]],
        rate,
        acc_pelvis=acc[:, BODY_SEGMENTS.index("pelvis")],
    )
    ip = BODY_SEGMENTS.index(
        "pelvis"
    )  # the pelvis node's acceleration helps the pins (fusion.skeleton.root_velocity)
    q_world_sensor = qt.mul(res.q_world_ref, q_ws)
    pelvis = pelvis_motion(q_seg[:, sk.index("pelvis")], q_world_sensor[:, ip], g_c[:, ip], acc[:, ip])
    foot_rate, foot_accel = foot_motion(q_world_sensor[:, feet], g_c[:, feet], acc[:, feet])
    root = root_from_feet(
        sk,
        q_seg,
        stance[0],
        stance[1],
        rate_hz=rate,
        pelvis=pelvis,
        foot_rate=foot_rate,
        foot_accel=foot_accel,
    )
    pose = forward_kinematics(sk, q_seg, root)

    report: dict = {"phases_s": {"npose": [npose.start / rate, npose.stop / rate],
                                 "walk": [walk.start / rate, walk.stop / rate]}}  # fmt: skip
    rr = check_ranges(sk, q_seg)
    walking = np.zeros(len(t), bool)
    for a, b in walks:
        walking[a:b] = True
    rw = check_ranges(sk, q_seg[walking])
    report["outside_range_all"] = rr.total_outside()
    report["outside_range_walking"] = rw.total_outside()
    report["worst_joint_angles_deg"] = {k: np.round(v, 1).tolist() for k, v in rr.worst.items()}
    # flips: long segments pointing the wrong way while standing or walking
    upright = still_mask(gyr, rate) | walking
    zw = qt.rotate(q_seg, np.array([0.0, 0.0, 1.0]))[..., 2]
    flips = {}
    for s in ("pelvis", "chest", "head", "thigh_l", "thigh_r", "shank_l", "shank_r"):
        flips[s] = float(np.mean(zw[upright, sk.index(s)] < 0.0))
    report["segment_upside_down_share"] = flips
    # heading agreement per walking bout (bouts split at turns of the pelvis)
    report["heading_vs_pelvis_deg"] = {}
    for a, b in _bouts(q_seg[:, sk.index("pelvis")], walks, rate):
        h = qt.heading(q_seg[a:b])
        d = h - h[:, :1]
        m = np.rad2deg(np.arctan2(np.sin(d).mean(0), np.cos(d).mean(0)))
        report["heading_vs_pelvis_deg"][f"{a / rate:.0f}-{b / rate:.0f} s"] = {
            s: round(float(m[i]), 1) for i, s in enumerate(sk.segments)
        }
    kf = np.rad2deg(ang["knee_l"][walking, 0])
    report["knee_l_flexion_walking_deg_p5_p95"] = [round(float(np.percentile(kf, 5)), 1),
                                                   round(float(np.percentile(kf, 95)), 1)]  # fmt: skip
    report["calibration_quality"] = res.quality
    _picture(picture, t, sk, pose, ang, walks, rate)
    return report


def _bouts(q_pelvis, walks, rate, turn_deg=60.0):
    """Split walking periods where the pelvis heading (1 s mean) turns by more than ``turn_deg``."""
    out = []
    h = np.unwrap(qt.heading(q_pelvis))
    n = int(rate)
    for a, b in walks:
        k = a
        while k + 2 * n <= b:
            # walk forward in 1 s blocks while the heading stays within turn_deg/2 of the bout start
            h0 = h[k : k + n].mean()
            e = k + n
            while e + n <= b and abs(h[e : e + n].mean() - h0) < np.deg2rad(turn_deg / 2):
                e += n
            if e - k >= 4 * n:
                out.append((k, e))
            k = e + n
    return out


def _picture(path: Path, t, sk, pose, ang, walks, rate) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(14, 8))
    times = [2.0, 20.0, walks[0][0] / rate + 6.0, walks[0][0] / rate + 6.4,
             walks[0][0] / rate + 6.8, (walks[1][0] / rate + 5.0) if len(walks) > 1 else t[-1] - 1]  # fmt: skip
    for k, tt in enumerate(times):
        i = int(np.clip(round(tt * rate), 0, len(t) - 1))
        ax = fig.add_subplot(2, len(times), k + 1, projection="3d")
        J, E = pose.joints[i], pose.ends[i]
        c = J[sk.index("pelvis")]
        for s in range(len(sk.segments)):
            col = "C0" if sk.segments[s].endswith("_l") else ("C3" if sk.segments[s].endswith("_r") else "k")
            ax.plot(*np.stack([J[s], E[s]]).T, color=col, lw=2)
            p = sk.parent_index[s]
            if p >= 0:
                ax.plot(*np.stack([J[p], J[s]]).T, color="0.6", lw=1)
        ax.set_xlim(c[0] - 1, c[0] + 1)
        ax.set_ylim(c[1] - 1, c[1] + 1)
        ax.set_zlim(0, 2)
        ax.set_title(f"t = {t[i]:.1f} s", fontsize=9)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
    ax = fig.add_subplot(2, 1, 2)
    for name, col in (("knee_l", "C0"), ("knee_r", "C3"), ("hip_l", "C2"), ("elbow_l", "C1")):
        ax.plot(t, np.rad2deg(ang[name][:, 0]), color=col, lw=0.8, label=f"{name} flexion")
    for a, b in walks:
        ax.axvspan(a / rate, b / rate, color="0.9")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("deg")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(
        "real 16-IMU recording (qmt full_body_example_data), calibrated automatically; grey: walking"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    import json

    rep = main(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT)
    print(json.dumps({k: v for k, v in rep.items() if k != "calibration_quality"}, indent=1))
