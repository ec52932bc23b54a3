"""Zero-velocity (foot stance) detection, one flag per sample.

SHOE, the stance hypothesis optimal detector (Skog, Handel, Nilsson, Rantakokko, "Zero-velocity
detection - an algorithm evaluation", IEEE TBME 57(11), 2010), is the generalised likelihood
ratio test (GLRT) for "the sensor is still" over a window of ``W`` samples::

    T_k = 1/W sum_i ( |y_a,i - g * mean(y_a)/|mean(y_a)||^2 / sigma_a^2 + |y_g,i|^2 / sigma_g^2 )

stance when ``T_k < gamma``. Here the window is *trailing* (samples ``k-W+1 .. k``), so the
detector is causal and the streaming :class:`ZeroVelocityDetector` and :func:`detect` agree
sample by sample; the first samples see a window padded with the first sample.

The ``imucap`` detector adds three causal rules that measure better on gait at several
speeds (see ``docs/displacement.md``):

- an adaptive threshold, a multiple of the statistic's recent minimum (the floor of the last
  stance rises with speed), used only while the recent statistic looks like gait;
- a gate on the *current* angular rate, ``|y_g,k| < max_gyr``: ends stance as soon as the foot
  starts to roll, without the trailing window's delay;
- an onset delay: stance starts only after ``min_stance`` consecutive candidate samples, which
  removes the short false stances at the top of the swing.

With ``stride`` set (the ``GAIT`` detector), the constants that depend on the gait follow it:
the stride period is estimated online from the angular rate
(:mod:`fusion.displacement.stride_period`, causal) and

- the adaptive threshold's window is ``adapt_periods`` stride periods (not a fixed count);
- the onset delay is ``onset_periods`` stride periods (at least ``min_stance``): slow gait has
  long stances and longer quasi-still moments in the swing, so it needs a longer delay;
- one stance per stride: after a stance ends, candidates resume it at once (no delay) until the
  angular rate has exceeded ``swing_gyr`` (a swing); only then does a new stance need the delay;
- hysteresis: inside a stance the threshold is ``hysteresis`` times higher;
- an exit relative to the stance's own floor: inside a stance the threshold is also at least
  ``exit_ratio`` times the lowest statistic of that stance so far, so a stance that is never
  quiet (its floor close to the entry threshold) is held up to a level set by its own floor,
  and a quiet one ends near the entry threshold.

Shapes: streaming ``(N, 3)``; batch ``(T, N, 3)`` (or ``(T, 3)``) with time steps ignored (the
windows are counted in samples; the defaults are for 200 Hz and work at 100 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fusion.displacement.gait_stance_fast import gait_stance
from fusion.displacement.stride_period import StridePeriodParams, StridePeriodTracker, stride_periods
from fusion.sensor import GRAVITY

__all__ = [
    "DetectorParams",
    "SHOE",
    "IMUCAP",
    "GAIT",
    "GAIT_HYSTERESIS",
    "IMUCAP_FIXED",
    "ZeroVelocityDetector",
    "shoe_statistic",
    "threshold",
    "detect",
]


@dataclass(frozen=True)
class DetectorParams:
    """Zero-velocity detector settings.

    Attributes
    ----------
    window : int
        SHOE window length, samples (5 at 200 Hz, as Skog et al.).
    sigma_acc : float
        Accelerometer noise standard deviation in the GLRT, m/s^2.
    sigma_gyr : float
        Gyro noise standard deviation in the GLRT, rad/s.
    threshold : float
        GLRT threshold ``gamma`` (unitless; with the sigmas above); the lower bound of the
        adaptive threshold.
    adapt_ratio : float
        Adaptive threshold: ``gamma_k = clip(adapt_ratio * min(T over the last adapt_window
        samples), threshold, threshold_max)``; 0 keeps the fixed ``threshold``. The recent
        minimum is the noise floor of the last stance, which rises with walking speed.
    adapt_window : int
        Samples of the running minimum (about one stride).
    threshold_max : float
        Upper bound of the adaptive threshold.
    adapt_contrast : float
        The adaptive threshold is used only when the window looks like gait: its largest
        statistic is at least ``adapt_contrast`` times its smallest. Otherwise (continuous
        vibration, or rest) the fixed ``threshold`` applies.
    max_gyr : float
        Gate on the current sample's angular rate norm, rad/s; ``inf`` disables it.
    min_stance : int
        Samples of consecutive candidates before a stance starts; 1 disables the delay.
    gravity : float
        Local gravity, m/s^2.
    stride : StridePeriodParams or None
        The online stride period estimate; ``None`` (default) keeps every window fixed and the
        four settings below unused.
    adapt_periods : float
        With ``stride``: the adaptive threshold's window in stride periods (capped at
        ``adapt_window`` samples, its buffer).
    onset_periods : float
        With ``stride``: the onset delay in stride periods, at least ``min_stance`` samples.
    swing_gyr : float
        With ``stride``: the angular rate, rad/s, that marks a swing. Until the rate exceeds it
        after a stance, candidates resume that stance at once; 0 makes every stance new.
    hysteresis : float
        With ``stride``: inside a stance the threshold is multiplied by this (>= 1).
    exit_ratio : float
        With ``stride``: inside a stance the threshold is at least ``exit_ratio`` times the
        lowest statistic of the stance so far (its floor; unitless ratio, >= 0; 0 disables).
        The stance ends when its statistic has risen that far above its own floor (or above
        the entry threshold times ``hysteresis``, or the rate gate opens).
    """

    window: int = 5
    sigma_acc: float = 0.01
    sigma_gyr: float = np.deg2rad(0.1)
    threshold: float = 1.0e5
    adapt_ratio: float = 0.0
    adapt_window: int = 240
    threshold_max: float = 3.0e6
    adapt_contrast: float = 30.0
    max_gyr: float = np.inf
    min_stance: int = 1
    gravity: float = GRAVITY
    stride: StridePeriodParams | None = None
    adapt_periods: float = 1.0
    onset_periods: float = 0.0
    swing_gyr: float = 0.0
    hysteresis: float = 1.0
    exit_ratio: float = 0.0

    def __post_init__(self):
        if int(self.window) != self.window or self.window < 1:
            raise ValueError(f"window must be a positive whole number of samples, got {self.window!r}")
        if int(self.min_stance) != self.min_stance or self.min_stance < 1:
            raise ValueError(
                f"min_stance must be a positive whole number of samples, got {self.min_stance!r}"
            )
        if int(self.adapt_window) != self.adapt_window or self.adapt_window < 1:
            raise ValueError(
                f"adapt_window must be a positive whole number of samples, got {self.adapt_window!r}"
            )
        if (
            not self.adapt_ratio >= 0
            or not self.threshold_max >= self.threshold
            or not self.adapt_contrast >= 1
        ):
            raise ValueError("adapt_ratio must be >= 0, threshold_max >= threshold and adapt_contrast >= 1")
        if not (self.sigma_acc > 0 and self.sigma_gyr > 0 and self.threshold > 0 and self.max_gyr > 0):
            raise ValueError("sigma_acc, sigma_gyr, threshold and max_gyr must be positive")
        if not (self.adapt_periods > 0 and self.onset_periods >= 0 and self.swing_gyr >= 0):
            raise ValueError("adapt_periods must be positive, onset_periods and swing_gyr >= 0")
        if not self.hysteresis >= 1:
            raise ValueError(f"hysteresis must be >= 1, got {self.hysteresis!r}")
        if not self.exit_ratio >= 0:
            raise ValueError(f"exit_ratio must be >= 0, got {self.exit_ratio!r}")


#: the plain SHOE detector of Skog et al. 2010 (the ``paper`` method's detector)
SHOE = DetectorParams(threshold=3.0e5)
#: SHOE with an adaptive threshold over a fixed window, a current-rate gate and an onset delay
IMUCAP_FIXED = DetectorParams(threshold=1.0e5, adapt_ratio=4.0, max_gyr=1.0, min_stance=3)
#: ``IMUCAP_FIXED`` with the window following the stride period estimated online, one stance per
#: stride, a lower threshold floor, and a stance that ends when its statistic has risen above its
#: own floor by the detector's contrast of still against moving (``exit_ratio`` =
#: ``adapt_contrast``; no hysteresis on the entry threshold)
GAIT = DetectorParams(
    threshold=3.0e4,
    adapt_ratio=4.0,
    adapt_window=720,
    adapt_contrast=30.0,
    max_gyr=1.0,
    min_stance=3,
    stride=StridePeriodParams(),
    adapt_periods=1.0,
    onset_periods=0.0,
    swing_gyr=2.0,
    hysteresis=1.0,
    exit_ratio=30.0,
)
#: ``GAIT`` as it was until 2026-12-24: a stance left only above 3 x its entry threshold
#: (hysteresis 3, chosen looking at all 14 footshoe trials), no exit relative to its own floor
GAIT_HYSTERESIS = replace(GAIT, hysteresis=3.0, exit_ratio=0.0)
#: the ``imucap`` method's detector
IMUCAP = GAIT


def _statistic_from_windows(acc_w: np.ndarray, gyr_w: np.ndarray, p: DetectorParams) -> np.ndarray:
    """GLRT statistic from windows ``(..., W, 3)``; returns ``(...)``."""
    mean = acc_w.mean(axis=-2, keepdims=True)
    u = mean / np.maximum(np.linalg.norm(mean, axis=-1, keepdims=True), 1e-12)
    ra = acc_w - p.gravity * u
    term = np.sum(ra * ra, axis=-1) / p.sigma_acc**2 + np.sum(gyr_w * gyr_w, axis=-1) / p.sigma_gyr**2
    return term.mean(axis=-1)


def _as_batch(gyr, acc):
    gyr = np.asarray(gyr, dtype=float)
    acc = np.asarray(acc, dtype=float)
    if gyr.shape != acc.shape or gyr.ndim not in (2, 3) or gyr.shape[-1] != 3:
        raise ValueError(f"gyr and acc must share a (T, 3) or (T, N, 3) shape, got {gyr.shape}, {acc.shape}")
    if gyr.shape[0] < 1:
        raise ValueError("need at least one sample")
    return gyr, acc


def shoe_statistic(gyr, acc, params: DetectorParams = SHOE) -> np.ndarray:
    """SHOE GLRT statistic over a trailing window: ``(T,)`` or ``(T, N)``.

    ``gyr`` rad/s and ``acc`` m/s^2, sensor frame, ``(T, 3)`` or ``(T, N, 3)``.
    """
    gyr, acc = _as_batch(gyr, acc)
    W = int(params.window)
    pad = [(W - 1, 0)] + [(0, 0)] * (gyr.ndim - 1)
    gp = np.pad(gyr, pad, mode="edge")
    ap = np.pad(acc, pad, mode="edge")
    # windows (T, ..., 3, W) -> (T, ..., W, 3)
    gw = np.swapaxes(np.lib.stride_tricks.sliding_window_view(gp, W, axis=0), -1, -2)
    aw = np.swapaxes(np.lib.stride_tricks.sliding_window_view(ap, W, axis=0), -1, -2)
    return _statistic_from_windows(aw, gw, params)


def threshold(statistic, params: DetectorParams) -> np.ndarray:
    """Per-sample threshold ``(T,)`` or ``(T, N)`` from the statistic (fixed or adaptive, causal)."""
    stat = np.asarray(statistic, dtype=float)
    if params.adapt_ratio <= 0:
        return np.full(stat.shape, float(params.threshold))
    M = int(params.adapt_window)
    pad = [(M - 1, 0)] + [(0, 0)] * (stat.ndim - 1)
    sp = np.pad(stat, pad, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(sp, M, axis=0)
    return _adaptive(win.min(axis=-1), win.max(axis=-1), params)


def _adaptive(low, high, p: DetectorParams):
    gamma = np.clip(p.adapt_ratio * low, p.threshold, p.threshold_max)
    return np.where(high >= p.adapt_contrast * low, gamma, p.threshold)


def detect(gyr, acc, params: DetectorParams = IMUCAP, *, fast: bool = True) -> np.ndarray:
    """Stance flags ``(T,)`` or ``(T, N)`` bool for a batch (same result as the streaming detector).

    ``fast``: the stride-adaptive rules (``params.stride`` set) run compiled
    (:mod:`fusion.displacement.gait_stance_fast`); ``False`` runs the reference state machine
    sample by sample (same flags, slower). The other detectors are vectorised either way.
    """
    gyr, acc = _as_batch(gyr, acc)
    stat = shoe_statistic(gyr, acc, params)
    if params.stride is not None:
        rate = np.linalg.norm(gyr, axis=-1)
        period = stride_periods(rate, params.stride).reshape(stat.shape)
        if fast:
            s2, r2, p2 = (a.reshape(len(stat), -1) for a in (stat, rate, period))
            cols = [gait_stance(s2[:, n], r2[:, n], p2[:, n], params) for n in range(s2.shape[1])]
            return np.stack(cols, axis=1).reshape(stat.shape)
        machine = _GaitStance(stat.reshape(len(stat), -1).shape[1], params)
        out = np.empty(stat.shape, dtype=bool)
        for k in range(len(stat)):
            out[k] = machine.update(stat[k], rate[k], period[k]).reshape(out[k].shape)
        return out
    cand = (stat < threshold(stat, params)) & (np.linalg.norm(gyr, axis=-1) < params.max_gyr)
    if params.min_stance <= 1:
        return cand
    run = np.zeros(cand.shape[1:], dtype=int)
    out = np.empty_like(cand)
    for k in range(len(cand)):
        run = np.where(cand[k], run + 1, 0)
        out[k] = run >= params.min_stance
    return out


class _GaitStance:
    """The stride-adaptive stance rules for N nodes, one sample at a time (state: plain arrays)."""

    def __init__(self, n_nodes: int, p: DetectorParams):
        self.p = p
        #: the last adapt_window statistics, oldest first, (N, M); filled with the first one
        self.history = np.zeros((n_nodes, int(p.adapt_window)))
        self.started = False
        self.run = np.zeros(n_nodes, dtype=int)
        self.in_stance = np.zeros(n_nodes, dtype=bool)
        #: a swing (rate above swing_gyr) since the last stance, or no stance yet
        self.swung = np.ones(n_nodes, dtype=bool)
        #: the lowest statistic of the current stance so far, (N,); 0 outside a stance
        self.stance_min = np.zeros(n_nodes)

    def update(self, stat, rate, period) -> np.ndarray:
        """``stat``, ``rate`` (rad/s) and ``period`` (samples) ``(N,)`` -> stance ``(N,)`` bool."""
        p = self.p
        stat = np.asarray(stat, dtype=float).reshape(self.run.shape)
        rate = np.asarray(rate, dtype=float).reshape(self.run.shape)
        period = np.asarray(period, dtype=float).reshape(self.run.shape)
        if p.adapt_ratio > 0:
            if not self.started:
                self.history[:] = stat[:, None]
                self.started = True
            else:
                self.history = np.concatenate([self.history[:, 1:], stat[:, None]], axis=1)
            M = self.history.shape[1]
            span = np.clip(np.round(p.adapt_periods * period), 1, M)
            recent = np.arange(M)[None, :] >= M - span[:, None]
            low = np.where(recent, self.history, np.inf).min(axis=1)
            high = np.where(recent, self.history, -np.inf).max(axis=1)
            gamma = _adaptive(low, high, p)
        else:
            gamma = np.full(stat.shape, float(p.threshold))
        held = np.maximum(p.hysteresis * gamma, p.exit_ratio * self.stance_min)
        gamma = np.where(self.in_stance, held, gamma)
        cand = (stat < gamma) & (rate < p.max_gyr)
        self.swung |= rate > p.swing_gyr
        self.run = np.where(cand, self.run + 1, 0)
        need = np.maximum(p.min_stance, np.round(p.onset_periods * period))
        was = self.in_stance
        self.in_stance = cand & ((self.run >= need) | ~self.swung)
        self.swung &= ~self.in_stance
        floor = np.where(was, np.minimum(self.stance_min, stat), stat)
        self.stance_min = np.where(self.in_stance, floor, 0.0)
        return self.in_stance.copy()


class ZeroVelocityDetector:
    """Streaming detector for N nodes; its state is two plain arrays.

    >>> det = ZeroVelocityDetector(n_nodes=2)
    >>> stance = det.update(gyr, acc)   # (2, 3) inputs -> (2,) bool
    """

    def __init__(self, n_nodes: int, params: DetectorParams = IMUCAP):
        if n_nodes < 1:
            raise ValueError(f"n_nodes must be at least 1, got {n_nodes}")
        self.params = params
        self.n_nodes = n_nodes
        W = int(params.window)
        #: the last W samples, oldest first: (N, W, 6) = acc xyz, gyr xyz; empty until the first sample
        self.buffer = np.zeros((n_nodes, W, 6))
        self.started = False
        #: consecutive candidate samples so far, (N,)
        self.run = np.zeros(n_nodes, dtype=int)
        #: the last statistic, (N,), a diagnostic
        self.statistic = np.zeros(n_nodes)
        #: the last adapt_window statistics, oldest first, (N, M)
        self.history = np.zeros((n_nodes, int(params.adapt_window)))
        #: with ``params.stride``: the stride period tracker and the stance rules
        self.stride = None if params.stride is None else StridePeriodTracker(n_nodes, params.stride)
        self.gait = None if params.stride is None else _GaitStance(n_nodes, params)

    def update(self, gyr, acc) -> np.ndarray:
        """One sample: ``gyr`` rad/s, ``acc`` m/s^2, ``(N, 3)``. Returns stance ``(N,)`` bool."""
        gyr = np.asarray(gyr, dtype=float).reshape(self.n_nodes, 3)
        acc = np.asarray(acc, dtype=float).reshape(self.n_nodes, 3)
        sample = np.concatenate([acc, gyr], axis=-1)
        first = not self.started
        if first:
            self.buffer[:] = sample[:, None, :]
            self.started = True
        else:
            self.buffer = np.concatenate([self.buffer[:, 1:], sample[:, None, :]], axis=1)
        p = self.params
        self.statistic = _statistic_from_windows(self.buffer[..., :3], self.buffer[..., 3:], p)
        if self.gait is not None:
            rate = np.linalg.norm(gyr, axis=-1)
            return self.gait.update(self.statistic, rate, self.stride.update(rate))
        if p.adapt_ratio > 0:
            if first:
                self.history[:] = self.statistic[:, None]
            else:
                self.history = np.concatenate([self.history[:, 1:], self.statistic[:, None]], axis=1)
            gamma = _adaptive(self.history.min(axis=1), self.history.max(axis=1), p)
        else:
            gamma = p.threshold
        cand = (self.statistic < gamma) & (np.linalg.norm(gyr, axis=-1) < p.max_gyr)
        self.run = np.where(cand, self.run + 1, 0)
        return self.run >= p.min_stance
