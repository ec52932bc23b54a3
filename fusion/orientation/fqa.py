"""Factored Quaternion Algorithm (Yun, Bachmann & McGhee, IEEE TIM 2008; paper ref. [20]).

Attitude from one accelerometer and magnetometer sample, factored as
``q_world_sensor = q_azimuth * q_elevation * q_roll`` with every factor computed from
half-angle identities of the measured vectors (no inverse trigonometry). Adapted to this
project's frames: world ENU (z up, y magnetic north), the accelerometer reads +g along
the sensor axis that points up.

Used to initialise the complementary filter and as its reference (paper section 2.3).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion.math.qscalar import qmul, qrot

__all__ = ["fqa", "fqa_scalar"]


@njit(cache=True)
def _half(sin_a, cos_a):
    """(cos(a/2), sin(a/2)) from sin(a), cos(a), a in (-pi, pi]."""
    c = math.sqrt(max(0.0, 0.5 * (1.0 + cos_a)))
    s = math.sqrt(max(0.0, 0.5 * (1.0 - cos_a)))
    if sin_a < 0.0:
        s = -s
    return c, s


@njit(cache=True)
def fqa_scalar(ax, ay, az, mx, my, mz, has_mag, yaw_c, yaw_s):
    """``q_world_sensor`` from one sample. Without a magnetometer the heading is taken from
    ``(cos(yaw/2), sin(yaw/2)) = (yaw_c, yaw_s)``."""
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if an == 0.0:
        return 1.0, 0.0, 0.0, 0.0
    ax /= an
    ay /= an
    az /= an
    # elevation (pitch, about y): a_x = -sin(pitch)
    sin_p = -ax
    cos_p = math.sqrt(max(0.0, 1.0 - sin_p * sin_p))
    # roll (about x): a_y = cos(p) sin(r), a_z = cos(p) cos(r)
    if cos_p > 1e-9:
        sin_r = ay / cos_p
        cos_r = az / cos_p
    else:
        sin_r, cos_r = 0.0, 1.0
    cp, sp = _half(sin_p, cos_p)
    cr, sr = _half(sin_r, cos_r)
    qe = qmul(cp, 0.0, sp, 0.0, cr, sr, 0.0, 0.0)  # q_elevation * q_roll
    if has_mag:
        ml = qrot(qe[0], qe[1], qe[2], qe[3], mx, my, mz)
        hn = math.sqrt(ml[0] * ml[0] + ml[1] * ml[1])
        if hn > 0.0:
            # azimuth psi turns the horizontal field onto +y (north):
            # cos(psi) = m_y / |m_h|, sin(psi) = m_x / |m_h|
            yaw_c, yaw_s = _half(ml[0] / hn, ml[1] / hn)
    return qmul(yaw_c, 0.0, 0.0, yaw_s, qe[0], qe[1], qe[2], qe[3])


@njit(cache=True)
def _fqa_many(acc, mag, has_mag, out):
    for i in range(acc.shape[0]):
        mx = my = mz = 0.0
        if has_mag:
            mx, my, mz = mag[i, 0], mag[i, 1], mag[i, 2]
        q = fqa_scalar(acc[i, 0], acc[i, 1], acc[i, 2], mx, my, mz, has_mag, 1.0, 0.0)
        for k in range(4):
            out[i, k] = q[k]


def fqa(acc, mag=None) -> np.ndarray:
    """Vectorised FQA: ``acc (..., 3)`` m/s^2 and ``mag (..., 3)`` uT to ``q_world_sensor (..., 4)``.

    Without ``mag`` the heading is zero (the sensor x axis projected on the horizontal
    points east).
    """
    acc = np.asarray(acc, dtype=float)
    if acc.shape[-1:] != (3,):
        raise ValueError(f"acc must have a last axis of 3, got {acc.shape}")
    flat = np.ascontiguousarray(acc.reshape(-1, 3))
    if mag is not None:
        mag = np.asarray(mag, dtype=float)
        if mag.shape != acc.shape:
            raise ValueError(f"mag shape {mag.shape} differs from acc shape {acc.shape}")
        mflat = np.ascontiguousarray(mag.reshape(-1, 3))
    else:
        mflat = np.zeros((1, 3))
    out = np.empty((flat.shape[0], 4))
    _fqa_many(flat, mflat, mag is not None, out)
    return out.reshape(acc.shape[:-1] + (4,))
