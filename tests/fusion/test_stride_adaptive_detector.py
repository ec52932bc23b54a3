"""The stride-adaptive zero-velocity detector (``zv.GAIT``) and the online stride period."""

import dataclasses

import numpy as np
import pytest
from synthetic_gait import walk

from fusion.displacement import stride_period as sp
from fusion.displacement import zero_velocity as zv
from fusion.sensor import GRAVITY

RATE_HZ = 200.0
#: (stance s, swing s): slow walking (stride 1.8 s) and running (stride 0.72 s)
CADENCES = {"slow": (0.9, 0.9), "fast": (0.12, 0.6)}


def runs(flags):
    """(start, end) sample indices of the runs of True."""
    d = np.diff(np.r_[0, np.asarray(flags, dtype=int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def noisy_gait(stance_s, swing_s, n_strides=10, seed=0, pause=True):
    """Synthetic gait with sensor noise; with ``pause``, a quasi-still moment late in every
    swing (10 samples at 0.45 rad/s with the specific force at g: the foot decelerating before
    the heel strike, as in slow walking)."""
    g = walk(n_strides, stance_s=stance_s, swing_s=swing_s, turn_rad=0.05)
    rng = np.random.default_rng(seed)
    gyr = g.gyr + rng.normal(0, np.deg2rad(0.2), g.gyr.shape)
    acc = g.acc + rng.normal(0, 0.05, g.acc.shape)
    if pause:
        for s, e in runs(~g.stance):
            k = s + int(0.8 * (e - s))
            gyr[k : k + 10] = [0.45, 0.0, 0.0]
            acc[k : k + 10] = acc[k] / np.linalg.norm(acc[k]) * GRAVITY
    return g, gyr, acc


@pytest.mark.parametrize("cadence", sorted(CADENCES))
def test_stride_period_is_found_at_slow_and_fast_cadence(cadence):
    stance_s, swing_s = CADENCES[cadence]
    g, gyr, _ = noisy_gait(stance_s, swing_s)
    true = round((stance_s + swing_s) * RATE_HZ)
    period = sp.stride_periods(np.linalg.norm(gyr, axis=1))
    assert period[0] == sp.StridePeriodParams().initial  # the prior until the first estimate
    walking = slice(round(3 * true) + 200, len(period) - 200)  # three strides in, before the end
    np.testing.assert_allclose(period[walking], true, atol=2)


def test_stride_period_streaming_equals_batch_and_ignores_rest():
    _, gyr, _ = noisy_gait(*CADENCES["fast"])
    rate = np.stack([np.linalg.norm(gyr, axis=1), np.full(len(gyr), 0.01)], axis=1)  # node 2 rests
    batch = sp.stride_periods(rate)
    tracker = sp.StridePeriodTracker(2)
    for k in range(len(rate)):
        np.testing.assert_array_equal(tracker.update(rate[k]), batch[k])
    assert np.all(batch[:, 1] == sp.StridePeriodParams().initial)  # no periodic peak: the prior


@pytest.mark.parametrize("cadence", sorted(CADENCES))
def test_one_stance_per_stride_at_slow_and_fast_cadence(cadence):
    g, gyr, acc = noisy_gait(*CADENCES[cadence])
    truth = runs(g.stance)
    found = runs(zv.detect(gyr, acc, zv.GAIT))
    assert len(found) == len(truth)
    quarter_swing = round(CADENCES[cadence][1] * RATE_HZ / 4)  # the swing ends are quasi-still
    for (s, e), (ts, te) in zip(found, truth, strict=True):
        assert ts - quarter_swing <= s < te and ts < e <= te + quarter_swing
    # the fixed-threshold detector takes the late-swing pause for a stance
    assert len(runs(zv.detect(gyr, acc, zv.IMUCAP_FIXED))) > len(truth)


def test_hysteresis_and_resume_keep_one_stance():
    """A jolt in the middle of a stance: the statistic rises for a few samples (hysteresis keeps
    the stance), or the rate exceeds the gate (the stance resumes at once, with no onset delay,
    since no swing came in between)."""
    hyst = zv.GAIT_HYSTERESIS
    g, gyr, acc = noisy_gait(*CADENCES["slow"], pause=False)
    (ts, te) = runs(g.stance)[3]
    mid = (ts + te) // 2
    rattle = acc.copy()
    rattle[mid : mid + 4] += [4.5, 0.0, 0.0]
    stat = zv.shoe_statistic(gyr, rattle, hyst)
    k = mid + int(np.argmax(stat[mid : mid + 8]))
    assert hyst.threshold < stat[k] < hyst.hysteresis * hyst.threshold  # between entry and exit
    s = zv.detect(gyr, rattle, hyst)
    assert s[ts + 20 : te - 20].all()
    assert not zv.detect(gyr, rattle, dataclasses.replace(hyst, hysteresis=1.0))[k]
    jolt = gyr.copy()
    jolt[mid : mid + 2] += [0.0, 1.5, 0.0]  # above max_gyr, below swing_gyr
    s = zv.detect(jolt, acc, zv.GAIT)
    stat_ok = np.flatnonzero(zv.shoe_statistic(jolt, acc, zv.GAIT)[mid:] < 3.0e4)[0] + mid
    assert not s[mid] and s[stat_ok]  # resumes on its first candidate sample
    every_new = dataclasses.replace(zv.GAIT, swing_gyr=0.0)
    assert not zv.detect(jolt, acc, every_new)[stat_ok]  # a new stance waits min_stance samples


def test_streaming_equals_batch_gait(footshoe_slow):
    gyr, acc = footshoe_slow[0][:2500], footshoe_slow[1][:2500]
    two_g = np.stack([gyr, gyr[::-1]], 1)
    two_a = np.stack([acc, acc[::-1]], 1)
    batch = zv.detect(two_g, two_a, zv.GAIT)
    det = zv.ZeroVelocityDetector(2, zv.GAIT)
    for k in range(len(gyr)):
        assert np.array_equal(det.update(two_g[k], two_a[k]), batch[k]), k
    assert 0.1 < batch.mean() < 0.8


def test_bad_stride_settings():
    with pytest.raises(ValueError, match="shortest"):
        sp.StridePeriodParams(shortest=100, longest=50)
    with pytest.raises(ValueError, match="hysteresis"):
        dataclasses.replace(zv.GAIT, hysteresis=0.5)
    with pytest.raises(ValueError, match="adapt_periods"):
        dataclasses.replace(zv.GAIT, adapt_periods=0.0)


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"threshold": 1.0e5, "hysteresis": 1.0, "onset_periods": 0.02},
        {"max_gyr": 1.5, "swing_gyr": 0.0, "adapt_periods": 0.5},
        {"adapt_ratio": 0.0},
        {"hysteresis": 3.0, "exit_ratio": 0.0},
        {"hysteresis": 2.0, "exit_ratio": 40.0, "max_gyr": 1.5},
    ],
)
def test_compiled_rules_equal_the_reference(footshoe_fast, footshoe_slow, changes):
    params = dataclasses.replace(zv.GAIT, **changes)
    n = 3000
    gyr = np.stack([footshoe_fast[0][:n], footshoe_slow[0][:n]], 1)
    acc = np.stack([footshoe_fast[1][:n], footshoe_slow[1][:n]], 1)
    fast = zv.detect(gyr, acc, params)
    ref = zv.detect(gyr, acc, params, fast=False)
    assert fast.shape == ref.shape == (n, 2)
    np.testing.assert_array_equal(fast, ref)
    np.testing.assert_array_equal(zv.detect(gyr[:, 1], acc[:, 1], params), ref[:, 1])
    assert 0.1 < fast.mean() < 0.8


def test_exit_ratio_holds_a_stance_up_to_a_multiple_of_its_own_floor():
    """A rise in the middle of a stance above the entry threshold: cut without any hysteresis,
    held when it stays under ``exit_ratio`` times the stance's own floor, cut again above it."""
    g, gyr, acc = noisy_gait(*CADENCES["slow"], pause=False)
    (ts, te) = runs(g.stance)[3]
    mid = (ts + te) // 2
    plain = dataclasses.replace(zv.GAIT, hysteresis=1.0, exit_ratio=0.0)
    stat = zv.shoe_statistic(gyr, acc, plain)
    floor = stat[ts + 5 : mid].min()
    # a rate of 0.5 rad/s for a few samples: above the entry threshold, under the gate
    bump = gyr.copy()
    bump[mid : mid + 4] += [0.0, 0.5, 0.0]
    stat_b = zv.shoe_statistic(bump, acc, plain)
    peak = stat_b[mid : mid + 10].max()
    k = mid + int(np.argmax(stat_b[mid : mid + 10]))
    assert zv.threshold(stat_b, plain)[k] < peak  # above the entry threshold there
    assert not zv.detect(bump, acc, plain)[k]
    ratio = 2.0 * peak / floor
    held = zv.detect(bump, acc, dataclasses.replace(plain, exit_ratio=ratio))
    assert held[ts + 20 : te - 20].all()
    cut = zv.detect(bump, acc, dataclasses.replace(plain, exit_ratio=0.5 * peak / floor))
    assert not cut[k]
    with pytest.raises(ValueError, match="exit_ratio"):
        dataclasses.replace(zv.GAIT, exit_ratio=-1.0)
    # imucap's detector: no hysteresis, the exit ratio is the detector's own still/moving contrast
    assert zv.GAIT.hysteresis == 1.0 and zv.GAIT.exit_ratio == zv.GAIT.adapt_contrast


def test_exit_ratio_holds_a_stance_that_is_never_quiet_and_ends_a_quiet_one_at_entry():
    """Today's detector on a stance whose statistic sits near the entry threshold all along (a
    roll at 0.25-0.35 rad/s from its first sample) keeps it whole; the same stance is cut into pieces when the
    exit is the entry threshold; a quiet stance ends where the entry threshold would end it."""
    g, gyr, acc = noisy_gait(*CADENCES["slow"], pause=False)
    (ts, te) = runs(g.stance)[3]
    roll = gyr.copy()
    k = np.arange(ts, te)
    roll[k, 1] += 0.30 + 0.05 * np.sin(2 * np.pi * (k - ts) / 40.0)  # above 3e4 at its peaks
    stat = zv.shoe_statistic(roll, acc, zv.GAIT)
    assert stat[k].max() > zv.GAIT.threshold
    whole = zv.detect(roll, acc, zv.GAIT)
    assert whole[ts + 20 : te - 20].all()
    at_entry = zv.detect(roll, acc, dataclasses.replace(zv.GAIT, exit_ratio=0.0))
    assert len(runs(at_entry[ts - 5 : te + 5])) > 1
    # quiet stances (a floor of sensor noise only) end exactly where the entry threshold ends them
    plain_flags = zv.detect(gyr, acc, dataclasses.replace(zv.GAIT, exit_ratio=0.0))
    np.testing.assert_array_equal(zv.detect(gyr, acc, zv.GAIT), plain_flags)
