import numpy as np
import pytest

from fusion import METHODS, OrientationFilter, estimate_orientation
from fusion.evaluation.orientation_metrics import error_angles_deg
from fusion.math import quaternion as quat
from fusion.orientation import imucap_filter
from fusion.orientation.fqa import fqa
from tests.fusion.synthetic import M_WORLD, signals_from_rates, smooth_random_rates

RATE = 100.0


def deg_err(q, q_true):
    return np.rad2deg(quat.angle_between(q, q_true))


def test_fqa_recovers_random_attitudes():
    rng = np.random.default_rng(1)
    q = quat.random_quat(rng, 500)
    acc = quat.rotate(quat.conj(q), [0, 0, 9.81])
    mag = quat.rotate(quat.conj(q), M_WORLD)
    assert deg_err(fqa(acc, mag), q).max() < 1e-6
    # without a magnetometer only the inclination is defined
    _, _, incl = error_angles_deg(fqa(acc), q)
    assert incl.max() < 1e-4  # arccos near 1 resolves about 1e-6 deg


def test_gyro_integration_follows_a_constant_rotation_exactly():
    T = 500
    w = np.tile([0.3, -0.2, 0.5], (T, 1))
    q0 = quat.from_axis_angle([1, 2, 3], 0.7)
    q, gyr, acc, mag = signals_from_rates(q0, w, RATE)
    est = estimate_orientation(gyr, acc, mag, rate_hz=RATE, method="gyro")
    assert deg_err(est, q).max() < 1e-6


@pytest.mark.parametrize("method", ["cf", "paper", "imucap"])
def test_filters_track_a_random_rotation_without_noise(method):
    rng = np.random.default_rng(2)
    T = 3000
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    est = estimate_orientation(gyr, acc, mag, rate_hz=RATE, method=method)
    assert deg_err(est, q)[10:].max() < 1.0


def test_imucap_estimates_gyro_bias_at_rest_and_gyro_drifts():
    T = int(60 * RATE)
    bias = np.deg2rad([0.6, -0.4, 0.8])
    q0 = quat.from_axis_angle([0.3, -1, 0.2], 0.9)
    q, gyr, acc, mag = signals_from_rates(q0, np.zeros((T, 3)), RATE)
    rng = np.random.default_rng(3)
    gyr = gyr + bias + rng.normal(0, 0.002, gyr.shape)
    acc = acc + rng.normal(0, 0.02, acc.shape)
    f = OrientationFilter(1, "imucap")
    for k in range(T):
        est = f.update(gyr[k], acc[k], mag[k], 1 / RATE)
    np.testing.assert_allclose(f.state.bias[0], bias, atol=np.deg2rad(0.05))
    assert f.state.rest_detected[0]
    assert deg_err(est[0], q[-1]) < 0.5
    drift = deg_err(estimate_orientation(gyr, acc, mag, rate_hz=RATE, method="gyro")[-1], q[-1])
    assert drift > 30  # 1.1 deg/s for 60 s


def test_imucap_rejects_a_magnetic_disturbance():
    rng = np.random.default_rng(4)
    T = int(120 * RATE)
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE, 0.8), RATE)
    # the sensor moves near a magnet from 40 s to 80 s: a disturbance of 20-40 uT whose
    # direction changes (a field that is not homogeneous, so never taken as a new Earth field)
    tt = np.arange(T) / RATE
    dist = 30.0 * np.stack([np.sin(0.5 * tt), np.cos(0.3 * tt), 0.3 * np.sin(0.7 * tt)], 1)
    dist[: int(40 * RATE)] = 0.0
    dist[int(80 * RATE) :] = 0.0
    mag_d = mag + quat.rotate(quat.conj(q), dist)
    err_imucap = deg_err(estimate_orientation(gyr, acc, mag_d, rate_hz=RATE, method="imucap"), q)
    err_cf = deg_err(estimate_orientation(gyr, acc, mag_d, rate_hz=RATE, method="cf"), q)
    window = slice(int(45 * RATE), int(80 * RATE))
    assert err_imucap[window].max() < 5.0  # small disturbances below the thresholds pass
    assert err_cf[window].max() > 10.0
    # the filter says so while it happens
    state = imucap_filter.init_state(1)
    args = (gyr[:, None], acc[:, None], mag_d[:, None], np.full((T, 1), 1 / RATE))
    imucap_filter.batch(*(a[: int(60 * RATE)] for a in args), state=state)
    assert state.mag_disturbed[0]
    imucap_filter.batch(*(a[int(60 * RATE) :] for a in args), state=state)
    assert not state.mag_disturbed[0]


def test_cf_lowpass_rejects_sustained_centripetal_acceleration():
    # a level sensor carried round a circle (1 Hz, 3 m/s^2): the raw accelerometer tilts by
    # 17 deg in a direction that turns; averaged in the gyro-integration frame it is gravity again
    from fusion.orientation import complementary

    T = int(70 * RATE)
    tt = np.arange(T) / RATE
    q_true = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    a_lin = 3.0 * np.stack([np.cos(2 * np.pi * tt), np.sin(2 * np.pi * tt), np.zeros(T)], 1)
    a_lin[: int(10 * RATE)] = 0.0  # still for 10 s, then round and round
    acc = a_lin + [0.0, 0.0, 9.81]
    mag = np.tile(M_WORLD, (T, 1))
    args = (np.zeros((T, 1, 3)), acc[:, None], mag[:, None], np.full((T, 1), 1 / RATE))
    late = slice(int(10 * RATE), T)
    err_lp = deg_err(complementary.batch(*args)[:, 0], q_true)[late]
    err_raw = deg_err(complementary.batch(*args, complementary.Params(acc_tau=0.0))[:, 0], q_true)[late]
    assert err_lp.max() < 0.4  # measured 0.19 deg; 0.53 with the raw sample
    assert err_raw.max() > 2.0 * err_lp.max()
    with pytest.raises(ValueError, match="acc_tau"):
        complementary.batch(*args, complementary.Params(acc_tau=-1.0))


def test_imucap_6d_mode_keeps_inclination_and_heading_follows_gyro():
    rng = np.random.default_rng(5)
    T = int(60 * RATE)
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    est = estimate_orientation(gyr, acc, None, rate_hz=RATE, method="imucap")
    _, heading, incl = error_angles_deg(est, q)
    assert incl[10:].max() < 0.5
    # the heading keeps its initial (arbitrary) offset: no drift without gyro errors
    assert np.ptp(heading[10:]) < 0.5


def test_irregular_time_steps_and_gaps():
    rng = np.random.default_rng(6)
    T = 8000
    dt = rng.uniform(0.5, 1.5, T) / RATE
    t = np.cumsum(dt)
    w = smooth_random_rates(rng, T, RATE)
    # exact signals for the irregular steps
    dq = quat.from_rotvec(w * dt[:, None])
    q = np.empty((T, 4))
    cur = quat.random_quat(rng)
    for k in range(T):
        if k:
            cur = quat.normalize(quat.mul(cur, dq[k]))
        q[k] = cur
    acc = quat.rotate(quat.conj(q), [0, 0, 9.81])
    mag = quat.rotate(quat.conj(q), M_WORLD)
    est = estimate_orientation(w, acc, mag, t=t, method="imucap")
    assert deg_err(est, q)[10:].max() < 1.0
    # drop 2 s of samples: the filter must re-converge within half a second
    keep = np.ones(T, bool)
    keep[3000:3200] = False
    est_gap = estimate_orientation(w[keep], acc[keep], mag[keep], t=t[keep], method="imucap")
    err = deg_err(est_gap, q[keep])
    settle = int(0.5 * RATE)
    assert err[3000 + settle :].max() < 2.0, err[3000 : 3000 + settle].max()


@pytest.mark.parametrize("method", list(METHODS))
def test_streaming_equals_batch_and_nodes_are_independent(method):
    rng = np.random.default_rng(7)
    T, N = 400, 3
    sig = [
        signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE) for _ in range(N)
    ]
    gyr = np.stack([s[1] for s in sig], 1) + 0.01
    acc = np.stack([s[2] for s in sig], 1)
    mag = np.stack([s[3] for s in sig], 1)
    many = estimate_orientation(gyr, acc, mag, rate_hz=RATE, method=method)
    assert many.shape == (T, N, 4)
    one = estimate_orientation(gyr[:, 1], acc[:, 1], mag[:, 1], rate_hz=RATE, method=method)
    np.testing.assert_allclose(many[:, 1], one, atol=1e-12)
    f = OrientationFilter(N, method)
    stream = np.stack([f.update(gyr[k], acc[k], mag[k], 1 / RATE) for k in range(T)])
    np.testing.assert_allclose(stream, many, atol=1e-12)


def test_compiled_imucap_matches_the_uncompiled_reference():
    rng = np.random.default_rng(8)
    T = 600
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    gyr = gyr + rng.normal(0, 0.01, gyr.shape)
    acc = acc + rng.normal(0, 0.3, acc.shape)
    args = (gyr[:, None], acc[:, None], mag[:, None], np.full((T, 1), 1 / RATE))
    np.testing.assert_allclose(imucap_filter.batch(*args), imucap_filter.batch_reference(*args), atol=1e-10)


def test_compiled_imucap_runs_nodes_in_pairs_as_the_reference_runs_each():
    """The batch loop steps nodes two at a time (``step_pair``); each node's events (a bad or
    long time step, a hole, a corrupt or missing sample, a rest) take its own branches while
    its partner's do not, and every output equals the uncompiled reference's."""
    rng = np.random.default_rng(11)
    T, N = 900, 5
    sig = [
        signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE) for _ in range(N)
    ]
    gyr = np.stack([s[1] for s in sig], 1) + rng.normal(0, 0.01, (T, N, 3))
    acc = np.stack([s[2] for s in sig], 1) + rng.normal(0, 0.3, (T, N, 3))
    mag = np.stack([s[3] for s in sig], 1) + rng.normal(0, 0.5, (T, N, 3))
    dt = np.full((T, N), 1 / RATE) * rng.uniform(0.98, 1.02, (T, N))
    gyr[500:800, 3] = 0.002  # node 3 rests (its partner, node 2, moves)
    acc[500:800, 3] = acc[500, 3]
    dt[100, 0] = np.nan  # bad time steps skip a sample
    dt[110, 1] = -1.0
    dt[200, 1] = 3.5 / RATE  # a hole
    dt[300, 2] = 1.0  # a gap
    gyr[150, 0, 1] = np.nan
    acc[160, 1] = np.inf
    acc[170:175, 2] = 0.0
    mag[180, 3, 2] = np.nan
    mag[190:195, 4] = 0.0
    mag[400:450, 0, 2] += 40.0  # a magnetic disturbance on node 0 only
    compiled = imucap_filter.batch(gyr, acc, mag, dt)
    np.testing.assert_array_equal(compiled, imucap_filter.batch_reference(gyr, acc, mag, dt))
    assert np.all(np.isfinite(compiled))


def test_bad_input_raises():
    g = np.zeros((10, 3))
    with pytest.raises(ValueError, match="unknown orientation method"):
        estimate_orientation(g, g, rate_hz=100, method="kalman9000")
    with pytest.raises(ValueError, match="rate_hz"):
        estimate_orientation(g, g)
    with pytest.raises(ValueError, match="NaN"):
        bad = g.copy()
        bad[3, 1] = np.nan
        estimate_orientation(g, bad, rate_hz=100)
    with pytest.raises(ValueError, match="shape"):
        estimate_orientation(g, np.zeros((10, 4)), rate_hz=100)
    with pytest.raises(ValueError, match="increase"):
        estimate_orientation(g, g, t=np.r_[0, 1, 2, 2, 3, 4, 5, 6, 7, 8] * 0.01)


def test_parallel_kernel_matches_the_serial_one():
    rng = np.random.default_rng(9)
    T, N = 300, 5
    gyr = rng.normal(0, 1, (T, N, 3))
    acc = rng.normal([0, 0, 9.81], 1, (T, N, 3))
    mag = rng.normal([0, 20, -40], 2, (T, N, 3))
    dt = np.full((T, N), 0.01)
    from fusion.math.kernel_io import run_batch

    p = imucap_filter.Params().as_array()
    serial = run_batch(imucap_filter.kernel, imucap_filter.init_state(N).rows, p, gyr, acc, mag, dt)
    parallel = run_batch(
        imucap_filter.kernel_parallel, imucap_filter.init_state(N).rows, p, gyr, acc, mag, dt
    )
    np.testing.assert_array_equal(serial, parallel)


def test_imucap_streaming_skips_non_finite_samples():
    rng = np.random.default_rng(10)
    T = 300
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    f = OrientationFilter(2, "imucap")
    for k in range(T):
        g = np.stack([gyr[k], gyr[k]])
        a = np.stack([acc[k], acc[k]])
        m = np.stack([mag[k], mag[k]])
        if k == 0 or k % 50 == 7:
            g[1, 0] = np.nan  # node 1 gets a corrupt gyro sample now and then
        if k % 50 == 9:
            m[1, 2] = np.inf
        out = f.update(g, a, m, 1 / RATE)
        assert np.all(np.isfinite(out))
        np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-9)
    assert deg_err(out[1], q[-1]) < 1.0


def test_every_method_provides_the_orientation_contract():
    from dataclasses import FrozenInstanceError

    from fusion.orientation import OrientationMethod, method_module

    for name in METHODS:
        mod = method_module(name)
        assert isinstance(mod, OrientationMethod)
        params = mod.Params()
        with pytest.raises(FrozenInstanceError):
            params.__setattr__(next(iter(vars(params))), None)
        assert params.as_array().ndim == 1
        state = mod.init_state(3, params)
        assert isinstance(state, mod.State) and state.rows.shape[0] == 3
