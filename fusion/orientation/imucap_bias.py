"""The imucap filter's gyro-bias estimate: a 3-state Kalman filter in the sensor frame.

Fed at rest by the low-passed gyro; in motion by the inclination corrections (the horizontal
part of ``R b``, VQF's scheme) and by the magnetometer heading corrections (the vertical
part, which VQF has not).
"""

from __future__ import annotations

from numba import njit

from fusion.math.lowpass import butter2_init_state, butter2_step
from fusion.orientation.imucap_params import (
    DEG,
    P_BIAS_FORGET,
    P_BIAS_SIGMA_INIT,
    P_BIAS_SIGMA_MAG,
    P_BIAS_SIGMA_MOTION,
    P_BIAS_SIGMA_REST,
    P_BIAS_VERT,
    P_MAG_BIAS,
    P_MOTION_BIAS,
    P_REST_BIAS,
    P_TAU_ACC,
)
from fusion.orientation.imucap_state import (
    S_BIAS,
    S_BIASP,
    S_BLP,
    S_BLP_ST,
    S_C_ACC,
    S_MAG_CORR_LP,
    S_MAG_VALID,
    S_MLP_N,
    S_MLP_T,
    S_REST,
    S_RGYR,
    S_RLP,
    S_RLP_ST,
)

__all__ = ["bias_update", "inv3"]


@njit(cache=True, error_model="numpy", inline="always")
def _lp1(s, x, st, out, ci):
    """One Butterworth step of the input ``x`` into ``s[out]`` (memory ``s[st:st+2]``)."""
    s[out] = butter2_step(x, s, st, s, ci)


@njit(cache=True, error_model="numpy", inline="always")
def _mean1(s, x, out, n):
    """One start-up step: ``s[out]``, the mean of ``n`` inputs so far, takes ``x`` in."""
    s[out] += (x - s[out]) / n


@njit(cache=True, error_model="numpy", inline="always")
def _lowpass_r_rb(s, r, rb, tau, dt):
    """Low-pass the 9 entries of ``r`` (``R(q_6D_sensor)``, row-major) into ``s[S_RLP:S_RLP+9]``
    and ``rb`` (``R b``) into ``s[S_BLP:S_BLP+3]``, with the start-up of
    :func:`fusion.orientation.imucap_state.lp3` on the one shared counter (``S_MLP_N``,
    ``S_MLP_T``); scalars in, so nothing goes through memory on the way."""
    c = S_C_ACC
    if s[S_MLP_T] < tau:
        n = s[S_MLP_N] + 1.0
        for i in range(9):
            _mean1(s, r[i], S_RLP + i, n)
        for i in range(3):
            _mean1(s, rb[i], S_BLP + i, n)
        s[S_MLP_N] = n
        s[S_MLP_T] += dt
        if s[S_MLP_T] >= tau:
            for i in range(9):
                butter2_init_state(s[S_RLP + i], s, S_RLP_ST + 2 * i, s, c)
            for i in range(3):
                butter2_init_state(s[S_BLP + i], s, S_BLP_ST + 2 * i, s, c)
        return
    for i in range(9):
        _lp1(s, r[i], S_RLP_ST + 2 * i, S_RLP + i, c)
    for i in range(3):
        _lp1(s, rb[i], S_BLP_ST + 2 * i, S_BLP + i, c)


@njit(cache=True, error_model="numpy", inline="always")
def bias_update(s, p, q6, ex, ey, dt, bias_clip, settled):
    """Kalman update of the gyro bias (VQF's scheme, plus the magnetometer's vertical part).

    ``s`` is the node's row, ``p`` the parameter array, ``q6`` the attitude ``q_6D_sensor``
    (wxyz tuple) after this sample's inclination correction, ``(ex, ey)`` the horizontal part
    of the normalised filtered accelerometer in the 6D frame before it, ``dt`` s,
    ``bias_clip`` rad/s; ``settled`` says the accelerometer low-pass is past its start-up
    (only then does the motion measurement count).

    Every matrix is in local scalars (registers), not in memory; at rest the measurement
    matrix is the identity, so ``P H^T = P`` and ``S = P + W`` (the same numbers the general
    products give).
    """
    # rotation matrix R(q_6D_sensor) (row-major), low-passed like the accelerometer (so that
    # it matches its delay), and so is R b
    w, x, y, z = q6
    r = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )
    b0, b1, b2 = s[S_BIAS], s[S_BIAS + 1], s[S_BIAS + 2]
    rb = (
        r[0] * b0 + r[1] * b1 + r[2] * b2,
        r[3] * b0 + r[4] * b1 + r[5] * b2,
        r[6] * b0 + r[7] * b1 + r[8] * b2,
    )
    _lowpass_r_rb(s, r, rb, p[P_TAU_ACC], dt)

    # process noise: the bias uncertainty grows by 0.1 deg/s over bias_forgetting_time
    V = (0.1 * DEG) ** 2 * dt / p[P_BIAS_FORGET]
    p0 = (p[P_BIAS_SIGMA_INIT] * DEG) ** 2
    P = S_BIASP
    for i in range(3):
        if s[P + 4 * i] < p0:
            s[P + 4 * i] += V
    # P is kept symmetric: its 6 distinct entries
    p00, p01, p02 = s[P], s[P + 1], s[P + 2]
    p11, p12, p22 = s[P + 4], s[P + 5], s[P + 8]

    if s[S_REST] > 0.5 and p[P_REST_BIAS] > 0.5:
        e0 = s[S_RGYR] - b0
        e1 = s[S_RGYR + 1] - b1
        e2 = s[S_RGYR + 2] - b2
        pr = (p[P_BIAS_SIGMA_REST] * DEG) ** 2
        wr = pr * pr / V + pr
        # H = I: P H^T = P, S = P + W
        t00, t01, t02 = p00, p01, p02
        t10, t11, t12 = p01, p11, p12
        t20, t21, t22 = p02, p12, p22
        s00, s01, s02 = p00 + wr, p01, p02
        s10, s11, s12 = p01, p11 + wr, p12
        s20, s21, s22 = p02, p12, p22 + wr
    elif p[P_MOTION_BIAS] > 0.5 and settled:
        # the inclination correction (rotation vector (ey, -ex, 0) per step) is what the
        # bias error R (b_true - b) failed to turn
        h00, h01, h02 = s[S_RLP], s[S_RLP + 1], s[S_RLP + 2]
        h10, h11, h12 = s[S_RLP + 3], s[S_RLP + 4], s[S_RLP + 5]
        h20, h21, h22 = s[S_RLP + 6], s[S_RLP + 7], s[S_RLP + 8]
        e0 = -ey / dt + s[S_BLP] - (h00 * b0 + h01 * b1 + h02 * b2)
        e1 = ex / dt + s[S_BLP + 1] - (h10 * b0 + h11 * b1 + h12 * b2)
        pm = (p[P_BIAS_SIGMA_MOTION] * DEG) ** 2
        wm = pm * pm / V + pm
        vert = -(h20 * b0 + h21 * b1 + h22 * b2)
        if p[P_MAG_BIAS] > 0.5 and s[S_MAG_VALID] > 0.5:
            e2 = vert - s[S_MAG_CORR_LP] + s[S_BLP + 2]
            pg = (p[P_BIAS_SIGMA_MAG] * DEG) ** 2
            w2 = pg * pg / V + pg
        else:
            e2 = vert
            w2 = wm / max(p[P_BIAS_VERT], 1e-10)
        # P H^T (row i of P times row j of H)
        t00 = p00 * h00 + p01 * h01 + p02 * h02
        t01 = p00 * h10 + p01 * h11 + p02 * h12
        t02 = p00 * h20 + p01 * h21 + p02 * h22
        t10 = p01 * h00 + p11 * h01 + p12 * h02
        t11 = p01 * h10 + p11 * h11 + p12 * h12
        t12 = p01 * h20 + p11 * h21 + p12 * h22
        t20 = p02 * h00 + p12 * h01 + p22 * h02
        t21 = p02 * h10 + p12 * h11 + p22 * h12
        t22 = p02 * h20 + p12 * h21 + p22 * h22
        # S = H (P H^T) + W
        s00 = h00 * t00 + h01 * t10 + h02 * t20 + wm
        s01 = h00 * t01 + h01 * t11 + h02 * t21
        s02 = h00 * t02 + h01 * t12 + h02 * t22
        s10 = h10 * t00 + h11 * t10 + h12 * t20
        s11 = h10 * t01 + h11 * t11 + h12 * t21 + wm
        s12 = h10 * t02 + h11 * t12 + h12 * t22
        s20 = h20 * t00 + h21 * t10 + h22 * t20
        s21 = h20 * t01 + h21 * t11 + h22 * t21
        s22 = h20 * t02 + h21 * t12 + h22 * t22 + w2
    else:
        return
    e0 = min(max(e0, -bias_clip), bias_clip)
    e1 = min(max(e1, -bias_clip), bias_clip)
    e2 = min(max(e2, -bias_clip), bias_clip)
    i00, i01, i02, i10, i11, i12, i20, i21, i22 = inv3(s00, s01, s02, s10, s11, s12, s20, s21, s22)
    # K = P H^T S^-1 ; b += K e
    k00 = t00 * i00 + t01 * i10 + t02 * i20
    k01 = t00 * i01 + t01 * i11 + t02 * i21
    k02 = t00 * i02 + t01 * i12 + t02 * i22
    k10 = t10 * i00 + t11 * i10 + t12 * i20
    k11 = t10 * i01 + t11 * i11 + t12 * i21
    k12 = t10 * i02 + t11 * i12 + t12 * i22
    k20 = t20 * i00 + t21 * i10 + t22 * i20
    k21 = t20 * i01 + t21 * i11 + t22 * i21
    k22 = t20 * i02 + t21 * i12 + t22 * i22
    s[S_BIAS] = min(max(b0 + (k00 * e0 + k01 * e1 + k02 * e2), -bias_clip), bias_clip)
    s[S_BIAS + 1] = min(max(b1 + (k10 * e0 + k11 * e1 + k12 * e2), -bias_clip), bias_clip)
    s[S_BIAS + 2] = min(max(b2 + (k20 * e0 + k21 * e1 + k22 * e2), -bias_clip), bias_clip)
    # P -= K (P H^T)^T, kept symmetric: the mean of both triangles' updates
    d00 = k00 * t00 + k01 * t01 + k02 * t02
    d11 = k10 * t10 + k11 * t11 + k12 * t12
    d22 = k20 * t20 + k21 * t21 + k22 * t22
    d01 = k00 * t10 + k01 * t11 + k02 * t12
    d10 = k10 * t00 + k11 * t01 + k12 * t02
    d02 = k00 * t20 + k01 * t21 + k02 * t22
    d20 = k20 * t00 + k21 * t01 + k22 * t02
    d12 = k10 * t20 + k11 * t21 + k12 * t22
    d21 = k20 * t10 + k21 * t11 + k22 * t12
    v = 0.5 * ((p00 - d00) + (p00 - d00))
    s[P] = v
    v = 0.5 * ((p11 - d11) + (p11 - d11))
    s[P + 4] = v
    v = 0.5 * ((p22 - d22) + (p22 - d22))
    s[P + 8] = v
    v = 0.5 * ((p01 - d01) + (s[P + 3] - d10))
    s[P + 1] = v
    s[P + 3] = v
    v = 0.5 * ((p02 - d02) + (s[P + 6] - d20))
    s[P + 2] = v
    s[P + 6] = v
    v = 0.5 * ((p12 - d12) + (s[P + 7] - d21))
    s[P + 5] = v
    s[P + 7] = v


@njit(cache=True, error_model="numpy", inline="always")
def inv3(a, b, c, d, e, f, g, h, i):
    """Inverse of the 3x3 matrix ``[[a, b, c], [d, e, f], [g, h, i]]``, row-major 9-tuple."""
    co0 = e * i - f * h
    co1 = f * g - d * i
    co2 = d * h - e * g
    inv = 1.0 / (a * co0 + b * co1 + c * co2)
    return (
        co0 * inv,
        (c * h - b * i) * inv,
        (b * f - c * e) * inv,
        co1 * inv,
        (a * i - c * g) * inv,
        (c * d - a * f) * inv,
        co2 * inv,
        (b * g - a * h) * inv,
        (a * e - b * d) * inv,
    )
