"""Synthetic IMU signals with known truth for the filter tests."""

from __future__ import annotations

import numpy as np

from fusion.math import quaternion as quat
from fusion.sensor import GRAVITY

M_WORLD = np.array([0.0, 20.0, -44.0])  # uT, ENU, a northern-hemisphere field (dip ~65 deg)


def signals_from_rates(q0, w_body: np.ndarray, rate_hz: float, m_world=M_WORLD):
    """Exact signals of a rotation with body rates ``w_body (T, 3)`` rad/s starting at ``q0``.

    Returns ``q_true (T, 4)``, ``gyr``, ``acc`` (gravity only), ``mag``; sample k of the
    gyro turns ``q_true[k-1]`` into ``q_true[k]``.
    """
    dt = 1.0 / rate_hz
    dq = quat.from_rotvec(w_body * dt)
    q = np.empty((len(w_body), 4))
    cur = np.asarray(q0, dtype=float)
    for k in range(len(w_body)):
        if k:
            cur = quat.normalize(quat.mul(cur, dq[k]))
        q[k] = cur
    q_c = quat.conj(q)
    acc = quat.rotate(q_c, np.array([0.0, 0.0, GRAVITY]))
    mag = quat.rotate(q_c, np.asarray(m_world, dtype=float))
    return q, w_body.copy(), acc, mag


def smooth_random_rates(rng, T: int, rate_hz: float, amp_rad_s: float = 1.5) -> np.ndarray:
    """Band-limited random body rates ``(T, 3)``."""
    from scipy.ndimage import gaussian_filter1d

    w = rng.standard_normal((T, 3))
    w = gaussian_filter1d(w, sigma=0.3 * rate_hz, axis=0)
    return amp_rad_s * w / np.std(w, axis=0)
