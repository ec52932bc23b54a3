"""What the batch readers' compiled timelines share (:mod:`backend.ingest.raw_batch` for UDP
datagrams, :mod:`backend.ingest.can_batch` for CAN frames): forgetting a node's timeline, and a
node's per-sample scale factors kept as one row when they never change."""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["forget_node", "node_scales"]


@numba.njit(cache=True)
def forget_node(n, u_max, window, late_run, last_t):  # pragma: no cover - compiled
    """:meth:`~backend.ingest.timing.NodeTimelines.reset` of node ``n``: its next sample re-anchors."""
    u_max[n] = -1
    window[n] = 0
    late_run[n] = 0
    last_t[n] = -np.inf


def node_scales(lsb: np.ndarray) -> np.ndarray:
    """A node's per-sample scales ``(K, 3)``: the first row alone ``(1, 3)`` when every row has
    its bits."""
    if len(lsb) and (lsb.view(np.int64) == lsb[:1].view(np.int64)).all():
        return lsb[:1].copy()
    return lsb
