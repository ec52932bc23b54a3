"""The paper's complementary + Kalman method (section 2.3, eq. 16-19).

Reading (see ``docs/orientation.md``). Eq. 18 gives a 2x2 process noise
``Q = diag(q_acc, q_gyro)`` and a scalar ``R = r_meas``: the state of each Kalman filter is
an (angle, gyro bias) pair and its measurement one angle. These are the equations and
the very names of the widely used per-axis Kalman filter for MPU-class IMUs (TKJ
Electronics' "KalmanFilter", Q_angle 0.001, Q_bias 0.003). Eq. 19 is its recursion:
predict the angle with the bias-corrected rate, correct it with the gain ``K`` towards the
measurement ``y_k``; the measurement is the complementary filter's attitude (eq. 16-17),
which the paper says "can be further corrected by using the Kalman filter".

Euler angles would make three such filters singular at +-90 deg pitch and wrap at
+-180 deg, so the three (angle, bias) filters run on the sensor axes in error form:

- predict: ``q- = q * exp(0.5 (y_g - b) dt)``; per axis the TKJ covariance step
  ``P00 += dt (dt P11 - P01 - P10 + q_acc)``, ``P01 -= dt P11``, ``P10 -= dt P11``,
  ``P11 += q_gyro dt``;
- innovation: the rotation vector ``y = log(q-^-1 * q_cf)`` (sensor frame), one
  component per filter;
- correct (eq. 19): the rotation vector
  ``K0 y`` turns ``q-``, ``b += K1 y``, with ``K = P[:, 0] / (P00 + r_meas)`` and the
  TKJ covariance update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from fusion.math.kernel_io import run_batch, run_step
from fusion.math.qscalar import qexp_step, qmul
from fusion.orientation import complementary
from fusion.orientation.complementary import cf_step
from fusion.orientation.samples import node_sample

__all__ = ["Params", "State", "init_state", "update", "batch", "kernel"]


@dataclass(frozen=True)
class Params:
    """Eq. 18 noise parameters (paper values) and the complementary filter feeding it."""

    q_acc: float = 0.001
    """Process noise of the angle state, rad^2/s (the paper's q_acc)."""
    q_gyro: float = 0.003
    """Process noise of the gyro bias state, (rad/s)^2/s (the paper's q_gyro)."""
    r_meas: float = 0.001
    """Measurement noise of the angle measurement, rad^2 (the paper's r_meas)."""
    cf: complementary.Params = complementary.Params()
    """The complementary filter of eq. 16-17 whose output is the measurement."""

    def as_array(self) -> np.ndarray:
        if min(self.q_acc, self.q_gyro) < 0 or self.r_meas <= 0:
            raise ValueError("q_acc and q_gyro must be >= 0 and r_meas > 0")
        return np.concatenate([[self.q_acc, self.q_gyro, self.r_meas], self.cf.as_array()])


# state row: q (4), b (3), P per axis (3 x [P00, P01 = P10, P11]), started (1), then the
# complementary filter's own row
S_Q, S_B, S_P, S_STARTED, S_CF = 0, 4, 7, 16, 17
ROW = S_CF + complementary.STATE_SIZE


@dataclass
class State:
    rows: np.ndarray  # (N, ROW)

    @property
    def bias(self) -> np.ndarray:
        return self.rows[:, S_B : S_B + 3].copy()


@njit(cache=True)
def kernel(rows, p, gyr, acc, mag, has_mag, dt, out):
    """The compiled loop over ``(T, N)`` samples, time outermost (arguments:
    :class:`fusion.orientation.contract.OrientationKernel`): per sample the complementary
    filter's step, then the three (angle, bias) Kalman filters of eq. 18-19."""
    q_acc, q_gyro, r_meas = p[0], p[1], p[2]
    pcf = p[3:]
    qcf = np.empty(4)
    y = np.empty(3)
    for t in range(gyr.shape[0]):
        for n in range(gyr.shape[1]):
            s = rows[n]
            gx, gy, gz, ax, ay, az, mx, my, mz = node_sample(gyr, acc, mag, has_mag, t, n)
            h = dt[t, n]
            cf_step(s[S_CF:], pcf, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, h, qcf)
            if s[S_STARTED] == 0.0:
                s[:S_CF] = 0.0
                s[S_Q : S_Q + 4] = qcf
                s[S_STARTED] = 1.0
                out[t, n] = qcf
                continue
            # predict: eq. 19's Phi x, the attitude turned by the bias-corrected rate
            q = qexp_step(s[0], s[1], s[2], s[3], gx - s[S_B], gy - s[S_B + 1], gz - s[S_B + 2], h)
            # measurement y_k - C x: rotation vector from the prediction to the CF attitude
            e = qmul(q[0], -q[1], -q[2], -q[3], qcf[0], qcf[1], qcf[2], qcf[3])
            sign = 1.0 if e[0] >= 0.0 else -1.0
            vn = math.sqrt(e[1] * e[1] + e[2] * e[2] + e[3] * e[3])
            k = 2.0 * math.atan2(vn, sign * e[0]) / vn * sign if vn > 1e-12 else 2.0 * sign
            y[0], y[1], y[2] = k * e[1], k * e[2], k * e[3]
            for i in range(3):
                o = S_P + 3 * i
                p00, p01, p11 = s[o], s[o + 1], s[o + 2]
                # covariance prediction with Q = diag(q_acc, q_gyro) (eq. 18)
                p00 += h * (h * p11 - 2.0 * p01 + q_acc)
                p01 -= h * p11
                p11 += q_gyro * h
                # gain and correction (eq. 19)
                S = p00 + r_meas
                k0 = p00 / S
                k1 = p01 / S
                s[S_B + i] += k1 * y[i]
                y[i] *= k0
                s[o] = p00 - k0 * p00
                s[o + 1] = p01 - k0 * p01
                s[o + 2] = p11 - k1 * p01
            q = qexp_step(q[0], q[1], q[2], q[3], y[0], y[1], y[2], 1.0)
            sign = 1.0 if q[0] >= 0.0 else -1.0
            for i in range(4):
                s[i] = sign * q[i]
                out[t, n, i] = s[i]


def init_state(n_nodes: int, params: Params = Params()) -> State:
    return State(rows=np.zeros((n_nodes, ROW + complementary.STATE_SIZE)))


def update(state: State, gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """One step for N nodes: inputs ``(N, 3)``; returns ``q_world_sensor (N, 4)``."""
    return run_step(kernel, state.rows, params.as_array(), gyr, acc, mag, dt)


def batch(gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """``(T, N, 3)`` inputs, ``dt (T, N)`` s; returns ``(T, N, 4)``."""
    return run_batch(kernel, init_state(np.shape(gyr)[1]).rows, params.as_array(), gyr, acc, mag, dt)
