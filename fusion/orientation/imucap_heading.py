"""The imucap filter's heading: the magnetometer's field in the 6D frame, magnetic disturbance
detection and rejection, and the heading offset's correction (VQF, Laidig & Seel 2023, with
imucap's start-up and the correction rate that feeds the bias filter's vertical part).

Scalar code on one node's state row (:mod:`fusion.orientation.imucap_state`), inlined into the
step (:mod:`fusion.orientation.imucap_kernel`).
"""

from __future__ import annotations

import math

from numba import njit

from fusion.math.qscalar import qrot, wrap_pi
from fusion.orientation.imucap_params import (
    DEG,
    P_MAG_DIP_TH,
    P_MAG_MAX_REJ,
    P_MAG_MIN_UNDIST,
    P_MAG_NEW_FIRST_T,
    P_MAG_NEW_MIN_GYR,
    P_MAG_NEW_T,
    P_MAG_NORM_TH,
    P_MAG_REJ,
    P_MAG_REJ_FACTOR,
    P_TAU_MAG,
)
from fusion.orientation.imucap_state import (
    S_DELTA,
    S_K_ACC1,
    S_K_CUR,
    S_K_MAG,
    S_K_REF,
    S_KMAG_INIT,
    S_MAG_CAND_DIP,
    S_MAG_CAND_NORM,
    S_MAG_CAND_T,
    S_MAG_CORR_LP,
    S_MAG_CORR_RATE,
    S_MAG_DIP,
    S_MAG_DIST,
    S_MAG_NORM,
    S_MAG_REF_DIP,
    S_MAG_REF_NORM,
    S_MAG_REJ_T,
    S_MAG_UNDIST_T,
    S_MAG_VALID,
    S_RGYR,
)

__all__ = ["mag_measure", "mag_update"]


@njit(cache=True, error_model="numpy", inline="always")
def mag_measure(q6, mx, my, mz):
    """The field ``m*`` (uT, sensor frame) in the 6D frame (``q6``, ``q_6D_sensor``): returns
    ``ok`` (a non-zero norm), its norm (uT), dip (rad, positive below the horizon) and heading
    (``atan2(m_x, m_y)``, rad: ENU north is +y)."""
    m = qrot(q6[0], q6[1], q6[2], q6[3], mx, my, mz)
    norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
    if norm <= 0.0:
        return False, 0.0, 0.0, 0.0
    dip = -math.asin(max(-1.0, min(1.0, m[2] / norm)))
    return True, norm, dip, math.atan2(m[0], m[1])


@njit(cache=True, error_model="numpy", inline="always")
def mag_update(s, p, norm, dip, heading, dt):
    """Magnetic disturbance detection and the heading correction of VQF, per sample, from the
    field's norm (uT), dip and heading (rad) in the 6D frame (:func:`mag_measure`); ``dt`` s.
    """
    rej = p[P_MAG_REJ] > 0.5
    if rej:
        kc = s[S_K_CUR]
        if s[S_MAG_NORM] == 0.0:
            s[S_MAG_NORM] = norm
            s[S_MAG_DIP] = dip
        else:
            s[S_MAG_NORM] += kc * (norm - s[S_MAG_NORM])
            s[S_MAG_DIP] += kc * (dip - s[S_MAG_DIP])
        cn = s[S_MAG_NORM]
        cd = s[S_MAG_DIP]
        kref = s[S_K_REF]
        dip_th = p[P_MAG_DIP_TH] * DEG
        ref_n = s[S_MAG_REF_NORM]
        if abs(cn - ref_n) < p[P_MAG_NORM_TH] * ref_n and abs(cd - s[S_MAG_REF_DIP]) < dip_th:
            s[S_MAG_UNDIST_T] += dt
            if s[S_MAG_UNDIST_T] >= p[P_MAG_MIN_UNDIST]:
                s[S_MAG_DIST] = 0.0
                s[S_MAG_REF_NORM] += kref * (cn - s[S_MAG_REF_NORM])
                s[S_MAG_REF_DIP] += kref * (cd - s[S_MAG_REF_DIP])
        else:
            s[S_MAG_UNDIST_T] = 0.0
            s[S_MAG_DIST] = 1.0
        # a new, consistent field is accepted after a while (while rotating)
        cand_n = s[S_MAG_CAND_NORM]
        if abs(cn - cand_n) < p[P_MAG_NORM_TH] * cand_n and abs(cd - s[S_MAG_CAND_DIP]) < dip_th:
            gyr_lp = math.sqrt(s[S_RGYR] ** 2 + s[S_RGYR + 1] ** 2 + s[S_RGYR + 2] ** 2)
            # the very first field needs no rotation: it is all the filter knows
            if gyr_lp >= p[P_MAG_NEW_MIN_GYR] * DEG or s[S_MAG_REF_NORM] == 0.0:
                s[S_MAG_CAND_T] += dt
            s[S_MAG_CAND_NORM] += kref * (cn - s[S_MAG_CAND_NORM])
            s[S_MAG_CAND_DIP] += kref * (cd - s[S_MAG_CAND_DIP])
            if s[S_MAG_DIST] > 0.5 and (
                s[S_MAG_CAND_T] >= p[P_MAG_NEW_T]
                or (s[S_MAG_REF_NORM] == 0.0 and s[S_MAG_CAND_T] >= p[P_MAG_NEW_FIRST_T])
            ):
                s[S_MAG_REF_NORM] = s[S_MAG_CAND_NORM]
                s[S_MAG_REF_DIP] = s[S_MAG_CAND_DIP]
                s[S_MAG_DIST] = 0.0
                s[S_MAG_UNDIST_T] = p[P_MAG_MIN_UNDIST]
        else:
            s[S_MAG_CAND_T] = 0.0
            s[S_MAG_CAND_NORM] = cn
            s[S_MAG_CAND_DIP] = cd

    # heading disagreement
    dis = wrap_pi(heading - s[S_DELTA])
    k = s[S_K_MAG]
    if rej:
        if s[S_MAG_DIST] > 0.5:
            if s[S_MAG_REJ_T] <= p[P_MAG_MAX_REJ]:
                s[S_MAG_REJ_T] += dt
                k = 0.0
            else:
                k /= p[P_MAG_REJ_FACTOR]
        else:
            s[S_MAG_REJ_T] = max(s[S_MAG_REJ_T] - p[P_MAG_REJ_FACTOR] * dt, 0.0)
    # fast start-up: the n-th sample gets a gain of at least 1/n, until t > tau_mag
    kinit = s[S_KMAG_INIT]
    if kinit != 0.0:
        if k < kinit:
            k = kinit
        kinit = kinit / (kinit + 1.0)
        if kinit * p[P_TAU_MAG] < dt:
            kinit = 0.0
        s[S_KMAG_INIT] = kinit
    s[S_DELTA] = wrap_pi(s[S_DELTA] + k * dis)
    s[S_MAG_CORR_RATE] = k * dis / dt
    # low-pass of the correction rate for the bias filter; only steady-state corrections count
    if k > 0.0 and kinit == 0.0 and s[S_MAG_DIST] < 0.5:
        s[S_MAG_CORR_LP] += s[S_K_ACC1] * (s[S_MAG_CORR_RATE] - s[S_MAG_CORR_LP])
        s[S_MAG_VALID] = 1.0
