"""A delivered batch counted in one compiled call: :meth:`backend.ingest.stats.NodeCounters.delivered`'s
numpy steps (``reference=True``) as one numba loop over the batch and its nodes, on the same
arrays: each node's received and saturated counts, its last values and times, its first and last
seen, its held peak angular rate and its measured rate. The same arithmetic per node (the angular
rates' norms are the reference's, ``sqrt`` of an ``einsum``, computed by the caller: NumPy's
``einsum`` may fuse the multiply-adds; NaN -> 0, inf -> the largest float), so the counters are
the reference's bit for bit (``tests/backend/test_stats_kernel.py``).
"""

from __future__ import annotations

from numba import njit

__all__ = ["count_delivered"]


@njit(cache=True)
def count_delivered(
    node, t, gyr, acc, mag, sat, norm, now, hold_s, largest,
    seen, received, saturated, last_t, last, first_seen, last_seen, rate_peak, rate_peak_t,
    mark_t, mark_n, rate, windowed, last_index, peak,
):  # fmt: skip
    """Count the batch's ``K`` samples (``node (K,)`` int64 ids < 64, ``t (K,)`` s, ``gyr``,
    ``acc``, ``mag (K, 3)``, ``sat (K,)`` bool, ``norm (K,)`` the norms of ``gyr``, rad/s) delivered at ``now`` (host clock, s) into the
    counters (64 rows each, updated in place); ``hold_s``: how long a peak rate is held, s;
    ``last_index``, ``peak`` (64,): scratch. Returns False, with nothing counted, if a node id is
    not a row (the reference's error is then the caller's to give)."""
    K = node.shape[0]
    for j in range(K):
        if node[j] < 0 or node[j] >= seen.shape[0]:
            return False
    for j in range(K):
        last_index[node[j]] = -1
        peak[node[j]] = 0.0
    for j in range(K):
        n = node[j]
        seen[n] = True
        received[n] += 1
        if sat[j]:
            saturated[n] += 1
        r = norm[j]
        if r != r:
            r = 0.0
        if r > largest:
            r = largest
        if r > peak[n]:
            peak[n] = r
        last_index[n] = j  # the last occurrence of each node wins
    for j in range(K):
        n = node[j]
        k = last_index[n]
        if k < 0:  # this node's row is done (it was in the batch twice)
            continue
        last_index[n] = -1
        last_t[n] = t[k]
        for d in range(3):
            last[0, n, d] = gyr[k, d]
            last[1, n, d] = acc[k, d]
            last[2, n, d] = mag[k, d]
        if first_seen[n] == 0.0:
            first_seen[n] = now
        last_seen[n] = now
        if peak[n] >= rate_peak[n] or now - rate_peak_t[n] > hold_s:
            rate_peak[n] = peak[n]
            rate_peak_t[n] = now
        if mark_t[n] == 0.0:
            mark_t[n] = now
            mark_n[n] = received[n]
        if not windowed[n] and now - first_seen[n] >= 0.1:  # first second: since first seen
            rate[n] = (received[n] - 1) / (now - first_seen[n])
        if now - mark_t[n] >= 1.0:
            rate[n] = (received[n] - mark_n[n]) / (now - mark_t[n])
            mark_t[n] = now
            mark_n[n] = received[n]
            windowed[n] = True
    return True
