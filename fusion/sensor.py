"""Physical constants and the sensor's specifications: gravity, MPU9250 full-scale ranges, LSBs.

One place for the numbers the filters, the simulator and the wire protocol all need, so none of
them imports another just for a constant.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "GRAVITY",
    "GYRO_RANGES_DPS",
    "ACCEL_RANGES_G",
    "MAG_UT_PER_LSB",
    "gyro_lsb_rad_s",
    "accel_lsb_m_s2",
]

GRAVITY = 9.80665  # m/s^2, standard gravity
#: MPU9250 gyro full-scale settings (deg/s) and accel settings (g); 16-bit signed counts
GYRO_RANGES_DPS = (250, 500, 1000, 2000)
ACCEL_RANGES_G = (2, 4, 8, 16)
#: AK8963 (the MPU9250's magnetometer) in 16-bit mode
MAG_UT_PER_LSB = 0.15


def gyro_lsb_rad_s(full_scale_dps: float) -> float:
    """One gyro count in rad/s for a full-scale range in deg/s (32768 counts per full scale)."""
    return np.deg2rad(full_scale_dps) / 32768.0


def accel_lsb_m_s2(full_scale_g: float) -> float:
    """One accelerometer count in m/s^2 for a full-scale range in g."""
    return full_scale_g * GRAVITY / 32768.0
