"""The imucap filter's per-node state row: its layout and the compiled helpers that read and
write it (a low-pass with start-up, the 6D attitude, the output).

The layout is one table: the fields in order with their widths; the offsets follow from it at
import and are plain ints, which numba compiles in as constants. The state layout is also the
format of saved live states (session processing continues from them): append new fields at
the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from fusion.math.lowpass import butter2_init_state, butter2_retime, butter2_step
from fusion.math.qscalar import qmul

__all__ = [
    "State",
    "Health",
    "STATE_SIZE",
    "WORK_SIZE",
    "reset_row",
    "q_6d",
    "output",
    "lp3",
    "retime_lp",
]


class _Row:
    """Consecutive fields of a float row: ``field(width)`` returns the next field's offset."""

    def __init__(self) -> None:
        self.size = 0

    def field(self, width: int = 1) -> int:
        offset = self.size
        self.size += width
        return offset


# ---- state layout: one float64 row per node -------------------------------------------
_s = _Row()
S_QGYR = _s.field(4)  # q_I_sensor, strapdown gyro quaternion
S_QACC = _s.field(4)  # q_6D_I, inclination correction
S_DELTA = _s.field()  # heading offset, rad (q_world_6D = Rz(delta))
S_BIAS = _s.field(3)  # gyro bias, rad/s, sensor frame
S_BIASP = _s.field(9)  # bias covariance, (rad/s)^2
S_ACC_LP_ST = _s.field(6)  # Butterworth memory, acc in frame I
S_ACC_LP = _s.field(3)  # last filtered acc in frame I
S_ACC_LP_N = _s.field()  # samples averaged so far during the filter's start-up
S_RGYR_ST = _s.field(6)  # rest detection gyro low-pass memory
S_RGYR = _s.field(3)  # last low-pass gyro
S_RGYR_N = _s.field()
S_RACC_ST = _s.field(6)  # rest detection accelerometer low-pass memory
S_RACC = _s.field(3)
S_RACC_N = _s.field()
S_REST_T = _s.field()
S_REST = _s.field()
S_RLP_ST = _s.field(18)  # low-pass memory of the 9 elements of R(q_6D_sensor)
S_RLP = _s.field(9)
S_BLP_ST = _s.field(6)  # low-pass memory of R b (3)
S_BLP = _s.field(3)
S_MLP_N = _s.field()  # start-up count for the R / R b low-passes
S_MAG_NORM = _s.field()  # current (low-pass) norm and dip
S_MAG_DIP = _s.field()
S_MAG_REF_NORM = _s.field()
S_MAG_REF_DIP = _s.field()
S_MAG_UNDIST_T = _s.field()
S_MAG_DIST = _s.field()
S_MAG_CAND_NORM = _s.field()
S_MAG_CAND_DIP = _s.field()
S_MAG_CAND_T = _s.field()
S_MAG_REJ_T = _s.field()
S_KMAG_INIT = _s.field()
S_MAG_CORR_RATE = _s.field()  # last heading correction rate, rad/s (world z)
S_MAG_CORR_LP_ST = _s.field(2)
S_MAG_CORR_LP = _s.field()
S_MAG_VALID = _s.field()  # 1 when the last heading correction may inform the bias
S_LAST_DT = _s.field()
S_C_ACC = _s.field(5)  # Butterworth coefficients for tau_acc at S_LAST_DT
S_C_REST = _s.field(5)  # for rest_filter_tau
S_STARTED = _s.field()  # 0 until the first sample
S_FLAGS_REST = _s.field()  # diagnostics: rest detected (0/1)
S_FLAGS_MAGDIST = _s.field()  # diagnostics: magnetic disturbance detected (0/1)
# elapsed start-up time of each low-pass group (next to its sample count above)
S_ACC_LP_T = _s.field()
S_RGYR_T = _s.field()
S_RACC_T = _s.field()
S_MLP_T = _s.field()
S_LAST_GYR = _s.field(3)  # last finite gyro sample
# first-order gains at S_LAST_DT: tau_mag, mag_current_tau, mag_ref_tau, tau_acc
S_K_MAG = _s.field()
S_K_CUR = _s.field()
S_K_REF = _s.field()
S_K_ACC1 = _s.field()
S_DT_NOM = _s.field()  # the usual sample time, s (0 before the first sample)
STATE_SIZE = _s.size

#: floats of the step's scratch argument ``work``: nothing is kept there any more (every
#: intermediate is a local scalar); the argument stays so that callers keep one signature
WORK_SIZE = 1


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
        """``(N,)`` bool: the node rested at its last sample."""
        return self.rows[:, S_FLAGS_REST] > 0.5

    @property
    def mag_disturbed(self) -> np.ndarray:
        """``(N,)`` bool: the magnetic field was disturbed at the node's last sample."""
        return self.rows[:, S_FLAGS_MAGDIST] > 0.5

    @property
    def bias_sigma(self) -> np.ndarray:
        """``(N,)`` rad/s: the bias estimate's uncertainty, one standard deviation along its
        least certain direction (the square root of the bias covariance's largest eigenvalue)."""
        p = self.rows[:, S_BIASP : S_BIASP + 9].reshape(-1, 3, 3)
        p = 0.5 * (p + np.swapaxes(p, 1, 2))
        return np.sqrt(np.clip(np.linalg.eigvalsh(p)[:, -1], 0.0, None))

    def health(self) -> Health:
        """What the filter knows of each node's sensors now (:class:`Health`), read from the rows."""
        r = self.rows
        ref_norm, ref_dip = r[:, S_MAG_REF_NORM], r[:, S_MAG_REF_DIP]
        known = ref_norm > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            norm_dev = np.where(known, r[:, S_MAG_NORM] / ref_norm - 1.0, np.nan)
        dip_dev = np.where(known, r[:, S_MAG_DIP] - ref_dip, np.nan)
        return Health(
            rest_detected=self.rest_detected,
            mag_disturbed=self.mag_disturbed,
            mag_reference_known=known,
            mag_norm_deviation=norm_dev,
            mag_dip_deviation_rad=dip_dev,
            mag_rejection_s=r[:, S_MAG_REJ_T].copy(),
            bias_rad_s=self.bias,
            bias_sigma_rad_s=self.bias_sigma,
        )


@dataclass(frozen=True)
class Health:
    """Read-only diagnostics of ``N`` nodes' filter rows (:meth:`State.health`); arrays ``(N,)``
    unless said otherwise.

    Attributes
    ----------
    rest_detected : bool
        The node rested at its last sample (its gyro bias is being measured).
    mag_disturbed : bool
        The field the node measures differs from the reference field (norm or dip): the
        magnetometer's heading correction is rejected (metal or a magnet nearby).
    mag_reference_known : bool
        The filter has accepted a reference field (False during its first seconds).
    mag_norm_deviation : float
        Current field norm over the reference norm, minus 1 (0.1: 10 % stronger); NaN without
        a reference.
    mag_dip_deviation_rad : float
        Current dip angle minus the reference dip, rad; NaN without a reference.
    mag_rejection_s : float
        How long the heading correction has been rejected, s (it counts back down, twice as
        fast, once the field is good again); past ``Params.mag_max_rejection_time`` the
        disturbed field is used with a reduced gain.
    bias_rad_s : (N, 3) float
        Gyro bias estimate, rad/s, sensor frame.
    bias_sigma_rad_s : float
        Its uncertainty (:attr:`State.bias_sigma`), rad/s: it grows without rest and without
        a trusted magnetometer, and so does the heading's drift.
    """

    rest_detected: np.ndarray
    mag_disturbed: np.ndarray
    mag_reference_known: np.ndarray
    mag_norm_deviation: np.ndarray
    mag_dip_deviation_rad: np.ndarray
    mag_rejection_s: np.ndarray
    bias_rad_s: np.ndarray
    bias_sigma_rad_s: np.ndarray


@njit(cache=True, error_model="numpy", inline="always")
def reset_row(s: np.ndarray) -> None:
    """A node's row ``s (STATE_SIZE,)`` to its start: zeros, identity quaternions."""
    s[:] = 0.0
    s[S_QGYR] = 1.0
    s[S_QACC] = 1.0


@njit(cache=True, error_model="numpy", inline="always")
def q_6d(s):
    """``q_6D_sensor = q_acc * q_gyr`` (wxyz tuple) of the row ``s``: the attitude before the
    heading offset."""
    return qmul(
        s[S_QACC],
        s[S_QACC + 1],
        s[S_QACC + 2],
        s[S_QACC + 3],
        s[S_QGYR],
        s[S_QGYR + 1],
        s[S_QGYR + 2],
        s[S_QGYR + 3],
    )


@njit(cache=True, error_model="numpy", inline="always")
def output(s, q6, out):
    """``q_world_sensor = Rz(delta) * q_6D_sensor`` of the row ``s`` into ``out[0:4]`` (w >= 0);
    ``q6`` is :func:`q_6d` of the row."""
    hd = 0.5 * s[S_DELTA]
    r = qmul(math.cos(hd), 0.0, 0.0, math.sin(hd), q6[0], q6[1], q6[2], q6[3])
    sign = 1.0 if r[0] >= 0.0 else -1.0
    for i in range(4):
        out[i] = sign * r[i]


@njit(cache=True, error_model="numpy", inline="always")
def lp3(s, x0, x1, x2, st, out, n_idx, t_idx, ci, tau, dt):
    """Low-pass three values ``x0, x1, x2`` into ``s[out:out+3]`` with VQF-style start-up.

    During the first ``tau`` seconds (``s[t_idx]``, elapsed; ``s[n_idx]`` samples) the output
    is the running mean of the input, then the Butterworth filter (memory ``s[st:st+6]``,
    coefficients ``s[ci:ci+5]``) takes over from that mean, so the filter neither lags nor
    rings at start. The inputs are scalars, so they stay in registers.
    """
    if s[t_idx] < tau:
        n = s[n_idx] + 1.0
        s[out] += (x0 - s[out]) / n
        s[out + 1] += (x1 - s[out + 1]) / n
        s[out + 2] += (x2 - s[out + 2]) / n
        s[n_idx] = n
        s[t_idx] += dt
        if s[t_idx] >= tau:
            for i in range(3):
                butter2_init_state(s[out + i], s, st + 2 * i, s, ci)
        return
    s[out] = butter2_step(x0, s, st, s, ci)
    s[out + 1] = butter2_step(x1, s, st + 2, s, ci)
    s[out + 2] = butter2_step(x2, s, st + 4, s, ci)


@njit(cache=True, error_model="numpy", inline="always")
def retime_lp(s, st, out, n_dim, t_idx, tau, c_old, ci, ratio):
    """Keep a running Butterworth low-pass (past its start-up) right across a change of dt;
    ``c_old`` = (b0, a1, a2) before, the new coefficients at ``s[ci:ci+5]``."""
    if s[t_idx] < tau:
        return
    for i in range(n_dim):
        butter2_retime(s, st + 2 * i, s[out + i], c_old[0], c_old[1], c_old[2], s, ratio, ci)
