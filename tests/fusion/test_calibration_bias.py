import numpy as np
import pytest

from fusion.calibration.gyro_bias import estimate_gyro_bias
from fusion.calibration.result import CalibrationRefused
from fusion.sensor import GRAVITY
from fusion.simulation.signal_model import SensorParams

RATE = 100.0


def _still(T, N, rng):
    sg, sa, _ = SensorParams().white_noise_std(RATE)
    bias = rng.normal(0, np.deg2rad(1.0), (N, 3))
    gyr = bias + rng.normal(0, sg, (T, N, 3))
    up = rng.normal(size=(N, 3))
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    acc = GRAVITY * up + rng.normal(0, sa, (T, N, 3))
    return gyr, acc, bias


def test_recovers_bias_while_still():
    rng = np.random.default_rng(0)
    gyr, acc, bias = _still(300, 15, rng)
    res = estimate_gyro_bias(gyr, acc, rate_hz=RATE)
    assert np.abs(res.bias - bias).max() < np.deg2rad(0.02)
    assert np.all(res.noise < np.deg2rad(0.2))
    assert set(res.quality()) == {"noise_deg_s", "spread_deg_s", "tilt_deg"}


def test_refuses_when_a_node_moved():
    rng = np.random.default_rng(1)
    gyr, acc, _ = _still(300, 15, rng)
    gyr[100:150, 4, 0] += np.deg2rad(20.0)  # node 4 turned by 10 deg
    with pytest.raises(CalibrationRefused, match="forearm_l moved") as e:
        estimate_gyro_bias(
            gyr,
            acc,
            rate_hz=RATE,
            node_names=[f"n{i}" for i in range(4)] + ["forearm_l"] + [f"m{i}" for i in range(10)],
        )
    assert e.value.node == "forearm_l" and e.value.step == "gyro_bias"
    assert "keep every node still" in str(e.value)


def test_refuses_a_slow_turn_seen_only_by_the_accelerometer():
    rng = np.random.default_rng(2)
    gyr, acc, _ = _still(300, 1, rng)
    ang = np.linspace(0, np.deg2rad(8), 300)  # a steady 2.7 deg/s tilt looks like bias to the gyro
    acc[:, 0] = GRAVITY * np.stack([np.sin(ang), 0 * ang, np.cos(ang)], -1)
    with pytest.raises(CalibrationRefused, match="moved"):
        estimate_gyro_bias(gyr[:, 0], acc[:, 0], rate_hz=RATE)


def test_refuses_too_short():
    rng = np.random.default_rng(3)
    gyr, acc, _ = _still(50, 2, rng)
    with pytest.raises(CalibrationRefused, match="at least 2 s"):
        estimate_gyro_bias(gyr, acc, rate_hz=RATE)
