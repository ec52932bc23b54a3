import numpy as np
import pytest

from fusion.calibration.mounting import (
    facing_from_tpose,
    facing_from_walk,
    heading_alignment,
    mean_orientation,
    npose_mounting,
)
from fusion.calibration.result import CalibrationRefused
from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.skeleton.segments import BODY_SEGMENTS

RATE = 100.0
N = len(BODY_SEGMENTS)
G = np.array([0.0, 0.0, GRAVITY])


def _jitter(rng, shape, deg):
    return qt.from_rotvec(rng.normal(0, np.deg2rad(deg) / np.sqrt(3), shape + (3,)))


class Suit:
    """Known mountings and per-node heading references, N-pose then a walk forward."""

    def __init__(self, seed, facing=0.7, shared=False):
        self.rng = rng = np.random.default_rng(seed)
        self.facing = facing
        self.q_seg_sensor = qt.random_quat(rng, (N,))
        self.delta = np.zeros(N) if shared else rng.uniform(-np.pi, np.pi, N)

    def observe(self, q_world_segment, a_world, tilt_deg=0.0):
        """Filter output (own heading reference, ~0.5 deg error, plus a constant tilt
        error of ``tilt_deg`` about a random horizontal axis) and accelerometer."""
        rng = self.rng
        q_ws = qt.mul(q_world_segment, self.q_seg_sensor)
        q_node = qt.mul(qt.from_heading(self.delta), q_ws)
        if tilt_deg:
            ax = rng.normal(size=(N, 3))
            ax[:, 2] = 0
            ax *= np.deg2rad(tilt_deg) / np.linalg.norm(ax, axis=1, keepdims=True)
            q_node = qt.mul(qt.from_rotvec(ax), q_node)
        q_node = qt.mul(_jitter(rng, q_node.shape[:-1], 0.5), q_node)
        acc = qt.rotate(qt.conj(q_ws), a_world + G)
        acc = acc + rng.normal(0, 0.05, (N, 3)) + rng.normal(0, 0.03, acc.shape)
        return q_node, acc

    def npose(self, T=200, tremor_deg=0.3):
        q_seg = qt.mul(qt.from_heading(np.full((T, N), self.facing)), _jitter(self.rng, (T, N), tremor_deg))
        return self.observe(q_seg, np.zeros((T, N, 3)))

    def walk(self, duration=5.0, distance=3.0, tilt_deg=0.0, keep=1.0):
        T = int(duration * RATE)
        t = np.arange(T) / RATE
        # positions: a smooth start and stop, steps at 1.8 Hz shake every node (from rest to rest)
        ramp = np.clip(np.minimum(t, duration - t) / 1.5, 0, 1)  # 1.5 s to get going or stop
        env = np.sin(0.5 * np.pi * ramp) ** 2
        s_fwd = np.cumsum(env) / RATE
        s_fwd *= distance / s_fwd[-1]
        fwd = np.array([np.cos(self.facing), np.sin(self.facing), 0.0])
        left = np.array([-fwd[1], fwd[0], 0.0])
        phase = self.rng.uniform(0, 2 * np.pi, N)
        w = 2 * np.pi * 1.8 * t[:, None]
        p = (s_fwd[:, None, None] * fwd + (env[:, None] * 0.02 * np.sin(w + phase))[..., None] * fwd
             + (env[:, None] * 0.03 * np.sin(w / 2 + phase))[..., None] * left
             + (env[:, None] * 0.02 * np.cos(w + phase))[..., None] * np.array([0, 0, 1.0]))  # fmt: skip
        a = np.gradient(np.gradient(p, 1 / RATE, axis=0), 1 / RATE, axis=0)
        swing = qt.from_axis_angle(np.array([0, 1.0, 0]), np.deg2rad(20) * np.sin(w / 2 + phase))
        q_seg = qt.mul(qt.from_heading(np.full((T, N), self.facing)), swing)
        n = int(keep * T)  # keep < 1: the recording stops while walking
        return self.observe(q_seg[:n], a[:n], tilt_deg)


def _errors_deg(q_est, q_true):
    return np.rad2deg(qt.angle_between(q_est, q_true))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_per_node_heading_recovers_mounting_without_magnetometer(seed):
    suit = Suit(seed)
    q_np, acc_np = suit.npose()
    q_w, acc_w = suit.walk()
    facing = facing_from_walk(q_w, acc_w, rate_hz=RATE)
    assert np.all(facing.straightness > 0.9) and np.all(np.abs(facing.distance_m - 3.0) < 0.3)
    used, q_ref, _ = heading_alignment(facing.facing_rad, mode="per_node", reference=0)
    res = npose_mounting(q_np, used, acc=acc_np)
    err = _errors_deg(res.q_segment_sensor, suit.q_seg_sensor)
    assert err.max() < 2.0, err
    # after alignment every node sees the same world: segments face the pelvis's facing
    q_seg = qt.mul(qt.mul(q_ref, mean_orientation(q_np)), qt.conj(res.q_segment_sensor))
    common = qt.from_heading(suit.facing + suit.delta[0])
    assert _errors_deg(q_seg, common).max() < 2.0


def test_walk_that_does_not_end_standing_with_tilt_errors():
    suit = Suit(11)
    q_w, acc_w = suit.walk(duration=12.0, distance=12.0, tilt_deg=1.5, keep=0.6)
    facing = facing_from_walk(q_w, acc_w, rate_hz=RATE, end_at_rest=False, check=())
    expected = suit.facing + suit.delta
    err = np.rad2deg(np.abs((facing.facing_rad - expected + np.pi) % (2 * np.pi) - np.pi))
    assert np.all(facing.axis_ratio > 4)
    assert err.max() < 3.0, err
    # the velocity estimate alone is off by more, but has the right sign
    err_v = np.rad2deg(np.abs((facing.velocity_facing_rad - expected + np.pi) % (2 * np.pi) - np.pi))
    assert err_v.max() > err.max() and err_v.max() < 90


def test_shared_heading_uses_the_pelvis_walk():
    suit = Suit(5, facing=-2.0, shared=True)
    q_np, acc_np = suit.npose()
    q_w, acc_w = suit.walk()
    facing = facing_from_walk(q_w, acc_w, rate_hz=RATE, check=[0])
    used, q_ref, spread = heading_alignment(facing.facing_rad, mode="shared", reference=0)
    np.testing.assert_allclose(q_ref, np.tile(qt.IDENTITY, (N, 1)))
    assert np.rad2deg(spread) < 3.0
    res = npose_mounting(q_np, used, acc=acc_np)
    assert _errors_deg(res.q_segment_sensor, suit.q_seg_sensor).max() < 2.0


def test_tpose_gives_the_facing_of_arm_nodes():
    suit = Suit(7)
    arms = [
        BODY_SEGMENTS.index(s)
        for s in ("upper_arm_l", "forearm_l", "hand_l", "upper_arm_r", "forearm_r", "hand_r")
    ]
    sides = ["l"] * 3 + ["r"] * 3
    q_np, _ = suit.npose()
    q_seg_t = qt.from_heading(np.full((200, N), suit.facing))
    for i, s in zip(arms, sides):  # arms out sideways: left +90 deg about x, right -90
        q_seg_t[:, i] = qt.mul(
            q_seg_t[:, i], qt.from_axis_angle([1, 0, 0], np.pi / 2 * (1 if s == "l" else -1))
        )
    q_tp, _ = suit.observe(q_seg_t, np.zeros((200, N, 3)))
    f = facing_from_tpose(mean_orientation(q_np)[arms], mean_orientation(q_tp)[arms], sides)
    expected = suit.facing + suit.delta[arms]
    err = np.rad2deg(np.abs((f - expected + np.pi) % (2 * np.pi) - np.pi))
    assert err.max() < 2.0


def test_refuses_walking_on_the_spot():
    suit = Suit(3)
    q_w, acc_w = suit.walk(distance=0.2)
    with pytest.raises(CalibrationRefused, match="walk at least four steps") as e:
        facing_from_walk(q_w, acc_w, rate_hz=RATE, node_names=BODY_SEGMENTS)
    assert e.value.step == "facing"


def test_refuses_moving_during_the_npose():
    suit = Suit(4)
    q_np, acc_np = suit.npose()
    q_np[100:, 7] = qt.mul(qt.from_axis_angle([0, 1, 0], 0.3), q_np[100:, 7])  # forearm_r lifts
    with pytest.raises(CalibrationRefused, match="forearm_r moved") as e:
        npose_mounting(q_np, 0.0, node_names=BODY_SEGMENTS)
    assert "stand upright and still" in str(e.value)


def test_refuses_a_tpose_without_raised_arms():
    suit = Suit(8)
    q_np, _ = suit.npose()
    m = mean_orientation(q_np)[3:4]
    with pytest.raises(CalibrationRefused, match="raise both arms"):
        facing_from_tpose(m, m, ["l"])


@pytest.mark.parametrize("err_deg", [0.0, 15.0, -40.0])
def test_hinge_facing_recovers_a_knee_node_heading(err_deg):
    from backend.testing.synthetic_walk import walk_truth
    from fusion.calibration.mounting import hinge_facing

    w = walk_truth()
    rng = np.random.default_rng(5)
    delta = rng.uniform(-np.pi, np.pi, len(w.segments))  # every node's own heading reference
    q_node = qt.mul(qt.from_heading(delta), qt.mul(w.q_world_segment, w.q_segment_sensor))
    ip, ic = w.segments.index("thigh_l"), w.segments.index("shank_l")
    q_parent = qt.mul(qt.from_heading(np.full(len(q_node), delta[0])), w.q_world_segment[:, ip])
    qn = mean_orientation(q_node[w.npose, ic])
    h = hinge_facing(q_parent, q_node[:, ic], qn, delta[ic] + np.deg2rad(err_deg), delta[0], rate_hz=RATE)
    err = np.rad2deg((h.facing_rad - delta[ic] + np.pi) % (2 * np.pi) - np.pi)
    assert abs(err) < 0.5
    assert h.off_axis < 0.01 and (err_deg == 0 or h.off_axis_before > 0.1)
