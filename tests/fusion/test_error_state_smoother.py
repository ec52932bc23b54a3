"""The offline displacement smoother (Rauch-Tung-Striebel over the error-state INS)."""

import dataclasses

import numpy as np
import pytest
import synthetic_gait
from synthetic_gait import walk

from fusion.displacement import METHODS, estimate_displacement
from fusion.displacement import error_state_ins as eskf
from fusion.displacement import error_state_ins_fast as fast
from fusion.displacement import error_state_smoother as sm
from fusion.displacement import zero_velocity as zv
from fusion.evaluation.trajectory_metrics import horizontal_errors
from fusion.math import quaternion as quat


@pytest.fixture(scope="module")
def noisy_walk():
    """12 strides with gyro and accelerometer bias, noise and scale errors (known truth)."""
    return synthetic_gait.noisy_walk(12, seed=3)


def test_the_record_is_the_filter_and_the_smoother_ends_on_it(footshoe_fast):
    gyr, acc, t = (a[:1500] for a in footshoe_fast[:3])
    dt = np.r_[np.median(np.diff(t)), np.diff(t)]
    stance = zv.detect(gyr, acc, zv.GAIT)
    q_f, p_f = fast.batch(gyr, acc, None, dt, stance, eskf.IMUCAP)
    rec = fast.batch_record(gyr, acc, None, dt, stance, eskf.IMUCAP)
    np.testing.assert_array_equal(rec.nominal[:, 0:4], q_f)
    np.testing.assert_array_equal(rec.nominal[:, 7:10], p_f)
    assert rec.running[-1] and not rec.running[0]
    # no update, no correction; every update moves the nominal state
    assert np.all(rec.correction[~stance] == 0.0)
    assert np.all(np.abs(rec.correction[stance & rec.running]).sum(axis=1) > 0)
    e = sm.smoothed_errors(rec)
    np.testing.assert_array_equal(e[-1], 0.0)
    assert np.abs(e[: len(e) // 2, 6:9]).max() > 1e-4  # but it moves the earlier samples
    q_s, p_s, s_used = sm.smooth(gyr, acc, None, dt, zv.GAIT, eskf.IMUCAP, sm.SmootherParams("forward"))
    np.testing.assert_array_equal(s_used, stance)
    np.testing.assert_allclose(p_s[-1], p_f[-1], atol=1e-12)
    np.testing.assert_allclose(quat.angle_between(q_s[-1], q_f[-1]), 0.0, atol=1e-9)


def test_without_updates_the_smoother_is_the_filter():
    """Nothing measured after the start: the smoothed error stays 0 (closed form)."""
    g = walk(2)
    T = len(g.t)
    dt = np.full(T, 0.005)
    stance = np.zeros(T, dtype=bool)
    rec = fast.batch_record(g.gyr, g.acc, None, dt, stance, eskf.IMUCAP)
    np.testing.assert_array_equal(sm.smoothed_errors(rec), 0.0)


@pytest.mark.parametrize("method", ["imucap", "paper"])
def test_smoother_is_closer_to_the_truth_than_the_filter(noisy_walk, method):
    g, s = noisy_walk
    _, p_f, _ = estimate_displacement(s.gyr, s.acc, t=g.t, method=method)
    q_s, p_s, stance = estimate_displacement(s.gyr, s.acc, t=g.t, method=method, offline=True)
    e_f = horizontal_errors(p_f, g.p)["rmse_m"]
    e_s = horizontal_errors(p_s, g.p)["rmse_m"]
    assert e_s < 0.9 * e_f
    z_f = np.sqrt(np.mean((p_f[:, 2] - g.p[:, 2]) ** 2))
    z_s = np.sqrt(np.mean((p_s[:, 2] - g.p[:, 2]) ** 2))
    assert z_s < z_f
    np.testing.assert_allclose(np.linalg.norm(q_s, axis=1), 1.0, atol=1e-9)
    assert (stance == g.stance).mean() > 0.9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_smoother_takes_back_the_drift_of_an_unaided_stretch(seed):
    """A sensor at rest, 4 s without a zero-velocity update between two stances, its
    accelerometer bias changed in between: the filter drifts by decimetres in the stretch; the
    zero velocity at its end tells the smoother the velocity error, so its drift grows steadily
    to the filter's own final error instead. (The stance hold per sample, 0.03 m: the final
    stance pins the end, which ``imucap``'s hold over a 2 s stance does more loosely.)"""
    rng = np.random.default_rng(seed)
    T = 1600
    dt = np.full(T, 0.005)
    stance = np.ones(T, dtype=bool)
    stance[400:1200] = False
    gyr = rng.normal(0.0, 1e-3, (T, 3))
    acc = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.05, (T, 3))
    acc[400:1200] += rng.normal(0.0, 0.02, 3)
    prm = dataclasses.replace(eskf.IMUCAP, hold_weight="sample", hold_position_std=0.03)
    _, p_f = fast.batch(gyr, acc, None, dt, stance, prm)
    rec = fast.batch_record(gyr, acc, None, dt, stance, prm)
    p_s = rec.nominal[:, 7:10] + sm.smoothed_errors(rec)[:, 6:9]
    stretch = slice(400, 1200)
    drift_f = np.linalg.norm(p_f[stretch], axis=1).max()
    drift_s = np.linalg.norm(p_s[stretch], axis=1).max()
    end = np.linalg.norm(p_f[-1])
    assert drift_f > 0.1
    assert drift_s < 0.3 * drift_f
    assert drift_s <= end * 1.05


def test_stance_modes(noisy_walk):
    g, s = noisy_walk
    fwd = sm.stance_flags(s.gyr, s.acc, zv.GAIT, "forward")
    np.testing.assert_array_equal(fwd, zv.detect(s.gyr, s.acc, zv.GAIT))
    lag = (zv.GAIT.window - 1) // 2
    np.testing.assert_array_equal(sm.stance_flags(s.gyr, s.acc, zv.GAIT)[:-lag], fwd[lag:])
    both = sm.stance_flags(s.gyr, s.acc, zv.GAIT, "both")
    either = sm.stance_flags(s.gyr, s.acc, zv.GAIT, "either")
    assert np.all(both <= fwd) and np.all(fwd <= either) and both.sum() < either.sum()
    back = zv.detect(s.gyr[::-1], s.acc[::-1], zv.GAIT)[::-1]
    np.testing.assert_array_equal(either, fwd | back)
    np.testing.assert_array_equal(both, fwd & back)


def test_bad_settings(noisy_walk):
    g, s = noisy_walk
    with pytest.raises(ValueError, match="stance must be one of"):
        sm.SmootherParams(stance="sideways")
    with pytest.raises(ValueError, match="Kalman filter method"):
        estimate_displacement(s.gyr, s.acc, t=g.t, method="integrate", offline=True)
    params = dataclasses.replace(METHODS["imucap"], detector=zv.SHOE)
    _, p, _ = estimate_displacement(s.gyr, s.acc, t=g.t, params=params, offline=True)
    assert np.isfinite(p).all()
