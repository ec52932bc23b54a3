import numpy as np
import pytest

from backend.testing.synthetic_walk import walk_truth
from fusion.evaluation.chain import (
    evaluate,
    fit_skeleton,
    foot_sliding_cm,
    joint_angle_rmse_deg,
    root_drift_m,
    true_stance,
)
from fusion.simulation.signal_model import SensorParams, simulate_signals


@pytest.fixture(scope="module")
def truth():
    return walk_truth()


def test_the_truth_is_self_consistent(truth):
    sk = fit_skeleton(truth.segments, truth.q_world_segment, truth.p_world_joint)
    assert sk.length("thigh_l") == pytest.approx(0.245 * 1.75, rel=1e-6)
    st = true_stance(sk, truth.q_world_segment, truth.p_world_joint[:, 0], truth.rate_hz)
    # the walker's own stance flags are found back (apart from the transitions)
    assert np.mean(st[0] == truth.stance[0]) > 0.9
    slide = foot_sliding_cm(sk, truth.q_world_segment, truth.p_world_joint[:, 0], *truth.stance)
    # a quarter of a millimetre: the sample of each switch, where the body keeps its velocity
    assert slide["max"] < 0.05
    rm = joint_angle_rmse_deg(sk, truth.q_world_segment, truth.q_world_segment)
    assert max(v.max() for v in rm.values()) == 0.0
    assert root_drift_m(truth.p_world_joint[:, 0], truth.p_world_joint[:, 0] + 1.0) == pytest.approx(0.0)


def test_whole_chain_on_a_noisy_9d_suit(truth):
    rng = np.random.default_rng(3)
    sig = simulate_signals(
        truth.gyr, truth.acc, truth.mag, rate_hz=truth.rate_hz, params=SensorParams(), rng=rng
    )
    res = evaluate(truth, sig.gyr, sig.acc, sig.mag, npose=truth.npose, facing_rad=0.0)
    d = res.to_dict()
    assert set(d) >= {"joint_rmse_deg", "root_drift_m", "foot_sliding_cm", "calibration_quality"}
    rm = res.joint_rmse_deg
    assert rm["knee_l"][0] < 3.0 and rm["knee_r"][0] < 3.0, rm
    assert rm["elbow_l"][0] < 3.0 and rm["elbow_r"][0] < 3.0, rm
    assert max(v.max() for v in rm.values()) < 5.0, rm
    walked = np.linalg.norm(truth.p_world_joint[-1, 0, :2] - truth.p_world_joint[0, 0, :2])
    assert walked > 2.0
    # the orientation filter's own heading error (about 3 deg while walking here) turns the
    # track: most of this drift is that, not the skeleton
    assert res.root_drift_m < 0.15
    assert res.foot_sliding_cm["max"] < 2.0
    # beside it the truth's own sliding over the same phases: the synthetic walker's feet stand
    own = d["truth_foot_sliding_cm"]
    assert own["phases"] == res.foot_sliding_cm["phases"] and own["max"] < 0.5


def _raised_arm(abduction_deg, err_rotvec_rad):
    """Chest at rest, left upper arm abducted by ``abduction_deg (T,)``; the estimate is off by
    one constant rotation in the arm's frame. Returns (segments, q_true, q_est), (T, 2, 4)."""
    from scipy.spatial.transform import Rotation

    from fusion.math import quaternion as qt

    T = len(abduction_deg)
    r = Rotation.from_euler("YXZ", np.stack([np.zeros(T), np.deg2rad(abduction_deg), np.zeros(T)], 1))
    q_arm = qt.from_xyzw(r.as_quat())
    q_err = qt.from_rotvec(np.asarray(err_rotvec_rad, dtype=float))
    q_true = np.stack([np.tile([1.0, 0.0, 0.0, 0.0], (T, 1)), q_arm], axis=1)
    q_est = q_true.copy()
    q_est[:, 1] = qt.mul(q_arm, q_err)
    return ("chest", "upper_arm_l"), q_true, q_est


def test_a_raised_arm_is_scored_by_its_error_not_by_the_euler_lock():
    from fusion.evaluation.chain import joint_rotation_rmse_deg
    from fusion.skeleton.joint_angles import BODY_JOINTS

    # the arm raised sideways from 0 to 89.9 deg, estimated 2 deg off throughout
    err = np.deg2rad(2.0) * np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
    segs, q_true, q_est = _raised_arm(np.linspace(0.0, 89.9, 400), err)
    sh = [j for j in BODY_JOINTS if j.name == "shoulder_l"]
    rot = joint_rotation_rmse_deg(segs, q_true, q_est, sh)
    assert rot["shoulder_l"] == pytest.approx(2.0, abs=1e-6)
    rm = joint_angle_rmse_deg(segs, q_true, q_est, sh)["shoulder_l"]
    # every angle's error within what a 2-deg rotation error can give outside the lock margin
    # (2 / sin(15 deg) = 7.7 deg); scored at the lock, flexion and internal rotation read
    # tens of degrees
    assert np.all(rm < 5.0), rm
    every = joint_angle_rmse_deg(segs, q_true, q_est, sh, lock_margin_deg=0.0)["shoulder_l"]
    assert every[0] > 10.0 and every[2] > 10.0, every
    assert rm[1] == pytest.approx(every[1])  # the middle angle is scored everywhere


def test_a_joint_always_at_the_lock_has_no_first_and_third_angle_figure():
    from fusion.skeleton.joint_angles import BODY_JOINTS

    segs, q_true, q_est = _raised_arm(np.full(50, 90.0), [0.0, 0.01, 0.0])
    sh = [j for j in BODY_JOINTS if j.name == "shoulder_l"]
    rm = joint_angle_rmse_deg(segs, q_true, q_est, sh)["shoulder_l"]
    assert np.isnan(rm[0]) and np.isnan(rm[2]) and np.isfinite(rm[1])
