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
