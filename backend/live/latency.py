"""Pose latency: the last values exactly and every value since the start in a histogram."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["LatencyMeter"]


class LatencyMeter:
    """Pose latency from packet arrival (``recv_time``) to publication, s.

    Keeps the last ``n`` values exactly (``median_ms``, ``p99_ms``, ``max_ms`` of
    :meth:`summary`: at 300 poses/s, the last ~7 s) and every value since the start in a
    histogram of log-spaced bins (100 per decade, each 2.3 % wide, 1 us .. 100 s), so
    ``summary()["since_start"]`` gives percentiles over the whole run (a long soak's p99, not
    only its last seconds). A histogram percentile is the upper edge of its bin: at most 2.3 %
    above the exact value.
    """

    BINS_PER_DECADE = 100
    LOWEST_S = 1e-6  # lower edge of the first bin; smaller (and negative) values count there
    DECADES = 8  # up to 100 s; larger values count in the last bin

    def __init__(self, n: int = 2000):
        self.values: deque[float] = deque(maxlen=n)
        self.count = 0
        self.max_s = float("-inf")
        self._n_bins = self.DECADES * self.BINS_PER_DECADE
        self._hist = [0] * self._n_bins

    def add(self, seconds: float) -> None:
        self.values.append(seconds)
        self.count += 1
        if seconds > self.max_s:
            self.max_s = seconds
        b = int(math.log10(seconds / self.LOWEST_S) * self.BINS_PER_DECADE) if seconds > self.LOWEST_S else 0
        self._hist[min(b, self._n_bins - 1)] += 1

    def percentile_since_start(self, q: float) -> float | None:
        """The ``q``-th percentile (0..100) of every value since the start, s (bin upper edge);
        None before the first value."""
        if not 0 <= q <= 100:
            raise ValueError(f"q must be in [0, 100], got {q}")
        if not self.count:
            return None
        cum = np.cumsum(self._hist)
        b = int(np.searchsorted(cum, max(1.0, q / 100 * self.count)))
        if b == self._n_bins - 1:  # the last bin has no upper edge
            return self.max_s
        return min(self.max_s, self.LOWEST_S * 10 ** ((b + 1) / self.BINS_PER_DECADE))

    def summary(self) -> dict:
        """``count``; ``median_ms``, ``p99_ms``, ``max_ms`` of the last ``n`` values; and
        ``since_start``: the same over every value (histogram, see the class docstring)."""
        if not self.values:
            return {
                "count": self.count,
                "median_ms": None,
                "p99_ms": None,
                "max_ms": None,
                "since_start": {"median_ms": None, "p99_ms": None, "max_ms": None},
            }
        v = np.asarray(self.values) * 1e3
        return {
            "count": self.count,
            "median_ms": round(float(np.median(v)), 3),
            "p99_ms": round(float(np.percentile(v, 99)), 3),
            "max_ms": round(float(v.max()), 3),
            "since_start": {
                "median_ms": round(1e3 * self.percentile_since_start(50), 3),
                "p99_ms": round(1e3 * self.percentile_since_start(99), 3),
                "max_ms": round(1e3 * self.max_s, 3),
            },
        }
