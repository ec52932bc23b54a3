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
uncompiled as the reference implementation (``_step.py_func``) in the tests.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields

import numpy as np
from numba import get_num_threads, njit, prange

from fusion.math.kernel_io import prepare, run_batch, run_step
from fusion.math.lowpass import (
    butter2_coeffs,
    butter2_init_state,
    butter2_retime,
    butter2_step,
    first_order_gain,
)
from fusion.math.qscalar import qexp_step, qmul, qrot, wrap_pi

__all__ = ["Params", "State", "init_state", "update", "batch", "STATE_SIZE"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class Params:
    """Tuning of the imucap filter. Rates in deg/s, times in s (converted once)."""

    tau_acc: float = 3.0
    """Time constant of the accelerometer low-pass in the inertial frame, s."""
    tau_mag: float = 15.0
    """Time constant of the magnetometer heading correction, s."""
    rest_bias_est: bool = True
    """Estimate the gyro bias while the node rests."""
    motion_bias_est: bool = True
    """Estimate the gyro bias in motion from the inclination correction."""
    mag_bias_est: bool = True
    """Also use the magnetometer heading correction for the (world-)vertical bias part."""
    mag_dist_rejection: bool = True
    """Detect and reject magnetic disturbances."""
    bias_sigma_init: float = 0.5
    """Initial bias uncertainty, deg/s."""
    bias_forgetting_time: float = 100.0
    """Time after which the bias uncertainty grows by 0.1 deg/s without measurements, s."""
    bias_clip: float = 2.0
    """Largest bias estimate, deg/s."""
    bias_sigma_motion: float = 0.1
    """Steady-state bias uncertainty from the motion measurement, deg/s."""
    bias_vertical_forgetting: float = 0.0001
    """Relative weight of the vertical bias measurement in motion without magnetometer."""
    bias_sigma_mag: float = 0.3
    """Steady-state bias uncertainty of the magnetometer-based vertical measurement, deg/s."""
    bias_sigma_rest: float = 0.03
    """Steady-state bias uncertainty at rest, deg/s."""
    rest_min_t: float = 1.5
    """Time the thresholds must hold before rest is detected, s."""
    rest_filter_tau: float = 0.5
    """Time constant of the rest detection low-pass, s."""
    rest_th_gyr: float = 2.0
    """Gyro deviation threshold for rest, deg/s."""
    rest_th_acc: float = 0.5
    """Accelerometer deviation threshold for rest, m/s^2."""
    mag_current_tau: float = 0.05
    """Low-pass time constant of the current field norm and dip, s."""
    mag_ref_tau: float = 20.0
    """Time constant of the reference norm and dip tracking, s."""
    mag_norm_th: float = 0.1
    """Relative norm deviation that counts as a disturbance."""
    mag_dip_th: float = 10.0
    """Dip angle deviation that counts as a disturbance, deg."""
    mag_new_time: float = 20.0
    """Time a new, consistent field must be seen (while rotating) to be accepted, s."""
    mag_new_first_time: float = 5.0
    """The same for the very first field, s."""
    mag_new_min_gyr: float = 20.0
    """Rotation rate above which the time towards accepting a new field counts, deg/s."""
    mag_min_undisturbed_time: float = 0.5
    """Time without disturbance before the magnetometer is trusted again, s."""
    mag_max_rejection_time: float = 60.0
    """Longest rejection; afterwards the disturbed field is used with a reduced gain, s."""
    mag_rejection_factor: float = 2.0
    """Gain reduction after the longest rejection, and how much faster rejection time recovers."""
    gap_time: float = 0.5
    """A time step longer than this is a gap: the filters restart from the next samples, s."""

    def as_array(self) -> np.ndarray:
        """The parameters as the float array the compiled step reads."""
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, bool) and (not np.isfinite(v)):
                raise ValueError(f"Params.{f.name} must be finite, got {v!r}")
        for name in ("tau_acc", "rest_filter_tau", "rest_min_t", "bias_forgetting_time", "gap_time"):
            if getattr(self, name) <= 0:
                raise ValueError(f"Params.{name} must be positive, got {getattr(self, name)!r}")
        return np.array([float(v) for v in astuple(self)], dtype=float)


_PARAM_INDEX = {f.name: i for i, f in enumerate(fields(Params))}


def _pi(name: str) -> int:
    return _PARAM_INDEX[name]


# parameter indices, as compile-time constants for the kernel
P_TAU_ACC = _pi("tau_acc")
P_TAU_MAG = _pi("tau_mag")
P_REST_BIAS = _pi("rest_bias_est")
P_MOTION_BIAS = _pi("motion_bias_est")
P_MAG_BIAS = _pi("mag_bias_est")
P_MAG_REJ = _pi("mag_dist_rejection")
P_BIAS_SIGMA_INIT = _pi("bias_sigma_init")
P_BIAS_FORGET = _pi("bias_forgetting_time")
P_BIAS_CLIP = _pi("bias_clip")
P_BIAS_SIGMA_MOTION = _pi("bias_sigma_motion")
P_BIAS_VERT = _pi("bias_vertical_forgetting")
P_BIAS_SIGMA_MAG = _pi("bias_sigma_mag")
P_BIAS_SIGMA_REST = _pi("bias_sigma_rest")
P_REST_MIN_T = _pi("rest_min_t")
P_REST_TAU = _pi("rest_filter_tau")
P_REST_TH_GYR = _pi("rest_th_gyr")
P_REST_TH_ACC = _pi("rest_th_acc")
P_MAG_CUR_TAU = _pi("mag_current_tau")
P_MAG_REF_TAU = _pi("mag_ref_tau")
P_MAG_NORM_TH = _pi("mag_norm_th")
P_MAG_DIP_TH = _pi("mag_dip_th")
P_MAG_NEW_T = _pi("mag_new_time")
P_MAG_NEW_FIRST_T = _pi("mag_new_first_time")
P_MAG_NEW_MIN_GYR = _pi("mag_new_min_gyr")
P_MAG_MIN_UNDIST = _pi("mag_min_undisturbed_time")
P_MAG_MAX_REJ = _pi("mag_max_rejection_time")
P_MAG_REJ_FACTOR = _pi("mag_rejection_factor")
P_GAP_TIME = _pi("gap_time")

# ---- state layout: one float64 row per node -------------------------------------------
S_QGYR = 0  # 4: q_I_sensor, strapdown gyro quaternion
S_QACC = 4  # 4: q_6D_I, inclination correction
S_DELTA = 8  # heading offset, rad (q_world_6D = Rz(delta))
S_BIAS = 9  # 3: gyro bias, rad/s, sensor frame
S_BIASP = 12  # 9: bias covariance, (rad/s)^2
S_ACC_LP_ST = 21  # 6: Butterworth memory, acc in frame I
S_ACC_LP = 27  # 3: last filtered acc in frame I
S_ACC_LP_N = 30  # samples averaged so far during the filter's start-up
S_RGYR_ST = 31  # 6: rest detection gyro low-pass memory
S_RGYR = 37  # 3: last low-pass gyro
S_RGYR_N = 40
S_RACC_ST = 41  # 6
S_RACC = 47  # 3
S_RACC_N = 50
S_REST_T = 51
S_REST = 52
S_RLP_ST = 53  # 18: low-pass memory of the 9 elements of R(q_6D_sensor)
S_RLP = 71  # 9
S_BLP_ST = 80  # 6: low-pass memory of R b (3)
S_BLP = 86  # 3
S_MLP_N = 89  # start-up count for the R / R b low-passes
S_MAG_NORM = 90  # current (low-pass) norm and dip
S_MAG_DIP = 91
S_MAG_REF_NORM = 92
S_MAG_REF_DIP = 93
S_MAG_UNDIST_T = 94
S_MAG_DIST = 95
S_MAG_CAND_NORM = 96
S_MAG_CAND_DIP = 97
S_MAG_CAND_T = 98
S_MAG_REJ_T = 99
S_KMAG_INIT = 100
S_MAG_CORR_RATE = 101  # last heading correction rate, rad/s (world z)
S_MAG_CORR_LP_ST = 102  # 2
S_MAG_CORR_LP = 104
S_MAG_VALID = 105  # 1 when the last heading correction may inform the bias
S_LAST_DT = 106
S_C_ACC = 107  # 5: Butterworth coefficients for tau_acc at S_LAST_DT
S_C_REST = 112  # 5: for rest_filter_tau
S_STARTED = 117  # 0 until the first sample
S_FLAGS_REST = 118  # diagnostics: rest detected (0/1)
S_FLAGS_MAGDIST = 119  # diagnostics: magnetic disturbance detected (0/1)
# elapsed start-up time of each low-pass group (next to its sample count above)
S_ACC_LP_T = 120
S_RGYR_T = 121
S_RACC_T = 122
S_MLP_T = 123
S_LAST_GYR = 124  # 3: last finite gyro sample
# first-order gains at S_LAST_DT: tau_mag, mag_current_tau, mag_ref_tau, tau_acc
S_K_MAG = 127
S_K_CUR = 128
S_K_REF = 129
S_K_ACC1 = 130
S_DT_NOM = 131  # the usual sample time, s (0 before the first sample)
STATE_SIZE = 132


@dataclass
class State:
    """Per-node filter state: ``rows (N, STATE_SIZE)`` floats (serialisable as one array)."""

    rows: np.ndarray

    @property
    def bias(self) -> np.ndarray:
        """Gyro bias estimate ``(N, 3)``, rad/s, sensor frame."""
        return self.rows[:, S_BIAS : S_BIAS + 3].copy()

    @property
    def rest_detected(self) -> np.ndarray:
        return self.rows[:, S_FLAGS_REST] > 0.5

    @property
    def mag_disturbed(self) -> np.ndarray:
        return self.rows[:, S_FLAGS_MAGDIST] > 0.5


@njit(cache=True, error_model="numpy", inline="always")
def _reset_row(s: np.ndarray) -> None:
    s[:] = 0.0
    s[S_QGYR] = 1.0
    s[S_QACC] = 1.0


@njit(cache=True, error_model="numpy", inline="always")
def _lp_vec(s, x, xo, n_dim, st, out, n_idx, t_idx, ci, tau, dt):
    """Low-pass ``n_dim`` values with VQF-style start-up.

    During the first ``tau`` seconds (``s[t_idx]``, elapsed; ``s[n_idx]`` samples) the output
    is the running mean of the input, then the Butterworth filter takes over from that
    mean, so the filter neither lags nor rings at start.
    """
    if s[t_idx] < tau:
        n = s[n_idx] + 1.0
        for i in range(n_dim):
            s[out + i] += (x[xo + i] - s[out + i]) / n
        s[n_idx] = n
        s[t_idx] += dt
        if s[t_idx] >= tau:
            for i in range(n_dim):
                butter2_init_state(s[out + i], s, st + 2 * i, s, ci)
        return
    for i in range(n_dim):
        s[out + i] = butter2_step(x[xo + i], s, st + 2 * i, s, ci)


@njit(cache=True, error_model="numpy", inline="always")
def _retime_lp(s, st, out, n_dim, t_idx, tau, c_old, ci, ratio):
    """Keep a running Butterworth low-pass (past its start-up) right across a change of dt;
    ``c_old`` = (b0, a1, a2) before, the new coefficients at ``s[ci:ci+5]``."""
    if s[t_idx] < tau:
        return
    for i in range(n_dim):
        butter2_retime(s, st + 2 * i, s[out + i], c_old[0], c_old[1], c_old[2], s, ratio, ci)


@njit(cache=True, error_model="numpy", _nrt=False)
def _step(s, p, gx, gy, gz, ax, ay, az, mx, my, mz, has_mag, dt, out, work):
    """Advance one node by one sample; writes ``q_world_sensor`` (wxyz) into ``out[0:4]``.

    ``work`` is scratch space of ``WORK_SIZE`` floats (allocated once per batch, not per sample).

    Compiled without numba's reference counting (``_nrt=False``: nothing here allocates) and
    with its helpers inlined: the atomic reference counts of array arguments and views were
    more than half of the time per sample.
    """
    # ---- time step, coefficients, gaps -------------------------------------------------
    if s[S_STARTED] == 0.0:
        _reset_row(s)
        s[S_STARTED] = 1.0
        s[S_KMAG_INIT] = 1.0
        p0 = (p[P_BIAS_SIGMA_INIT] * DEG) ** 2
        s[S_BIASP] = p0
        s[S_BIASP + 4] = p0
        s[S_BIASP + 8] = p0
        s[S_LAST_DT] = -1.0
    # ---- invalid input: a non-finite gyro sample is replaced by the last good one, a
    # non-finite accelerometer or magnetometer sample counts as missing, a bad dt skips ----
    if not (math.isfinite(dt) and dt > 0.0):
        _output(s, out)
        return
    # two or more lost samples (dt over 2.5 usual sample times, under gap_time): integrate the mean
    # of the rates at both ends of the hole rather than the newest rate over all of it
    pgx, pgy, pgz = s[S_LAST_GYR], s[S_LAST_GYR + 1], s[S_LAST_GYR + 2]
    nom = s[S_DT_NOM]
    hole = nom > 0.0 and dt > 2.5 * nom and dt <= p[P_GAP_TIME]
    if nom <= 0.0:
        s[S_DT_NOM] = dt
    elif not hole:
        s[S_DT_NOM] = nom + 0.05 * (dt - nom)
    if math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz):
        s[S_LAST_GYR] = gx
        s[S_LAST_GYR + 1] = gy
        s[S_LAST_GYR + 2] = gz
    else:
        gx, gy, gz = s[S_LAST_GYR], s[S_LAST_GYR + 1], s[S_LAST_GYR + 2]
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
        ax = ay = az = 0.0
    if has_mag and not (math.isfinite(mx) and math.isfinite(my) and math.isfinite(mz)):
        has_mag = False
    gap = dt > p[P_GAP_TIME]
    if gap:
        # restart the low-pass filters and the fast heading start-up
        s[S_ACC_LP_N] = 0.0
        s[S_RGYR_N] = 0.0
        s[S_RACC_N] = 0.0
        s[S_MLP_N] = 0.0
        s[S_ACC_LP_T] = 0.0
        s[S_RGYR_T] = 0.0
        s[S_RACC_T] = 0.0
        s[S_MLP_T] = 0.0
        for i in range(3):
            s[S_ACC_LP + i] = 0.0
            s[S_RGYR + i] = 0.0
            s[S_RACC + i] = 0.0
            s[S_BLP + i] = 0.0
        for i in range(9):
            s[S_RLP + i] = 0.0
        s[S_MAG_CORR_LP] = 0.0
        s[S_REST_T] = 0.0
        s[S_REST] = 0.0
        s[S_KMAG_INIT] = 1.0
        dt_int = 0.0  # the rotation during the gap is unknown; do not extrapolate it
    else:
        dt_int = dt
    # coefficients follow the time step; jitter below 0.01 % (timestamps differ in their last
    # bits) keeps the previous ones, which then err by less than that in their time constants
    if abs(dt - s[S_LAST_DT]) > 1e-4 * dt:
        last_dt = s[S_LAST_DT]
        acc_old = (s[S_C_ACC], s[S_C_ACC + 3], s[S_C_ACC + 4])
        rest_old = (s[S_C_REST], s[S_C_REST + 3], s[S_C_REST + 4])
        butter2_coeffs(p[P_TAU_ACC], dt, s[S_C_ACC : S_C_ACC + 5])
        butter2_coeffs(p[P_REST_TAU], dt, s[S_C_REST : S_C_REST + 5])
        s[S_K_MAG] = first_order_gain(p[P_TAU_MAG], dt)
        s[S_K_CUR] = first_order_gain(p[P_MAG_CUR_TAU], dt)
        s[S_K_REF] = first_order_gain(p[P_MAG_REF_TAU], dt)
        s[S_K_ACC1] = first_order_gain(p[P_TAU_ACC], dt)
        if last_dt > 0.0:  # carry the running low-passes over to the new sample time
            r = dt / last_dt
            _retime_lp(s, S_ACC_LP_ST, S_ACC_LP, 3, S_ACC_LP_T, p[P_TAU_ACC], acc_old, S_C_ACC, r)
            _retime_lp(s, S_RLP_ST, S_RLP, 9, S_MLP_T, p[P_TAU_ACC], acc_old, S_C_ACC, r)
            _retime_lp(s, S_BLP_ST, S_BLP, 3, S_MLP_T, p[P_TAU_ACC], acc_old, S_C_ACC, r)
            _retime_lp(s, S_RGYR_ST, S_RGYR, 3, S_RGYR_T, p[P_REST_TAU], rest_old, S_C_REST, r)
            _retime_lp(s, S_RACC_ST, S_RACC, 3, S_RACC_T, p[P_REST_TAU], rest_old, S_C_REST, r)
        s[S_LAST_DT] = dt

    vec = W_VEC
    # ---- rest detection (gyro) ---------------------------------------------------------
    rest_on = p[P_REST_BIAS] > 0.5 or p[P_MAG_REJ] > 0.5
    bias_clip = p[P_BIAS_CLIP] * DEG
    if rest_on:
        work[vec + 0] = gx
        work[vec + 1] = gy
        work[vec + 2] = gz
        _lp_vec(s, work, vec, 3, S_RGYR_ST, S_RGYR, S_RGYR_N, S_RGYR_T, S_C_REST, p[P_REST_TAU], dt)
        dev = (gx - s[S_RGYR]) ** 2 + (gy - s[S_RGYR + 1]) ** 2 + (gz - s[S_RGYR + 2]) ** 2
        if (
            dev >= (p[P_REST_TH_GYR] * DEG) ** 2
            or abs(s[S_RGYR]) > bias_clip
            or abs(s[S_RGYR + 1]) > bias_clip
            or abs(s[S_RGYR + 2]) > bias_clip
        ):
            s[S_REST_T] = 0.0
            s[S_REST] = 0.0

    # ---- strapdown integration, paper eq. 5-6 -----------------------------------------
    if dt_int > 0.0:
        wx, wy, wz = gx, gy, gz
        if hole:
            wx, wy, wz = 0.5 * (gx + pgx), 0.5 * (gy + pgy), 0.5 * (gz + pgz)
        q = qexp_step(
            s[S_QGYR],
            s[S_QGYR + 1],
            s[S_QGYR + 2],
            s[S_QGYR + 3],
            wx - s[S_BIAS],
            wy - s[S_BIAS + 1],
            wz - s[S_BIAS + 2],
            dt_int,
        )
        for i in range(4):
            s[S_QGYR + i] = q[i]

    # ---- accelerometer: rest detection, low-pass in frame I, inclination ---------------
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0:
        if p[P_REST_BIAS] > 0.5:
            work[vec + 0] = ax
            work[vec + 1] = ay
            work[vec + 2] = az
            _lp_vec(s, work, vec, 3, S_RACC_ST, S_RACC, S_RACC_N, S_RACC_T, S_C_REST, p[P_REST_TAU], dt)
            dev = (ax - s[S_RACC]) ** 2 + (ay - s[S_RACC + 1]) ** 2 + (az - s[S_RACC + 2]) ** 2
            if dev >= p[P_REST_TH_ACC] ** 2:
                s[S_REST_T] = 0.0
                s[S_REST] = 0.0
            else:
                s[S_REST_T] += dt
                if s[S_REST_T] >= p[P_REST_MIN_T]:
                    s[S_REST] = 1.0
        aI = qrot(s[S_QGYR], s[S_QGYR + 1], s[S_QGYR + 2], s[S_QGYR + 3], ax, ay, az)
        work[vec + 0] = aI[0]
        work[vec + 1] = aI[1]
        work[vec + 2] = aI[2]
        _lp_vec(s, work, vec, 3, S_ACC_LP_ST, S_ACC_LP, S_ACC_LP_N, S_ACC_LP_T, S_C_ACC, p[P_TAU_ACC], dt)
        e = qrot(
            s[S_QACC],
            s[S_QACC + 1],
            s[S_QACC + 2],
            s[S_QACC + 3],
            s[S_ACC_LP],
            s[S_ACC_LP + 1],
            s[S_ACC_LP + 2],
        )
        en = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        if en > 0.0:
            ex = e[0] / en
            ey = e[1] / en
            ez = e[2] / en
            # shortest rotation taking the filtered acc to world z (full correction)
            qw = math.sqrt(max(0.0, (ez + 1.0) * 0.5))
            if qw > 1e-6:
                c0, c1, c2 = qw, 0.5 * ey / qw, -0.5 * ex / qw
            else:
                c0, c1, c2 = 0.0, 1.0, 0.0
            q = qmul(c0, c1, c2, 0.0, s[S_QACC], s[S_QACC + 1], s[S_QACC + 2], s[S_QACC + 3])
            qn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            for i in range(4):
                s[S_QACC + i] = q[i] / qn

            # ---- gyro bias Kalman filter (3 states, sensor frame) ----------------------
            # not across a gap, nor while the low-pass restarts: those corrections
            # re-align the inclination and say nothing about the bias
            if (p[P_MOTION_BIAS] > 0.5 or p[P_REST_BIAS] > 0.5) and not gap:
                _bias_update(s, p, ex, ey, dt, work, bias_clip, s[S_ACC_LP_T] >= p[P_TAU_ACC])

    # ---- magnetometer: disturbance detection and heading ------------------------------
    q6 = qmul(
        s[S_QACC],
        s[S_QACC + 1],
        s[S_QACC + 2],
        s[S_QACC + 3],
        s[S_QGYR],
        s[S_QGYR + 1],
        s[S_QGYR + 2],
        s[S_QGYR + 3],
    )
    s[S_MAG_VALID] = 0.0
    if has_mag and (mx != 0.0 or my != 0.0 or mz != 0.0):
        _mag_update(s, p, q6, mx, my, mz, dt)
    else:
        s[S_MAG_CORR_RATE] = 0.0

    _output(s, out)
    s[S_FLAGS_REST] = s[S_REST]
    s[S_FLAGS_MAGDIST] = s[S_MAG_DIST]


@njit(cache=True, error_model="numpy", inline="always")
def _output(s, out):
    """``q_world_sensor = Rz(delta) * q_acc * q_gyr`` into ``out`` (w >= 0)."""
    q6 = qmul(
        s[S_QACC],
        s[S_QACC + 1],
        s[S_QACC + 2],
        s[S_QACC + 3],
        s[S_QGYR],
        s[S_QGYR + 1],
        s[S_QGYR + 2],
        s[S_QGYR + 3],
    )
    hd = 0.5 * s[S_DELTA]
    r = qmul(math.cos(hd), 0.0, 0.0, math.sin(hd), q6[0], q6[1], q6[2], q6[3])
    sign = 1.0 if r[0] >= 0.0 else -1.0
    for i in range(4):
        out[i] = sign * r[i]


# scratch layout of ``work`` (offsets; no slices: a numba slice costs a reference count per use)
W_VEC = 0  # 9: low-pass inputs
W_RB = 9  # 3: R b
W_H = 18  # 9: measurement matrix
W_E = 27  # 3: innovation
W_W = 30  # 3: measurement noise (diagonal)
W_PHT = 33  # 9: P H^T
W_S = 42  # 9: innovation covariance
W_K = 51  # 9: gain
W_SI = 60  # 9: S^-1
WORK_SIZE = 69


@njit(cache=True, error_model="numpy", inline="always")
def _bias_update(s, p, ex, ey, dt, work, bias_clip, settled):
    """Kalman update of the gyro bias (VQF's scheme, plus the magnetometer's vertical part)."""
    # rotation matrix R(q_6D_sensor) (row-major), low-passed like the accelerometer (so that
    # it matches its delay), and so is R b
    w, x, y, z = qmul(
        s[S_QACC],
        s[S_QACC + 1],
        s[S_QACC + 2],
        s[S_QACC + 3],
        s[S_QGYR],
        s[S_QGYR + 1],
        s[S_QGYR + 2],
        s[S_QGYR + 3],
    )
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
    _lp_vec(s, work, W_VEC, 9, S_RLP_ST, S_RLP, S_MLP_N, S_MLP_T, S_C_ACC, tau, dt)
    s[S_MLP_N] = n0
    s[S_MLP_T] = t0
    _lp_vec(s, work, W_RB, 3, S_BLP_ST, S_BLP, S_MLP_N, S_MLP_T, S_C_ACC, tau, dt)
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
    _inv3(work, S, work, W_SI)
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
def _inv3(A, ao, out, oo):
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


@njit(cache=True, error_model="numpy", inline="always")
def _mag_update(s, p, q6, mx, my, mz, dt):
    """Magnetic disturbance detection and the heading correction of VQF, per sample."""
    m = qrot(q6[0], q6[1], q6[2], q6[3], mx, my, mz)
    norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
    if norm <= 0.0:
        return
    dip = -math.asin(max(-1.0, min(1.0, m[2] / norm)))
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

    # heading disagreement: ENU north is +y
    dis = wrap_pi(math.atan2(m[0], m[1]) - s[S_DELTA])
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


@njit(cache=True, error_model="numpy", _nrt=False)
def _run_nodes(rows, p, gyr, acc, mag, has_mag, dt, out, work, n0, n1):
    """Nodes ``n0 .. n1-1`` of a batch ``gyr (T, N, 3)`` ... ``out (T, N, 4)``, time outermost:
    one sample of all of them lies in one cache line or a few, and their state rows stay in
    the L1 cache."""
    for t in range(gyr.shape[0]):
        for n in range(n0, n1):
            mx = my = mz = 0.0
            if has_mag:
                mx = mag[t, n, 0]
                my = mag[t, n, 1]
                mz = mag[t, n, 2]
            _step(
                rows[n],
                p,
                gyr[t, n, 0],
                gyr[t, n, 1],
                gyr[t, n, 2],
                acc[t, n, 0],
                acc[t, n, 1],
                acc[t, n, 2],
                mx,
                my,
                mz,
                has_mag,
                dt[t, n],
                out[t, n],
                work,
            )


@njit(cache=True, error_model="numpy")
def _run(rows, p, gyr, acc, mag, has_mag, dt, out):
    """One thread: streaming steps and small batches."""
    _run_nodes(rows, p, gyr, acc, mag, has_mag, dt, out, np.empty(WORK_SIZE), 0, gyr.shape[1])


@njit(cache=True, error_model="numpy", parallel=True)
def _run_blocks(rows, p, gyr, acc, mag, has_mag, dt, out, n_blocks):
    N = gyr.shape[1]
    work = np.empty((n_blocks, WORK_SIZE))
    for c in prange(n_blocks):
        _run_nodes(
            rows, p, gyr, acc, mag, has_mag, dt, out, work[c], c * N // n_blocks, (c + 1) * N // n_blocks
        )


def _run_parallel(rows, p, gyr, acc, mag, has_mag, dt, out):
    """The nodes in one block per CPU thread (numba ``prange``): long batches of several nodes."""
    _run_blocks(rows, p, gyr, acc, mag, has_mag, dt, out, max(1, min(gyr.shape[1], get_num_threads())))


#: below this many node-samples a batch stays on one thread
PARALLEL_MIN_WORK = 200_000


def init_state(n_nodes: int, params: Params = Params()) -> State:
    """A fresh state for ``n_nodes`` nodes (the first sample initialises each node)."""
    return State(rows=np.zeros((n_nodes, STATE_SIZE)))


def update(state: State, gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """One step for all N nodes: inputs ``(N, 3)`` (SI), ``dt`` s (scalar or ``(N,)``).

    Returns ``q_world_sensor (N, 4)``.
    """
    return run_step(_run, state.rows, params.as_array(), gyr, acc, mag, dt)


def batch(gyr, acc, mag, dt, params: Params = Params(), state: State | None = None) -> np.ndarray:
    """All samples: ``gyr, acc, mag (T, N, 3)``, ``dt (T, N)`` s. Returns ``(T, N, 4)``.

    ``state`` (optional) continues from a previous run and is updated in place.
    """
    if state is None:
        state = init_state(np.shape(gyr)[1], params)
    T, N = np.shape(gyr)[:2]
    kernel = _run_parallel if N > 1 and T * N >= PARALLEL_MIN_WORK else _run
    return run_batch(kernel, state.rows, params.as_array(), gyr, acc, mag, dt)


def batch_reference(gyr, acc, mag, dt, params: Params = Params()) -> np.ndarray:
    """The same computation uncompiled (plain Python and numpy): the reference for tests."""
    g, a, m, has_mag, d = prepare(gyr, acc, mag, dt)
    rows = init_state(g.shape[1], params).rows
    out = np.empty(g.shape[:-1] + (4,))
    pa = params.as_array()
    work = np.empty(WORK_SIZE)
    T, N = g.shape[:2]
    for t in range(T):
        for n in range(N):
            mm = m[t, n] if has_mag else np.zeros(3)
            _step.py_func(rows[n], pa, *g[t, n], *a[t, n], *mm, has_mag, d[t, n], out[t, n], work)
    return out
