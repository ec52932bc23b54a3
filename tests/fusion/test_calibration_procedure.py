import numpy as np
import pytest

from fusion.calibration.procedure import calibrate_recording
from fusion.calibration.result import CalibrationRefused, CalibrationResult
from fusion.math import quaternion as qt
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.fusion.test_mounting_calibration import RATE, Suit


def _recording(seed):
    suit = Suit(seed)
    q_np, acc_np = suit.npose(T=300)
    q_w, acc_w = suit.walk()
    q = np.concatenate([q_np, q_w])
    acc = np.concatenate([acc_np, acc_w])
    rng = np.random.default_rng(seed)
    bias = rng.normal(0, 0.02, (len(BODY_SEGMENTS), 3))
    gyr = bias + rng.normal(0, 0.002, acc.shape)  # the orientations are given, gyro only for the bias
    return suit, q, acc, gyr, bias


def test_whole_procedure_without_magnetometer():
    suit, q, acc, gyr, bias = _recording(0)
    res, _ = calibrate_recording(
        gyr, acc, rate_hz=RATE, segments=BODY_SEGMENTS, npose=slice(0, 300), walk=slice(300, None),
        q_world_sensor=q,
    )  # fmt: skip
    assert np.abs(res.gyro_bias - bias).max() < 1e-3
    err = np.rad2deg(qt.angle_between(res.q_segment_sensor, suit.q_seg_sensor))
    assert err.max() < 2.0
    assert res.quality["heading"]["mode"] == "per_node"
    # applying it to the N-pose gives all segments facing the same way, upright
    q_seg = res.segment_orientations(q[:300])
    up = qt.rotate(q_seg, np.array([0, 0, 1.0]))
    assert np.rad2deg(np.arccos(np.clip(up[..., 2], -1, 1))).max() < 3.0
    h = qt.heading(q_seg)
    assert np.rad2deg(np.abs((h - h[:, :1] + np.pi) % (2 * np.pi) - np.pi)).max() < 3.0
    # the facing it says it used is where the figure faces (the quick resets turn to it)
    f = np.deg2rad(res.quality["heading"]["facing_deg"])
    assert np.rad2deg(np.abs((h - f + np.pi) % (2 * np.pi) - np.pi)).max() < 3.0
    # and it survives a trip through JSON
    res2 = CalibrationResult.from_dict(res.to_dict())
    np.testing.assert_allclose(res2.segment_orientations(q[:10]), q_seg[:10])


def test_without_a_walk_the_heading_is_refused():
    _, q, acc, gyr, _ = _recording(1)
    with pytest.raises(CalibrationRefused, match="walk a few steps"):
        calibrate_recording(
            gyr, acc, rate_hz=RATE, segments=BODY_SEGMENTS, npose=slice(0, 300), q_world_sensor=q
        )
