"""Compiled (numba) stance rules of the stride-adaptive detector (``zv.GAIT``), one node at a time.

Same rules, same order of operations, as the reference state machine of
:mod:`fusion.displacement.zero_velocity` (run sample by sample in Python); the tests check that
both give the same flags. :func:`fusion.displacement.zero_velocity.detect` uses this one by
default (``fast=True``).

The reference keeps the last ``adapt_window`` statistics in a buffer filled with the first one;
here the running minimum and maximum read the statistic itself over the last ``span`` samples
(``span <= adapt_window``), clamped at the first sample, which is the same window.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["gait_stance"]


@numba.njit(cache=True)
def _run(stat, rate, period, knobs, windows):
    threshold, adapt_ratio, threshold_max, adapt_contrast = knobs[0], knobs[1], knobs[2], knobs[3]
    adapt_periods, max_gyr, onset_periods, swing_gyr, hysteresis, exit_ratio = (
        knobs[4],
        knobs[5],
        knobs[6],
        knobs[7],
        knobs[8],
        knobs[9],
    )
    M, min_stance = windows[0], windows[1]
    T = stat.shape[0]
    out = np.empty(T, dtype=np.bool_)
    run = 0
    in_stance = False
    swung = True
    stance_min = 0.0
    for k in range(T):
        if adapt_ratio > 0:
            span = min(max(np.rint(adapt_periods * period[k]), 1.0), float(M))
            first = max(0, k - int(span) + 1)
            low = np.inf
            high = -np.inf
            for j in range(first, k + 1):
                low = min(low, stat[j])
                high = max(high, stat[j])
            gamma = min(max(adapt_ratio * low, threshold), threshold_max)
            if not high >= adapt_contrast * low:
                gamma = threshold
        else:
            gamma = threshold
        if in_stance:
            gamma = max(hysteresis * gamma, exit_ratio * stance_min)
        cand = stat[k] < gamma and rate[k] < max_gyr
        swung = swung or rate[k] > swing_gyr
        run = run + 1 if cand else 0
        need = max(float(min_stance), np.rint(onset_periods * period[k]))
        was = in_stance
        in_stance = cand and (run >= need or not swung)
        swung = swung and not in_stance
        if not in_stance:
            stance_min = 0.0
        elif was:
            stance_min = min(stance_min, stat[k])
        else:
            stance_min = stat[k]
        out[k] = in_stance
    return out


def gait_stance(stat, rate, period, params) -> np.ndarray:
    """Stance flags ``(T,)`` bool of one node from its SHOE statistic ``(T,)``, angular rate norm
    ``(T,)`` rad/s and stride period ``(T,)`` samples, with ``params`` a ``DetectorParams``
    (its ``stride`` set)."""
    p = params
    knobs = np.array(
        [
            p.threshold,
            p.adapt_ratio,
            p.threshold_max,
            p.adapt_contrast,
            p.adapt_periods,
            p.max_gyr,
            p.onset_periods,
            p.swing_gyr,
            p.hysteresis,
            p.exit_ratio,
        ],
        dtype=float,
    )
    windows = np.array([int(p.adapt_window), int(p.min_stance)], dtype=np.int64)
    return _run(
        np.ascontiguousarray(stat, dtype=float),
        np.ascontiguousarray(rate, dtype=float),
        np.ascontiguousarray(period, dtype=float),
        knobs,
        windows,
    )
