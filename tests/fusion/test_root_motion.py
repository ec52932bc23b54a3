import numpy as np
import pytest

from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.skeleton.body_model import build_body
from fusion.skeleton.kinematics import forward_kinematics, npose_orientations
from fusion.skeleton.root_motion import StanceParams, detect_stance, detect_support, root_from_feet

SK = build_body(1.75)
RATE = 100.0


def _compass_gait(steps=6, theta0=np.deg2rad(20), n=50, facing=0.0):
    """Stiff legs swinging as inverted pendulums, feet kept level; left stands first."""
    T = steps * n
    q = npose_orientations(SK, facing, (T,)).copy()
    stance = {"l": np.zeros(T, bool), "r": np.zeros(T, bool)}
    for k in range(steps):
        # stance hip angle, +: leg ahead (flexion); the double-stance instant (-theta0) is the
        # next step's first sample, not sampled twice (that would stop the body for a sample)
        th = np.linspace(theta0, -theta0, n, endpoint=False)
        st, sw = ("l", "r") if k % 2 == 0 else ("r", "l")
        sl = slice(k * n, (k + 1) * n)
        for side, ang in ((st, th), (sw, -th)):
            hip = qt.mul(qt.from_heading(facing), qt.from_axis_angle([0, 1, 0], -ang))
            for seg in ("thigh", "shank"):
                q[sl, SK.index(f"{seg}_{side}")] = hip
        stance[st][sl] = True
    return q, stance


def test_compass_gait_walks_the_step_length_without_sliding_or_sinking():
    theta0 = np.deg2rad(20)
    facing = 0.5
    q, stance = _compass_gait(theta0=theta0, facing=facing)
    root = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE)
    leg = SK.length("thigh_l") + SK.length("shank_l")
    step = 2 * leg * np.sin(theta0)
    fwd = np.array([np.cos(facing), np.sin(facing)])
    travelled = (root[-1, :2] - root[0, :2]) @ fwd
    # every step carries the root over the standing foot by one step length (the clip ends one
    # sample, 2 theta0 / 50 of hip angle, before the last double stance)
    last = leg * (np.sin(theta0) - np.sin(theta0 - 2 * theta0 / 50))
    assert travelled == pytest.approx(6 * step - last, abs=0.002)
    sites = forward_kinematics(SK, q, root).sites
    names = [s.name for s in SK.sites]
    for side in "lr":
        heel = sites[:, names.index(f"heel_{side}")]
        d = np.diff(np.concatenate([[0], stance[side].astype(int), [0]]))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            slide = np.linalg.norm(heel[a:b, :2] - heel[a, :2], axis=1).max()
            assert slide < 1e-9
            # on the floor, no sinking: what the switch leaves (the root was 4 mm higher a sample
            # before, over the other foot; no hop) decays within the stance
            assert np.abs(heel[a:b, 2]).max() < 0.005
            assert abs(heel[b - 1, 2]) < 1e-4


def test_standing_still_keeps_the_root_in_place():
    T = 200
    q = npose_orientations(SK, 0.0, (T,))
    on = np.ones(T, bool)
    root = root_from_feet(SK, q, on, on, rate_hz=RATE)
    np.testing.assert_allclose(root, np.broadcast_to(root[0], root.shape), atol=1e-12)
    assert root[0, 2] == pytest.approx(0.530 * 1.75)


def test_detect_stance_on_a_synthetic_foot():
    t = np.arange(300) / RATE
    swing = (t > 1.0) & (t < 2.0)
    gyr = np.zeros((300, 3))
    gyr[swing, 1] = 5.0 * np.sin(np.pi * (t[swing] - 1.0))
    acc = np.tile([0, 0, GRAVITY], (300, 1))
    acc[swing, 0] = 8.0
    st = detect_stance(gyr, acc, RATE)
    assert st[:90].all() and st[210:].all() and not st[110:190].any()


def _pivot_and_swing(T=200):
    """Left foot turns on its ball (2.5 rad/s, carrying the body: |f| stays near g), right foot
    swings (6 rad/s, 4 m/s^2 off g): neither passes the zero-velocity test."""
    gyr_l = np.tile([0.0, 0.0, 2.5], (T, 1))
    acc_l = np.tile([0.0, 0.3, GRAVITY], (T, 1))
    gyr_r = np.tile([0.0, 6.0, 0.0], (T, 1))
    acc_r = np.tile([4.0, 0.0, GRAVITY], (T, 1))
    return gyr_l, acc_l, gyr_r, acc_r


def test_detect_support_lets_the_calmer_foot_carry_the_body_between_stances():
    g_l, a_l, g_r, a_r = _pivot_and_swing()
    assert not detect_stance(g_l, a_l, RATE).any() and not detect_stance(g_r, a_r, RATE).any()
    st_l, st_r = detect_support(g_l, a_l, g_r, a_r, RATE)
    assert st_l.all() and not st_r.any()
    st_r2, st_l2 = detect_support(g_r, a_r, g_l, a_l, RATE)  # sides swapped: the same foot
    assert st_l2.all() and not st_r2.any()
    # the old rule: nobody stands, the root coasts
    st_l, st_r = detect_support(g_l, a_l, g_r, a_r, RATE, StanceParams(gap_rule="none"))
    assert not st_l.any() and not st_r.any()
    # where a foot passes the test, the rule adds nothing
    g_r[50:100], a_r[50:100] = 0.0, [0.0, 0.0, GRAVITY]
    st_l, st_r = detect_support(g_l, a_l, g_r, a_r, RATE)
    assert st_r[55:95].all() and not st_l[55:95].any() and st_l[:45].all()


def test_detect_support_leaves_flight_to_coast():
    """Running or a jump: the pelvis node in free fall (specific force ~0) means no foot
    carries the body, however calm one is."""
    g_l, a_l, g_r, a_r = _pivot_and_swing()
    pelvis = np.tile([0.0, 0.0, GRAVITY], (200, 1))
    pelvis[80:120] = [0.3, 0.0, 0.5]  # flight
    st_l, st_r = detect_support(g_l, a_l, g_r, a_r, RATE, acc_pelvis=pelvis)
    assert not st_l[85:115].any() and not st_r.any()
    assert st_l[:75].all() and st_l[125:].all()
    with pytest.raises(ValueError, match="acc_pelvis"):
        detect_support(g_l, a_l, g_r, a_r, RATE, acc_pelvis=pelvis[:10])
    with pytest.raises(ValueError, match="gap_rule"):
        StanceParams(gap_rule="lowest")


def test_bad_inputs():
    q = npose_orientations(SK, 0.0, (10,))
    with pytest.raises(ValueError, match="stance_l"):
        root_from_feet(SK, q, np.ones(9, bool), np.ones(10, bool), rate_hz=RATE)


def test_foot_rolls_over_the_heel_then_the_ball():
    """The whole figure, rigid, tips back onto the left heel, then forward onto the ball."""
    T = 200
    pitch = np.concatenate([np.linspace(0, -0.3, 100), np.linspace(-0.3, 0.3, 100)])
    q = qt.mul(qt.from_axis_angle(np.array([0, 1.0, 0]), pitch)[:, None], npose_orientations(SK, 0.0, (T,)))
    on = np.ones(T, bool)
    off = np.zeros(T, bool)
    root = root_from_feet(SK, q, on, off, rate_hz=RATE)
    names = [s.name for s in SK.sites]
    sites = forward_kinematics(SK, q, root).sites
    heel, ball = sites[:, names.index("heel_l")], sites[:, names.index("ball_l")]
    back, fwd = pitch < -1e-9, pitch > 1e-9
    # tipping back: the heel stays where it stood; tipping forward: the ball does
    # (horizontally exact; vertically within the one-sample lag of the switch, decaying)
    np.testing.assert_allclose(heel[back], np.broadcast_to(heel[0], heel[back].shape), atol=1e-9)
    b = ball[fwd]
    np.testing.assert_allclose(b[:, :2], np.broadcast_to(b[0, :2], b[:, :2].shape), atol=1e-9)
    assert np.abs(b[:, 2]).max() < 1e-3
    assert np.all(np.diff(root, axis=0) ** 2 < 0.01**2)  # continuous: no jumps


def test_root_is_continuous_when_the_kinematics_disagree_in_double_stance():
    q, stance = _compass_gait()
    i = SK.index("thigh_r")
    q[:, i] = qt.mul(q[:, i], qt.from_axis_angle([0, 1, 0], np.deg2rad(4)))  # a 4 deg error
    k = np.flatnonzero(np.diff(stance["l"].astype(int)) == -1)
    for i in k:  # long double stance with disagreeing feet
        stance["l"][i : i + 6] = True
    root = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE)
    steps = np.linalg.norm(np.diff(root, axis=0), axis=1)
    assert steps.max() < 2.5 * np.median(steps)  # no jumps at the anchor switches


def test_missed_stance_samples_coast_or_pin_the_lower_foot():
    from backend.testing.synthetic_walk import walk_truth
    from fusion.skeleton.root_motion import RootParams

    w = walk_truth()  # swing foot lifted by knee flexion (unlike the compass gait)
    truth_root = w.p_world_joint[:, 0]
    gaps = [f.copy() for f in w.stance]
    for f in gaps:  # the detector misses the first 8 samples of every stance
        for a in np.flatnonzero(np.diff(f.astype(int)) == 1) + 1:
            f[a : a + 8] = False
    for mode, tol in (("coast", 0.1), ("lowest", 0.02)):
        root = root_from_feet(
            SK, w.q_world_segment, gaps[0], gaps[1], rate_hz=RATE, params=RootParams(no_stance=mode)
        )
        err = np.linalg.norm(
            root[:, :2] - root[0, :2] - (truth_root[:, :2] - truth_root[0, :2]), axis=1
        ).max()
        assert err < tol, (mode, err)
    with pytest.raises(ValueError, match="no_stance"):
        RootParams(no_stance="fly")


def test_streaming_tracker_matches_the_batch():
    from fusion.skeleton.root_motion import RootTracker

    q, stance = _compass_gait(steps=3)
    batch = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE)
    tr = RootTracker(SK)
    stream = np.array([tr.update(q[t], stance["l"][t], stance["r"][t], 1 / RATE) for t in range(len(q))])
    np.testing.assert_allclose(stream, batch, atol=1e-12)
    tr.reset()
    assert tr.p_world_root is None and tr.anchor is None


def test_the_trace_names_the_pin_the_root_followed():
    """The figure tips back onto the left heel, then forward onto the ball; a gap at the end."""
    T = 200
    pitch = np.concatenate([np.linspace(0, -0.3, 100), np.linspace(-0.3, 0.3, 100)])
    q = qt.mul(qt.from_axis_angle(np.array([0, 1.0, 0]), pitch)[:, None], npose_orientations(SK, 0.0, (T,)))
    on = np.ones(T, bool)
    on[-10:] = False
    off = np.zeros(T, bool)
    trace = []
    root = root_from_feet(SK, q, on, off, rate_hz=RATE, trace=trace)
    np.testing.assert_array_equal(root, root_from_feet(SK, q, on, off, rate_hz=RATE))
    assert len(trace) == T
    back, fwd = pitch < -1e-9, pitch > 1e-9
    fwd[-10:] = False
    assert all(trace[t] == ("l", 0) for t in np.flatnonzero(back))  # the heel
    assert all(trace[t] == ("l", 1) for t in np.flatnonzero(fwd))  # the ball
    assert trace[-10:] == [(None, -1)] * 10  # no foot standing
