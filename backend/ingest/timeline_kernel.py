"""The sample timelines compiled: one packet of the live ingest
(:func:`process_packet`, what :meth:`backend.ingest.timing.NodeTimelines.process` runs; its numpy
steps stay the reference), and what the batch readers' kernels share with it
(:mod:`backend.ingest.raw_batch` for UDP datagrams, :mod:`backend.ingest.can_batch` for CAN
frames): forgetting a node's timeline, and a node's per-sample scale factors kept as one row when
they never change."""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["forget_node", "anchor_node", "node_scales", "process_packet"]


@numba.njit(cache=True)
def forget_node(n, u_max, window, late_run, last_t):  # pragma: no cover - compiled
    """:meth:`~backend.ingest.timing.NodeTimelines.reset` of node ``n``: its next sample re-anchors."""
    u_max[n] = -1
    window[n] = 0
    late_run[n] = 0
    last_t[n] = -np.inf


@numba.njit(cache=True, inline="always")
def anchor_node(n, anchor_s, u_max, rate, offset, anchor_t, last_t, drift_ppm, jump_s):  # pragma: no cover
    """Anchor node ``n``'s clock offset on a packet's time ``anchor_s`` (its newest delivered
    sample ``u_max[n]``): the minimum filter that may rise by ``drift_ppm``, re-anchored on a
    jump over ``jump_s``. Returns True if it jumped."""
    cand = anchor_s - u_max[n] / rate[n]
    first = not np.isfinite(last_t[n])
    allowed = offset[n] + drift_ppm * 1e-6 * max(0.0, anchor_s - anchor_t[n])
    jumped = not first and abs(cand - offset[n]) > jump_s
    offset[n] = cand if first or jumped else min(cand, allowed)
    anchor_t[n] = anchor_s
    return jumped


def node_scales(lsb: np.ndarray) -> np.ndarray:
    """A node's per-sample scales ``(K, 3)``: the first row alone ``(1, 3)`` when every row has
    its bits."""
    if len(lsb) and (lsb.view(np.int64) == lsb[:1].view(np.int64)).all():
        return lsb[:1].copy()
    return lsb


@numba.njit(cache=True)
def process_packet(
    node,
    counter,
    reset,
    rate,
    anchor_s,
    u_max,
    window,
    offset,
    anchor_t,
    late_run,
    last_t,
    tp,
    out_u,
    out_t,
    keep,
    ev,
):  # pragma: no cover - compiled
    """:meth:`~backend.ingest.timing.NodeTimelines.process` of one packet, compiled: the same
    steps on the same state arrays, record by record in packet order, with the same bits.

    ``reset``: (K,) bool (all False for none); ``tp``: max_gap_s, max_late_run,
    anchor_drift_ppm, clock_jump_s. Fills ``out_u``, ``out_t``, ``keep`` (K,) and ``ev`` (4, 64):
    lost, duplicates, late, resyncs per node; returns the number of clock jumps."""
    max_gap_s, max_late_run, drift_ppm, jump_s = tp[0], np.int64(tp[1]), tp[2], tp[3]
    one = np.uint64(1)
    K = len(node)
    for i in range(K):
        n = node[i]
        c = counter[i]
        fresh = u_max[n] < 0
        if reset[i] and not fresh:
            forget_node(n, u_max, window, late_run, last_t)
            ev[3, n] += 1
            fresh = True
        d = ((c - (u_max[n] & 0xFFFF) + 32768) & 0xFFFF) - 32768
        if not fresh and (d > np.int64(max_gap_s * rate[n]) or late_run[n] >= max_late_run):
            ev[3, n] += 1
            forget_node(n, u_max, window, late_run, last_t)
            fresh = True
        if fresh:
            u = c
            d = 1
        else:
            u = u_max[n] + d
        out_u[i] = u
        keep[i] = d > 0
        if d > 0:  # forward: gaps are losses, shift the received window
            if not fresh:
                ev[0, n] += d - 1
            window[n] = (window[n] << np.uint64(d) if d < 64 else np.uint64(0)) | one
            u_max[n] = u
            late_run[n] = 0
        else:  # not forward: a duplicate if its window bit is set, else a late arrival
            kb = -d
            bit = (window[n] >> np.uint64(kb)) & one if kb < 64 else np.uint64(0)
            if bit != 0:
                ev[1, n] += 1
                late_run[n] = 0
            else:
                ev[2, n] += 1
                late_run[n] += 1
                if kb < 64:
                    window[n] |= one << np.uint64(kb)
    # anchor the offsets on the newest delivered sample of each node in this packet
    jumps = 0
    seen = np.zeros(64, np.bool_)
    for i in range(K):
        n = node[i]
        if not keep[i] or seen[n]:
            continue
        seen[n] = True
        if anchor_node(n, anchor_s, u_max, rate, offset, anchor_t, last_t, drift_ppm, jump_s):
            jumps += 1
    # times strictly increase per node even while the offset estimate moves
    for i in range(K):
        n = node[i]
        t = offset[n] + out_u[i] / (rate[n] if rate[n] > 0 else 1.0)
        if keep[i]:
            floor = last_t[n] + 0.5 / rate[n]
            if t < floor:
                t = floor
            last_t[n] = t
        out_t[i] = t
    return jumps
