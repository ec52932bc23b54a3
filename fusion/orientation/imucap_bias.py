"""The imucap filter's gyro-bias estimate: a 3-state Kalman filter in the sensor frame.

Fed at rest by the low-passed gyro; in motion by the inclination corrections (the horizontal
part of ``R b``, VQF's scheme) and by the magnetometer heading corrections (the vertical
part, which VQF has not).
"""

from __future__ import annotations

from numba import njit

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
    W_E,
    W_H,
    W_K,
    W_PHT,
    W_RB,
    W_S,
    W_SI,
    W_VEC,
    W_W,
    lp_vec,
    q_6d,
)

__all__ = ["bias_update", "inv3"]


@njit(cache=True, error_model="numpy", inline="always")
def bias_update(s, p, ex, ey, dt, work, bias_clip, settled):
    """Kalman update of the gyro bias (VQF's scheme, plus the magnetometer's vertical part).

    ``s`` is the node's row, ``p`` the parameter array, ``(ex, ey)`` the horizontal part of the
    normalised filtered accelerometer in the 6D frame before this sample's inclination
    correction, ``dt`` s, ``work`` the scratch space, ``bias_clip`` rad/s; ``settled`` says the
    accelerometer low-pass is past its start-up (only then does the motion measurement count).
    """
    # rotation matrix R(q_6D_sensor) (row-major), low-passed like the accelerometer (so that
    # it matches its delay), and so is R b
    w, x, y, z = q_6d(s)
    r = W_VEC
    work[r] = 1 - 2 * (y * y + z * z)
    work[r + 1] = 2 * (x * y - w * z)
    work[r + 2] = 2 * (x * z + w * y)
    work[r + 3] = 2 * (x * y + w * z)
    work[r + 4] = 1 - 2 * (x * x + z * z)
    work[r + 5] = 2 * (y * z - w * x)
    work[r + 6] = 2 * (x * z - w * y)
    work[r + 7] = 2 * (y * z + w * x)
    work[r + 8] = 1 - 2 * (x * x + y * y)
    b0, b1, b2 = s[S_BIAS], s[S_BIAS + 1], s[S_BIAS + 2]
    for i in range(3):
        work[W_RB + i] = work[r + 3 * i] * b0 + work[r + 3 * i + 1] * b1 + work[r + 3 * i + 2] * b2
    tau = p[P_TAU_ACC]
    n0 = s[S_MLP_N]
    t0 = s[S_MLP_T]
    lp_vec(s, work, W_VEC, 9, S_RLP_ST, S_RLP, S_MLP_N, S_MLP_T, S_C_ACC, tau, dt)
    s[S_MLP_N] = n0
    s[S_MLP_T] = t0
    lp_vec(s, work, W_RB, 3, S_BLP_ST, S_BLP, S_MLP_N, S_MLP_T, S_C_ACC, tau, dt)
    Rl = S_RLP
    bl = S_BLP

    # process noise: the bias uncertainty grows by 0.1 deg/s over bias_forgetting_time
    V = (0.1 * DEG) ** 2 * dt / p[P_BIAS_FORGET]
    p0 = (p[P_BIAS_SIGMA_INIT] * DEG) ** 2
    P = S_BIASP
    for i in range(3):
        if s[P + 4 * i] < p0:
            s[P + 4 * i] += V

    H = W_H
    e = W_E
    W = W_W
    if s[S_REST] > 0.5 and p[P_REST_BIAS] > 0.5:
        work[e] = s[S_RGYR] - b0
        work[e + 1] = s[S_RGYR + 1] - b1
        work[e + 2] = s[S_RGYR + 2] - b2
        for i in range(9):
            work[H + i] = 0.0
        work[H] = 1.0
        work[H + 4] = 1.0
        work[H + 8] = 1.0
        pr = (p[P_BIAS_SIGMA_REST] * DEG) ** 2
        wr = pr * pr / V + pr
        work[W] = wr
        work[W + 1] = wr
        work[W + 2] = wr
    elif p[P_MOTION_BIAS] > 0.5 and settled:
        # the inclination correction (rotation vector (ey, -ex, 0) per step) is what the
        # bias error R (b_true - b) failed to turn
        work[e] = -ey / dt + s[bl] - (s[Rl] * b0 + s[Rl + 1] * b1 + s[Rl + 2] * b2)
        work[e + 1] = ex / dt + s[bl + 1] - (s[Rl + 3] * b0 + s[Rl + 4] * b1 + s[Rl + 5] * b2)
        for i in range(9):
            work[H + i] = s[Rl + i]
        pm = (p[P_BIAS_SIGMA_MOTION] * DEG) ** 2
        wm = pm * pm / V + pm
        work[W] = wm
        work[W + 1] = wm
        vert = -(s[Rl + 6] * b0 + s[Rl + 7] * b1 + s[Rl + 8] * b2)
        if p[P_MAG_BIAS] > 0.5 and s[S_MAG_VALID] > 0.5:
            work[e + 2] = vert - s[S_MAG_CORR_LP] + s[bl + 2]
            pg = (p[P_BIAS_SIGMA_MAG] * DEG) ** 2
            work[W + 2] = pg * pg / V + pg
        else:
            work[e + 2] = vert
            work[W + 2] = wm / max(p[P_BIAS_VERT], 1e-10)
    else:
        return
    for i in range(3):
        work[e + i] = min(max(work[e + i], -bias_clip), bias_clip)
    # K = P H^T (W + H P H^T)^-1 ; b += K e ; P -= K H P = K (P H^T)^T (P symmetric)
    PHt = W_PHT
    for i in range(3):
        for j in range(3):
            work[PHt + 3 * i + j] = (
                s[P + 3 * i] * work[H + 3 * j]
                + s[P + 3 * i + 1] * work[H + 3 * j + 1]
                + s[P + 3 * i + 2] * work[H + 3 * j + 2]
            )
    S = W_S
    for i in range(3):
        for j in range(3):
            work[S + 3 * i + j] = (
                work[H + 3 * i] * work[PHt + j]
                + work[H + 3 * i + 1] * work[PHt + 3 + j]
                + work[H + 3 * i + 2] * work[PHt + 6 + j]
            )
        work[S + 4 * i] += work[W + i]
    inv3(work, S, work, W_SI)
    K = W_K
    Si = W_SI
    for i in range(3):
        for j in range(3):
            work[K + 3 * i + j] = (
                work[PHt + 3 * i] * work[Si + j]
                + work[PHt + 3 * i + 1] * work[Si + 3 + j]
                + work[PHt + 3 * i + 2] * work[Si + 6 + j]
            )
    for i in range(3):
        bi = s[S_BIAS + i] + (
            work[K + 3 * i] * work[e] + work[K + 3 * i + 1] * work[e + 1] + work[K + 3 * i + 2] * work[e + 2]
        )
        s[S_BIAS + i] = min(max(bi, -bias_clip), bias_clip)
    # P -= K PHt^T, kept symmetric
    for i in range(3):
        for j in range(i, 3):
            dij = (
                work[K + 3 * i] * work[PHt + 3 * j]
                + work[K + 3 * i + 1] * work[PHt + 3 * j + 1]
                + work[K + 3 * i + 2] * work[PHt + 3 * j + 2]
            )
            dji = (
                work[K + 3 * j] * work[PHt + 3 * i]
                + work[K + 3 * j + 1] * work[PHt + 3 * i + 1]
                + work[K + 3 * j + 2] * work[PHt + 3 * i + 2]
            )
            v = 0.5 * ((s[P + 3 * i + j] - dij) + (s[P + 3 * j + i] - dji))
            s[P + 3 * i + j] = v
            s[P + 3 * j + i] = v


@njit(cache=True, error_model="numpy", inline="always")
def inv3(A, ao, out, oo):
    """Inverse of the 3x3 matrix ``A[ao:ao+9]`` (row-major) into ``out[oo:oo+9]``."""
    a, b, c = A[ao], A[ao + 1], A[ao + 2]
    d, e, f = A[ao + 3], A[ao + 4], A[ao + 5]
    g, h, i = A[ao + 6], A[ao + 7], A[ao + 8]
    co0 = e * i - f * h
    co1 = f * g - d * i
    co2 = d * h - e * g
    inv = 1.0 / (a * co0 + b * co1 + c * co2)
    out[oo] = co0 * inv
    out[oo + 1] = (c * h - b * i) * inv
    out[oo + 2] = (b * f - c * e) * inv
    out[oo + 3] = co1 * inv
    out[oo + 4] = (a * i - c * g) * inv
    out[oo + 5] = (c * d - a * f) * inv
    out[oo + 6] = co2 * inv
    out[oo + 7] = (b * g - a * h) * inv
    out[oo + 8] = (a * e - b * d) * inv
