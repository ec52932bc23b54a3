"""Scalar quaternion helpers for the compiled (numba) filter kernels.

Same conventions as :mod:`fusion.math.quaternion` (wxyz, Hamilton), written on scalars so
that the kernels allocate nothing per sample.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["qmul", "qrot", "qexp_step", "qnormalize", "wrap_pi"]


@njit(cache=True, error_model="numpy")
def qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product a * b."""
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@njit(cache=True, error_model="numpy")
def qrot(q0, q1, q2, q3, x, y, z):
    """Rotate (x, y, z) by the unit quaternion q: q v q*."""
    tx = 2.0 * (q2 * z - q3 * y)
    ty = 2.0 * (q3 * x - q1 * z)
    tz = 2.0 * (q1 * y - q2 * x)
    return (
        x + q0 * tx + q2 * tz - q3 * ty,
        y + q0 * ty + q3 * tx - q1 * tz,
        z + q0 * tz + q1 * ty - q2 * tx,
    )


@njit(cache=True, error_model="numpy")
def qexp_step(q0, q1, q2, q3, wx, wy, wz, dt):
    """``q * exp(0.5 * w * dt)`` for a body-frame rate w (rad/s), normalised (paper eq. 5-6)."""
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    if wn * dt < 1e-15:
        return q0, q1, q2, q3
    c = math.cos(0.5 * wn * dt)
    k = math.sin(0.5 * wn * dt) / wn
    r = qmul(q0, q1, q2, q3, c, k * wx, k * wy, k * wz)
    return qnormalize(r[0], r[1], r[2], r[3])


@njit(cache=True, error_model="numpy")
def qnormalize(q0, q1, q2, q3):
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    return q0 / n, q1 / n, q2 / n, q3 / n


@njit(cache=True, error_model="numpy")
def wrap_pi(a):
    """Wrap an angle to [-pi, pi]."""
    if a > math.pi:
        a -= 2.0 * math.pi
    elif a < -math.pi:
        a += 2.0 * math.pi
    return a
