"""The root's horizontal velocity filter (fusion/skeleton/root_velocity.py) inside root_from_feet and the
live root: a foot that swivels does not drag the figure, a still foot is followed exactly
enough, bad pelvis samples are contained, the streaming and batch roots agree, and the
recorded root's smoother is the least-squares solution. ``root_from_feet`` smooths by default:
the behaviour tests run on it, and on the forward filter (the live root) where it says so."""

import numpy as np
import pytest

from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.skeleton.kinematics import forward_kinematics, npose_orientations
from fusion.skeleton.live_root import LiveRoot
from fusion.skeleton.root_motion import RootParams, root_from_feet
from fusion.skeleton.root_velocity import (
    PelvisMotion,
    RootVelocityParams,
    RootVelocityState,
    foot_motion,
    pelvis_motion,
    smooth,
    update,
)
from tests.fusion.test_root_motion import RATE, SK, _compass_gait

P_NODE = np.array(RootVelocityParams().p_segment_node)


def _true_pelvis(q, root):
    """The pelvis node's true motion for a figure whose root follows ``root (T, 3)``."""
    qp = q[:, SK.index("pelvis")]
    r = qt.rotate(qp, P_NODE)
    node = root + r
    a = np.zeros_like(node)
    a[1:-1] = (node[2:] - 2 * node[1:-1] + node[:-2]) * RATE**2
    w = np.zeros_like(node)
    w[1:] = qt.rotate(qp[1:], qt.to_rotvec(qt.mul(qt.conj(qp[:-1]), qp[1:])) * RATE)
    return PelvisMotion(a + [0.0, 0.0, GRAVITY], w, r)


def _swivel(T=100, turn_deg=90.0, start=30, n=20):
    """N-pose standing on the left foot; from ``start`` the left foot turns ``turn_deg`` about the
    vertical within ``n`` samples (about the ankle: its heel and ball slide round it) while the
    body stays where it is. Returns q, stance, foot rates (rad/s)."""
    q = npose_orientations(SK, 0.0, (T,)).copy()
    yaw = np.deg2rad(turn_deg) * np.clip((np.arange(T) - start) / n, 0.0, 1.0)
    q[:, SK.index("foot_l")] = qt.from_heading(yaw)
    rate = np.zeros((T, 2))
    rate[1:, 0] = np.abs(np.diff(yaw)) * RATE
    return q, (np.ones(T, bool), np.zeros(T, bool)), rate


def test_a_swivelling_foot_does_not_drag_the_root():
    q, (sl, sr), rate = _swivel()
    still = np.zeros((len(q), 3))
    pin = root_from_feet(SK, q, sl, sr, rate_hz=RATE)
    filt = root_from_feet(
        SK,
        q,
        sl,
        sr,
        rate_hz=RATE,
        pelvis=_true_pelvis(q, still),
        foot_rate=rate,
        params=RootParams(smooth=False),
    )
    moved_pin = np.linalg.norm(pin[-1, :2] - pin[0, :2])
    moved_filt = np.linalg.norm(filt[:, :2] - filt[0, :2], axis=1).max()
    # pinning the heel that slides round the ankle carries the body 9.4 cm; the filter, told by the
    # pelvis node that the body stays and by the foot's 7.9 rad/s that the pin is doubtful, 2.7 cm
    # (the longer the turn, the less it trusts the integrated acceleration, whose error grows)
    assert moved_pin > 0.09
    assert moved_filt < 0.03
    # the recorded root sees the turn from both ends: still before, still after, and a pelvis
    # node that felt nothing in between; 0.3 cm
    smoothed = root_from_feet(SK, q, sl, sr, rate_hz=RATE, pelvis=_true_pelvis(q, still), foot_rate=rate)
    assert np.linalg.norm(smoothed[:, :2] - smoothed[0, :2], axis=1).max() < 0.2 * moved_filt
    # without the foot's rate the pin is trusted as a still foot's: it asks for a jump in velocity
    # the pelvis node does not feel, and the right foot (beside it, still) is taken instead; with
    # no gate either, the root is dragged again
    blind = root_from_feet(SK, q, sl, sr, rate_hz=RATE, pelvis=_true_pelvis(q, still), foot_rate=0 * rate)
    assert np.linalg.norm(blind[:, :2] - blind[0, :2], axis=1).max() < 0.005
    trusting = root_from_feet(
        SK,
        q,
        sl,
        sr,
        rate_hz=RATE,
        pelvis=_true_pelvis(q, still),
        foot_rate=0 * rate,
        params=RootParams(velocity=RootVelocityParams(gate=None)),
    )
    assert np.linalg.norm(trusting[-1, :2] - trusting[0, :2]) > 0.07


def test_a_still_foot_is_followed_even_with_a_biased_pelvis_node():
    q, stance = _compass_gait()
    pin = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE)
    pelvis = _true_pelvis(q, pin)
    rate = np.zeros((len(q), 2))  # the compass gait's feet stay level
    filt = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE, pelvis=pelvis, foot_rate=rate)
    assert np.abs(filt - pin).max() < 0.002
    # an accelerometer 0.3 m/s^2 off (or a tilt error of 1.7 deg) for 3 s of walking: the pins
    # keep the root within millimetres (alone it would be off by 1.35 m)
    biased = PelvisMotion(pelvis.f_world + [0.3, 0.0, 0.0], pelvis.w_world, pelvis.r_world)
    filt = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE, pelvis=biased, foot_rate=rate)
    assert np.abs(filt[:, :2] - pin[:, :2]).max() < 0.005
    # a knock on the node (one sample of 50 g sideways) moves the root by a few millimetres at most
    knock = PelvisMotion(pelvis.f_world.copy(), pelvis.w_world, pelvis.r_world)
    knock.f_world[150] += [0.0, 50 * GRAVITY, 0.0]
    filt = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE, pelvis=knock, foot_rate=rate)
    assert np.abs(filt[:, :2] - pin[:, :2]).max() < 0.005
    # and a NaN sample is skipped (the pin alone decides there)
    knock.f_world[160] = np.nan
    filt = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE, pelvis=knock, foot_rate=rate)
    assert np.all(np.isfinite(filt))


def test_with_no_foot_standing_the_pelvis_node_carries_the_root():
    """Flight (a jump, running): no pin; the root follows the node's acceleration, not the last
    velocity alone."""
    T = 60
    q = npose_orientations(SK, 0.0, (T,))
    on = np.ones(T, bool)
    on[20:] = False  # both feet leave the floor at sample 20
    truth = np.zeros((T, 3))
    t = np.arange(T) / RATE
    truth[:, 0] = np.where(t > 0.2, 2.0 * (t - 0.2) ** 2, 0.0)  # 4 m/s^2 forward in the air
    pelvis = _true_pelvis(q, truth)
    root = root_from_feet(SK, q, on, on, rate_hz=RATE, pelvis=pelvis, foot_rate=np.zeros((T, 2)))
    assert root[-1, 0] - root[0, 0] == pytest.approx(truth[-1, 0], abs=0.01)
    coast = root_from_feet(SK, q, on, on, rate_hz=RATE)
    assert coast[-1, 0] - coast[0, 0] == pytest.approx(0.0, abs=1e-9)


def test_the_live_root_matches_the_batch_root_with_the_filter():
    q, stance = _compass_gait(steps=4)
    qs, _, rate = _swivel(T=len(q), start=120, n=15)
    q[:, SK.index("foot_l")] = qs[:, SK.index("foot_l")]  # the left foot swivels in its stance
    pin = root_from_feet(SK, q, stance["l"], stance["r"], rate_hz=RATE)
    pelvis = _true_pelvis(q, pin)
    pelvis.f_world[:, 0] += 0.2  # and the node is biased: the two must still agree exactly
    batch = root_from_feet(
        SK,
        q,
        stance["l"],
        stance["r"],
        rate_hz=RATE,
        pelvis=pelvis,
        foot_rate=rate,
        params=RootParams(smooth=False),
    )
    live = LiveRoot([s.name for s in SK.sites])
    sites = forward_kinematics(SK, q).sites
    out = np.array(
        [
            live.step(
                sites[t],
                {"l": bool(stance["l"][t]), "r": bool(stance["r"][t])},
                1.0 / RATE,
                PelvisMotion(pelvis[0][t], pelvis[1][t], pelvis[2][t]),
                rate[t],
            )
            for t in range(len(q))
        ]
    )
    np.testing.assert_allclose(out - out[0], batch - batch[0], atol=1e-9)
    assert np.abs(batch - pin).max() > 0.005  # the swivel made the filter matter


def test_pelvis_motion_and_bad_settings():
    q_wp = qt.from_heading(np.array([0.0, np.pi / 2]))
    q_ws = qt.mul(q_wp, qt.from_axis_angle([1.0, 0, 0], np.pi / 2))  # node turned on the pelvis
    f_s = qt.rotate(qt.conj(q_ws), np.array([0.0, 0.0, GRAVITY]))
    m = pelvis_motion(q_wp, q_ws, np.zeros((2, 3)), f_s)
    np.testing.assert_allclose(m.f_world, [[0, 0, GRAVITY]] * 2, atol=1e-9)
    np.testing.assert_allclose(m.r_world, [[-0.10, 0, 0.05], [0, -0.10, 0.05]], atol=1e-12)
    with pytest.raises(ValueError, match="leading shape"):
        pelvis_motion(q_wp, q_ws, np.zeros((3, 3)), f_s)
    # one sample at a time (the live path, in floats) is the batch path
    rng = np.random.default_rng(5)
    qa, qb = qt.random_quat(rng, (20,)), qt.random_quat(rng, (20,))
    g, a = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    batch = pelvis_motion(qa, qb, g, a)
    for t in range(20):
        one = pelvis_motion(qa[t], qb[t], g[t], a[t])
        for x, y in zip(one, batch):
            np.testing.assert_allclose(x, y[t], atol=1e-12)
    for bad in (
        {"accel_noise": 0.0},
        {"pin_noise": -1.0},
        {"contact_uncertainty_m": -0.1},
        {"accel_max": 0.0},
        {"p_segment_node": (0.0, 0.0)},
    ):
        with pytest.raises(ValueError):
            RootVelocityParams(**bad)
    q, (sl, sr), rate = _swivel(T=10)
    with pytest.raises(ValueError, match="foot_rate"):
        root_from_feet(SK, q, sl, sr, rate_hz=RATE, pelvis=_true_pelvis(q, np.zeros((10, 3))))
    # RootParams(velocity=None) turns the filter off: the pin alone
    off = root_from_feet(
        SK,
        q,
        sl,
        sr,
        rate_hz=RATE,
        pelvis=_true_pelvis(q, np.zeros((10, 3))),
        foot_rate=rate,
        params=RootParams(velocity=None),
    )
    np.testing.assert_array_equal(off, root_from_feet(SK, q, sl, sr, rate_hz=RATE))
    # one update: a pin on a still foot is taken nearly whole, one on a fast-turning foot barely
    prm, pm = RootVelocityParams(), PelvisMotion(np.array([0.0, 0, GRAVITY]), np.zeros(3), np.zeros(3))
    v_still = update(prm, RootVelocityState(v_node=np.zeros(2), var=1e-3), 0.01, pm, v_pin=[1.0, 0.0])
    v_turn = update(
        prm, RootVelocityState(v_node=np.zeros(2), var=1e-3), 0.01, pm, v_pin=[1.0, 0.0], foot_rate=10.0
    )
    assert v_still[0] > 0.9 and v_turn[0] < 0.01


def test_a_foot_that_accelerates_is_doubted_but_not_let_off_the_gate():
    prm, pm = RootVelocityParams(), PelvisMotion(np.array([0.0, 0, GRAVITY]), np.zeros(3), np.zeros(3))

    def one(v_pin, **k):
        h = []
        v = update(
            prm, RootVelocityState(v_node=np.zeros(2), var=1e-3), 0.01, pm, v_pin=v_pin, history=h, **k
        )
        return v[0], h[0][8]

    # a foot node that accelerates (landing, pushing off) is still moving: at 1 m/s^2 its pin is
    # taken by about half (noise 0.01 + 0.03 * 1 m/s against 0.044 m/s of prediction), at 5 m/s^2
    # barely; a still foot's nearly whole
    v_still, _ = one([0.1, 0.0])
    v_moving, broken = one([0.1, 0.0], foot_accel=1.0)
    v_fast, _ = one([0.1, 0.0], foot_accel=5.0)
    assert v_still > 0.09 and 0.03 < v_moving < 0.07 and v_fast < 0.01 and not broken
    # a pin the prediction cannot explain fails the gate all the same (0.5 m/s off: 11 standard
    # deviations of the prediction and the turning doubt, 3 with the acceleration's too): taken
    # with the doubt, and marked so that the smoother carries nothing back across it
    v_far, broken = one([0.5, 0.0], foot_accel=5.0)
    assert broken and v_far < 0.05
    # the doubt is the node's horizontal acceleration in the world: a node tilted 90 deg that
    # reads gravity on its x axis and 3 m/s^2 on its z axis accelerates at 3 m/s^2
    q_ws = qt.from_axis_angle([0, 1.0, 0], -np.pi / 2)  # sensor x up, sensor z forward
    rate, accel = foot_motion(q_ws, [0.0, 0.5, 0.0], [GRAVITY, 0.0, 3.0])
    assert rate == pytest.approx(0.5) and accel == pytest.approx(3.0, abs=1e-9)
    rng = np.random.default_rng(6)
    q, g, a = qt.random_quat(rng, (7, 2)), rng.normal(size=(7, 2, 3)), rng.normal(size=(7, 2, 3))
    rates, accels = foot_motion(q, g, a)  # (T, 2): one sample at a time (floats, live) is the same
    assert rates.shape == accels.shape == (7, 2)
    assert foot_motion(q[3, 1], g[3, 1], a[3, 1]) == pytest.approx((rates[3, 1], accels[3, 1]), abs=1e-12)
    with pytest.raises(ValueError, match="leading shape"):
        foot_motion(q, g[:, 0], a)
    with pytest.raises(ValueError, match="accel_time_s"):
        RootVelocityParams(accel_time_s=-0.1)


def test_a_flagged_foot_that_swings_is_not_followed_when_the_other_foot_stands():
    """Both feet flagged (a slow swing passes the zero-velocity test), the left one the anchor
    (it stood first), and from sample 40 the left leg swings forward at 2 rad/s while the body
    stays: the left pin asks for a jump of about 1.8 m/s that the pelvis node does not feel and the
    right foot's pin does not show, so the right foot is taken as the standing one. (The flight
    test is off: it would unflag the swinging foot as it rises, which is not what this tests.)"""
    T = 80
    q = npose_orientations(SK, 0.0, (T,)).copy()
    hip = np.deg2rad(2.0 * 57.3) * np.clip((np.arange(T) - 40) / RATE, 0.0, None)  # 2 rad/s from 40
    swing = qt.from_axis_angle([0, 1.0, 0], -hip)
    for seg in ("thigh_l", "shank_l", "foot_l"):
        q[:, SK.index(seg)] = qt.mul(swing, q[:, SK.index(seg)])
    left = np.ones(T, bool)
    right = np.ones(T, bool)
    right[:5] = False  # the left foot stood first: it is the anchor
    pelvis = _true_pelvis(q, np.zeros((T, 3)))
    rate = np.zeros((T, 2))
    rate[41:, 0] = 2.0
    gated = root_from_feet(
        SK, q, left, right, rate_hz=RATE, pelvis=pelvis, foot_rate=rate, params=RootParams(flight=None)
    )
    ungated = root_from_feet(
        SK,
        q,
        left,
        right,
        rate_hz=RATE,
        pelvis=pelvis,
        foot_rate=rate,
        params=RootParams(velocity=RootVelocityParams(gate=None, both_feet=False), flight=None),
    )
    # without the gate but with both feet's pins, the standing foot's (certain: it does not turn)
    # outweighs the swinging anchor's
    both = root_from_feet(
        SK,
        q,
        left,
        right,
        rate_hz=RATE,
        pelvis=pelvis,
        foot_rate=rate,
        params=RootParams(velocity=RootVelocityParams(gate=None), flight=None),
    )
    moved = {
        name: np.linalg.norm(r[:, :2] - r[0, :2], axis=1).max()
        for name, r in (("gated", gated), ("ungated", ungated), ("both", both))
    }
    assert moved["ungated"] > 0.2  # the root follows the swinging foot backwards
    assert moved["gated"] < 0.01
    assert moved["both"] < 0.01
    with pytest.raises(ValueError, match="gate"):
        RootVelocityParams(gate=0.0)


def _random_run(rng, K, params, broken_at=()):
    """``K`` updates from a fresh state with random accelerations, pins and foot rates (some
    samples without a pin); returns the history and the inputs ``(u dt, z, R)`` of the linear
    model (``z`` NaN where there was no pin). ``broken_at``: samples whose acceleration is 10 g
    (above ``accel_max``: clipped, the smoother's chain broken there)."""
    state, hist = RootVelocityState(), []
    a = rng.normal(0.0, 2.0, (K, 2))
    a[list(broken_at)] = [10 * GRAVITY, 0.0]
    z = rng.normal(0.0, 0.5, (K, 2))
    rate = rng.uniform(0.0, 8.0, K)
    has = rng.random(K) < 0.8
    dt = 0.01
    for k in range(K):
        pm = PelvisMotion(np.array([a[k, 0], a[k, 1], GRAVITY]), np.zeros(3), np.zeros(3))
        update(params, state, dt, pm, v_pin=z[k] if has[k] else None, foot_rate=rate[k], history=hist)
    a_c = a.copy()
    n = np.linalg.norm(a_c, axis=1, keepdims=True)
    a_c = np.where(n > params.accel_max, a_c * params.accel_max / n, a_c)
    a_prev = np.vstack([a_c[:1], a_c[:-1]])
    u_dt = 0.5 * (a_c + a_prev) * dt
    R = (params.pin_noise + params.contact_uncertainty_m * rate) ** 2
    return hist, u_dt, np.where(has[:, None], z, np.nan), R, dt


def test_the_smoother_is_the_least_squares_solution():
    """The fast path (Rauch-Tung-Striebel in floats) against the simple reference: the velocities
    that minimise the prior, process and pin residuals, solved as one linear system."""
    rng = np.random.default_rng(11)
    prm = RootVelocityParams(gate=None)
    K = 120
    hist, u_dt, z, R, dt = _random_run(rng, K, prm)
    q_var = prm.accel_noise**2 * dt
    # unknowns x_0 (the fresh state: 0 with variance 1) .. x_K, one axis at a time
    A = np.zeros((K + 1, K + 1))
    A[0, 0] = 1.0
    b = np.zeros((K + 1, 2))
    for k in range(1, K + 1):
        A[k - 1 : k + 1, k - 1 : k + 1] += np.array([[1.0, -1.0], [-1.0, 1.0]]) / q_var
        b[k - 1] -= u_dt[k - 1] / q_var
        b[k] += u_dt[k - 1] / q_var
        if np.isfinite(z[k - 1, 0]):
            A[k, k] += 1.0 / R[k - 1]
            b[k] += z[k - 1] / R[k - 1]
    reference = np.linalg.solve(A, b)[1:]
    np.testing.assert_allclose(smooth(hist), reference, atol=1e-9)
    # the last sample is the filter's own; the filter alone is not the solution elsewhere
    np.testing.assert_allclose(smooth(hist)[-1], hist[-1][3:5], atol=1e-12)
    assert np.abs(np.array([h[3:5] for h in hist]) - reference).max() > 0.01
    assert smooth([]).shape == (0, 2)


def test_the_smoother_carries_nothing_back_across_a_clipped_sample():
    rng = np.random.default_rng(12)
    prm = RootVelocityParams(gate=None)
    hist, *_ = _random_run(rng, 80, prm, broken_at=(50,))
    assert [k for k, h in enumerate(hist) if h[8]] == [50]
    # the clipped 8 g are unknown: they went into the variance, so the pin after decides
    assert hist[50][2] > (8 * GRAVITY * 0.01) ** 2
    whole = smooth(hist)
    np.testing.assert_allclose(whole[:50], smooth(hist[:50]), atol=1e-12)
    # and a pin that no pin's agreement can save (gate) breaks the chain the same way
    state = RootVelocityState(v_node=np.zeros(2), var=1e-4)
    h = []
    pm = PelvisMotion(np.array([0.0, 0.0, GRAVITY]), np.zeros(3), np.zeros(3))
    update(RootVelocityParams(), state, 0.01, pm, v_pin=[0.0, 0.0], history=h)
    update(RootVelocityParams(), state, 0.01, pm, v_pin=[3.0, 0.0], history=h)
    assert [x[8] for x in h] == [False, True]


def test_both_standing_feet_share_the_legs_error():
    """Both feet stand still for 2 s while the estimated right leg is off by an error that grows
    (its contact points move 3 cm/s forward relative to the root; the left leg is right); the
    pelvis node is at rest. With the anchor's pin alone (the left foot, which stood first) the
    root stays and the right foot slides all 6 cm; with both pins the feet share the error."""
    from fusion.skeleton.kinematics import sites_from_root
    from fusion.skeleton.root_motion import FOOT_SITES

    T = 200
    q = npose_orientations(SK, 0.0, (T,))
    c = sites_from_root(SK, q, FOOT_SITES["l"] + FOOT_SITES["r"]).copy()
    c[:, 3:, 0] += 0.03 * np.arange(T)[:, None] / RATE  # the right foot's contact points drift forward
    left, right = np.ones(T, bool), np.ones(T, bool)
    right[:3] = False  # the left foot is the anchor
    pelvis = PelvisMotion(np.tile([0.0, 0.0, GRAVITY], (T, 1)), np.zeros((T, 3)), np.tile(P_NODE, (T, 1)))
    kw = {"rate_hz": RATE, "pelvis": pelvis, "foot_rate": np.zeros((T, 2)), "contacts": c}

    def slides(params):
        out = []
        for reference in (False, True):
            root = root_from_feet(SK, None, left, right, params=params, reference=reference, **kw)
            world = root[:, None, :2] + c[:, :, :2]
            out.append([np.linalg.norm(world[3:, k] - world[3, k], axis=1).max() for k in (0, 4)])
        np.testing.assert_array_equal(out[0], out[1])  # compiled and reference alike
        return out[0]  # left heel, right ball

    alone = slides(RootParams(velocity=RootVelocityParams(both_feet=False)))
    assert alone[0] < 1e-3 and alone[1] > 0.055, alone
    both = slides(RootParams())
    assert max(both) < 0.04, both
    assert both[0] + both[1] == pytest.approx(0.06, abs=0.01)  # shared, not lost or doubled
    live = slides(RootParams(smooth=False))
    assert max(live) < 0.04, live


def test_a_sliding_foot_flagged_only_as_the_calmer_one_is_dropped_a_resting_one_believed():
    """The root moves at 1 m/s, the prediction sure of it; a foot pin says it stopped (a foot that
    lands sliding, flagged by the calmer-foot rule): 0.22 m/s further than the gate allows."""
    prm = RootVelocityParams().for_smoothing()  # the recorded root's pass; live: off
    pm = PelvisMotion(np.array([0.0, 0, GRAVITY]), np.zeros(3), np.zeros(3))
    assert prm.drop_unsure and not RootVelocityParams().drop_unsure

    def run(n, sure, params=prm):
        state, h, vs = RootVelocityState(v_node=np.array([1.0, 0.0]), var=1e-3), [], []
        for _ in range(n):
            vs.append(update(params, state, 0.01, pm, v_pin=[0.0, 0.0], history=h, sure=sure)[0])
        return np.array(vs), [x[8] for x in h]

    dropped, broken = run(1, (False,))
    assert dropped[0] == 1.0 and broken[0]  # the prediction carries on; nothing smoothed across
    for sure, params in (((True,), prm), ((), prm), ((False,), RootVelocityParams())):
        used, broken = run(1, sure, params)  # the zero-velocity test's flag, or none known, or off
        assert used[0] < 0.9 and broken[0]
    # pins that disagree for longer than max_drop_s (0.2 s) mean the prediction is off: believed
    vs, _ = run(25, (False,))
    assert (vs[:19] == 1.0).all() and vs[21] < 0.9 and vs[-1] < 0.1  # 20 x 0.01 s: rounding
    with pytest.raises(ValueError, match="max_drop_s"):
        RootVelocityParams(max_drop_s=-1.0)


def test_a_flights_landing_does_not_cut_the_smoother():
    """The take-off's estimate is 1.0 m/s, the body flies at 1.2 m/s for 0.3 s (no pin, no
    acceleration), lands on a sliding calmer foot whose pins fail the gate (dropped), then stands:
    its pins say 1.2 m/s. The backward pass carries that over the landing into the flight (the
    more, the nearer the landing: the take-off's estimate was sure of itself)."""
    pm = PelvisMotion(np.array([0.0, 0, GRAVITY]), np.zeros(3), np.zeros(3))

    def run(params, flight=30):
        state, h = RootVelocityState(v_node=np.array([1.0, 0.0]), var=1e-3), []
        for _ in range(flight):
            update(params, state, 0.01, pm, history=h)
        for _ in range(3):  # landing: the pins say it stopped, too far off the prediction
            update(params, state, 0.01, pm, v_pin=[0.0, 0.0], history=h, sure=(False,))
        for _ in range(30):
            update(params, state, 0.01, pm, v_pin=[1.2, 0.0], history=h, sure=(True,))
        return h, smooth(h)[:flight, 0]

    prm = RootVelocityParams().for_smoothing()
    cut = RootVelocityParams(landing_after_s=None).for_smoothing()
    h, flown = run(prm)
    h_cut, flown_cut = run(cut)
    assert [x[8] for x in h[30:33]] == [False] * 3 and all(x[8] for x in h_cut[30:33])
    assert [x[:8] for x in h] == [x[:8] for x in h_cut]  # the forward filter (live) is the same
    np.testing.assert_allclose(flown_cut, 1.0, atol=1e-12)  # the take-off's alone
    assert flown[-1] > 1.15 and flown.mean() > 1.08 and (np.diff(flown) > 0).all()  # both ends
    # a gap shorter than landing_after_s (0.1 s) is no flight: its dropped pins cut the chain
    h_short, _ = run(prm, flight=5)
    assert all(x[8] for x in h_short[5:8])
    with pytest.raises(ValueError, match="landing_after_s"):
        RootVelocityParams(landing_after_s=-0.1)
