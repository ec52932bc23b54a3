"""Gyro bias from a still period (calibration step 1).

While a node is still its gyro reads its bias plus white noise, so the bias is the mean.
The step refuses if any node moved: a moving node's mean is not its bias. "Moved" is
judged on short-window means (so white noise does not trigger it): the gyro must stay
within ``gyr_spread_max`` of its mean and the accelerometer's direction within
``acc_tilt_max`` of its mean direction, and its norm near g.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.calibration.result import CalibrationRefused
from fusion.sensor import GRAVITY

__all__ = ["GyroBiasParams", "GyroBiasResult", "estimate_gyro_bias"]


@dataclass(frozen=True)
class GyroBiasParams:
    """Thresholds of the still step.

    min_duration_s : s, shortest accepted still period (default 2 s)
    window_s : s, averaging window of the motion tests (default 0.2 s)
    gyr_spread_max : rad/s, largest deviation of the windowed gyro from its mean
        (default 0.087 rad/s = 5 deg/s: an actor standing still sways and trembles, with
        zero mean rate, which does not bias the estimate; a node that is picked up or
        turned exceeds it)
    acc_tilt_max : rad, largest change of the accelerometer direction (default 2 deg)
    acc_norm_tol : m/s^2, allowed deviation of the mean accelerometer norm from g
        (default 1.0; larger means the node was accelerated or is broken)
    bias_max : rad/s, larger estimates are refused as implausible (default 0.35 = 20 deg/s)
    """

    min_duration_s: float = 2.0
    window_s: float = 0.2
    gyr_spread_max: float = np.deg2rad(5.0)
    acc_tilt_max: float = np.deg2rad(2.0)
    acc_norm_tol: float = 1.0
    bias_max: float = np.deg2rad(20.0)


@dataclass(frozen=True)
class GyroBiasResult:
    """``bias (N, 3)`` rad/s; quality per node: ``noise (N,)`` rad/s (std of the gyro
    about its mean, per axis RMS), ``spread (N,)`` rad/s and ``tilt (N,)`` rad (the
    motion tests' largest values)."""

    bias: np.ndarray
    noise: np.ndarray
    spread: np.ndarray
    tilt: np.ndarray

    def quality(self) -> dict:
        return {
            "noise_deg_s": np.rad2deg(self.noise).tolist(),
            "spread_deg_s": np.rad2deg(self.spread).tolist(),
            "tilt_deg": np.rad2deg(self.tilt).tolist(),
        }


def _windowed_means(x: np.ndarray, n: int) -> np.ndarray:
    """Means over consecutive windows of ``n`` samples along axis 0."""
    W = x.shape[0] // n
    return x[: W * n].reshape((W, n) + x.shape[1:]).mean(axis=1)


def estimate_gyro_bias(
    gyr,
    acc=None,
    *,
    rate_hz: float,
    node_names=None,
    params: GyroBiasParams = GyroBiasParams(),
) -> GyroBiasResult:
    """Gyro bias of every node from a still period.

    Parameters
    ----------
    gyr : (T, N, 3) or (T, 3) array
        Angular rate, rad/s, sensor frame.
    acc : same shape, optional
        Specific force, m/s^2; enables the tilt and norm tests (recommended).
    node_names : sequence of str, optional
        For the messages.

    Raises
    ------
    CalibrationRefused
        Too short, or a node moved, with the node's name and what to do.
    """
    g = np.asarray(gyr, dtype=float)
    single = g.ndim == 2
    if single:
        g = g[:, None, :]
    if g.ndim != 3 or g.shape[-1] != 3:
        raise ValueError(f"gyr must have shape (T, 3) or (T, N, 3), got {np.shape(gyr)}")
    T, N, _ = g.shape
    a = None
    if acc is not None:
        a = np.asarray(acc, dtype=float)
        if single:
            a = a[:, None, :]
        if a.shape != g.shape:
            raise ValueError(f"acc must have the shape of gyr {np.shape(gyr)}, got {np.shape(acc)}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    names = list(node_names) if node_names is not None else [f"node {i}" for i in range(N)]
    if len(names) != N:
        raise ValueError(f"{len(names)} node names for {N} nodes")
    if not (np.all(np.isfinite(g)) and (a is None or np.all(np.isfinite(a)))):
        raise ValueError("gyr and acc must be finite")
    dur = T / rate_hz
    if dur < params.min_duration_s:
        raise CalibrationRefused(
            f"the still period lasted {dur:.1f} s; keep every node still for at least "
            f"{params.min_duration_s:.0f} s and record again",
            step="gyro_bias",
        )
    bias = g.mean(axis=0)
    noise = np.sqrt(np.mean((g - bias) ** 2, axis=(0, 2)))
    n = max(1, int(round(params.window_s * rate_hz)))
    gw = _windowed_means(g, n)
    spread = np.max(np.linalg.norm(gw - bias, axis=-1), axis=0)
    tilt = np.zeros(N)
    if a is not None:
        aw = _windowed_means(a, n)
        am = a.mean(axis=0)
        u = aw / np.linalg.norm(aw, axis=-1, keepdims=True)
        um = am / np.linalg.norm(am, axis=-1, keepdims=True)
        tilt = np.max(np.arccos(np.clip(np.sum(u * um, axis=-1), -1, 1)), axis=0)
        norm = np.linalg.norm(am, axis=-1)
        bad = np.flatnonzero(np.abs(norm - GRAVITY) > params.acc_norm_tol)
        if bad.size:
            i = int(bad[0])
            raise CalibrationRefused(
                f"{names[i]} reads {norm[i]:.1f} m/s^2 instead of about {GRAVITY:.1f}: it was "
                "moving or its accelerometer is faulty; hold it still and repeat, or check "
                "the node",
                step="gyro_bias",
                node=names[i],
            )
    for i in range(N):
        if spread[i] > params.gyr_spread_max or tilt[i] > params.acc_tilt_max:
            raise CalibrationRefused(
                f"{names[i]} moved during the still step (rotation up to "
                f"{np.rad2deg(spread[i]):.1f} deg/s, tilt up to {np.rad2deg(tilt[i]):.1f} deg; "
                f"limits {np.rad2deg(params.gyr_spread_max):.1f} deg/s and "
                f"{np.rad2deg(params.acc_tilt_max):.1f} deg): keep every node still (lay the "
                f"nodes down, or stand without moving) for {params.min_duration_s:.0f} s and "
                "repeat",
                step="gyro_bias",
                node=names[i],
            )
        b = np.linalg.norm(bias[i])
        if b > params.bias_max:
            raise CalibrationRefused(
                f"{names[i]} shows a gyro bias of {np.rad2deg(b):.1f} deg/s, more than "
                f"{np.rad2deg(params.bias_max):.0f} deg/s: it was turning slowly or is faulty; "
                "hold it still and repeat, or check the node",
                step="gyro_bias",
                node=names[i],
            )
    if single:
        return GyroBiasResult(bias[0], noise[:1], spread[:1], tilt[:1])
    return GyroBiasResult(bias, noise, spread, tilt)
