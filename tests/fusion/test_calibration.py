import json

import numpy as np
import pytest

from fusion.calibration.result import CalibrationRefused, CalibrationResult
from fusion.math import quaternion as qt
from fusion.skeleton.segments import BODY_SEGMENTS


def _result(rng):
    N = len(BODY_SEGMENTS)
    soft = np.eye(3) + 0.02 * rng.normal(size=(N, 3, 3))
    soft = 0.5 * (soft + np.swapaxes(soft, 1, 2))
    return CalibrationResult(
        nodes=tuple(f"node{i}" for i in range(N)),
        segments=BODY_SEGMENTS,
        gyro_bias=rng.normal(0, 0.01, (N, 3)),
        mag_hard_iron=rng.normal(0, 10, (N, 3)),
        mag_soft_iron=soft,
        q_segment_sensor=qt.random_quat(rng, N),
        q_world_ref=qt.from_heading(rng.uniform(-3, 3, N)),
        quality={"gyro_bias": {"noise_deg_s": np.ones(N) * 0.1}, "facing_spread_deg": np.float64(1.5)},
    )


def test_round_trip_through_json():
    rng = np.random.default_rng(0)
    r = _result(rng)
    text = json.dumps(r.to_dict())
    r2 = CalibrationResult.from_dict(json.loads(text))
    assert r2.nodes == r.nodes and r2.segments == r.segments
    for f in ("gyro_bias", "mag_hard_iron", "mag_soft_iron", "q_segment_sensor", "q_world_ref"):
        np.testing.assert_allclose(getattr(r2, f), getattr(r, f))
    assert r2.quality["facing_spread_deg"] == 1.5
    with pytest.raises(ValueError, match="not an imucap calibration"):
        CalibrationResult.from_dict({"nodes": []})


def test_apply_to_a_recording():
    rng = np.random.default_rng(1)
    r = _result(rng)
    N, T = len(r.nodes), 7
    q_world_segment = qt.random_quat(rng, (T, N))
    # what each node's filter would report: its own heading reference, the sensor's mounting
    q_world_sensor = qt.mul(qt.mul(qt.conj(r.q_world_ref), q_world_segment), r.q_segment_sensor)
    got = r.segment_orientations(q_world_sensor)
    np.testing.assert_allclose(qt.angle_between(got, q_world_segment), 0.0, atol=1e-7)
    gyr = rng.normal(size=(T, N, 3))
    mag = rng.normal(size=(T, N, 3))
    g2, a2, m2 = r.correct_imu(gyr, None, mag)
    np.testing.assert_allclose(g2, gyr - r.gyro_bias)
    assert a2 is None
    np.testing.assert_allclose(m2[3, 4], r.mag_soft_iron[4] @ (mag[3, 4] - r.mag_hard_iron[4]))


def test_identity_and_replace():
    r = CalibrationResult.identity(BODY_SEGMENTS)
    q = qt.random_quat(np.random.default_rng(2), (3, len(BODY_SEGMENTS)))
    np.testing.assert_allclose(r.segment_orientations(q), q, atol=1e-12)
    r2 = r.replace(gyro_bias=np.ones((15, 3)), quality={"a": 1})
    assert r2.gyro_bias[0, 0] == 1 and r2.quality == {"a": 1}
    with pytest.raises(ValueError, match="unknown"):
        r.replace(colour="red")


def test_refusal_is_a_value_error_with_context():
    e = CalibrationRefused("hold still", step="gyro_bias", node="head")
    assert isinstance(e, ValueError) and e.step == "gyro_bias" and e.node == "head"


def test_one_node_applies_as_the_whole_result_does():
    """Session processing and the live pipeline apply a calibration node by node (and the live
    path as 4 x 4 maps): each must give exactly what the whole result gives for that node."""
    rng = np.random.default_rng(3)
    r = _result(rng)
    T, N = 50, len(r.nodes)
    gyr, mag = rng.normal(size=(T, N, 3)), rng.normal(0, 40, (T, N, 3))
    q_ws = qt.random_quat(rng, T * N).reshape(T, N, 4)
    g_all, _, m_all = r.correct_imu(gyr, None, mag)
    q_all = r.segment_orientations(q_ws)
    for k, seg in enumerate(r.segments):
        node = r.for_segment(seg)
        assert node.calibrated
        np.testing.assert_allclose(node.correct_gyr(gyr[:, k]), g_all[:, k], atol=1e-12)
        np.testing.assert_allclose(node.correct_mag(mag[:, k]), m_all[:, k], atol=1e-9)
        np.testing.assert_allclose(node.world_segment(q_ws[:, k]), q_all[:, k], atol=1e-12)
        np.testing.assert_allclose(q_ws[:, k] @ node.segment_map().T, q_all[:, k], atol=1e-12)
        np.testing.assert_allclose(
            q_ws[:, k] @ node.sensor_map().T, qt.mul(r.q_world_ref[k], q_ws[:, k]), atol=1e-12
        )
    none = r.for_segment("no_such_segment")
    assert not none.calibrated
    np.testing.assert_array_equal(none.correct_mag(mag[:, 0]), mag[:, 0])
    np.testing.assert_allclose(none.segment_map(), np.eye(4), atol=0)
