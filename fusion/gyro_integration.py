"""Gyro-only strapdown attitude integration (paper eq. 5-6), the drifting baseline.

``q_world_sensor[t] = q_world_sensor[t-1] * exp(0.5 * (y_g - b_g) * dt)``, with the exact
exponential map (:func:`fusion.quaternion.from_rotvec`). The paper writes the product with
the increment on the left (``exp(0.5 Omega dt) q``), which is the same rotation for its
vector-matrix form of ``Omega``; for ``q_world_sensor`` with body-frame rates the
increment multiplies on the right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion import quaternion as quat

__all__ = ["GyroParams", "GyroState", "init_state", "update", "batch"]


@dataclass(frozen=True)
class GyroParams:
    """Gyro integration has no tuning. ``q_init`` (wxyz) is the start attitude (default identity)."""

    q_init: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass
class GyroState:
    q_world_sensor: np.ndarray  # (N, 4)


def init_state(n_nodes: int, params: GyroParams = GyroParams()) -> GyroState:
    q0 = quat.normalize(np.asarray(params.q_init, dtype=float))
    return GyroState(q_world_sensor=np.tile(q0, (n_nodes, 1)))


def update(state: GyroState, gyr, acc, mag, dt, params: GyroParams = GyroParams()) -> np.ndarray:
    """One step for N nodes: ``gyr (N, 3)`` rad/s, ``dt`` s (scalar or ``(N,)``). Returns ``(N, 4)``."""
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (len(state.q_world_sensor),))
    dq = quat.from_rotvec(np.asarray(gyr, dtype=float) * dt[:, None])  # eq. 5-6
    state.q_world_sensor = quat.normalize(quat.mul(state.q_world_sensor, dq))
    return state.q_world_sensor.copy()


def batch(gyr, acc, mag, dt, params: GyroParams = GyroParams()) -> np.ndarray:
    """All samples at once: ``gyr (T, N, 3)``, ``dt (T, N)``; returns ``(T, N, 4)``.

    Sample ``t`` is the attitude after integrating ``gyr[t]`` over ``dt[t]``.
    """
    gyr = np.asarray(gyr, dtype=float)
    dq = quat.from_rotvec(gyr * np.asarray(dt, dtype=float)[..., None])
    T, N = gyr.shape[:2]
    out = np.empty((T, N, 4))
    q = np.tile(quat.normalize(np.asarray(params.q_init, dtype=float)), (N, 1))
    for t in range(T):
        q = quat.mul(q, dq[t])
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        out[t] = q
    return out
