"""Quick resets on synthetic data: a known yaw drift is removed, a known strap slip recovered."""

import numpy as np
import pytest

from fusion.calibration.resets import calibration_facing, full_reset, heading_reset, mounting_reset
from fusion.calibration.result import CalibrationRefused, CalibrationResult
from fusion.math import quaternion as qt

SEGMENTS = ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r")
FACING = np.deg2rad(30.0)
#: per segment, how far it pitches (about its y axis) for a squat of depth 1
SQUAT_PITCH = {"pelvis": 0.3, "thigh_l": -1.0, "shank_l": 0.8, "foot_l": 0.0, "thigh_r": -1.0, "shank_r": 0.8}


def _ry(a):
    a = np.asarray(a, float)
    z = np.zeros_like(a)
    return np.stack([np.cos(a / 2), z, np.sin(a / 2), z], -1)


def _squat(T_stand=60, T_motion=200, depth=np.deg2rad(70)):
    """True ``q_world_segment (T, N, 4)``: standing facing FACING, then one squat and up."""
    s = np.r_[np.zeros(T_stand), np.sin(np.linspace(0, np.pi, T_motion)) * depth]
    k = np.array([SQUAT_PITCH[seg] for seg in SEGMENTS])
    return qt.mul(qt.from_heading(np.full((len(s), len(SEGMENTS)), FACING)), _ry(s[:, None] * k[None]))


def _suit(rng):
    """A calibration that is right (random mountings, per-node references) and the function
    that makes its nodes' filter outputs from true segment orientations."""
    N = len(SEGMENTS)
    q_ss = qt.random_quat(rng, N)
    q_ref = qt.from_heading(rng.uniform(-3, 3, N))
    cal = CalibrationResult.identity(SEGMENTS).replace(
        q_segment_sensor=q_ss, q_world_ref=q_ref, quality={"heading": {"facing_deg": 30.0}}
    )

    def sensors(q_seg, q_ss_true=q_ss, drift=np.zeros(N)):
        q_ws = qt.mul(qt.mul(qt.conj(q_ref), q_seg), q_ss_true)
        return qt.mul(qt.from_heading(drift), q_ws)  # a drifted heading reference

    return cal, sensors


def _err_deg(cal, q_ws, q_seg):
    return np.rad2deg(qt.angle_between(cal.segment_orientations(q_ws), q_seg))


def test_heading_reset_removes_a_known_yaw_drift():
    rng = np.random.default_rng(3)
    cal, sensors = _suit(rng)
    q_seg = _squat()
    drift = np.deg2rad(rng.uniform(10, 40, len(SEGMENTS)) * rng.choice([-1, 1], len(SEGMENTS)))
    q_ws = sensors(q_seg, drift=drift)
    assert _err_deg(cal, q_ws, q_seg).min() > 9.0  # the drift shows
    new = heading_reset(cal, q_ws[:60], calibration_facing(cal))
    err = _err_deg(new, q_ws, q_seg)  # over the standing and the squat
    assert err.max() < 0.5, err.max()
    np.testing.assert_allclose(new.q_segment_sensor, cal.q_segment_sensor)  # pitch/roll untouched
    # a forward given instead becomes the calibration's (the next reset's default)
    assert calibration_facing(heading_reset(cal, q_ws[:60], 0.5)) == pytest.approx(0.5)
    ch = new.quality["reset"]["heading_change_deg"]
    np.testing.assert_allclose([-ch[s] for s in SEGMENTS], np.rad2deg(drift), atol=0.5)


def test_heading_reset_leaves_nodes_without_data_alone_and_refuses_motion():
    rng = np.random.default_rng(4)
    cal, sensors = _suit(rng)
    q_ws = sensors(_squat(), drift=np.full(len(SEGMENTS), 0.3))
    q = q_ws[:60].copy()
    q[:, 2] = np.nan
    new = heading_reset(cal, q, FACING)
    np.testing.assert_allclose(new.q_world_ref[2], cal.q_world_ref[2])
    err = _err_deg(new, q_ws[:60], _squat()[:60])
    assert err[:, [0, 1, 3, 4, 5]].max() < 0.5 and err[:, 2].min() > 10
    with pytest.raises(CalibrationRefused, match="moved by"):
        heading_reset(cal, q_ws[60:], FACING)  # squatting, not standing


def test_full_reset_relevels_a_tilted_mounting():
    rng = np.random.default_rng(5)
    cal, sensors = _suit(rng)
    q_seg = _squat()
    tilt = qt.from_axis_angle([1.0, 0.0, 0.0], np.deg2rad(12.0))
    q_ss_true = cal.q_segment_sensor.copy()
    q_ss_true[0] = qt.mul(tilt, q_ss_true[0])  # the pelvis node tipped over on its strap
    q_ws = sensors(q_seg, q_ss_true, drift=np.full(len(SEGMENTS), np.deg2rad(20)))
    assert _err_deg(heading_reset(cal, q_ws[:60], FACING), q_ws[:60], q_seg[:60])[:, 0].min() > 10
    new = full_reset(cal, q_ws[:60], FACING)
    assert _err_deg(new, q_ws[:60], q_seg[:60]).max() < 0.5
    assert new.quality["reset"]["kind"] == "full"


def test_mounting_reset_recovers_a_strap_slip():
    rng = np.random.default_rng(6)
    cal, sensors = _suit(rng)
    q_seg = _squat()
    q_ss_true = cal.q_segment_sensor.copy()
    slip = qt.from_heading(np.deg2rad(35.0))  # about the thigh's long axis: standing cannot show it
    q_ss_true[1] = qt.mul(slip, q_ss_true[1])
    q_ws = sensors(q_seg, q_ss_true, drift=np.deg2rad(rng.uniform(-20, 20, len(SEGMENTS))))
    # a heading reset alone makes standing right but the squat wrong for the slipped thigh
    h = heading_reset(cal, q_ws[:60], FACING)
    assert _err_deg(h, q_ws[:60], q_seg[:60]).max() < 0.5
    assert _err_deg(h, q_ws, q_seg)[:, 1].max() > 20
    new = mounting_reset(cal, q_ws, FACING, stand=slice(0, 60))
    err = _err_deg(new, q_ws, q_seg)
    assert err.max() < 0.5, err.max(axis=0)
    mount_err = np.rad2deg(qt.angle_between(new.q_segment_sensor[1], q_ss_true[1]))
    assert mount_err < 0.5
    methods = {s: v["method"] for s, v in new.quality["reset"]["nodes"].items()}
    assert methods["thigh_l"] == "axis" and methods["shank_l"] == "axis" and methods["foot_l"] == "level"


def test_bad_input_is_refused_with_a_reason():
    cal = CalibrationResult.identity(SEGMENTS)
    with pytest.raises(ValueError, match="shape"):
        heading_reset(cal, np.zeros((3, 2, 4)), 0.0)
    with pytest.raises(ValueError, match="finite"):
        heading_reset(cal, np.tile(qt.IDENTITY, (3, len(SEGMENTS), 1)), float("nan"))
    with pytest.raises(ValueError, match="stand must"):
        mounting_reset(cal, np.tile(qt.IDENTITY, (3, len(SEGMENTS), 1)), 0.0, stand=slice(0, 3))
    assert calibration_facing(cal) is None
