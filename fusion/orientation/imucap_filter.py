"""imucap's default orientation filter.

The structure follows VQF (Laidig & Seel, "VQF: Highly accurate IMU orientation estimation
with bias estimation and magnetic disturbance rejection", Information Fusion 2023), which
this module re-implements from the paper, and extends:

1. strapdown integration of the bias-corrected gyro into a quasi-inertial frame I
   (paper eq. 5-6, exact exponential map, per-sample ``dt``);
2. inclination: the accelerometer is rotated into frame I and low-pass filtered there
   (second-order Butterworth, time constant ``tau_acc``). In I the linear acceleration
   of any bounded motion averages out, so the filtered vector is gravity; the inclination
   correction ``q_acc`` aligns it with world z;
3. gyro bias: a 3-state Kalman filter, fed at rest (rest detection from low-pass gyro and
   accelerometer deviations) by the gyro itself, and in motion by the inclination
   correction (observing the horizontal part of ``R b``) and, new here, by the
   magnetometer heading correction (observing the vertical part), so the heading does not
   drift during long magnetic disturbances;
4. heading: the magnetometer's horizontal direction in the 6D frame drives a heading
   offset ``delta`` with a first-order gain (time constant ``tau_mag``), with fast
   start-up (gain at least 1/n for the n-th sample) and magnetic disturbance
   rejection (field norm and dip against a learned reference; a new, consistent field is
   accepted after ``mag_new_time`` of rotation);
5. without a magnetometer (6D mode) the heading follows the gyro;
6. gaps: a time step longer than ``gap_time`` restarts the low-pass filters and the fast
   start-up, so the estimate re-converges within a few samples; across a shorter hole (two or more
   lost samples) the gyro is integrated with the mean of the rates at both ends, and the
   low-passes carry over to the changed sample time (:func:`fusion.math.lowpass.butter2_retime`).

Everything is computed per node with scalar code compiled by numba; the same source runs
uncompiled as the reference implementation (:func:`batch_reference`) in the tests.

Modules: :mod:`~fusion.orientation.imucap_params` (``Params``),
:mod:`~fusion.orientation.imucap_state` (the state row and its layout),
:mod:`~fusion.orientation.imucap_kernel` (the compiled step and loops),
:mod:`~fusion.orientation.imucap_bias` (the gyro-bias Kalman filter),
:mod:`~fusion.orientation.imucap_heading` (the magnetometer's heading); this one holds the
public API (:class:`fusion.orientation.contract.OrientationMethod`).
"""

from __future__ import annotations

import numpy as np

from fusion.math.kernel_io import prepare, run_batch, run_step
from fusion.orientation.imucap_kernel import kernel, kernel_parallel, step
from fusion.orientation.imucap_params import Params
from fusion.orientation.imucap_state import STATE_SIZE, WORK_SIZE, State

__all__ = [
    "Params",
    "State",
    "init_state",
    "update",
    "batch",
    "batch_reference",
    "kernel",
    "kernel_parallel",
    "STATE_SIZE",
    "PARALLEL_MIN_WORK",
]

#: below this many node-samples a batch stays on one thread
PARALLEL_MIN_WORK = 200_000


def init_state(n_nodes: int, params: Params = Params()) -> State:
    """A fresh state for ``n_nodes`` nodes (the first sample initialises each node)."""
    return State(rows=np.zeros((n_nodes, STATE_SIZE)))


def update(state: State, gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """One step for all N nodes: inputs ``(N, 3)`` (SI), ``dt`` s (scalar or ``(N,)``).

    Returns ``q_world_sensor (N, 4)``.
    """
    return run_step(kernel, state.rows, params.as_array(), gyr, acc, mag, dt)


def batch(gyr, acc, mag, dt, params: Params = Params(), state: State | None = None) -> np.ndarray:
    """All samples: ``gyr, acc, mag (T, N, 3)``, ``dt (T, N)`` s. Returns ``(T, N, 4)``.

    ``state`` (optional) continues from a previous run and is updated in place.
    """
    if state is None:
        state = init_state(np.shape(gyr)[1], params)
    T, N = np.shape(gyr)[:2]
    run = kernel_parallel if N > 1 and T * N >= PARALLEL_MIN_WORK else kernel
    return run_batch(run, state.rows, params.as_array(), gyr, acc, mag, dt)


def batch_reference(gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """The same computation with the step's source uncompiled (plain Python and numpy; the stage
    helpers it calls run compiled): the reference for tests."""
    g, a, m, has_mag, d = prepare(gyr, acc, mag, dt)
    rows = init_state(g.shape[1], params).rows
    out = np.empty(g.shape[:-1] + (4,))
    pa = params.as_array()
    work = np.empty(WORK_SIZE)
    T, N = g.shape[:2]
    for t in range(T):
        for n in range(N):
            mm = m[t, n] if has_mag else np.zeros(3)
            step.py_func(rows[n], pa, *g[t, n], *a[t, n], *mm, has_mag, d[t, n], out[t, n], work)
    return out
