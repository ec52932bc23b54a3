import dataclasses

import numpy as np
import pytest

from fusion.displacement import error_state_ins as eskf
from fusion.displacement import error_state_ins_fast as fast
from fusion.displacement import zero_velocity as zv
from fusion.math import quaternion as quat
from fusion.sensor import GRAVITY


def run_reference(gyr, acc, mag, dt, stance, params):
    st = eskf.init_state(1, params)
    q = np.empty((len(gyr), 4))
    p = np.empty((len(gyr), 3))
    for k in range(len(gyr)):
        qk, pk = eskf.update(
            st,
            gyr[k : k + 1],
            acc[k : k + 1],
            None if mag is None else mag[k : k + 1],
            dt[k : k + 1],
            stance[k : k + 1],
            params,
        )
        q[k], p[k] = qk[0], pk[0]
    return q, p, st


ALL_ON = dataclasses.replace(
    eskf.IMUCAP,
    zaru_std=np.deg2rad(2.0),
    hold_heading_std=np.deg2rad(1.0),
    hold_position_std=0.01,
    mag_heading_std=np.deg2rad(5.0),
)


@pytest.mark.parametrize(
    "params",
    [
        eskf.PAPER,
        eskf.IMUCAP,
        ALL_ON,
        dataclasses.replace(eskf.IMUCAP, hold_weight="stance"),
        dataclasses.replace(eskf.IMUCAP, hold_weight="length"),
        dataclasses.replace(eskf.IMUCAP, hold_weight="sample"),
    ],
)
def test_fast_equals_reference_with_every_update(params, footshoe_fast):
    gyr, acc, t = (a[:900] for a in footshoe_fast[:3])
    dt = np.r_[0.005, np.diff(t)]
    stance = zv.detect(gyr, acc, zv.IMUCAP)
    mag = quat.rotate(
        quat.conj(quat.from_rotvec(np.cumsum(gyr * dt[:, None], 0))), np.array([5.0, 20.0, -40.0])
    )
    for m in (None, mag):
        qr, pr, _ = run_reference(gyr, acc, m, dt, stance, params)
        qf, pf = fast.batch(gyr, acc, m, dt, stance, params)
        np.testing.assert_allclose(pf, pr, atol=1e-9)
        np.testing.assert_allclose(qf, qr, atol=1e-9)


def test_zupt_holds_a_biased_still_sensor():
    """A still, tilted sensor with accelerometer bias: ZUPTs keep it within millimetres."""
    T = 2000
    q_true = quat.from_rotvec(np.array([0.2, 0.1, 0.0]))
    acc = quat.rotate(quat.conj(q_true), np.array([0.0, 0.0, GRAVITY])) + [0.05, -0.03, 0.02]
    acc = np.tile(acc, (T, 1))
    gyr = np.tile([0.002, -0.001, 0.003], (T, 1))
    q, p = fast.batch(gyr, acc, None, np.full(T, 0.005), np.ones(T, bool), eskf.IMUCAP)
    assert np.abs(p).max() < 0.005
    q0, p0 = fast.batch(gyr, acc, None, np.full(T, 0.005), np.zeros(T, bool), eskf.IMUCAP)
    assert np.abs(p0).max() > 0.1  # without stance the same data drifts


def test_zaru_estimates_the_gyro_bias_at_rest():
    T = 4000
    bias = np.array([0.01, -0.02, 0.015])
    gyr = np.tile(bias, (T, 1))
    gyr[:100] = 0.0  # the start window sees no bias
    acc = np.tile([0.0, 0.0, GRAVITY], (T, 1))
    p = dataclasses.replace(eskf.IMUCAP, zaru_std=np.deg2rad(0.5))
    _, _, st = run_reference(gyr[:1500], acc[:1500], None, np.full(1500, 0.005), np.ones(1500, bool), p)
    np.testing.assert_allclose(st.b_g[0], bias, atol=np.deg2rad(0.05))


def test_heading_hold_stops_yaw_drift_in_stance():
    T = 1000
    gyr = np.tile([0.0, 0.0, 0.02], (T, 1))  # an unknown yaw bias
    gyr[:100] = 0.0
    acc = np.tile([0.0, 0.0, GRAVITY], (T, 1))
    dt = np.full(T, 0.005)
    on = dataclasses.replace(eskf.IMUCAP, hold_heading_std=np.deg2rad(0.1))
    q_on, _ = fast.batch(gyr, acc, None, dt, np.ones(T, bool), on)
    q_off, _ = fast.batch(gyr, acc, None, dt, np.ones(T, bool), eskf.IMUCAP)
    yaw_on = np.rad2deg(abs(quat.heading(q_on[-1]) - quat.heading(q_on[100])))
    yaw_off = np.rad2deg(abs(quat.heading(q_off[-1]) - quat.heading(q_off[100])))
    assert yaw_off > 4.0  # 0.02 rad/s for 4.5 s
    assert yaw_on < 0.5


def test_magnetometer_sets_heading():
    """Still sensor, field pointing north-east-down: the heading turns the field to north."""
    T = 3000
    acc = np.tile([0.0, 0.0, GRAVITY], (T, 1))
    mag = np.tile([15.0, 15.0, -40.0], (T, 1))  # 45 deg off north in the start frame
    q, _ = fast.batch(np.zeros((T, 3)), acc, mag, np.full(T, 0.005), np.ones(T, bool), eskf.PAPER)
    m_world = quat.rotate(q[-1], mag[-1])
    assert abs(np.rad2deg(np.arctan2(m_world[0], m_world[1]))) < 1.0


def test_params_are_checked():
    with pytest.raises(ValueError, match="acc_noise"):
        eskf.EskfParams(acc_noise=0.0)
    with pytest.raises(ValueError, match="zupt_std"):
        eskf.EskfParams(zupt_std=-1.0)
    with pytest.raises(ValueError, match="n_nodes"):
        eskf.init_state(0)


def test_magnetometer_stops_heading_drift():
    """Still sensor with a yaw gyro bias the start window does not see: the field keeps north."""
    T = 3000
    acc = np.tile([0.0, 0.0, GRAVITY], (T, 1))
    mag = np.tile([15.0, 15.0, -40.0], (T, 1))
    gyr = np.tile([0.0, 0.0, 0.01], (T, 1))
    gyr[:100] = 0.0
    dt = np.full(T, 0.005)
    for params, limit in ((eskf.PAPER, 1.5), (eskf.IMUCAP, 3.0)):
        q, _ = fast.batch(gyr, acc, mag, dt, np.ones(T, bool), params)
        m_world = quat.rotate(q[-1], mag[-1])
        assert abs(np.rad2deg(np.arctan2(m_world[0], m_world[1]))) < limit
    q, _ = fast.batch(gyr, acc, None, dt, np.ones(T, bool), eskf.PAPER)
    assert np.rad2deg(abs(quat.heading(q[-1]) - quat.heading(q[100]))) > 5.0


def test_hold_weight_per_stance_does_not_grow_with_the_stance():
    """After a short swing, a still foot: held per sample, a ten times longer stance pins the
    position far tighter (each sample one more measurement); held per stance, the stance's
    holds weigh about one measurement whatever its length."""
    sd = {}
    for w in eskf.HOLD_WEIGHTS:
        for n in (60, 600):
            T = 150 + 100 + n
            gyr, acc = np.zeros((T, 3)), np.tile([0.0, 0.0, GRAVITY], (T, 1))
            stance = np.ones(T, dtype=bool)
            stance[150:250] = False
            prm = dataclasses.replace(eskf.IMUCAP, hold_position_std=0.01, hold_weight=w)
            rec = fast.batch_record(gyr, acc, None, np.full(T, 0.005), stance, prm)
            sd[w, n] = np.sqrt(rec.P[-1, 6, 6])  # east position std, m
            if n == 60 and w == "duration":  # the reference agrees (per stance: the test above)
                _, _, st = run_reference(gyr, acc, None, np.full(T, 0.005), stance, prm)
                np.testing.assert_allclose(st.P[0], rec.P[-1], atol=1e-12)
                assert st.held[0] == n - 1
    assert sd["sample", 600] < 0.7 * sd["sample", 60]
    assert sd["stance", 600] >= 0.95 * sd["stance", 60]
    assert sd["sample", 60] < sd["duration", 60] < sd["stance", 60]
    with pytest.raises(ValueError, match="hold_weight"):
        dataclasses.replace(eskf.IMUCAP, hold_weight="never")


def _second_stance_information(n_first, n_second, weight, std=0.01):
    """Still start, swing, a stance of ``n_first`` samples, swing, one of ``n_second``: what the
    second stance's holds add to the east position's information (1/m^2) at its end, against
    the same run without holds; the reference's state with the holds."""
    T = 150 + 100 + n_first + 100 + n_second
    gyr, acc = np.zeros((T, 3)), np.tile([0.0, 0.0, GRAVITY], (T, 1))
    stance = np.ones(T, dtype=bool)
    stance[150:250] = False
    stance[250 + n_first : 350 + n_first] = False
    var = {}
    for s in (std, None):
        prm = dataclasses.replace(eskf.IMUCAP, hold_position_std=s, hold_weight=weight)
        rec = fast.batch_record(gyr, acc, None, np.full(T, 0.005), stance, prm)
        var[s] = rec.P[-1, 6, 6], rec.P[350 + n_first - 1, 6, 6]  # end, end of the swing
    prm = dataclasses.replace(eskf.IMUCAP, hold_position_std=std, hold_weight=weight)
    _, _, st = run_reference(gyr, acc, None, np.full(T, 0.005), stance, prm)
    np.testing.assert_allclose(st.P[0, 6, 6], var[std][0], rtol=1e-9)
    # the holds are relative to the stance's start: information added since the swing ended
    gain_hold = 1 / var[std][0] - 1 / var[std][1]
    gain_none = 1 / var[None][0] - 1 / var[None][1]
    return gain_hold - gain_none, st


def test_hold_weight_by_length_spreads_one_measurement_over_the_expected_stance():
    """By the expected length: a slow gait's stances (600 samples) are held about as much as a
    running gait's (20), about one measurement of 0.01 m (1e4 / m^2), where per sample they
    are held far tighter; the expected length is learned from the previous stance, so a short
    stance after a long one is held loosely from its first sample."""
    slow, st = _second_stance_information(600, 600, "length")
    running, _ = _second_stance_information(20, 20, "length")
    assert st.last_held[0] == 599
    assert 0.5 < slow / running < 2.0
    assert 3e3 < running < 3e4
    per_sample = [_second_stance_information(n, n, "sample")[0] for n in (600, 20)]
    assert per_sample[0] > 5 * per_sample[1]
    after_long, _ = _second_stance_information(600, 20, "length")
    assert after_long < 0.8 * running  # per stance ("stance"): 0.96


def test_hold_weight_walk_holds_a_slow_stance_looser_than_a_running_one():
    """As a random walk (imucap's default): a stance's holds weigh about one measurement of
    variance ``std^2 tau`` over its ``tau`` seconds, so a 3 s stance (600 samples) is held 30
    times less than a 0.1 s one (20 samples) in the ideal (measured here about 7 times): 0.06 m/sqrt(s) over 0.1 s is about 0.019 m
    (2.8e3 / m^2)."""
    assert eskf.IMUCAP.hold_weight == "walk"
    slow, st = _second_stance_information(600, 600, "walk", std=0.06)
    running, _ = _second_stance_information(20, 20, "walk", std=0.06)
    assert st.last_held[0] == 599
    assert 1e3 < running < 1e4
    assert slow < 0.25 * running  # ("length": 1.3 times, "sample": 9 times more)
