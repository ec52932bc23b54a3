"""x-io x-IMU3 units to SI: one table for the CSV importer and the live source.

The x-IMU3 (its Data Logger files and its data messages alike) gives the gyroscope in deg/s,
the accelerometer in g, the magnetometer in a.u., the temperature in degC and the battery in
V and %. imucap works in SI (``docs/conventions.md``):

- deg/s -> rad/s: x pi/180;
- g -> m/s^2: x 9.80665 (:data:`fusion.sensor.GRAVITY`), specific force as imucap's nodes
  measure it (a device at rest reads +1 g on its upward axis, as an MPU9250 does);
- magnetometer a.u. -> uT: x :data:`UT_PER_AU` (see there);
- degC and V as they are.

The axes are the device's own (its sensor frame); they are not remapped.
"""

from __future__ import annotations

import math

import numpy as np

from fusion.sensor import GRAVITY

__all__ = ["UT_PER_AU", "GYRO", "ACCEL", "MAG", "UNITS_NOTE", "inertial_to_si", "magnetometer_to_si"]

#: uT per magnetometer a.u.: the x-IMU3's magnetometer is calibrated so that the Earth's field
#: reads about 1 a.u.; 50 uT is the mid-latitude Earth field. imucap's filter uses the field's
#: direction and its relative changes, so this scale only sets the uT shown in exports.
UT_PER_AU = 50.0

#: per quantity, {unit as the x-IMU3 writes it: factor to SI}
GYRO = {"deg/s": math.pi / 180.0, "rad/s": 1.0}
ACCEL = {"g": GRAVITY, "m/s^2": 1.0, "m/s2": 1.0}
MAG = {"a.u.": UT_PER_AU, "uT": 1.0}

#: the conversions, as a session or a status report states them
UNITS_NOTE = {
    "gyr": "deg/s -> rad/s",
    "acc": f"g -> m/s^2 (x {GRAVITY:g})",
    "mag": f"a.u. -> uT (x {UT_PER_AU:g}: 1 a.u. taken as the Earth's field)",
}


def inertial_to_si(gyr_dps, acc_g) -> tuple[np.ndarray, np.ndarray]:
    """``(gyr rad/s, acc m/s^2)`` of x-IMU3 rates in deg/s and accelerations in g (``(..., 3)``)."""
    return np.asarray(gyr_dps, float) * GYRO["deg/s"], np.asarray(acc_g, float) * ACCEL["g"]


def magnetometer_to_si(mag_au) -> np.ndarray:
    """uT of x-IMU3 magnetometer readings in a.u. (``(..., 3)``)."""
    return np.asarray(mag_au, float) * MAG["a.u."]
