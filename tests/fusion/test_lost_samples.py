"""Lost samples: the imucap filter across holes of a few samples (bursty WiFi loss).

Before these fixes, 10 % loss in bursts of 3 gave 2.0 deg RMS on the noise-free rotation
below (0.23 deg with independent loss), and the accelerometer low-pass wandered by up to
+-1.2 m/s^2 on a constant input whenever the sample time changed.
"""

import numpy as np

from fusion import estimate_orientation
from fusion.math import quaternion as quat
from fusion.math.lowpass import butter2_coeffs, butter2_init_state, butter2_retime, butter2_step
from tests.fusion.synthetic import signals_from_rates, smooth_random_rates

RATE = 100.0


def _bursty_keep(rng, T, loss, burst):
    leave = 1.0 / burst
    enter = loss * leave / (1.0 - loss)
    bad = False
    lost = np.zeros(T, bool)
    for k in range(T):
        bad = (rng.random() >= leave) if bad else (rng.random() < enter)
        lost[k] = bad
    lost[0] = False
    return ~lost


def _low_pass(x, dt, retime):
    c = np.zeros(5)
    st = np.zeros(2)
    butter2_coeffs(3.0, dt[0], c)
    y = x[0]
    butter2_init_state(y, st, 0, c)
    out = np.empty(len(x))
    for k in range(len(x)):
        if k and dt[k] != dt[k - 1]:
            old = c.copy()
            butter2_coeffs(3.0, dt[k], c)
            if retime:
                butter2_retime(st, 0, y, old[0], old[3], old[4], c, dt[k] / dt[k - 1])
        y = butter2_step(x[k], st, 0, c)
        out[k] = y
    return out


def test_butterworth_low_pass_carries_over_to_a_new_sample_time():
    rng = np.random.default_rng(0)
    dt = 0.01 * rng.choice([1, 1, 1, 1, 1, 1, 4], 3000)
    const = np.full(3000, 9.81)
    np.testing.assert_allclose(_low_pass(const, dt, retime=True), 9.81, atol=1e-9)
    assert np.abs(_low_pass(const, dt, retime=False) - 9.81).max() > 0.1  # what it did before
    # a slow signal is followed as well as with a regular sample time
    t = np.cumsum(dt)
    x = 9.81 + np.sin(2 * np.pi * 0.02 * t)
    regular = np.interp(
        t,
        np.arange(0, t[-1] + 0.01, 0.01),
        _low_pass(
            9.81 + np.sin(2 * np.pi * 0.02 * np.arange(0, t[-1] + 0.01, 0.01)),
            np.full(int(round(t[-1] / 0.01)) + 1, 0.01),
            retime=True,
        ),
    )
    assert np.abs(_low_pass(x, dt, retime=True) - regular).max() < 0.02


def test_imucap_filter_across_bursts_of_lost_samples():
    rng = np.random.default_rng(8)
    T = 6000
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    t = np.arange(T) / RATE
    for loss, burst, limit_deg in ((0.1, 1.0, 0.5), (0.1, 3.0, 1.0), (0.3, 3.0, 1.0)):
        keep = _bursty_keep(rng, T, loss, burst)
        est = estimate_orientation(gyr[keep], acc[keep], mag[keep], t=t[keep], method="imucap")
        err = np.rad2deg(quat.angle_between(est, q[keep]))[500:]
        assert np.sqrt(np.mean(err**2)) < limit_deg, (loss, burst)


def test_regular_sample_times_are_untouched_by_the_hole_logic():
    rng = np.random.default_rng(9)
    T = 2000
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    est = estimate_orientation(gyr, acc, mag, rate_hz=RATE, method="imucap")
    assert np.rad2deg(quat.angle_between(est, q))[10:].max() < 0.05
