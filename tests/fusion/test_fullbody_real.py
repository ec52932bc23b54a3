"""Real data: the 16-IMU full-body excerpt (tests/data/fullbody) calibrates without tuning.

No optical truth: plausibility is judged (docs/skeleton.md): joint angles inside
physiological ranges, no segment upside down, a walking knee pattern, segments facing
the way the pelvis walks.
"""

from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.phases import periods, still_mask, walking_mask
from fusion.calibration.procedure import calibrate_recording
from fusion.evaluation.plausibility import check_ranges
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.joint_angles import joint_angles
from fusion.skeleton.node_map import default_node_map, segment_orientations
from fusion.skeleton.segments import BODY_SEGMENTS

DATA = Path(__file__).resolve().parents[1] / "data" / "fullbody" / "fullbody_excerpt.npz"


@pytest.fixture(scope="module")
def run():
    d = np.load(DATA)
    gyr = d["gyr_mrad_s"] * 1e-3
    acc = d["acc_4mm_s2"] * 4e-3
    q = qt.normalize(d["q_world_sensor_e4"] * 1e-4)
    rate = float(d["rate_hz"])
    n0 = int(round((d["windows_s"][0, 1] - d["windows_s"][0, 0]) * rate))  # the first window
    # phases found automatically: the N-pose is the first still period of the first window,
    # the walk starts in the second window from its last still moment of the lower body
    still = periods(still_mask(gyr[:n0], rate), int(2 * rate))
    npose = slice(*still[0])
    feet = [BODY_SEGMENTS.index("foot_l"), BODY_SEGMENTS.index("foot_r")]
    walks = [(a + n0, b + n0) for a, b in periods(walking_mask(gyr[n0:, feet], rate), int(3 * rate))]
    lower = [
        BODY_SEGMENTS.index(s)
        for s in ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
    ]
    rest = [
        p
        for p in periods(still_mask(gyr[n0:, lower], rate), int(0.5 * rate))
        if p[1] + n0 <= walks[0][0] + rate
    ]
    walk = slice(n0 + rest[-1][1] - int(0.5 * rate), walks[0][1])
    res, q = calibrate_recording(gyr, acc, rate_hz=rate, segments=BODY_SEGMENTS, npose=npose, walk=walk,
                                 walk_ends_at_rest=False, q_world_sensor=q)  # fmt: skip
    sk = build_body(1.75)
    q_seg = segment_orientations(default_node_map(), sk, res.segment_orientations(q))
    return sk, q_seg, walks, rate, res


def test_phases_are_found(run):
    _, _, walks, rate, res = run
    assert walks and (walks[0][1] - walks[0][0]) / rate > 5.0
    assert res.quality["heading"]["mode"] == "per_node"


def test_joint_angles_are_physiological(run):
    sk, q_seg, walks, _, _ = run
    a, b = walks[0]
    rr = check_ranges(sk, q_seg[a:b])
    assert rr.total_outside() < 0.01, rr.worst
    # no segment upside down while walking
    up = qt.rotate(q_seg[a:b], np.array([0.0, 0.0, 1.0]))[..., 2]
    for s in ("pelvis", "chest", "head", "thigh_l", "thigh_r", "shank_l", "shank_r"):
        assert np.all(up[:, sk.index(s)] > 0.0), s


def test_walking_knee_pattern(run):
    sk, q_seg, walks, _, _ = run
    a, b = walks[0]
    ang = joint_angles(sk, q_seg[a:b])
    for side in "lr":
        k = np.rad2deg(ang[f"knee_{side}"][:, 0])
        assert -10 < np.percentile(k, 5) < 15  # nearly straight in stance
        assert 45 < np.percentile(k, 95) < 95  # flexed in swing


def test_legs_and_trunk_face_the_walking_direction(run):
    sk, q_seg, walks, _, _ = run
    a, b = walks[0]
    h = qt.heading(q_seg[a:b])
    d = h - h[:, :1]
    mean = np.rad2deg(np.arctan2(np.sin(d).mean(0), np.cos(d).mean(0)))
    for s in ("chest", "head", "thigh_l", "thigh_r", "shank_l", "shank_r", "foot_l", "foot_r"):
        assert abs(mean[sk.index(s)]) < 30, (s, mean[sk.index(s)])
