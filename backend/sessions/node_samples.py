"""A recorded node's samples as offline processing takes them (:mod:`backend.sessions.processing`):
SI arrays, or int16 counts scaled on use for long takes, and the rule that drops samples whose
time went back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NodeSamples", "CountSamples", "increasing"]


@dataclass
class NodeSamples:
    """All samples of one node, SI units, sensor frame, in counter order."""

    gateway_id: int
    node: int
    segment: str | None
    rate_hz: float
    t: np.ndarray  # (K,) s, gateway clock
    counter: np.ndarray
    gyr: np.ndarray  # (K, 3) rad/s
    acc: np.ndarray  # (K, 3) m/s^2
    mag: np.ndarray  # (K, 3) uT
    mag_valid: np.ndarray  # (K,) bool
    recv: np.ndarray | None = None  # (K,) s, host receive time of each sample's packet
    q_world_sensor: np.ndarray | None = None  # (K, 4) wxyz: the node's own orientation (SlimeVR)


class CountSamples(NodeSamples):
    """:class:`NodeSamples` kept as the node's int16 ``counts`` ``(K, 3 kinds: gyr, acc, mag, 3
    axes)`` and scales ``lsb`` (``(K, 3)``, or ``(1, 3)`` when one for all samples): ``gyr``,
    ``acc`` and ``mag`` are made at each access, ``counts * lsb`` as the ingest scales them (the
    same bits), so a long take's samples take a quarter of the memory and only the SI arrays of
    the node being used exist."""

    def __init__(self, gateway_id, node, segment, rate_hz, t, counter, counts, lsb, mag_valid, recv=None):
        self.counts = counts
        self.lsb = lsb
        super().__init__(gateway_id, node, segment, rate_hz, t, counter, None, None, None, mag_valid, recv)

    def _made(self, value) -> None:  # the dataclass's __init__ sets None
        if value is not None:
            raise AttributeError("the SI samples of CountSamples are made from its counts")

    gyr = property(lambda self: self.counts[:, 0] * self.lsb[:, 0:1], _made)
    acc = property(lambda self: self.counts[:, 1] * self.lsb[:, 1:2], _made)
    mag = property(lambda self: self.counts[:, 2] * self.lsb[:, 2:3], _made)


def increasing(t: np.ndarray) -> np.ndarray:
    """Mask of the samples whose time is above every earlier one's (strictly increasing times
    for the filters; a sample that went back is left out)."""
    t = np.asarray(t, float)
    if len(t) == 0:
        return np.zeros(0, bool)
    prev_max = np.maximum.accumulate(np.r_[-np.inf, t[:-1]])
    return t > prev_max
