"""Stride period of a foot-mounted sensor, estimated online from its angular rate.

A walking or running foot repeats its motion once per stride (stance, push-off, swing, heel
strike), so the norm of its angular rate ``|y_g|`` is periodic with the stride period. Its
autocorrelation over the last few strides peaks at that lag; the period is the lag of the peak,
searched between the shortest and the longest human stride (about 0.4 s sprinting to 3 s very
slow walking).

The estimate is *causal*: at sample ``k`` it uses only ``|y_g|`` up to ``k``; it is refreshed every
``every`` samples and held in between, and it keeps its last (or initial) value while the signal
does not look periodic (standing, fidgeting, the start of a recording). :func:`stride_periods`
(batch) and :class:`StridePeriodTracker` (streaming) give the same values sample by sample.

Windows and lags are counted in samples (defaults for 200 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StridePeriodParams", "autocorrelation_period", "stride_periods", "StridePeriodTracker"]


@dataclass(frozen=True)
class StridePeriodParams:
    """Settings of the online stride period estimate (samples; defaults for 200 Hz).

    Attributes
    ----------
    initial : int
        The period assumed until the first estimate, samples (240: 1.2 s, normal walking).
    shortest, longest : int
        The lag range searched, samples (80 and 600: 0.4 s and 3 s, the range of human strides).
    history : int
        Samples of ``|y_g|`` in the autocorrelation; at least ``2 * shortest`` are needed for an
        estimate, and ``2 * longest`` (the default 1200, 6 s) holds two of the longest strides.
    every : int
        Samples between two estimates (25: 8 per second at 200 Hz).
    min_correlation : float
        The normalised autocorrelation at the peak must reach this (0.4) for a new estimate; a
        weaker peak is not gait and the previous period is kept.
    harmonic_ratio : float
        Guard against the peaks at multiples of the period: the shortest lag whose peak is at
        least this fraction (0.85) of the highest one is taken.
    min_rate_std : float
        The standard deviation of ``|y_g|`` in the window must reach this, rad/s (0.1: far above
        gyro noise, about 0.005 rad/s, far below a step, several rad/s); a still or barely moving
        sensor gives no estimate.
    """

    initial: int = 240
    shortest: int = 80
    longest: int = 600
    history: int = 1200
    every: int = 25
    min_correlation: float = 0.4
    harmonic_ratio: float = 0.85
    min_rate_std: float = 0.1

    def __post_init__(self):
        for name in ("initial", "shortest", "longest", "history", "every"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive whole number of samples, got {v!r}")
        if not 2 <= self.shortest < self.longest or self.history < 2 * self.shortest:
            raise ValueError(
                "need 2 <= shortest < longest and history >= 2 * shortest, got "
                f"shortest={self.shortest}, longest={self.longest}, history={self.history}"
            )
        if not (0 < self.min_correlation <= 1 and 0 < self.harmonic_ratio <= 1):
            raise ValueError("min_correlation and harmonic_ratio must be in (0, 1]")
        if not self.min_rate_std > 0:
            raise ValueError(f"min_rate_std must be positive, got {self.min_rate_std!r}")


def autocorrelation_period(x, params: StridePeriodParams = StridePeriodParams()) -> float:
    """The stride period (samples) of one window ``x`` ``(n,)`` of ``|y_g|`` (rad/s), or ``nan``.

    ``nan`` when the window is shorter than ``2 * shortest`` samples, varies by less than
    ``min_rate_std`` or shows no periodic peak
    (no interior local maximum of the unbiased, normalised autocorrelation of at least
    ``min_correlation`` in the lag range).
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    lo = int(params.shortest)
    hi = min(int(params.longest), n // 2)
    if n < 2 * lo or hi < lo + 2 or not x.std() >= params.min_rate_std:
        return float("nan")
    x = x - x.mean()
    size = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(x, size)
    ac = np.fft.irfft(f * np.conj(f), size)[: hi + 2]
    if not ac[0] > 0:
        return float("nan")
    lags = np.arange(lo - 1, hi + 2)
    r = ac[lo - 1 : hi + 2] / (n - lags) / (ac[0] / n)
    inner = r[1:-1]
    peak = (inner >= r[:-2]) & (inner >= r[2:]) & (inner >= params.min_correlation)
    if not peak.any():
        return float("nan")
    best = inner[peak].max()
    first = np.flatnonzero(peak & (inner >= params.harmonic_ratio * best))[0]
    return float(lo + first)


def _refresh(k: int, params: StridePeriodParams) -> bool:
    """Whether the estimate is refreshed at sample ``k`` (0-based)."""
    return (k + 1) % int(params.every) == 0


def stride_periods(gyr_norm, params: StridePeriodParams = StridePeriodParams()) -> np.ndarray:
    """Causal stride period at every sample, ``(T,)`` or ``(T, N)`` samples, from ``|y_g|`` (rad/s)."""
    g = np.asarray(gyr_norm, dtype=float)
    single = g.ndim == 1
    g = g.reshape(len(g), -1)
    out = np.empty(g.shape)
    H = int(params.history)
    for n in range(g.shape[1]):
        period = float(params.initial)
        for k in range(len(g)):
            if _refresh(k, params):
                est = autocorrelation_period(g[max(0, k + 1 - H) : k + 1, n], params)
                if np.isfinite(est):
                    period = est
            out[k, n] = period
    return out[:, 0] if single else out


class StridePeriodTracker:
    """Streaming stride period for N nodes: ``update(gyr_norm (N,)) -> period (N,)`` samples."""

    def __init__(self, n_nodes: int, params: StridePeriodParams = StridePeriodParams()):
        if n_nodes < 1:
            raise ValueError(f"n_nodes must be at least 1, got {n_nodes}")
        self.params = params
        #: the last ``history`` values of |y_g|, oldest first, (N, history); ``count`` are real
        self.buffer = np.zeros((n_nodes, int(params.history)))
        self.count = 0
        #: the current estimate, (N,) samples
        self.period = np.full(n_nodes, float(params.initial))

    def update(self, gyr_norm) -> np.ndarray:
        g = np.asarray(gyr_norm, dtype=float).reshape(len(self.period))
        self.buffer = np.concatenate([self.buffer[:, 1:], g[:, None]], axis=1)
        k = self.count
        self.count += 1
        if _refresh(k, self.params):
            window = self.buffer[:, -min(self.count, self.buffer.shape[1]) :]
            for n in range(len(self.period)):
                est = autocorrelation_period(window[n], self.params)
                if np.isfinite(est):
                    self.period[n] = est
        return self.period.copy()
