"""Tuning of the imucap orientation filter (:mod:`fusion.orientation.imucap_filter`) and the
index of each parameter in the array the compiled kernel reads."""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields

import numpy as np

__all__ = ["Params", "DEG"]

#: one degree in rad (rates and angles in ``Params`` are in degrees)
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
