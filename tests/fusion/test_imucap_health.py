"""The imucap filter's per-node diagnostics (``State.health``): closed-form reads of a row, and a
run where one of two still nodes meets a magnet while the other does not."""

from __future__ import annotations

import numpy as np

from fusion.math import quaternion as quat
from fusion.orientation import imucap_filter
from fusion.orientation.imucap_state import S_BIASP, S_MAG_DIP, S_MAG_NORM, S_MAG_REF_DIP, S_MAG_REF_NORM
from tests.fusion.synthetic import signals_from_rates

RATE = 100.0


def test_health_reads_the_rows():
    state = imucap_filter.init_state(3)
    r = state.rows
    # node 0: no reference field yet; node 1: 10 % stronger, dip 5 deg steeper; node 2: as the reference
    r[1, S_MAG_NORM], r[1, S_MAG_REF_NORM] = 55.0, 50.0
    r[1, S_MAG_DIP], r[1, S_MAG_REF_DIP] = np.deg2rad(70.0), np.deg2rad(65.0)
    r[2, S_MAG_NORM] = r[2, S_MAG_REF_NORM] = 48.0
    # bias covariances: diagonal (node 0), and with a correlation (node 1: eigenvalues 3 and 1)
    r[0, S_BIASP : S_BIASP + 9] = np.diag([1e-4, 4e-4, 9e-4]).ravel()
    r[1, S_BIASP : S_BIASP + 9] = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]]).ravel() * 1e-6
    h = state.health()
    np.testing.assert_array_equal(h.mag_reference_known, [False, True, True])
    assert np.isnan(h.mag_norm_deviation[0]) and np.isnan(h.mag_dip_deviation_rad[0])
    np.testing.assert_allclose(h.mag_norm_deviation[1:], [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(h.mag_dip_deviation_rad[1:], [np.deg2rad(5.0), 0.0], atol=1e-12)
    np.testing.assert_allclose(h.bias_sigma_rad_s, [0.03, np.sqrt(3e-6), 0.0], atol=1e-12)
    assert h.bias_rad_s.shape == (3, 3)


def test_health_of_a_still_node_and_of_one_near_a_magnet():
    T = int(30 * RATE)
    q0 = quat.from_axis_angle([0.3, -1, 0.2], 0.9)
    q, gyr, acc, mag = signals_from_rates(q0, np.zeros((T, 3)), RATE)
    rng = np.random.default_rng(5)
    gyr = gyr + np.deg2rad([0.3, -0.2, 0.4]) + rng.normal(0, 0.002, gyr.shape)
    two = [np.stack([x, x], 1) for x in (gyr, acc, mag)]
    state = imucap_filter.init_state(2)
    dt = np.full((T, 2), 1 / RATE)
    imucap_filter.batch(*two, dt, state=state)
    h = state.health()
    assert h.rest_detected.all()
    assert not h.mag_disturbed.any()
    assert h.mag_reference_known.all()
    assert np.abs(h.mag_norm_deviation).max() < 0.02
    assert np.rad2deg(h.bias_sigma_rad_s).max() < 0.1  # from the initial 0.5 deg/s
    # node 1 comes near a magnet for 3 s: 30 uT more, world-fixed, pointing east
    g2, a2, m2 = (x[: int(3 * RATE)].copy() for x in two)
    m2[:, 1] += quat.rotate(quat.conj(q[: int(3 * RATE)]), [30.0, 0.0, 0.0])
    imucap_filter.batch(g2, a2, m2, dt[: int(3 * RATE)], state=state)
    h = state.health()
    np.testing.assert_array_equal(h.mag_disturbed, [False, True])
    assert h.mag_norm_deviation[1] > 0.1
    assert 2.5 < h.mag_rejection_s[1] <= 3.01 and h.mag_rejection_s[0] == 0.0
