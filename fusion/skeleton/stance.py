"""Stance flags of the feet nodes: the zero-velocity test and the calmer foot between stances.

:func:`detect_stance` is a minimal zero-velocity detector (a foot node at rest on the floor: low
angular rate, specific force near g); :func:`detect_support` adds, where neither foot passes it,
the calmer foot (:func:`calmness`: a foot turning on its ball carries the body at an angular rate
well above the test's limit), except while the pelvis node is in free fall. What
:func:`fusion.skeleton.root_motion.root_from_feet` pins (re-exported there); the flags of feet that
the pelvis node's vertical motion puts in the air are dropped there (:mod:`fusion.skeleton.flight`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.sensor import GRAVITY

__all__ = ["StanceParams", "detect_stance", "calmness", "detect_support"]


@dataclass(frozen=True)
class StanceParams:
    """Thresholds of :func:`detect_stance` (a foot node at rest on the floor).

    gyr_max : rad/s, foot angular rate below which the foot may stand (default 1.0 rad/s)
    acc_dev_max : m/s^2, allowed deviation of the specific force norm from g (default 2.0)
    window_s : s, moving-average window of both tests (default 0.05 s)
    min_duration_s : s, shorter stance phases are dropped (default 0.05 s)
    gap_rule : what :func:`detect_support` does where neither foot passes the test:
        "calmer" (default) flags the calmer foot, "none" leaves both unflagged (the root then
        coasts, ``RootParams.no_stance``)
    calm_window_s : s, past window of the calmness score (default 0.1 s; causal, as live)
    calm_acc_scale : m/s^2, a specific-force deviation from g of this much weighs as much as
        1 rad/s of angular rate in the calmness score (default 0.5)
    flight_acc_max : m/s^2, the body is in flight (running, a jump: no foot carries it, the
        root coasts) while the pelvis node's specific force, averaged over ``window_s``, is
        below this (default 0.4 g; in free fall it is 0, walking keeps it within 0.7-1.3 g)
    """

    gyr_max: float = 1.0
    acc_dev_max: float = 2.0
    window_s: float = 0.05
    min_duration_s: float = 0.05
    gap_rule: str = "calmer"
    calm_window_s: float = 0.1
    calm_acc_scale: float = 0.5
    flight_acc_max: float = 0.4 * GRAVITY

    def __post_init__(self):
        if self.gap_rule not in ("calmer", "none"):
            raise ValueError(f"gap_rule must be 'calmer' or 'none', got {self.gap_rule!r}")
        if not (self.calm_window_s > 0 and self.calm_acc_scale > 0):
            raise ValueError(
                "calm_window_s and calm_acc_scale must be positive, got "
                f"{self.calm_window_s} and {self.calm_acc_scale}"
            )


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = n // 2
    xp = np.pad(x, (pad, n - 1 - pad), mode="edge")
    return np.convolve(xp, k, mode="valid")


def detect_stance(gyr_foot, acc_foot, rate_hz: float, params: StanceParams = StanceParams()) -> np.ndarray:
    """Per-sample stance flags ``(T,)`` of one foot node from its gyro and accelerometer.

    Parameters
    ----------
    gyr_foot : (T, 3) array, rad/s, sensor frame
    acc_foot : (T, 3) array, specific force, m/s^2, sensor frame
    """
    g = np.asarray(gyr_foot, dtype=float)
    a = np.asarray(acc_foot, dtype=float)
    if g.ndim != 2 or g.shape[1] != 3 or a.shape != g.shape:
        raise ValueError(f"gyr_foot and acc_foot must both be (T, 3), got {g.shape}, {a.shape}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    n = max(1, int(round(params.window_s * rate_hz)))
    w = _moving_average(np.linalg.norm(g, axis=1), n)
    f = _moving_average(np.abs(np.linalg.norm(a, axis=1) - GRAVITY), n)
    stance = (w < params.gyr_max) & (f < params.acc_dev_max)
    return _drop_short(stance, int(round(params.min_duration_s * rate_hz)))


def calmness(gyr_foot, acc_foot, rate_hz: float, params: StanceParams = StanceParams()) -> np.ndarray:
    """Per-sample motion score ``(T,)`` of one foot node (lower is calmer): angular rate (rad/s)
    plus the specific force's deviation from g in units of ``calm_acc_scale``, averaged over
    the past ``calm_window_s`` (causal, so the live root computes the same)."""
    g = np.asarray(gyr_foot, dtype=float)
    a = np.asarray(acc_foot, dtype=float)
    x = np.linalg.norm(g, axis=1) + np.abs(np.linalg.norm(a, axis=1) - GRAVITY) / params.calm_acc_scale
    n = max(1, int(round(params.calm_window_s * rate_hz)))
    c = np.concatenate([[0.0], np.cumsum(x)])
    t = np.arange(1, len(x) + 1)
    lo = np.maximum(0, t - n)
    return (c[t] - c[lo]) / (t - lo)


def detect_support(
    gyr_l, acc_l, gyr_r, acc_r, rate_hz: float, params: StanceParams = StanceParams(), acc_pelvis=None
) -> tuple[np.ndarray, np.ndarray]:
    """Stance flags ``(stance_l, stance_r)`` of both feet: :func:`detect_stance` on each, and
    where neither passes, the calmer foot (:func:`calmness`) carries the figure
    (``params.gap_rule="calmer"``), unless the pelvis node's specific force ``acc_pelvis``
    ``(T, 3)`` (optional) says the body is in flight (``params.flight_acc_max``).

    Why: a foot that turns on its ball or rolls over its heel has an angular rate well above
    the zero-velocity test's limit while it carries the body; with no foot flagged the root
    coasts on its last velocity. On the virtual suit with CMU 131_01 (seeds 0-3) the calmer-foot
    rule took the root drift from 0.29-0.34 m to 0.165-0.182 m and the worst foot sliding
    from 5.4-6.0 to 1.5-1.7 cm (``docs/skeleton.md``).
    """
    st_l = detect_stance(gyr_l, acc_l, rate_hz, params)
    st_r = detect_stance(gyr_r, acc_r, rate_hz, params)
    if params.gap_rule == "none":
        return st_l, st_r
    left_calmer = calmness(gyr_l, acc_l, rate_hz, params) <= calmness(gyr_r, acc_r, rate_hz, params)
    gap = ~st_l & ~st_r
    if acc_pelvis is not None:
        a = np.asarray(acc_pelvis, dtype=float)
        if a.shape != st_l.shape + (3,):
            raise ValueError(f"acc_pelvis must have shape ({len(st_l)}, 3), got {a.shape}")
        n = max(1, int(round(params.window_s * rate_hz)))
        gap &= _moving_average(np.linalg.norm(a, axis=1), n) >= params.flight_acc_max
    return st_l | (gap & left_calmer), st_r | (gap & ~left_calmer)


def _drop_short(flags: np.ndarray, min_len: int) -> np.ndarray:
    out = flags.copy()
    if min_len <= 1:
        return out
    d = np.diff(np.concatenate([[0], flags.astype(int), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    for a, b in zip(starts, stops):
        if b - a < min_len:
            out[a:b] = False
    return out
