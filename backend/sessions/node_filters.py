"""The filters of offline processing (:mod:`backend.sessions.processing`): each recorded node's
samples to its ``q_world_sensor``, from a fresh filter or from the live filters' state saved
when the recording started, and that state at any point of a recording (a cut take continues
from it).

Two nodes whose filters start fresh are run at once, on both cores (the method's parallel
kernel, numba ``prange``): the same checks, time steps and bits as one
:func:`~fusion.orientation.estimate_orientation` a node.
"""

from __future__ import annotations

import numpy as np

from backend.sessions.node_samples import NodeSamples
from fusion.calibration.result import CalibrationResult, NodeCalibration
from fusion.math.kernel_io import run_batch
from fusion.orientation import (
    METHODS,
    check_imu_arrays,
    estimate_orientation,
    method_module,
    streaming_method,
    time_steps,
)

__all__ = ["filtered_nodes", "filter_state_before"]


def _saved_row(ns: NodeSamples, method: str, state: dict | None) -> tuple[np.ndarray, float] | None:
    """``(row (1, R), last sample time)`` of node ``ns`` in a saved filter ``state``, if it holds
    the node for ``method`` and ends before the node's first sample; else None (a fresh filter)."""
    if state is None or str(state["method"]) != method:
        return None
    keys = np.asarray(state["keys"]).reshape(-1, 2)
    hit = np.flatnonzero((keys[:, 0] == ns.gateway_id) & (keys[:, 1] == ns.node))
    if len(hit) and np.isfinite(state["last_t"][hit[0]]) and state["last_t"][hit[0]] < ns.t[0]:
        return np.array(state["rows"][hit[0]][None], dtype=float), float(state["last_t"][hit[0]])
    return None


def _run_kernel(mod, rows: np.ndarray, ns: NodeSamples, n: int, gyr, mag, dt) -> np.ndarray:
    """The method's compiled filter over node ``ns``'s first ``n`` samples from ``rows`` (updated
    in place); ``(n, 4)`` q_world_sensor."""
    m = np.where(ns.mag_valid[:n, None], mag, np.nan)
    return run_batch(
        mod.kernel, rows, mod.Params().as_array(), gyr[:, None], ns.acc[:n, None], m[:, None], dt[:, None]
    )[:, 0]


def _orientation(ns: NodeSamples, gyr, mag, method: str, state: dict | None) -> np.ndarray:
    """Batch filter of one node, continuing from the live state saved at the start if there is one
    (then the export equals the live poses from the first sample), else from a fresh filter; a
    node that fused on board (its own ``q_world_sensor``) is taken as it is."""
    if ns.q_world_sensor is not None:
        return ns.q_world_sensor
    saved = _saved_row(ns, method, state)
    if saved is not None:
        rows, last_t = saved
        return _run_kernel(
            method_module(method), rows, ns, len(ns.t), gyr, mag, np.diff(ns.t, prepend=last_t)
        )
    return estimate_orientation(gyr, ns.acc, mag, t=ns.t, method=method)


def filtered_nodes(pair, used, calibration, method: str, state: dict | None) -> list[tuple]:
    """``(j, segment, node samples, its calibration, gyr, q_world_sensor)`` of one or two nodes
    (``pair``: ``(j, segment)`` each; ``used``: segment -> its node's samples), the gyro
    calibrated (and the magnetometer, for the filter): each node's orientation as
    :func:`_orientation` gives it; two whose filters start fresh run at once (:func:`_fresh_pair`)."""
    out = []
    for j, seg in pair:
        ns = used[seg]
        node = NodeCalibration.identity() if calibration is None else calibration.for_segment(seg)
        gyr, mag = ns.gyr, ns.mag
        if node.calibrated:
            gyr, mag = node.correct_gyr(gyr), node.correct_mag(mag)
        out.append([j, seg, ns, node, gyr, mag, None])
    mod = method_module(method) if method in METHODS else None
    fresh = [ns.q_world_sensor is None and _saved_row(ns, method, state) is None for _, _, ns, *_ in out]
    if len(out) == 2 and all(fresh) and hasattr(mod, "kernel_parallel"):
        out[0][6], out[1][6] = _fresh_pair(mod, [(x[2], x[4], x[5]) for x in out])
    else:
        for x in out:
            x[6] = _orientation(x[2], x[4], x[5], method, state)
    return [(j, seg, ns, node, gyr, q) for j, seg, ns, node, gyr, _, q in out]


def _fresh_pair(mod, nodes) -> tuple[np.ndarray, np.ndarray]:
    """``q_world_sensor`` of two nodes (``(node samples, gyr, mag)`` each) from fresh filters, what
    :func:`~fusion.orientation.estimate_orientation` gives each (the same checks, time steps and
    bits), on both cores at once: the method's parallel kernel over the two, the shorter padded
    at its end with its last sample (a filter is causal: what comes after a sample never changes
    its output; the padding's outputs are dropped)."""
    T = max(len(ns.t) for ns, _, _ in nodes)
    gyr, acc, mag = (np.empty((T, 2, 3)) for _ in range(3))
    dt = np.empty((T, 2))
    for k, (ns, g, m) in enumerate(nodes):
        n = len(ns.t)
        g, a, m, _ = check_imu_arrays(g, ns.acc, m)  # (n, 1, 3)
        for src, dst in ((g, gyr), (a, acc), (m, mag)):
            dst[:n, k], dst[n:, k] = src[:, 0], src[-1, 0]
        dt[:n, k] = time_steps(n, None, ns.t)
        dt[n:, k] = dt[n - 1, k]
    params = mod.Params()
    q = run_batch(mod.kernel_parallel, mod.init_state(2, params).rows, params.as_array(), gyr, acc, mag, dt)
    return q[: len(nodes[0][0].t), 0], q[: len(nodes[1][0].t), 1]


def filter_state_before(
    nodes: list[NodeSamples],
    recv_before: float,
    *,
    method: str,
    calibration: CalibrationResult | None,
    actor_calibrations: dict[int, CalibrationResult] | None = None,
    filter_state: dict | None = None,
) -> dict | None:
    """The filters' state after every sample of ``nodes`` received before ``recv_before`` (host
    time, s), computed as :func:`process_nodes` computes them (the same calibrations, the saved
    ``filter_state`` to start from), in :meth:`backend.live.pipeline.LivePipeline.filter_state`'s
    layout. A recording cut there continues from it, so its frames equal the whole one's over
    the same span. None if no node has such samples. A batch-only ``method`` (``offline``) has
    no state of its own: the state is that of the method it smooths (its playback's)."""
    method = streaming_method(method)
    mod = method_module(method)
    out: dict[str, list] = {k: [] for k in ("keys", "segments", "rates", "rows", "last_t", "q_world_sensor")}
    for ns in nodes:
        if ns.segment is None or ns.recv is None:
            continue
        before = np.flatnonzero(ns.recv < recv_before)
        if not len(before):
            continue
        n = int(before[-1]) + 1
        cal = (actor_calibrations or {}).get(ns.gateway_id, calibration)
        node = NodeCalibration.identity() if cal is None else cal.for_segment(ns.segment)
        gyr, mag = ns.gyr[:n], ns.mag[:n]
        if node.calibrated:
            gyr, mag = node.correct_gyr(gyr), node.correct_mag(mag)
        saved = _saved_row(ns, method, filter_state)
        if saved is None:
            rows, dt = np.array(mod.init_state(1).rows, dtype=float), time_steps(n, ns.rate_hz, ns.t[:n])
        else:
            rows, dt = saved[0], np.diff(ns.t[:n], prepend=saved[1])
        q = _run_kernel(mod, rows, ns, n, gyr, mag, dt)
        for k, v in (
            ("keys", (ns.gateway_id, ns.node)),
            ("segments", ns.segment),
            ("rates", ns.rate_hz),
            ("rows", rows[0]),
            ("last_t", ns.t[n - 1]),
            ("q_world_sensor", q[-1]),
        ):
            out[k].append(v)
    if not out["keys"]:
        return None
    return {
        "method": method,
        "keys": np.array(out["keys"], np.int64).reshape(-1, 2),
        "segments": np.array(out["segments"]),
        "rates": np.array(out["rates"], float),
        "rows": np.array(out["rows"], float),
        "last_t": np.array(out["last_t"], float),
        "q_world_sensor": np.array(out["q_world_sensor"], float),
    }
