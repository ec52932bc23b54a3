import numpy as np
import pytest

from backend.virtual_suit import SuitParams, VirtualSuit


@pytest.fixture(scope="session")
def small_suit_factory():
    """Build a virtual suit on the shipped motion (no ../shared at run time)."""

    def make(**kw):
        kw.setdefault("seed", 4)
        kw.setdefault("loop", False)
        kw.setdefault("record_truth", True)
        return VirtualSuit.from_bvh(params=SuitParams(**kw))

    return make


def reconstruct(batches, n_nodes):
    """Per node: unwrapped counters, times and SI values from a list of SampleBatch."""
    out = {}
    for n in range(n_nodes):
        bs = [b.select(b.node == n) for b in batches]
        bs = [b for b in bs if len(b)]
        if not bs:
            continue
        out[n] = {k: np.concatenate([getattr(b, k) for b in bs]) for k in ("counter", "t", "gyr", "acc", "mag")}
    return out
