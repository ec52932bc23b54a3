"""Orientation error measures of the BROAD benchmark (Laidig et al., Data 2021).

The error quaternion is taken in the world frame, ``q_err = q_est * conj(q_ref)``:

- total error: ``2 acos(|w|)``;
- heading error (about world z): ``2 atan(|z / w|)``;
- inclination error: ``2 acos(sqrt(w^2 + z^2))``.

RMSE over the samples a mask selects (BROAD's ``movement``), ignoring rows where the
reference is NaN (optical markers lost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as quat

__all__ = ["OrientationErrors", "orientation_errors", "error_angles_deg", "rmse"]


def error_angles_deg(q_est, q_ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample total, heading and inclination errors in degrees, ``(T,)`` each (NaN kept)."""
    q_est = np.asarray(q_est, dtype=float)
    q_ref = np.asarray(q_ref, dtype=float)
    if q_est.shape != q_ref.shape or q_est.shape[-1] != 4:
        raise ValueError(f"q_est {q_est.shape} and q_ref {q_ref.shape} must share a (..., 4) shape")
    e = quat.mul(q_est, quat.conj(q_ref))
    w = np.abs(e[..., 0])
    z = e[..., 3]
    z = np.where(e[..., 0] < 0, -z, z)
    total = 2.0 * np.arccos(np.clip(w, -1.0, 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        heading = 2.0 * np.arctan(np.abs(z / w))
    heading = np.where(w == 0, np.pi, heading)
    incl = 2.0 * np.arccos(np.clip(np.sqrt(w**2 + z**2), -1.0, 1.0))
    return np.rad2deg(total), np.rad2deg(heading), np.rad2deg(incl)


def rmse(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise ValueError("no valid samples to compute an RMSE over")
    return float(np.sqrt(np.mean(x**2)))


@dataclass(frozen=True)
class OrientationErrors:
    """RMS errors in degrees."""

    total: float
    heading: float
    inclination: float


def orientation_errors(q_est, q_ref, mask=None) -> OrientationErrors:
    """BROAD's RMSE measures (degrees) over ``mask`` (default: all), ignoring NaN references."""
    tot, hd, inc = error_angles_deg(q_est, q_ref)
    valid = np.all(np.isfinite(np.asarray(q_ref, dtype=float)), axis=-1)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool).reshape(valid.shape)
        valid &= mask
    return OrientationErrors(rmse(tot[valid]), rmse(hd[valid]), rmse(inc[valid]))
