"""Offline processing's filters: two nodes whose filters start fresh run at once on both cores,
and give each node what one ``estimate_orientation`` a node gives, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from backend.sessions.node_filters import filtered_nodes
from backend.sessions.node_samples import NodeSamples
from fusion.math import quaternion as quat
from fusion.orientation import estimate_orientation
from tests.fusion.synthetic import signals_from_rates, smooth_random_rates

RATE = 100.0


def _node(rng, node: int, segment: str, T: int) -> NodeSamples:
    _, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    t = 3.0 + np.cumsum(rng.uniform(0.8, 1.6, T)) / RATE  # irregular steps, holes of lost samples
    mag_valid = rng.random(T) > 0.1
    gyr = gyr + rng.normal(0, 0.02, gyr.shape)
    acc = acc + rng.normal(0, 0.3, acc.shape)
    return NodeSamples(1, node, segment, RATE, t, np.arange(T), gyr, acc, mag, mag_valid)


@pytest.mark.parametrize("lengths", [(700, 450), (450, 700), (600, 600)])
def test_a_pair_of_fresh_filters_gives_each_node_its_own_bits(lengths):
    rng = np.random.default_rng(sum(lengths))
    used = {s: _node(rng, k, s, T) for k, (s, T) in enumerate(zip(("pelvis", "chest"), lengths))}
    out = filtered_nodes([(0, "pelvis"), (1, "chest")], used, None, "imucap", None)
    assert [(j, seg) for j, seg, *_ in out] == [(0, "pelvis"), (1, "chest")]
    for _, _, ns, _, gyr, q in out:
        ref = estimate_orientation(ns.gyr, ns.acc, ns.mag, t=ns.t, method="imucap")
        assert q.shape == ref.shape
        np.testing.assert_array_equal(q, ref)
        np.testing.assert_array_equal(gyr, ns.gyr)


def test_a_pair_checks_its_inputs_as_one_node_does():
    rng = np.random.default_rng(5)
    used = {s: _node(rng, k, s, 300) for k, s in enumerate(("pelvis", "chest"))}
    used["chest"].acc[40, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        filtered_nodes([(0, "pelvis"), (1, "chest")], used, None, "imucap", None)
