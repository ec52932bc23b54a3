"""A check the batch readers' tests share: both read paths of a raw file give the same samples."""

from __future__ import annotations

import numpy as np

from backend.sessions.processing import read_samples

#: the per-sample arrays of a node's samples that must be equal, bit for bit
FIELDS = ("t", "counter", "gyr", "acc", "mag", "mag_valid", "recv")


def assert_same_samples(raw) -> dict:
    """:func:`read_samples` of ``raw`` gives the same node samples and read info from the batch
    reader and from the per-packet replay; returns the info."""
    fast, info = read_samples(raw)
    ref, ref_info = read_samples(raw, reference=True)
    assert info == ref_info
    assert [(n.gateway_id, n.node, n.segment, n.rate_hz) for n in fast] == [
        (n.gateway_id, n.node, n.segment, n.rate_hz) for n in ref
    ]
    for a, b in zip(fast, ref, strict=True):
        for f in FIELDS:
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and x.shape == y.shape, (a.node, f)
            np.testing.assert_array_equal(x, y, err_msg=f"node {a.node} {f}")
    return info
