"""Helpers of the UDP and CAN codec tests."""

import numpy as np

from backend.protocol.layout import SAMPLE_DTYPE


def random_samples(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` :data:`SAMPLE_DTYPE` records of nodes ``0, 1, ...`` (mod 64) with random counters and
    int16 readings, status 1 (magnetometer fresh)."""
    s = np.zeros(n, SAMPLE_DTYPE)
    s["node"] = np.arange(n) % 64
    s["counter"] = rng.integers(0, 65536, n)
    for f in ("acc", "gyr", "mag"):
        s[f] = rng.integers(-32768, 32768, (n, 3))
    s["status"] = 1
    return s
