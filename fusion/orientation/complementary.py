"""The paper's quaternion complementary filter (section 2.3, eq. 16-17).

Reading of the equations (see ``docs/orientation.md``):

- reference ``Q = q_ref``: the FQA attitude of the accelerometer and the magnetometer
  (without a magnetometer, FQA's inclination with the filter's own heading); the
  accelerometer low-passed in the gyro-integration frame (``acc_tau``) by default, the
  current sample with ``acc_tau=0``;
- error (eq. 16): ``Q~ = q_hat^-1 * q_ref``, taken with a non-negative scalar part; its
  vector part ``q~`` is half the small rotation, in the sensor frame, that takes the
  estimate to the reference;
- eq. 17: ``dq_hat/dt = 1/2 q_hat * (0, beta)`` with ``beta = y_g - b_hat + k_p q~`` and the
  bias estimate as the integral ``b_hat = -k_i int q~ dt`` (the paper writes
  ``b_hat = -k_i q~``; a proportional bias would double the proportional term, so the
  usual PI reading of Mahony's filter is implemented);
- the first sample initialises ``q_hat`` from FQA.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from fusion.math.kernel_io import run_batch, run_step
from fusion.math.qscalar import qexp_step, qmul, qrot, wrap_pi
from fusion.orientation.fqa import fqa_scalar
from fusion.orientation.samples import node_sample
from fusion.sensor import GRAVITY

__all__ = ["Params", "State", "init_state", "update", "batch", "kernel", "cf_step"]


@dataclass(frozen=True)
class Params:
    """Gains of eq. 17."""

    k_p: float = 0.2
    """Proportional gain, 1/s: an error of angle a is corrected at ``k_p a / 2`` rad/s."""
    k_i: float = 0.002
    """Integral (bias) gain, 1/s^2."""
    bias_clip: float = 5.0
    """Largest bias estimate, deg/s."""
    acc_gate: float = math.inf
    """The reference is used only while ``| |acc| - g | <= acc_gate * g`` (unitless; default
    off). Off since the low-pass (``acc_tau``): a hard gate keeps exactly the
    samples whose linear acceleration happens to leave the norm near g, and biases the tilt."""
    level_mag: bool = True
    """Take the reference azimuth from the field levelled with the estimate's inclination
    instead of FQA's own (from the accelerometer)."""
    mag_gate: float = 0.1
    """The magnetometer enters the reference only while its norm is within this fraction
    of the first sample's (unitless); otherwise the field is disturbed."""
    acc_tau: float = 3.0
    """s, time constant of the low-pass applied to the accelerometer before it enters the
    reference (0: the raw sample, as the paper writes). The low-pass runs in the frame of
    bias-corrected gyro integration alone (nearly inertial over seconds): linear acceleration
    integrates to a velocity change, which stays bounded, so it averages out there while
    gravity does not, and no correction of ``q_hat`` feeds back into it (VQF's quasi-inertial
    low-pass, Laidig & Seel 2023; 3 s is VQF's default)."""

    def as_array(self) -> np.ndarray:
        if min(self.k_p, self.k_i, self.bias_clip, self.acc_gate, self.mag_gate, self.acc_tau) < 0:
            raise ValueError("complementary filter gains, gates and acc_tau must be non-negative")
        return np.array(
            [
                self.k_p,
                self.k_i,
                math.radians(self.bias_clip),
                self.acc_gate,
                float(self.level_mag),
                self.mag_gate,
                self.acc_tau,
            ]
        )


# state row: q_hat (4), b_hat (3), started (1), reference field norm (1), low-passed
# accelerometer in the gyro-only frame I (3), q_I_sensor (4)
STATE_SIZE = 16


@dataclass
class State:
    rows: np.ndarray  # (N, STATE_SIZE)

    @property
    def q_world_sensor(self) -> np.ndarray:
        return self.rows[:, 0:4].copy()

    @property
    def bias(self) -> np.ndarray:
        return self.rows[:, 4:7].copy()


@njit(cache=True)
def cf_step(s, p, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt, out):
    """One sample of eq. 16-17 for one node; writes q_hat into ``out[0:4]``."""
    if s[7] == 0.0:
        q = fqa_scalar(ax, ay, az, mx, my, mz, has_mag, 1.0, 0.0)
        for i in range(4):
            s[i] = q[i]
        s[4] = s[5] = s[6] = 0.0
        s[7] = 1.0
        s[8] = math.sqrt(mx * mx + my * my + mz * mz) if has_mag else 0.0
        s[9], s[10], s[11] = ax, ay, az  # frame I starts as the sensor frame
        s[12], s[13], s[14], s[15] = 1.0, 0.0, 0.0, 0.0
        for i in range(4):
            out[i] = s[i]
        return
    # a field whose norm is off the first sample's by more than mag_gate is disturbed:
    # this sample's reference keeps the estimate's own heading
    if has_mag and s[8] > 0.0:
        if abs(math.sqrt(mx * mx + my * my + mz * mz) - s[8]) > p[5] * s[8]:
            has_mag = False
    gate_ok = abs(math.sqrt(ax * ax + ay * ay + az * az) - GRAVITY) <= p[3] * GRAVITY
    if p[6] > 0.0:
        # low-pass in the frame I of bias-corrected gyro integration alone: linear
        # acceleration averages out there, and no correction of q_hat feeds back into it
        qi = qexp_step(s[12], s[13], s[14], s[15], gx - s[4], gy - s[5], gz - s[6], dt)
        for i in range(4):
            s[12 + i] = qi[i]
        w = qrot(qi[0], qi[1], qi[2], qi[3], ax, ay, az)
        alpha = 1.0 - math.exp(-dt / p[6])
        s[9] += alpha * (w[0] - s[9])
        s[10] += alpha * (w[1] - s[10])
        s[11] += alpha * (w[2] - s[11])
        ax, ay, az = qrot(qi[0], -qi[1], -qi[2], -qi[3], s[9], s[10], s[11])
    # reference: FQA; in 6D keep the estimate's own heading
    hx = 1.0 - 2.0 * (s[2] * s[2] + s[3] * s[3])
    hy = 2.0 * (s[1] * s[2] + s[0] * s[3])
    yaw = math.atan2(hy, hx)
    if has_mag and p[4] > 0.5:
        # azimuth from the field levelled with the estimate's own inclination
        m = qrot(s[0], s[1], s[2], s[3], mx, my, mz)
        if m[0] != 0.0 or m[1] != 0.0:
            yaw = wrap_pi(yaw + math.atan2(m[0], m[1]))
    r = fqa_scalar(ax, ay, az, mx, my, mz, has_mag and p[4] < 0.5, math.cos(0.5 * yaw), math.sin(0.5 * yaw))
    # eq. 16: Q~ = q_hat^-1 * q_ref
    e = qmul(s[0], -s[1], -s[2], -s[3], r[0], r[1], r[2], r[3])
    sign = 1.0 if e[0] >= 0.0 else -1.0
    ex, ey, ez = sign * e[1], sign * e[2], sign * e[3]
    kp, ki, clip = p[0], p[1], p[2]
    if not gate_ok:
        kp = 0.0
        ki = 0.0
    # eq. 17: integral bias, then beta
    for i, ev in enumerate((ex, ey, ez)):
        b = s[4 + i] - ki * ev * dt
        s[4 + i] = min(clip, max(-clip, b))
    bx = gx - s[4] + kp * ex
    by = gy - s[5] + kp * ey
    bz = gz - s[6] + kp * ez
    q = qexp_step(s[0], s[1], s[2], s[3], bx, by, bz, dt)
    sign = 1.0 if q[0] >= 0.0 else -1.0
    for i in range(4):
        s[i] = sign * q[i]
        out[i] = s[i]


@njit(cache=True)
def kernel(rows, params, gyr, acc, mag, has_mag, dt, out):
    """The compiled loop: every sample ``(T, N)`` through :func:`cf_step`, time outermost
    (arguments: :class:`fusion.orientation.contract.OrientationKernel`)."""
    for t in range(gyr.shape[0]):
        for n in range(gyr.shape[1]):
            gx, gy, gz, ax, ay, az, mx, my, mz = node_sample(gyr, acc, mag, has_mag, t, n)
            cf_step(rows[n], params, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt[t, n], out[t, n])


def init_state(n_nodes: int, params: Params = Params()) -> State:
    return State(rows=np.zeros((n_nodes, STATE_SIZE)))


def update(state: State, gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """One step for N nodes (inputs ``(N, 3)``); returns ``q_world_sensor (N, 4)``."""
    return run_step(kernel, state.rows, params.as_array(), gyr, acc, mag, dt)


def batch(gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """``(T, N, 3)`` inputs, ``dt (T, N)``; returns ``(T, N, 4)``."""
    return run_batch(kernel, init_state(np.shape(gyr)[1]).rows, params.as_array(), gyr, acc, mag, dt)
