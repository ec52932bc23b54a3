"""Segments assigned in place of what nodes announce (``Ingest.node_segments``): the hub applies
them to every hello, keeps them when the node says hello again, gives the announced one back
when the assignment goes; the tables go to disk and back; a recorded raw file read with a
session's assignments gives its nodes those segments, on both readers."""

from __future__ import annotations

import numpy as np
import pytest

from backend.ingest import Ingest
from backend.ingest import segment_assignments as sa
from backend.ingest.raw_file import RawWriter
from backend.ingest.samples import RAW_UDP, RawPacket
from backend.protocol.layout import SAMPLE_DTYPE, NodeConfig
from backend.protocol.udp_codec import encode_hello, encode_samples
from backend.sessions.processing import read_samples
from backend.sessions.tracker_assignments import NODES, TRACKERS, load_assignments, save_assignments

GW = 7
HELLO = [NodeConfig(0, "pelvis"), NodeConfig(1, "thigh_l"), NodeConfig(2, None)]


def _samples(seq: int, t_us: int) -> bytes:
    rec = np.zeros(3, SAMPLE_DTYPE)
    rec["node"] = [0, 1, 2]
    rec["counter"] = seq
    rec["acc"][:, 2] = 2048
    return encode_samples(GW, seq, t_us, rec)


def _segments(ingest: Ingest) -> dict[int, str | None]:
    return {n: c.segment for (g, n), c in sorted(ingest.configs().items()) if g == GW}


def test_an_assigned_segment_replaces_the_announced_one_and_holds_over_a_new_hello():
    ingest = Ingest()
    ingest.feed_datagram(encode_hello(GW, 0, 0, HELLO), 1.0)
    sa.assign(ingest.node_segments, sa.gateway_key(GW), 1, "thigh_r")
    sa.assign(ingest.node_segments, sa.gateway_key(GW), 2, "head")
    sa.assign(ingest.node_segments, sa.gateway_key(GW), 0, None)  # out of the figure
    ingest.apply_node_segments()
    assert _segments(ingest) == {0: None, 1: "thigh_r", 2: "head"}
    assert ingest.announced() == {(GW, 0): "pelvis", (GW, 1): "thigh_l", (GW, 2): None}
    assert ingest.stats.nodes[(GW, 1)].segment == "thigh_r"  # what GET /api/nodes shows
    ingest.feed_datagram(encode_hello(GW, 1, 1000, HELLO), 2.0)  # the gateway says hello again
    assert _segments(ingest) == {0: None, 1: "thigh_r", 2: "head"}
    sa.unassign(ingest.node_segments, sa.gateway_key(GW), 1)
    ingest.apply_node_segments()
    assert _segments(ingest) == {0: None, 1: "thigh_l", 2: "head"}
    # another gateway's nodes keep theirs
    ingest.feed_datagram(encode_hello(GW + 1, 0, 0, HELLO), 3.0)
    assert ingest.configs()[(GW + 1, 1)].segment == "thigh_l"


def test_a_new_hub_applies_a_table_given_before_the_first_hello():
    ingest = Ingest()
    ingest.node_segments = {sa.gateway_key(GW): {2: "foot_l"}}
    ingest.feed_datagram(encode_hello(GW, 0, 0, HELLO), 1.0)
    assert _segments(ingest) == {0: "pelvis", 1: "thigh_l", 2: "foot_l"}


def test_bad_assignments_are_refused_with_what_is_expected():
    table: sa.Assignments = {}
    with pytest.raises(ValueError, match="unknown segment 'tail'"):
        sa.assign(table, "7", 0, "tail")
    with pytest.raises(ValueError, match="node id must be 0..63"):
        sa.assign(table, "7", 64, "head")
    assert table == {}


def test_both_tables_go_to_their_files_and_back(tmp_path):
    nodes = {"7": {0: None, 3: "thigh_l"}}
    trackers = {"aa:bb:cc:dd:ee:ff": {1: "head"}}
    save_assignments(tmp_path, nodes, NODES)
    save_assignments(tmp_path, trackers, TRACKERS)
    assert load_assignments(tmp_path, NODES) == nodes
    assert load_assignments(tmp_path, TRACKERS) == trackers
    assert (tmp_path / "node_segments.json").read_text().startswith('{\n "gateways"')
    (tmp_path / "node_segments.json").write_text(
        '{"gateways": {"7": {"0": "tail", "1": null, "99": "head"}}}'
    )
    assert load_assignments(tmp_path, NODES) == {"7": {1: None}}  # the unknown ones left out


@pytest.mark.parametrize("reference", [False, True], ids=["batch", "reference"])
def test_a_raw_file_read_with_a_sessions_assignments_gives_its_nodes_those_segments(tmp_path, reference):
    raw = tmp_path / "raw.imucraw"
    with RawWriter(raw) as w:
        w.write(RawPacket(RAW_UDP, 1.0, encode_hello(GW, 0, 0, HELLO), 0, True))
        for k in range(1, 50):
            w.write(RawPacket(RAW_UDP, 1.0 + k * 0.01, _samples(k, k * 10_000), 0, True))
    plain, _ = read_samples(raw, reference=reference)
    assert [(ns.node, ns.segment) for ns in plain] == [(0, "pelvis"), (1, "thigh_l"), (2, None)]
    table = {sa.gateway_key(GW): {0: None, 1: "thigh_r", 2: "head"}}
    assigned, _ = read_samples(raw, reference=reference, node_segments=table)
    assert [(ns.node, ns.segment) for ns in assigned] == [(0, None), (1, "thigh_r"), (2, "head")]
    assert all(len(ns.t) == len(p.t) > 40 for ns, p in zip(assigned, plain))


def test_a_nodes_peak_angular_rate_is_held_for_half_a_second_then_the_newest():
    """What the trackers page picks the shaken node by (``GET /api/nodes``: ``rate_rad_s``)."""
    ingest = Ingest()
    ingest.feed_datagram(encode_hello(GW, 0, 0, HELLO), 1.0)
    lsb = NodeConfig(1).gyr_lsb

    def send(seq, t, gyr_counts):
        rec = np.zeros(3, SAMPLE_DTYPE)
        rec["node"], rec["counter"] = [0, 1, 2], seq
        rec["gyr"][1] = gyr_counts
        ingest.feed_datagram(encode_samples(GW, seq, seq * 10_000, rec), t)
        ingest.flush(t, force=True)

    send(1, 1.00, [0, 0, 0])
    send(2, 1.01, [1000, 0, 0])  # the shake
    send(3, 1.02, [100, 0, 0])
    nodes = ingest.stats.nodes
    assert nodes[(GW, 1)].rate_rad_s == pytest.approx(1000 * lsb)
    assert nodes[(GW, 0)].rate_rad_s == 0.0
    send(4, 1.60, [100, 0, 0])  # more than half a second after the peak: the newest
    assert ingest.stats.nodes[(GW, 1)].rate_rad_s == pytest.approx(100 * lsb)
