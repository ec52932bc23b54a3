"""Low-pass filter coefficients and steps used inside the attitude filters (numba-compatible).

Second-order Butterworth filters are parameterised by a time constant ``tau`` (s) as in
VQF (Laidig & Seel 2023): the cut-off frequency is ``sqrt(2) / (2 pi tau)``, so that a
step response settles like a first-order filter with that time constant.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["butter2_coeffs", "first_order_gain", "butter2_step", "butter2_init_state", "butter2_retime"]


@njit(cache=True, error_model="numpy")
def butter2_coeffs(tau: float, dt: float, out: np.ndarray) -> None:
    """Second-order Butterworth low-pass, written into ``out = [b0, b1, b2, a1, a2]``.

    Discretised with the bilinear transform (prewarped), direct form II transposed.
    """
    fc = math.sqrt(2.0) / (2.0 * math.pi * tau)
    c = math.tan(math.pi * fc * dt)
    d = c * c + math.sqrt(2.0) * c + 1.0
    b0 = c * c / d
    out[0] = b0
    out[1] = 2.0 * b0
    out[2] = b0
    out[3] = 2.0 * (c * c - 1.0) / d
    out[4] = (1.0 - math.sqrt(2.0) * c + c * c) / d


@njit(cache=True, error_model="numpy")
def first_order_gain(tau: float, dt: float) -> float:
    """Gain ``k`` of ``y += k (x - y)`` for time constant ``tau`` (s); 1 for ``tau == 0``."""
    if tau < 0.0:
        return 0.0
    if tau == 0.0:
        return 1.0
    return 1.0 - math.exp(-dt / tau)


@njit(cache=True, error_model="numpy")
def butter2_step(x: float, state: np.ndarray, i: int, c: np.ndarray, ci: int = 0) -> float:
    """One step of the filter with coefficients ``c[ci:ci+5]``; ``state[i:i+2]`` holds its memory."""
    y = c[ci] * x + state[i]
    state[i] = c[ci + 1] * x - c[ci + 3] * y + state[i + 1]
    state[i + 1] = c[ci + 2] * x - c[ci + 4] * y
    return y


@njit(cache=True, error_model="numpy")
def butter2_init_state(y0: float, state: np.ndarray, i: int, c: np.ndarray, ci: int = 0) -> None:
    """Set ``state[i:i+2]`` to a filter at rest with constant input and output ``y0``."""
    state[i] = y0 * (1.0 - c[ci])
    state[i + 1] = y0 * (c[ci + 2] - c[ci + 4])


@njit(cache=True, error_model="numpy")
def butter2_retime(
    state: np.ndarray,
    i: int,
    y: float,
    b0_old: float,
    a1_old: float,
    a2_old: float,
    c_new: np.ndarray,
    dt_ratio: float,
    ci: int = 0,
) -> None:
    """Carry the memory ``state[i:i+2]`` over to new coefficients ``c_new`` when the sample
    time changes (a lost sample, irregular timestamps), keeping the output ``y`` and its slope.

    The direct-form-II-transposed memory depends on the coefficients; reusing it with others
    throws the output off by up to ~10 % of its value at ``tau / dt ~ 300`` (lost samples made
    the accelerometer low-pass of the imucap filter wander). From the old memory, the last
    input ``x = (s2 + a2 y) / b0`` is exact; the previous output follows assuming the input
    before it was the same; the previous output is then moved along the slope by
    ``dt_ratio = dt_new / dt_old``, and the memory rebuilt with the new coefficients
    ``c_new[ci:ci+5]``. A filter
    at rest stays exactly at rest.
    """
    s1 = state[i]
    s2 = state[i + 1]
    bx = s2 + a2_old * y  # b0_old * x_last
    y_prev = (3.0 * bx - a1_old * y - s1) / a2_old
    y_prev = y - (y - y_prev) * dt_ratio
    bx_new = bx * (c_new[ci] / b0_old)
    state[i] = 3.0 * bx_new - c_new[ci + 3] * y - c_new[ci + 4] * y_prev
    state[i + 1] = bx_new - c_new[ci + 4] * y
