from pathlib import Path

import numpy as np
import pytest

from fusion.math import quaternion as quat
from fusion.orientation import gyro_integration
from fusion.sensor import GRAVITY
from fusion.simulation.bvh import parse_bvh
from fusion.simulation.motion_imu import EARTH_FIELD_UT, MagDisturbance, MotionImuParams, suit_motion
from fusion.skeleton.segments import BODY_SEGMENTS

ROOT = Path(__file__).resolve().parents[2]
CMU = parse_bvh((ROOT / "backend" / "data" / "motion" / "cmu_131_01_start_walk_stop.bvh").read_text())


def integrate(q0, gyr, dt):
    """Exact strapdown integration ``q[k] = q[k-1] exp(gyr[k] dt)`` (paper eq. 5-6), ``(T, N, 4)``."""
    dq = quat.from_rotvec(gyr * dt)
    out = np.empty(gyr.shape[:-1] + (4,))
    q = q0
    for k in range(len(gyr)):
        q = quat.normalize(quat.mul(q, dq[k]))
        out[k] = q
    return out


def _static(bvh):
    """The same skeleton holding its first pose."""
    from dataclasses import replace

    return replace(bvh, motion=np.repeat(bvh.motion[:1], 240, axis=0))


def test_at_rest_the_accelerometer_reads_gravity_and_the_gyro_zero():
    m = suit_motion(_static(CMU), MotionImuParams(), rng=np.random.default_rng(0))
    up_in_sensor = quat.rotate(quat.conj(m.q_world_sensor), np.array([0, 0, GRAVITY]))
    np.testing.assert_allclose(m.acc, up_in_sensor, atol=1e-9)
    np.testing.assert_allclose(m.gyr, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(m.mag, axis=-1), np.linalg.norm(EARTH_FIELD_UT), atol=1e-9)


@pytest.mark.parametrize("rate", [100, 200])
def test_integrating_the_gyro_follows_the_truth(rate):
    m = suit_motion(CMU, MotionImuParams(rate_hz=rate, hands=True), rng=np.random.default_rng(1))
    dt = np.full(m.gyr[1:].shape[:2], 1.0 / rate)
    err = np.zeros(m.gyr.shape[1:2])
    for n in range(m.gyr.shape[1]):  # each node starts from its true attitude
        p = gyro_integration.Params(q_init=tuple(m.q_world_sensor[0, n]))
        q = gyro_integration.batch(m.gyr[1:, n : n + 1], m.acc[1:, n : n + 1], None, dt[:, n : n + 1], p)[
            :, 0
        ]
        err[n] = np.degrees(quat.angle_between(q, m.q_world_sensor[1:, n])).max()
    q = integrate(m.q_world_sensor[0], m.gyr[1:], 1.0 / rate)  # the same, with quaternion maths only
    err = np.maximum(err, np.degrees(quat.angle_between(q, m.q_world_sensor[1:])).max(axis=0))
    assert err.max() < 1e-6


def test_specific_force_is_the_second_derivative_of_position_minus_gravity():
    m = suit_motion(CMU, MotionImuParams(), rng=np.random.default_rng(2))
    dt = 1 / m.rate_hz
    a_w = (m.p_world_sensor[2:] - 2 * m.p_world_sensor[1:-1] + m.p_world_sensor[:-2]) / dt**2
    f_w = quat.rotate(m.q_world_sensor[1:-1], m.acc[1:-1])
    np.testing.assert_allclose(f_w, a_w - np.array([0, 0, -GRAVITY]), atol=1e-6)
    # walking: the pelvis moves forward more than 2 m and the feet see real impacts
    assert np.linalg.norm(m.p_world_sensor[-1, 0] - m.p_world_sensor[0, 0]) > 2.0
    foot = m.segments.index("foot_l")
    assert np.linalg.norm(f_w[:, foot], axis=-1).max() > 2 * GRAVITY


def test_looping_is_periodic_and_shifted():
    m = suit_motion(CMU, MotionImuParams(loop=True), rng=np.random.default_rng(3))
    assert m.loop and np.linalg.norm(m.loop_shift) > 2.0 and m.loop_shift[2] == 0.0
    # the wrap-around step is as smooth as the steps inside the motion
    inside = np.abs(np.diff(m.acc, axis=0)).max(axis=(1, 2))
    wrap = np.abs(m.acc[0] - m.acc[-1]).max()
    assert wrap < np.percentile(inside, 99)
    step_wrap = quat.angle_between(m.q_world_sensor[0], m.q_world_sensor[-1]).max()
    step_inside = quat.angle_between(m.q_world_sensor[1:], m.q_world_sensor[:-1]).max()
    assert step_wrap <= step_inside


def test_mounting_and_disturbance():
    p = MotionImuParams(disturbances=(MagDisturbance("hand_r", (30.0, 0, 0), 0.1),))
    m = suit_motion(CMU, p, rng=np.random.default_rng(4))
    assert quat.angle(m.q_segment_sensor).min() > 0  # random mounting
    np.testing.assert_allclose(m.q_world_sensor, quat.mul(m.q_world_segment, m.q_segment_sensor), atol=1e-12)
    norms = np.linalg.norm(m.mag, axis=-1)
    i_hand, i_far = m.segments.index("hand_r"), m.segments.index("foot_l")
    assert np.abs(norms[:, i_hand] - 50).max() > 10  # disturbed
    assert np.abs(norms[:, i_far] - 50).max() < 1.0  # far away


def test_procedural_fingers_move_and_stay_attached():
    m = suit_motion(CMU, MotionImuParams(hands=True), rng=np.random.default_rng(5))
    assert len(m.segments) == 45
    i = m.segments.index("index3_l")
    rel = quat.mul(quat.conj(m.q_world_segment[:, m.segments.index("hand_l")]), m.q_world_segment[:, i])
    flex = np.degrees(quat.angle(rel))
    assert flex.max() - flex.min() > 30  # the finger curls
    d = np.linalg.norm(m.p_world_joint[:, i] - m.p_world_joint[:, m.segments.index("hand_l")], axis=-1)
    assert d.max() - d.min() < 0.1  # within the hand's reach


def test_bad_params():
    with pytest.raises(ValueError):
        MotionImuParams(rate_hz=0)
    with pytest.raises(ValueError, match="not in the BVH"):
        suit_motion(CMU, MotionImuParams(segments=("pelvis", "tail")), rng=np.random.default_rng(0))


@pytest.mark.parametrize("loop", [False, True])
def test_still_phase_stands_in_the_n_pose(loop):
    m = suit_motion(CMU, MotionImuParams(still_s=2.0, loop=loop), rng=np.random.default_rng(6))
    still = slice(0, 170)  # 2 s at 100 Hz, minus the zero-phase smoothing's reach
    np.testing.assert_allclose(m.gyr[25:170], 0.0, atol=1e-4)  # far below the sensor noise
    up = quat.rotate(quat.conj(m.q_world_sensor[still]), np.array([0, 0, GRAVITY]))
    np.testing.assert_allclose(m.acc[25:170], up[25:170], atol=1e-3)
    # N-pose: every segment's frame is the (heading-turned) world frame, arms hang down
    q_ref = m.q_world_segment[100, m.segments.index("pelvis")]
    rel = quat.mul(quat.conj(q_ref), m.q_world_segment[100])
    assert np.degrees(quat.angle(rel)).max() < 1e-6
    arm = (
        m.p_world_joint[100, m.segments.index("hand_l")]
        - m.p_world_joint[100, m.segments.index("upper_arm_l")]
    )
    assert arm[2] < -0.4 and abs(arm[0]) < 0.05
    # then it walks
    assert np.linalg.norm(m.p_world_sensor[-1, 0] - m.p_world_sensor[0, 0]) > 2.0
    if loop:
        wrap = np.abs(m.acc[0] - m.acc[-1]).max()
        assert wrap < np.percentile(np.abs(np.diff(m.acc, axis=0)).max(axis=(1, 2)), 99)


def test_fingers_rest_during_the_still_phase():
    m = suit_motion(CMU, MotionImuParams(still_s=2.0, hands=True, loop=True), rng=np.random.default_rng(7))
    fingers = [i for i, s in enumerate(m.segments) if s not in BODY_SEGMENTS]
    np.testing.assert_allclose(m.gyr[25:170][:, fingers], 0.0, atol=1e-4)
    assert np.abs(m.gyr[400:, fingers]).max() > 1.0  # and move afterwards
    wrap = np.abs(m.gyr[0] - m.gyr[-1]).max()
    assert wrap < np.percentile(np.abs(np.diff(m.gyr, axis=0)).max(axis=(1, 2)), 99)
