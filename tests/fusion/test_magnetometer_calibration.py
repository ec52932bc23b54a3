import numpy as np
import pytest

from fusion.calibration.magnetometer import fit_magnetometer, sphere_coverage
from fusion.calibration.result import CalibrationRefused
from fusion.math import quaternion as qt

FIELD_WORLD = np.array([0.0, 20.0, -42.0])  # uT, ENU, northern mid latitudes


def _readings(q_world_sensor, rng, noise=0.3):
    h = qt.rotate(qt.conj(q_world_sensor), FIELD_WORLD)
    D = np.array([[1.08, 0.04, -0.02], [0.04, 0.95, 0.03], [-0.02, 0.03, 1.02]])  # soft iron
    b = np.array([12.0, -30.0, 5.0])  # hard iron, uT
    return h @ D.T + b + rng.normal(0, noise, h.shape), D, b


def _slow_tumble(T, rng):
    """Turning about all three axes at incommensurate rates (a hand-held figure of eight)."""
    t = np.linspace(0, 60, T)
    rpy = np.stack([np.pi * np.sin(0.31 * t), 1.4 * np.sin(0.53 * t + 1), 0.7 * t], -1)
    return qt.quat_from_euler_zyx(rpy + rng.normal(0, 0.01, rpy.shape))


def test_recovers_hard_and_soft_iron():
    rng = np.random.default_rng(0)
    m, D, b = _readings(_slow_tumble(3000, rng), rng)
    cal = fit_magnetometer(m)
    assert np.linalg.norm(cal.hard_iron - b) < 0.5
    assert cal.coverage > 0.75
    assert cal.residual < 0.01
    # the correction undoes the distortion up to a rotation: W D is a scaled rotation
    WD = cal.soft_iron @ D
    np.testing.assert_allclose(WD @ WD.T / np.cbrt(np.linalg.det(WD)) ** 2, np.eye(3), atol=0.01)
    assert cal.field_uT == pytest.approx(np.linalg.norm(FIELD_WORLD), rel=0.02)


def test_refuses_a_rotation_about_one_axis_only():
    rng = np.random.default_rng(1)
    yaw = np.linspace(0, 4 * np.pi, 2000)
    m, _, _ = _readings(qt.from_heading(yaw), rng)
    with pytest.raises(CalibrationRefused, match="turn the node slowly") as e:
        fit_magnetometer(m, node_name="the node")
    assert e.value.step == "magnetometer"


def test_refuses_too_few_samples():
    rng = np.random.default_rng(2)
    m, _, _ = _readings(_slow_tumble(50, rng), rng)
    with pytest.raises(CalibrationRefused, match="only 50"):
        fit_magnetometer(m)


def test_coverage_of_a_full_sphere_and_a_cap():
    rng = np.random.default_rng(3)
    d = rng.normal(size=(5000, 3))
    assert sphere_coverage(d) == 1.0
    cap = d[d[:, 2] / np.linalg.norm(d, axis=1) > 0.5]
    assert 0.2 < sphere_coverage(cap) < 0.4  # the cap is a quarter of the sphere
