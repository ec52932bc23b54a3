"""Reading one sample of one node inside the compiled kernels (shared by the methods' loops)."""

from __future__ import annotations

from numba import njit

__all__ = ["node_sample"]


@njit(cache=True, error_model="numpy")
def node_sample(gyr, acc, mag, has_mag, t, n):
    """Sample ``t`` of node ``n`` as nine floats ``gx, gy, gz, ax, ay, az, mx, my, mz``.

    ``gyr, acc, mag`` are the kernel's ``(T, N, 3)`` inputs (rad/s, m/s^2, uT, sensor frame);
    without a magnetometer (``has_mag`` false, ``mag`` a dummy) the field reads zero.
    """
    mx = my = mz = 0.0
    if has_mag:
        mx = mag[t, n, 0]
        my = mag[t, n, 1]
        mz = mag[t, n, 2]
    return gyr[t, n, 0], gyr[t, n, 1], gyr[t, n, 2], acc[t, n, 0], acc[t, n, 1], acc[t, n, 2], mx, my, mz
