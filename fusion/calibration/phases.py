"""Find the phases of a calibration recording: still periods and walking.

So that a recording can be calibrated without hand-entered times: the N-pose is a
period in which every node is still, the walk a period in which the feet swing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PhaseParams", "still_mask", "walking_mask", "periods"]


@dataclass(frozen=True)
class PhaseParams:
    """Thresholds.

    still_gyr_max : rad/s, windowed mean gyro norm below which a node is still (0.1)
    walk_gyr_min : rad/s, windowed mean foot gyro norm above which the feet swing (1.0)
    window_s : s, averaging window (0.5 s still, twice that for walking)
    """

    still_gyr_max: float = 0.1
    walk_gyr_min: float = 1.0
    window_s: float = 0.5


def _windowed(x: np.ndarray, n: int) -> np.ndarray:
    k = np.ones(n) / n
    pad = n // 2
    xp = np.pad(x, [(pad, n - 1 - pad)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    return np.apply_along_axis(lambda c: np.convolve(c, k, mode="valid"), 0, xp)


def still_mask(gyr, rate_hz: float, params: PhaseParams = PhaseParams()) -> np.ndarray:
    """``(T,)`` True where every node of ``gyr (T, N, 3)`` (rad/s) is still."""
    g = np.asarray(gyr, dtype=float)
    if g.ndim != 3 or g.shape[-1] != 3:
        raise ValueError(f"gyr must have shape (T, N, 3), got {g.shape}")
    n = max(1, int(round(params.window_s * rate_hz)))
    w = _windowed(np.linalg.norm(g, axis=-1), n)
    return np.all(w < params.still_gyr_max, axis=1)


def walking_mask(gyr_feet, rate_hz: float, params: PhaseParams = PhaseParams()) -> np.ndarray:
    """``(T,)`` True where both feet of ``gyr_feet (T, 2, 3)`` (rad/s) swing on average."""
    g = np.asarray(gyr_feet, dtype=float)
    if g.ndim != 3 or g.shape[-1] != 3:
        raise ValueError(f"gyr_feet must have shape (T, 2, 3), got {g.shape}")
    n = max(1, int(round(2 * params.window_s * rate_hz)))
    w = _windowed(np.linalg.norm(g, axis=-1), n)
    return np.all(w > params.walk_gyr_min, axis=1)


def periods(mask, min_len: int = 1) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the runs of True in ``mask`` at least ``min_len`` long."""
    m = np.asarray(mask, dtype=bool)
    d = np.diff(np.concatenate([[0], m.astype(int), [0]]))
    return [
        (int(a), int(b)) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)) if b - a >= min_len
    ]
