"""Synthetic foot-mounted walking with known truth, for the displacement tests.

The foot stands still (stance), then swings one stride forward with a smooth profile: zero
velocity, acceleration and angular rate at both ends, a lift of the toe, a pitch of the foot and
a turn of the heading (so the path curves). The sensor is mounted with its z axis down, like the
footshoe trials.

Gyro samples are the exact rotation between consecutive attitudes (``q_k = q_{k-1} *
exp(w_k dt)``), accelerometer samples the specific force ``C(q_k)^T (a_world - g_world)`` from
the analytic acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as quat
from fusion.sensor import GRAVITY

#: sensor z down, x forward: q_foot_sensor, a half turn about x
Q_FOOT_SENSOR = np.array([0.0, 1.0, 0.0, 0.0])


@dataclass
class Gait:
    t: np.ndarray  # (T,) s
    gyr: np.ndarray  # (T, 3) rad/s, sensor frame
    acc: np.ndarray  # (T, 3) m/s^2, sensor frame
    q: np.ndarray  # (T, 4) q_world_sensor
    p: np.ndarray  # (T, 3) m, world ENU, starting at 0
    stance: np.ndarray  # (T,) bool, true stance


def walk(
    n_strides: int = 10,
    *,
    rate_hz: float = 200.0,
    stride_m: float = 1.2,
    stance_s: float = 0.45,
    swing_s: float = 0.55,
    lift_m: float = 0.12,
    pitch_rad: float = 0.6,
    turn_rad: float = 0.15,
    still_s: float = 1.0,
    heading0: float = 0.3,
) -> Gait:
    dt = 1.0 / rate_hz
    n_still, n_st, n_sw = round(still_s * rate_hz), round(stance_s * rate_hz), round(swing_s * rate_hz)
    segs = [("stance", n_still)] + [("swing", n_sw), ("stance", n_st)] * n_strides + [("stance", n_still)]
    T = sum(n for _, n in segs)
    p = np.zeros((T, 3))
    a = np.zeros((T, 3))
    yaw = np.zeros(T)
    pitch = np.zeros(T)
    stance = np.zeros(T, dtype=bool)
    k = 0
    pos = np.zeros(3)
    psi = heading0
    for kind, n in segs:
        if kind == "stance":
            p[k : k + n] = pos
            yaw[k : k + n] = psi
            stance[k : k + n] = True
        else:
            tau = (np.arange(1, n + 1)) / n  # ends exactly at the next stance
            Ts = n * dt
            w = 2 * np.pi * tau
            s = tau - np.sin(w) / (2 * np.pi)
            sdd = (2 * np.pi * np.sin(w)) / Ts**2
            d = np.array([np.cos(psi + 0.5 * turn_rad), np.sin(psi + 0.5 * turn_rad), 0.0])
            z = lift_m * ((1 - np.cos(w)) / 2) ** 2
            zdd = lift_m * (2 * np.pi / Ts) ** 2 / 2 * (np.cos(w) - np.cos(2 * w))
            p[k : k + n] = pos + stride_m * s[:, None] * d + z[:, None] * [0, 0, 1]
            a[k : k + n] = stride_m * sdd[:, None] * d + zdd[:, None] * [0, 0, 1]
            yaw[k : k + n] = psi + turn_rad * s
            pitch[k : k + n] = pitch_rad * (1 - np.cos(w)) / 2 * np.sin(w / 2)
            pos = pos + stride_m * d
            psi = psi + turn_rad
        k += n
    q_world_foot = quat.mul(quat.from_axis_angle([0, 0, 1.0], yaw), quat.from_axis_angle([0, 1.0, 0], pitch))
    q = quat.mul(q_world_foot, Q_FOOT_SENSOR)
    gyr = np.zeros((T, 3))
    gyr[1:] = quat.to_rotvec(quat.mul(quat.conj(q[:-1]), q[1:])) / dt
    f_world = a - np.array([0.0, 0.0, -GRAVITY])
    acc = quat.rotate(quat.conj(q), f_world)
    return Gait(t=np.arange(T) * dt, gyr=gyr, acc=acc, q=q, p=p, stance=stance)


def noisy_walk(strides: int, seed: int):
    """``(gait, signals)``: :func:`walk` of ``strides`` strides measured with gyro and
    accelerometer bias (0.5 deg/s, 0.05 m/s^2), noise and scale errors, no magnetometer."""
    from fusion.simulation.signal_model import SensorParams, simulate_signals

    g = walk(strides)
    sp = SensorParams(gyr_bias_init=np.deg2rad(0.5), acc_bias_init=0.05)
    s = simulate_signals(
        g.gyr, g.acc, np.zeros_like(g.gyr), rate_hz=200.0, params=sp, rng=np.random.default_rng(seed)
    )
    return g, s
