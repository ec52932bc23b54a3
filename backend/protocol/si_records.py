"""Samples in SI units as protocol v1 records: what a gateway would have sent for them.

Devices that do not speak imucap's protocol (recordings made elsewhere, x-io's x-IMU3) are
turned into protocol records here, so the hub, the recorder, playback and every export read
them as they read a suit's packets. Two users: the importers' writer (a whole recording at once)
and the live x-IMU3 source (a few samples at a time).

Counters: a sample at ``t`` s on its device's clock has the unwrapped counter ``round(t * rate)``
(:func:`counters`); the 16-bit wrap happens here. Values: int16 counts at the node's full-scale
ranges (:class:`~backend.protocol.layout.NodeConfig`); a value beyond the range is clipped and
its sample flagged saturated. The magnetometer, slower than the inertial samples, is held: each
sample carries the newest reading taken at or before it, flagged fresh once per reading
(:func:`hold_mag`).
"""

from __future__ import annotations

import numpy as np

from backend.protocol.layout import SAMPLE_DTYPE, STATUS_DTYPE, NodeConfig, Status
from fusion.simulation.signal_model import to_counts

__all__ = ["HEADROOM", "full_scale", "counters", "hold_mag", "sample_records", "status_record"]

#: a full scale is chosen to hold the largest value with this much to spare
HEADROOM = 1.02


def full_scale(peak: float, ranges: tuple[int, ...], unit: float) -> int:
    """The smallest of ``ranges`` (in units of ``unit`` SI) that holds ``peak`` (SI) with
    :data:`HEADROOM`; the largest if none does."""
    for r in ranges:
        if peak * HEADROOM <= r * unit:
            return r
    return ranges[-1]


def counters(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Unwrapped sample counters ``round(t * rate)`` (int64) of sample times ``t`` (s)."""
    return np.rint(np.asarray(t, float) * rate_hz).astype(np.int64)


def hold_mag(
    t: np.ndarray, t_mag: np.ndarray, mag: np.ndarray, used: int = -1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The magnetometer reading each sample carries: ``(mag (K, 3) uT, have (K,), fresh (K,))``.

    Sample ``k`` (time ``t[k]`` s) carries the newest reading at or before it (``t_mag``, s,
    increasing; ``mag`` (M, 3) uT); ``have`` is False where there is none yet (its value is 0),
    ``fresh`` True on the first sample that carries a reading. ``used``: the index of a reading
    already sent before ``t[0]`` (a stream passes its last reading as ``t_mag[0]`` and 0), so it
    is not fresh again; -1 for none.
    """
    t = np.asarray(t, float)
    j = np.searchsorted(np.asarray(t_mag, float), t + 1e-9, side="right") - 1
    have = j >= 0
    held = np.where(have[:, None], np.asarray(mag, float).reshape(-1, 3)[np.clip(j, 0, None)], 0.0)
    fresh = have & (j != np.r_[used, j[:-1]])
    return held, have, fresh


def sample_records(
    cfg: NodeConfig,
    u: np.ndarray,
    gyr: np.ndarray,
    acc: np.ndarray,
    mag: np.ndarray | None = None,
    mag_fresh: np.ndarray | None = None,
    status: np.ndarray | int = 0,
    node: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """``(SAMPLE_DTYPE records (K,), samples clipped)`` of node ``cfg`` with unwrapped counters
    ``u`` (K,), rates ``gyr`` (K, 3) rad/s, specific force ``acc`` (K, 3) m/s^2 and the held
    magnetometer ``mag`` (K, 3) uT flagged ``MAG_VALID`` where ``mag_fresh``; ``status`` adds
    flags (e.g. ``Status.RESET``). ``node`` (K,): the records of several nodes that share
    ``cfg``'s full scales (default: all ``cfg.node``)."""
    gyr, acc = np.asarray(gyr, float).reshape(-1, 3), np.asarray(acc, float).reshape(-1, 3)
    rec = np.zeros(len(u), SAMPLE_DTYPE)
    rec["node"] = cfg.node if node is None else node
    rec["counter"] = (np.asarray(u, np.int64) & 0xFFFF).astype(np.uint16)
    rec["gyr"] = to_counts(gyr, cfg.gyr_lsb)
    rec["acc"] = to_counts(acc, cfg.acc_lsb)
    sat_g = (np.abs(gyr) > 32767 * cfg.gyr_lsb).any(-1)
    sat_a = (np.abs(acc) > 32767 * cfg.acc_lsb).any(-1)
    flags = np.zeros(len(u), np.int64) | status
    flags |= np.where(sat_g, int(Status.GYR_SATURATED), 0) | np.where(sat_a, int(Status.ACC_SATURATED), 0)
    if mag is not None:
        rec["mag"] = to_counts(mag, cfg.mag_ut_per_lsb)
        if mag_fresh is not None:
            flags |= np.where(mag_fresh, int(Status.MAG_VALID), 0)
    rec["status"] = flags
    return rec, int((sat_g | sat_a).sum())


def status_record(
    node: int, counter: int, battery_v: float | None = None, temperature_c: float | None = None
) -> np.ndarray:
    """One STATUS_DTYPE record: battery voltage (V) and temperature (degC) at sample ``counter``
    (unwrapped; a value not given is sent as 0)."""
    st = np.zeros(1, STATUS_DTYPE)
    st["node"] = node
    st["counter"] = int(counter) & 0xFFFF
    if battery_v is not None:
        st["battery_mv"] = int(np.clip(round(battery_v * 1000.0), 0, 0xFFFF))
    if temperature_c is not None:
        st["temperature_cc"] = int(np.clip(round(temperature_c * 100.0), -32768, 32767))
    return st
