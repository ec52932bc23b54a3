"""Scripted actions of the virtual actor (the calibration wizard without hardware)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.calibration.magnetometer import MagParams, fit_magnetometer, sphere_coverage
from fusion.calibration.mounting import facing_from_tpose, facing_from_walk
from fusion.calibration.procedure import calibrate_recording
from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.simulation.bvh import parse_bvh
from fusion.simulation.motion_imu import MotionImuParams, suit_motion
from fusion.simulation.scripted_actions import ScriptParams
from fusion.simulation.scripted_motion import ACTIONS, MotionTimeline
from fusion.skeleton.segments import BODY_SEGMENTS

BVH = Path(__file__).resolve().parents[2] / "backend" / "data" / "motion" / "cmu_131_01_start_walk_stop.bvh"
RATE = 100.0


@pytest.fixture(scope="module")
def base():
    bvh = parse_bvh(BVH.read_text())
    return suit_motion(bvh, MotionImuParams(rate_hz=RATE, hands=True), rng=np.random.default_rng(4))


def _run(base, actions, k_first=150, params=ScriptParams()):
    """Perform ``[(action, seconds), ...]`` one after the other; returns the timeline, the
    start sample of each action and every field over the whole run."""
    tl = MotionTimeline(base, params)
    starts = []
    k = k_first
    for action, secs in actions:
        starts.append(tl.perform(action, k))
        k += int(secs * RATE)
    kk = np.arange(k)
    f = {
        n: getattr(tl, n)[kk]
        for n in ("q_world_segment", "p_world_joint", "q_world_sensor", "gyr", "acc", "mag")
    }
    return tl, starts, f


def _wrap(a):
    """Angles in rad wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _body(name):
    return BODY_SEGMENTS.index(name)


def test_base_motion_plays_unchanged_until_the_first_action(base):
    tl, (k0,), f = _run(base, [("npose", 3)])
    for name in ("q_world_segment", "gyr", "acc", "mag"):
        np.testing.assert_array_equal(f[name][:k0], getattr(base, name)[:k0])
    assert tl.n_samples > 10**15 and tl.loop and tl.action == "npose"
    assert np.all(np.isfinite(f["gyr"])) and np.all(np.isfinite(f["acc"]))


def test_npose_segments_straight_and_still(base):
    tl, (k0,), f = _run(base, [("npose", 4)])
    hold = slice(k0 + int(1.2 * RATE), None)  # after the blend
    q = f["q_world_segment"][hold]
    facing = qt.heading(q[:, _body("pelvis")])
    rel = qt.mul(qt.conj(qt.from_heading(facing))[:, None], q)
    # every segment (body and fingers) in its N-pose frame: identity up to the facing
    assert np.rad2deg(qt.angle(rel)).max() < 1e-6
    assert np.abs(f["gyr"][hold]).max() < 1e-9
    np.testing.assert_allclose(np.linalg.norm(f["acc"][hold], axis=-1), GRAVITY, atol=1e-6)
    # standing on the floor as the captured actor did: feet at the lowest ankle height
    feet = f["p_world_joint"][hold][:, [_body("foot_l"), _body("foot_r")], 2]
    np.testing.assert_allclose(feet, tl.ankle_z, atol=0.02)


def test_an_actor_told_a_facing_turns_to_it_during_the_blend(base):
    k0 = 700  # well into the captured walk, facing elsewhere
    away = float(qt.heading(base.q_world_segment[k0, _body("pelvis")]))
    told = away + 1.2
    tl = MotionTimeline(base)
    k = tl.perform("npose", k0, facing=told)
    q = tl.q_world_segment[np.arange(k, k + 300)]
    heading = qt.heading(q[:, _body("pelvis")])
    # starts where the actor was, ends facing the heading told, turning smoothly in between
    assert abs(np.rad2deg(_wrap(heading[0] - away))) < 2.0
    assert np.rad2deg(np.abs(_wrap(heading[150:] - told))).max() < 1e-6
    assert np.rad2deg(np.abs(_wrap(np.diff(heading)))).max() < 2.0
    # the captured motion keeps its own facing; a non-finite one is refused
    tl.perform("captured", k + 300, facing=0.0)
    with pytest.raises(ValueError, match="facing"):
        tl.perform("still", k + 400, facing=float("nan"))


def test_still_is_zero_rate(base):
    _, (k0,), f = _run(base, [("still", 3)])
    g = f["gyr"][k0 + int(1.1 * RATE) :]
    assert np.abs(g).max() < 1e-9


def test_transitions_are_smooth(base):
    actions = [("npose", 3), ("rotate", 6), ("tpose", 3), ("walk", 6), ("still", 2)]
    _, starts, f = _run(base, actions)
    scripted = slice(starts[0], None)
    g = np.linalg.norm(f["gyr"][scripted], axis=-1)
    assert g.max() < 8.0  # rad/s: no flips at the switches or in the blends
    q = f["q_world_sensor"][scripted]
    step = np.rad2deg(qt.angle_between(q[1:], q[:-1]))
    assert step.max() < 5.0  # deg per sample


def test_gyro_integrates_to_the_orientation(base):
    """Same convention as motion_imu: integrating the gyro from a sample reproduces the truth."""
    _, (k0, k1), f = _run(base, [("npose", 2), ("rotate", 8)])
    q = f["q_world_sensor"][k1 - 1]
    err = 0.0
    for k in range(k1, len(f["gyr"])):  # q[k] = q[k-1] exp(w dt), paper eq. 5-6
        q = qt.mul(q, qt.from_rotvec(f["gyr"][k] / RATE))
        err = max(err, float(np.rad2deg(qt.angle_between(q, f["q_world_sensor"][k])).max()))
    assert err < 1e-6


def test_rotate_covers_the_sphere_for_a_magnetometer_fit(base):
    p = ScriptParams()
    _, (k0, k1), f = _run(base, [("npose", 2), ("rotate", 2 + p.tumble_sweep_s)])
    w = slice(k1 + int(2 * RATE), None)  # after the blend and the speed-up
    mag = f["mag"][w]
    cov = np.array([sphere_coverage(mag[:, i], MagParams().cells) for i in range(mag.shape[1])])
    assert cov.min() >= MagParams().min_coverage, cov.min()
    # slowly: the rate stays near one turn per tumble_spin_s
    rate = np.linalg.norm(f["gyr"][w], axis=-1)
    assert rate.max() < 2.0 * (2 * np.pi / p.tumble_spin_s)
    # and a fit on it works, with a hard-iron offset added
    rng = np.random.default_rng(0)
    for i in (0, 5, 20, 44):
        hard = rng.normal(0, 15, 3)
        cal = fit_magnetometer(mag[:, i] + hard + rng.normal(0, 0.3, mag[:, i].shape))
        np.testing.assert_allclose(cal.hard_iron, hard, atol=1.0)


def test_walk_moves_forward_without_sliding(base):
    p = ScriptParams()
    tl, (k0, k1, k2), f = _run(base, [("npose", 2), ("walk", 7), ("still", 1)])
    pel = f["p_world_joint"][:, _body("pelvis")]
    facing = qt.heading(f["q_world_segment"][k1 - 1, _body("pelvis")])
    fwd = np.array([np.cos(facing), np.sin(facing)])
    d = pel[k2 - 1, :2] - pel[k1, :2]
    want = (p.walk_steps - 1) * p.step_length_m
    assert d @ fwd == pytest.approx(want, abs=0.05)
    assert abs(d @ np.array([-fwd[1], fwd[0]])) < 0.02  # straight
    # feet planted in stance: each ankle is still in at least half of the walk
    for foot in ("foot_l", "foot_r"):
        a = f["p_world_joint"][k1:k2, _body(foot)]
        speed = np.linalg.norm(np.diff(a, axis=0), axis=-1) * RATE
        assert np.mean(speed < 0.01) > 0.5
        assert a[:, 2].min() >= tl.ankle_z - 1e-6  # never through the floor
    # ends standing still
    assert np.abs(f["gyr"][k2 - 20 : k2]).max() < 1e-6
    # the calibration's heading step measures it (with the true orientations)
    nodes = list(range(15))
    fr = facing_from_walk(f["q_world_sensor"][k1:k2, nodes], f["acc"][k1:k2, nodes], rate_hz=RATE)
    assert fr.distance_m.min() > 1.0
    # true orientations are in the world frame: every node finds the walking direction
    dev = (fr.facing_rad - facing + np.pi) % (2 * np.pi) - np.pi
    assert np.rad2deg(np.abs(dev)).max() < 3.0


def test_tpose_arms_out_sideways(base):
    _, (k0, k1), f = _run(base, [("npose", 3), ("tpose", 3)])
    qn = f["q_world_sensor"][k1 - 10]
    qtp = f["q_world_sensor"][-10]
    arms = [_body(s) for s in ("upper_arm_l", "forearm_l", "hand_l", "upper_arm_r", "forearm_r", "hand_r")]
    facing_true = qt.heading(f["q_world_segment"][k1 - 10, _body("pelvis")])
    got = facing_from_tpose(qn[arms], qtp[arms], ["l"] * 3 + ["r"] * 3)
    # each node's facing in its own reference, compared with the truth through its mounting
    seg_rel = qt.mul(qt.conj(f["q_world_segment"][k1 - 10, arms]), qn[arms])  # q_segment_sensor
    assert np.allclose(np.rad2deg(qt.angle_between(seg_rel, base.q_segment_sensor[arms])), 0, atol=1e-6)
    # arms horizontal, pointing out to their side
    up = qt.rotate(f["q_world_segment"][-10, arms], np.array([0, 0, -1.0]))  # bone direction
    assert np.abs(up[:, 2]).max() < 1e-6
    left = np.array([-np.sin(facing_true), np.cos(facing_true), 0.0])
    assert np.all(up[:3] @ left > 0.99) and np.all(up[3:] @ left < -0.99)
    # and the calibration's T-pose step finds the facing (true orientations: world reference)
    dev = (got - facing_true + np.pi) % (2 * np.pi) - np.pi
    assert np.rad2deg(np.abs(dev)).max() < 1.0


def test_whole_calibration_runs_on_the_scripted_actor(base):
    """still -> rotate -> N-pose -> T-pose -> walk, calibrated as the wizard does (with the true
    orientations, as the calibration's own tests do): every mounting found within 2 deg."""
    _, (k_np, k_rot, k_tp, k_walk, k_end), f = _run(
        base, [("npose", 4), ("rotate", 28), ("tpose", 3), ("walk", 8), ("still", 1)]
    )
    N = 15
    rng = np.random.default_rng(1)
    gyr = f["gyr"][:, :N] + rng.normal(0, 0.002, f["gyr"][:, :N].shape) + 0.01
    res, _ = calibrate_recording(
        gyr, f["acc"][:, :N], f["mag"][:, :N], rate_hz=RATE, segments=BODY_SEGMENTS,
        still=slice(k_np + 120, k_rot), npose=slice(k_np + 120, k_rot),
        mag_windows=slice(k_rot + 200, k_tp), tpose=slice(k_tp + 120, k_walk),
        walk=slice(k_walk, k_end), q_world_sensor=f["q_world_sensor"][:, :N],
    )  # fmt: skip
    np.testing.assert_allclose(res.gyro_bias, 0.01, atol=2e-3)
    err = np.rad2deg(qt.angle_between(res.q_segment_sensor, base.q_segment_sensor[:N]))
    assert err.max() < 2.0, err
    assert min(res.quality["magnetometer"]["coverage"]) >= 0.5


def test_unknown_action_and_bad_params(base):
    tl = MotionTimeline(base)
    with pytest.raises(ValueError, match="unknown action"):
        tl.perform("dance", 0)
    with pytest.raises(ValueError):
        ScriptParams(walk_steps=1)
    with pytest.raises(ValueError):
        ScriptParams(transition_s=0)
    assert set(ACTIONS) == {"still", "npose", "tpose", "rotate", "walk", "squat", "captured"}


def test_captured_returns_to_the_captured_motion_without_a_jump():
    """After the N-pose, ``captured`` plays the captured (looping, as the demo's) walk again,
    from where the actor stands and faces: the legs swing, the root moves, no signal jumps."""
    bvh = parse_bvh(BVH.read_text())
    looping = suit_motion(bvh, MotionImuParams(rate_hz=RATE, loop=True), rng=np.random.default_rng(4))
    tl, (_, k1), f = _run(looping, [("npose", 4), ("captured", 4)], k_first=looping.n_samples - 200)
    thigh = f["q_world_segment"][k1 + int(1.2 * RATE) :, _body("thigh_l")]
    swing = np.rad2deg(qt.angle_between(thigh, thigh[:1]))
    assert swing.max() > 10.0, swing.max()
    still = f["q_world_segment"][k1 - 50 : k1, _body("thigh_l")]
    assert np.rad2deg(qt.angle_between(still, still[:1])).max() < 1e-6  # the N-pose before
    root = f["p_world_joint"][:, tl.skeleton.root]
    assert np.linalg.norm(root[-1, :2] - root[k1, :2]) > 0.3  # it walks on
    assert np.abs(np.diff(root, axis=0)).max() < 0.05  # m per sample: never a jump
    assert np.all(np.isfinite(f["gyr"])) and np.abs(f["gyr"]).max() < 30.0  # the capture's own hands reach 21
    assert tl.action == "captured"


def test_a_scheduled_action_is_cancelled_by_an_earlier_one(base):
    tl, plain = MotionTimeline(base), MotionTimeline(base)
    tl.perform("npose", 100)
    plain.perform("npose", 100)
    assert tl.perform("captured", 900) == 900  # scheduled ahead
    tl.perform("tpose", 500)  # before it: the return to the captured motion is off
    plain.perform("tpose", 500)
    for k0 in range(0, 1400, 10):  # in chunks, as the virtual suit reads it
        k = np.arange(k0, k0 + 10)
        np.testing.assert_array_equal(tl.q_world_segment[k], plain.q_world_segment[k])
    assert tl.action == "tpose"


def test_an_action_never_rewrites_samples_handed_out(base):
    tl = MotionTimeline(base)
    before = tl.gyr[np.arange(0, 400)].copy()
    k = tl.perform("walk", 200)  # asked to start in the past
    assert k == 400
    np.testing.assert_array_equal(tl.gyr[np.arange(0, 400)], before)


def test_wizard_order_calibrates_on_estimated_orientations(base):
    """The wizard's order on noisy sensors, orientations from the imucap filter (run by the
    calibration on the corrected signals): still -> rotate -> N-pose -> T-pose -> walk. With the
    walk window cut tight around the steps (still periods found from the gyro), every mounting
    is found within 3 deg and the figure then stands straight, all segments facing one way."""
    from fusion.calibration.phases import periods, still_mask
    from fusion.simulation.signal_model import SensorParams, apply_errors, init_error_state

    _, (k_st, k_rot, k_np, k_tp, k_walk, k_end), f = _run(
        base, [("still", 4), ("rotate", 28), ("npose", 5), ("tpose", 3), ("walk", 7), ("still", 3)]
    )
    N = 15
    rng = np.random.default_rng(7)
    err_state = init_error_state(N, SensorParams(), rng)
    sig = apply_errors(f["gyr"][:, :N], f["acc"][:, :N], f["mag"][:, :N], err_state, rate_hz=RATE, rng=rng)
    still = periods(still_mask(sig.gyr, RATE), int(0.5 * RATE))
    before = max(b for a, b in still if b <= k_walk + int(1.5 * RATE))  # end of standing
    after = min(a for a, b in still if a >= k_walk + int(1.5 * RATE))  # feet together again
    res, q = calibrate_recording(
        sig.gyr, sig.acc, sig.mag, rate_hz=RATE, segments=BODY_SEGMENTS, method="imucap",
        still=slice(k_st + 120, k_rot), npose=slice(k_tp - 250, k_tp),
        mag_windows=slice(k_rot + 200, k_np), tpose=slice(k_tp + 120, k_walk),
        walk=slice(before - 20, after + 20),
    )  # fmt: skip
    err = np.rad2deg(qt.angle_between(res.q_segment_sensor, base.q_segment_sensor[:N]))
    assert err.max() < 3.0, err
    q_seg = res.segment_orientations(q[k_end + 150 :])
    tilt = np.rad2deg(np.arccos(np.clip(qt.rotate(q_seg, np.array([0, 0, 1.0]))[..., 2], -1, 1)))
    assert tilt.max() < 2.0
    h = qt.heading(q_seg)
    assert np.rad2deg(np.abs((h - h[:, :1] + np.pi) % (2 * np.pi) - np.pi)).max() < 4.0
