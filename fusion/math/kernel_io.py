"""Array plumbing shared by the compiled filters: contiguous float64 inputs, output buffers.

A kernel is ``run(rows, params, gyr, acc, mag, has_mag, dt, out)`` over ``(T, N, ...)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["prepare", "run_batch", "run_step"]


def prepare(gyr, acc, mag, dt):
    gyr = np.ascontiguousarray(gyr, dtype=float)
    acc = np.ascontiguousarray(acc, dtype=float)
    has_mag = mag is not None
    mag = np.ascontiguousarray(mag, dtype=float) if has_mag else np.zeros((1, 1, 3))
    dt = np.ascontiguousarray(np.broadcast_to(np.asarray(dt, dtype=float), gyr.shape[:-1]))
    return gyr, acc, mag, has_mag, dt


def run_batch(kernel, rows, params, gyr, acc, mag, dt) -> np.ndarray:
    """Run ``kernel`` over all samples ``(T, N, 3)``; ``rows`` is updated in place."""
    g, a, m, has_mag, d = prepare(gyr, acc, mag, dt)
    out = np.empty(g.shape[:-1] + (4,))
    kernel(rows, params, g, a, m, has_mag, d, out)
    return out


def run_step(kernel, rows, params, gyr, acc, mag, dt) -> np.ndarray:
    """One time step for N nodes: inputs ``(N, 3)``, ``dt`` scalar or ``(N,)``; returns ``(N, 4)``."""
    n = len(rows)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (n,))[None]
    return run_batch(
        kernel,
        rows,
        params,
        np.asarray(gyr)[None],
        np.asarray(acc)[None],
        None if mag is None else np.asarray(mag)[None],
        dt,
    )[0]
