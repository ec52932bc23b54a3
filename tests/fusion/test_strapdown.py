import numpy as np
import pytest

from fusion.displacement import strapdown as sd
from fusion.math import quaternion as quat
from fusion.sensor import GRAVITY


def test_constant_acceleration_is_exact():
    """Level sensor, 1 m/s^2 east after the start window: p = a t^2 / 2 exactly (eq. 7)."""
    T, dt = 300, 0.01
    acc = np.tile([0.0, 0.0, GRAVITY], (T, 1))
    acc[50:, 0] = 1.0
    p = sd.StrapdownParams(start=sd.StillStartParams(init_duration=0.2))
    q, pos = sd.batch(np.zeros((T, 1, 3)), acc[:, None], np.full((T, 1), dt), p)
    t = (np.arange(T) - 49) * dt
    expected = np.where(t > 0, 0.5 * t**2, 0.0)
    np.testing.assert_allclose(pos[:, 0, 0], expected, atol=1e-9)
    np.testing.assert_allclose(pos[:, 0, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(q[:, 0], np.tile(quat.IDENTITY, (T, 1)), atol=1e-12)


def test_start_window_sets_tilt_and_gyro_bias():
    rng = np.random.default_rng(0)
    q_true = quat.from_rotvec(np.array([0.3, -0.2, 1.0]))
    f_sensor = quat.rotate(quat.conj(q_true), np.array([0.0, 0.0, GRAVITY]))
    T = 200
    bias = np.array([0.01, -0.02, 0.005])
    gyr = bias + rng.normal(0, 0.002, (T, 3))
    acc = f_sensor + rng.normal(0, 0.02, (T, 3))
    st = sd.init_state(1)
    for k in range(T):
        q, p = sd.update(st, gyr[k : k + 1], acc[k : k + 1], np.array([0.005]))
    up_est = quat.rotate(q[0], f_sensor)
    assert np.rad2deg(np.arccos(up_est[2] / np.linalg.norm(up_est))) < 0.5
    np.testing.assert_allclose(st.b_g[0], bias, atol=0.001)
    assert np.linalg.norm(p) < 0.05  # still sensor, bias removed: centimetres in 0.5 s


def test_start_window_stops_at_motion():
    s = sd.StillStart(1, sd.StillStartParams(init_duration=10.0))
    up = np.array([[0.0, 0.0, GRAVITY]])
    assert not s.push(np.zeros((1, 3)), up, np.array([0.01]))[0]
    assert s.push(np.array([[1.0, 0, 0]]), up, np.array([0.01]))[0]  # 1 rad/s: moving
    assert s.n[0] == 1


def test_attitude_from_accel_rejects_zero():
    with pytest.raises(ValueError, match="non-zero"):
        sd.attitude_from_accel(np.zeros(3))
    q = sd.attitude_from_accel(np.array([0.0, 0.0, -GRAVITY]))  # upside down
    np.testing.assert_allclose(quat.rotate(q, [0.0, 0.0, -1.0]), [0, 0, 1.0], atol=1e-12)
