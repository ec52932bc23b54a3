"""Gyro-only strapdown attitude integration (paper eq. 5-6), the drifting baseline.

``q_world_sensor[t] = q_world_sensor[t-1] * exp(0.5 * y_g[t] * dt[t])`` with the exact
exponential map. The paper writes ``exp(0.5 Omega(y') dt) q`` with its 4x4 matrix
``Omega``; for ``q_world_sensor`` and body-frame rates that is the right product
``q * exp(...)``. No bias is removed (the paper's ``y' = y - b`` needs an estimate of ``b``,
which only the other methods have).

The start attitude is FQA's from the first accelerometer (and magnetometer) sample, so
that the drift, not an arbitrary start, is what the baseline shows; or ``Params.q_init``,
the attitude before the first sample, which the first gyro sample then turns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from fusion.math.kernel_io import run_batch, run_step
from fusion.math.qscalar import qexp_step
from fusion.orientation.fqa import fqa_scalar

__all__ = ["Params", "State", "init_state", "update", "batch", "kernel"]


@dataclass(frozen=True)
class Params:
    """Gyro integration has nothing to tune but its start."""

    q_init: tuple[float, float, float, float] | None = None
    """``q_world_sensor`` (wxyz) before the first sample; ``None``: FQA of the first sample."""

    def as_array(self) -> np.ndarray:
        if self.q_init is None:
            return np.zeros(5)
        q = np.asarray(self.q_init, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) == 0:
            raise ValueError(f"q_init must be a non-zero wxyz quaternion, got {self.q_init!r}")
        return np.concatenate([[1.0], q / np.linalg.norm(q)])


@dataclass
class State:
    rows: np.ndarray  # (N, 5): q_world_sensor (4), started (1)

    @property
    def q_world_sensor(self) -> np.ndarray:
        return self.rows[:, :4].copy()


@njit(cache=True)
def kernel(rows, p, gyr, acc, mag, has_mag, dt, out):
    """The compiled loop over ``(T, N)`` samples, time outermost (arguments:
    :class:`fusion.orientation.contract.OrientationKernel`); the first sample of a node sets its
    start attitude, the others turn it by their gyro sample."""
    for t in range(gyr.shape[0]):
        for n in range(gyr.shape[1]):
            s = rows[n]
            if s[4] == 0.0 and p[0] > 0.5:
                for i in range(4):
                    s[i] = p[1 + i]
                s[4] = 1.0
            if s[4] == 0.0:
                mx = my = mz = 0.0
                if has_mag:
                    mx, my, mz = mag[t, n, 0], mag[t, n, 1], mag[t, n, 2]
                q = fqa_scalar(acc[t, n, 0], acc[t, n, 1], acc[t, n, 2], mx, my, mz, has_mag, 1.0, 0.0)
                s[4] = 1.0
            else:
                q = qexp_step(s[0], s[1], s[2], s[3], gyr[t, n, 0], gyr[t, n, 1], gyr[t, n, 2], dt[t, n])
            for i in range(4):
                s[i] = q[i]
                out[t, n, i] = q[i]


def init_state(n_nodes: int, params: Params = Params()) -> State:
    return State(rows=np.zeros((n_nodes, 5)))


def update(state: State, gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """One step for N nodes: inputs ``(N, 3)``; returns ``q_world_sensor (N, 4)``."""
    return run_step(kernel, state.rows, params.as_array(), gyr, acc, mag, dt)


def batch(gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """``(T, N, 3)`` inputs, ``dt (T, N)`` s; returns ``(T, N, 4)``."""
    return run_batch(kernel, init_state(np.shape(gyr)[1]).rows, params.as_array(), gyr, acc, mag, dt)
