import dataclasses

import numpy as np
import pytest
from synthetic_gait import walk

from fusion.displacement import zero_velocity as zv
from fusion.sensor import GRAVITY


def still(T, rng, up=np.array([0.0, 0.0, -1.0])):
    """Samples of a still sensor whose ``-z`` points up... ``up`` is the up axis in the sensor frame."""
    acc = GRAVITY * up + rng.normal(0, 0.02, (T, 3))
    gyr = rng.normal(0, np.deg2rad(0.1), (T, 3))
    return gyr, acc


@pytest.mark.parametrize("params", [zv.SHOE, zv.IMUCAP_FIXED, zv.IMUCAP])
def test_still_sensor_is_stance(params):
    gyr, acc = still(400, np.random.default_rng(0))
    s = zv.detect(gyr, acc, params)
    assert s[params.min_stance - 1 :].all()


@pytest.mark.parametrize("params", [zv.SHOE, zv.IMUCAP_FIXED, zv.IMUCAP])
def test_rotating_or_shaking_sensor_is_not_stance(params):
    rng = np.random.default_rng(1)
    gyr, acc = still(400, rng)
    spin = gyr + np.array([0.0, 0.0, 2.0])  # 2 rad/s about the vertical, in place
    assert not zv.detect(spin, acc, params).any()
    # SHOE weighs the gyro most: with sigma_acc 0.01 and gamma 1e5 it admits ~3 m/s^2 of residual
    shake = acc + np.array([20.0, 0.0, 0.0]) * np.sin(np.arange(400) * 0.6)[:, None]  # 19 Hz, 2 g
    assert zv.detect(gyr, shake, params).mean() < 0.1


def test_detects_synthetic_stances():
    rng = np.random.default_rng(2)
    g = walk(8)
    gyr = g.gyr + rng.normal(0, np.deg2rad(0.2), g.gyr.shape)
    acc = g.acc + rng.normal(0, 0.05, g.acc.shape)
    s = zv.detect(gyr, acc, zv.IMUCAP)
    assert (s == g.stance).mean() > 0.95
    # flags in a swing only at its quasi-still ends, never in the middle
    mid_swing = ~g.stance & (np.convolve(~g.stance, np.ones(41), "same") == 41)
    assert not s[mid_swing].any()


def test_adaptive_threshold_follows_the_stance_floor():
    p = dataclasses.replace(zv.SHOE, adapt_ratio=4.0, adapt_window=10, threshold=1.0, threshold_max=100.0)
    stat = np.array([5000.0] * 10 + [5.0] + [5000.0] * 20)
    gamma = zv.threshold(stat, p)
    assert gamma[0] == pytest.approx(1.0)  # no contrast in the window: the fixed threshold
    assert gamma[10] == pytest.approx(20.0)  # 4 * the stance floor 5
    assert gamma[19] == pytest.approx(20.0)  # still in the window
    assert gamma[20] == pytest.approx(1.0)  # out of the window
    stat = np.array([500.0] * 10 + [1.0] + [500.0] * 20)
    assert zv.threshold(stat, p)[12] == pytest.approx(4.0)
    assert zv.threshold(stat * 1000, p)[12] == pytest.approx(100.0)  # clipped at threshold_max


@pytest.mark.parametrize("params", [zv.SHOE, zv.IMUCAP_FIXED, zv.IMUCAP])
def test_streaming_equals_batch(params, footshoe_fast):
    gyr, acc = footshoe_fast[0][:1500], footshoe_fast[1][:1500]
    two_g = np.stack([gyr, gyr[::-1]], 1)
    two_a = np.stack([acc, acc[::-1]], 1)
    batch = zv.detect(two_g, two_a, params)
    stat = zv.shoe_statistic(two_g, two_a, params)
    det = zv.ZeroVelocityDetector(2, params)
    for k in range(len(gyr)):
        assert np.array_equal(det.update(two_g[k], two_a[k]), batch[k]), k
        np.testing.assert_allclose(det.statistic, stat[k], rtol=1e-9)
    assert 0.2 < batch.mean() < 0.8


def test_bad_input():
    with pytest.raises(ValueError, match="window"):
        zv.DetectorParams(window=0)
    with pytest.raises(ValueError, match="shape"):
        zv.detect(np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="n_nodes"):
        zv.ZeroVelocityDetector(0)
