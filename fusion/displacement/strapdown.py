"""Strapdown inertial navigation: attitude, velocity and displacement by integration.

Paper eq. 5-9, the drifting baseline (paper Table 1: metres of error within seconds), and
the nominal-state propagation shared with the error-state filter
(:mod:`fusion.displacement.error_state_ins`).

Per sample ``k`` with time step ``dt`` (s):

- attitude (eq. 5-6):  ``q_k = q_{k-1} * exp(0.5 (y_g - b_g) dt)``, ``q = q_world_sensor``;
- acceleration (eq. 8): ``a_k = C(q_k) (y_a - b_a) + g_world``, with ``g_world = (0, 0, -g)``
  (ENU, z up). The accelerometer reads specific force, ``+g`` on the axis that points up at
  rest, so the paper's ``- g_0`` is ``+ g_world`` here;
- velocity and displacement (eq. 7): ``v_k = v_{k-1} + a_k dt`` and
  ``S_k = S_{k-1} + v_{k-1} dt + 0.5 a_k dt^2`` (exact for constant acceleration over the
  step; the paper's ``S_k = S_{k-1} + v_{k-1} dt`` drops the last term).

Start: :class:`StillStart` averages the first still samples (at most ``init_duration``) to
set the initial attitude from the mean specific force (roll and pitch by FQA, as the
orientation filters; heading 0) and, optionally, the initial gyro bias from the mean rate.

Shapes: streaming steps ``(N, 3)`` for N nodes; batches ``(T, N, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as quat
from fusion.orientation.fqa import fqa
from fusion.sensor import GRAVITY

__all__ = [
    "UP",
    "gravity_world",
    "attitude_from_accel",
    "propagate",
    "StillStartParams",
    "StillStart",
    "StrapdownParams",
    "StrapdownState",
    "init_state",
    "update",
    "batch",
]

UP = np.array([0.0, 0.0, 1.0])


def gravity_world(g: float = GRAVITY) -> np.ndarray:
    """Gravitational acceleration in the world frame ENU, m/s^2: ``(0, 0, -g)``."""
    return np.array([0.0, 0.0, -float(g)])


def attitude_from_accel(acc_sensor) -> np.ndarray:
    """``q_world_sensor (..., 4)`` that turns the specific force ``acc_sensor (..., 3)`` to +z.

    Roll and pitch from the accelerometer by FQA (:func:`fusion.orientation.fqa.fqa`, the orientation
    filters' start); heading zero: the sensor x axis, projected on the horizontal, points east.
    """
    acc_sensor = np.asarray(acc_sensor, dtype=float)
    if np.any(np.linalg.norm(acc_sensor, axis=-1) < 1e-6):
        raise ValueError("initial attitude needs a non-zero accelerometer reading")
    return fqa(acc_sensor)


def propagate(q, v, p, gyr, acc, dt, g_world):
    """One strapdown step for N nodes (paper eq. 5-9).

    Parameters
    ----------
    q : (N, 4) ``q_world_sensor`` at ``k-1``.
    v, p : (N, 3) velocity (m/s) and displacement (m), world frame ENU, at ``k-1``.
    gyr : (N, 3) bias-corrected angular rate, rad/s, sensor frame.
    acc : (N, 3) bias-corrected specific force, m/s^2, sensor frame.
    dt : (N,) time step, s.
    g_world : (3,) gravity, m/s^2, world frame.

    Returns
    -------
    q, v, p at ``k`` and ``a_world (N, 3)``, the acceleration used (m/s^2, world frame).
    """
    q = quat.mul(q, quat.from_rotvec(gyr * dt[:, None]))  # eq. 5-6
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    a = quat.rotate(q, acc) + g_world  # eq. 8-9
    dt3 = dt[:, None]
    p = p + v * dt3 + 0.5 * a * dt3**2  # eq. 7
    v = v + a * dt3  # eq. 7
    return q, v, p, a


@dataclass(frozen=True)
class StillStartParams:
    """How a filter starts from the first samples.

    Attributes
    ----------
    init_duration : float
        Longest averaging window at the start, s. Averaging stops earlier at the first
        sample that is not still. 0 uses the first sample only.
    still_gyr : float
        Largest angular rate norm of a still sample, rad/s.
    still_acc : float
        Largest deviation of the specific force norm from ``g`` of a still sample, m/s^2.
    estimate_gyr_bias : bool
        Take the mean rate of the still window as the initial gyro bias.
    """

    init_duration: float = 0.5
    still_gyr: float = 0.3
    still_acc: float = 0.6
    estimate_gyr_bias: bool = True


class StillStart:
    """Accumulates the first still samples of N nodes; plain arrays, streaming.

    ``push`` returns a boolean ``(N,)`` mask of nodes whose start window closed at this
    sample (their mean accel and gyro are then in :attr:`acc_mean`, :attr:`gyr_mean`).
    """

    def __init__(self, n_nodes: int, params: StillStartParams, g: float = GRAVITY):
        self.params = params
        self.g = float(g)
        self.n = np.zeros(n_nodes)
        self.elapsed = np.zeros(n_nodes)
        self.acc_sum = np.zeros((n_nodes, 3))
        self.gyr_sum = np.zeros((n_nodes, 3))
        self.done = np.zeros(n_nodes, dtype=bool)

    @property
    def acc_mean(self) -> np.ndarray:
        return self.acc_sum / np.maximum(self.n, 1)[:, None]

    @property
    def gyr_mean(self) -> np.ndarray:
        return self.gyr_sum / np.maximum(self.n, 1)[:, None]

    def push(self, gyr, acc, dt) -> np.ndarray:
        p = self.params
        active = ~self.done
        still = (np.linalg.norm(gyr, axis=-1) <= p.still_gyr) & (
            np.abs(np.linalg.norm(acc, axis=-1) - self.g) <= p.still_acc
        )
        first = active & (self.n == 0)
        take = active & (still | first)
        self.acc_sum[take] += acc[take]
        self.gyr_sum[take] += gyr[take]
        self.n[take] += 1
        self.elapsed[active & ~first] += dt[active & ~first]
        close = active & ((~still & ~first) | (self.elapsed >= p.init_duration))
        self.done |= close
        return close


@dataclass(frozen=True)
class StrapdownParams:
    """Plain integration (paper eq. 7-9); no correction.

    Attributes
    ----------
    start : StillStartParams
        Initial attitude (and gyro bias) from the first still samples.
    gravity : float
        Local gravity, m/s^2.
    """

    start: StillStartParams = StillStartParams()
    gravity: float = GRAVITY


@dataclass
class StrapdownState:
    """Plain arrays for N nodes."""

    q_world_sensor: np.ndarray  # (N, 4)
    v_world: np.ndarray  # (N, 3) m/s
    p_world: np.ndarray  # (N, 3) m
    b_g: np.ndarray  # (N, 3) rad/s, from the start window
    start: StillStart


def init_state(n_nodes: int, params: StrapdownParams = StrapdownParams()) -> StrapdownState:
    return StrapdownState(
        q_world_sensor=np.tile(quat.IDENTITY, (n_nodes, 1)),
        v_world=np.zeros((n_nodes, 3)),
        p_world=np.zeros((n_nodes, 3)),
        b_g=np.zeros((n_nodes, 3)),
        start=StillStart(n_nodes, params.start, params.gravity),
    )


def update(state: StrapdownState, gyr, acc, dt, params: StrapdownParams = StrapdownParams()):
    """One sample for N nodes: ``gyr, acc (N, 3)``, ``dt (N,)`` s.

    Returns ``q_world_sensor (N, 4)`` and ``p_world (N, 3)`` (m, 0 during the start window).
    """
    gyr = np.asarray(gyr, dtype=float)
    acc = np.asarray(acc, dtype=float)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (len(gyr),))
    running = state.start.done.copy()
    if np.any(running):
        q, v, p, _ = propagate(
            state.q_world_sensor[running],
            state.v_world[running],
            state.p_world[running],
            gyr[running] - state.b_g[running],
            acc[running],
            dt[running],
            gravity_world(params.gravity),
        )
        state.q_world_sensor[running], state.v_world[running], state.p_world[running] = q, v, p
    if not np.all(running):
        closed = state.start.push(gyr, acc, dt)
        waiting = ~running
        state.q_world_sensor[waiting] = attitude_from_accel(state.start.acc_mean[waiting])
        if params.start.estimate_gyr_bias:
            state.b_g[closed] = state.start.gyr_mean[closed]
    return state.q_world_sensor.copy(), state.p_world.copy()


def batch(gyr, acc, dt, params: StrapdownParams = StrapdownParams()):
    """All samples: ``gyr, acc (T, N, 3)``, ``dt (T, N)``. Returns ``q (T, N, 4)``, ``p (T, N, 3)``."""
    gyr = np.asarray(gyr, dtype=float)
    acc = np.asarray(acc, dtype=float)
    T, N = gyr.shape[:2]
    state = init_state(N, params)
    q_out = np.empty((T, N, 4))
    p_out = np.empty((T, N, 3))
    for k in range(T):
        q_out[k], p_out[k] = update(state, gyr[k], acc[k], dt[k], params)
    return q_out, p_out
