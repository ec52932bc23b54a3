"""The compiled count of a delivered batch (``backend.ingest.stats_kernel``) against the numpy steps
it replaces (``NodeCounters.delivered(..., reference=True)``): the same counters, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from backend.ingest.stats import NodeCounters

FIELDS = (
    "seen", "received", "saturated", "last_t", "last", "first_seen", "last_seen", "rate_peak",
    "rate_peak_t", "mark_t", "mark_n", "rate", "windowed",
)  # fmt: skip


def _batches(rng, n=3000):
    """Batches of 1-40 nodes (some twice), NaN, infinite and huge angular rates, saturation, a
    host clock that steps by 0-1.5 s, and now and then nodes forgotten (expired)."""
    now = 1000.0
    for k in range(n):
        K = int(rng.integers(1, 41))
        node = rng.choice(64, size=K, replace=False) if k % 3 else rng.integers(0, 64, size=K)
        gyr = rng.normal(0, 3, (K, 3)) * (10.0 ** rng.integers(-3, 3, (K, 1)))
        gyr[rng.random(K) < 0.02, 1] = np.nan
        gyr[rng.random(K) < 0.02, 0] = np.inf
        gyr[rng.random(K) < 0.01] = 1e300
        now += float(rng.choice([0.0, 0.0625, 0.0625, 0.125, 0.25, 0.5, 1.5]))  # exact: ties at the limits
        yield (
            node.astype(np.int64), rng.normal(size=K), gyr, rng.normal(size=(K, 3)),
            rng.normal(size=(K, 3)), rng.random(K) < 0.1, now, rng.integers(0, 64, 3) if k % 97 == 0 else None,
        )  # fmt: skip


def test_the_compiled_count_gives_the_numpy_steps_counters():
    rng = np.random.default_rng(7)
    ref, fast = NodeCounters(1), NodeCounters(1)
    for node, t, gyr, acc, mag, sat, now, forget in _batches(rng):
        ref.delivered(node, t, gyr, acc, mag, sat, now, reference=True)
        fast.delivered(node, t, gyr, acc, mag, sat, now)
        if forget is not None:
            ref.forget(forget)
            fast.forget(forget)
        for name in FIELDS:
            a, b = getattr(ref, name), getattr(fast, name)
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(b, a, err_msg=name)
    assert ref.windowed.all() and (ref.rate > 0).all() and ref.saturated.sum() > 0
    assert np.isclose(ref.rate_peak.max(), np.finfo(float).max)  # the infinite rate, capped


def test_a_node_id_out_of_range_fails_as_the_numpy_steps_do():
    c = NodeCounters(1)
    z = np.zeros((1, 3))
    with pytest.raises(IndexError):
        c.delivered(np.array([64]), np.zeros(1), z, z, z, np.zeros(1, bool), 1.0)
    assert c.received.sum() == 0
