"""CAN recordings decoded at once (:mod:`backend.ingest.can_batch`, through
:func:`backend.ingest.raw_batch.read_batch`) give exactly what the reference, the replay frame
by frame through :meth:`backend.ingest.hub.Ingest.feed_can`, gives: the samples of every node and
the ingest's counters, on virtual CAN takes (classic and FD) with lost frames, receive-time
jitter, receive-clock jumps both ways, copies and swapped frames, bad frames of every kind, a node
whose config comes late, a rate and a range changed mid-take, a node reset, two buses in one
file, the gateway and node caps, and a torn last record; and a CAN session's exports are the
same bytes from both paths."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import backend.sessions.processing as processing
from backend.export.session_files import make_session_file
from backend.ingest.hub import Ingest, IngestParams
from backend.ingest.raw_batch import read_batch
from backend.ingest.raw_file import RAW_MAGIC, encode_record, read_raw
from backend.ingest.replay_source import replay_into
from backend.ingest.samples import RAW_CAN, RAW_CAN_FD, RawPacket
from backend.protocol.can_codec import Kind, can_id, decode_frame, encode_config
from backend.protocol.layout import VERSION, Status
from backend.sessions.processing import read_samples
from backend.sessions.store import SessionStore
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.raw_read_checks import assert_same_samples

T0 = 1.7e9


def _take(folder, seconds: float, fd: bool, **params) -> tuple[SessionStore, dict]:
    """A virtual CAN take of 5 nodes written as a session in ``folder``: its store (open) and meta."""
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, **params), segments=BODY_SEGMENTS[:5])
    meta = write_session(folder, suit, seconds=seconds, start_time=T0, transport="can", fd=fd)
    store = SessionStore(folder)
    store.open()
    return store, store.get(meta["id"])


def _raw(folder, seconds: float, fd: bool, **params):
    store, meta = _take(folder, seconds, fd, **params)
    path = store.folder(meta["id"]) / "raw.imucraw"
    store.close()
    return path


def _kind_node(p: RawPacket) -> tuple[int, int]:
    return p.can_id >> 6, p.can_id & 0x3F


def _frame(cid: int, data: bytes, recv: float, fd: bool = False, channel: int = 256) -> RawPacket:
    return RawPacket(RAW_CAN_FD if fd else RAW_CAN, recv, data, cid, True, channel)


def _tampered(raw_path, out_path, rng: np.random.Generator) -> None:
    """The take with what a USB-CAN adapter, a bus and a hostile sender add (see the module)."""
    pkts = list(read_raw(raw_path))
    out, held = [], []
    reset_at = None
    for i, p in enumerate(pkts):
        kind, node = _kind_node(p)
        data, recv = p.data, p.recv_time + rng.exponential(0.002)  # the adapter's latency
        if recv > T0 + 2.5:
            recv += 2.0  # the receive clock jumps ahead
        if recv > T0 + 6.5:
            recv -= 1.5  # and back
        if kind == Kind.CONFIG and node == 2 and p.recv_time < T0 + 1.5:
            continue  # node 2's config comes late: its samples until then are dropped
        if kind == Kind.CONFIG and node == 4 and p.recv_time > T0 + 3.0:
            cfg = decode_frame(p.can_id, data).value  # node 4 now samples at 50 Hz: a new timeline
            data = encode_config(replace(cfg, rate_hz=50)).data
        if kind == Kind.CONFIG and node == 1 and p.recv_time > T0 + 2.0:
            cfg = decode_frame(p.can_id, data).value  # node 1's gyro range changes: new scales, same timeline
            data = encode_config(replace(cfg, gyr_range_dps=500)).data
        if kind == Kind.FD_SAMPLE and node == 3 and p.recv_time > T0 + 3.5:  # node 3 resets
            b = bytearray(data)
            c = int.from_bytes(b[:2], "little")
            reset_at = c if reset_at is None else reset_at
            b[:2] = ((c - reset_at) & 0xFFFF).to_bytes(2, "little")
            if c == reset_at:
                b[2] |= int(Status.RESET)
            data = bytes(b)
        out.append(RawPacket(p.kind, recv, data, p.can_id, True, p.channel))
        if i % 97 == 13:  # a copy on the bus
            out.append(RawPacket(p.kind, recv + 0.0001, data, p.can_id, True, p.channel))
        last3 = out[-3:]
        whole = kind == Kind.FD_SAMPLE or (
            kind == Kind.MAG and len({(q.can_id & 0x3F, q.data[6:]) for q in last3}) == 1
        )
        size = 1 if kind == Kind.FD_SAMPLE else 3
        if i % 89 == 40 and whole:
            out += out[-size:]  # a whole sample again: a duplicate
        if i % 151 == 75 and whole:  # a whole sample held back behind newer ones: late
            held.append((i + 40, out[-size:]))
            del out[-size:]
        while held and held[0][0] <= i:
            out += held.pop(0)[1]
        if i == 300:  # bad frames: every reason decode_frame has
            out += [
                _frame(0x800, bytes(8), recv),  # bad_frame: id over 11 bits
                _frame(6 << 6 | 1, bytes(8), recv),  # bad_type
                _frame(can_id(Kind.ACC, 1), bytes(7), recv),  # bad_length
                _frame(can_id(Kind.STATUS, 1), bytes([0, 0, 0, 0, 0, 1, 0, 0]), recv),  # bad_flags
                _frame(can_id(Kind.CONFIG, 1), bytes([VERSION + 1]) + bytes(7), recv),  # bad_version
                _frame(can_id(Kind.CONFIG, 1), bytes([VERSION, 0, 9, 0, 0, 0, 100, 0]), recv),  # bad_range
                _frame(can_id(Kind.FD_SAMPLE, 1), bytes(3) + b"\x01" + bytes(20), recv, fd=True),  # reserved
                _frame(
                    can_id(Kind.FD_SAMPLE, 1), bytes(2) + b"\x80" + bytes(21), recv, fd=True
                ),  # status bit
            ]
    swap = rng.choice(np.arange(5, len(out) - 5), size=len(out) // 50, replace=False)
    for k in swap:  # neighbours swapped (an adapter's two receive queues): incomplete, late samples
        a, b = out[k], out[k + 1]
        out[k] = RawPacket(b.kind, a.recv_time, b.data, b.can_id, True, b.channel)
        out[k + 1] = RawPacket(a.kind, b.recv_time, a.data, a.can_id, True, a.channel)
    last = encode_record(out[-1])
    out_path.write_bytes(RAW_MAGIC + b"".join(encode_record(p) for p in out) + last[: len(last) // 2])


def _reference(raw, params: IngestParams) -> tuple[dict, Ingest]:
    """Per ``(gateway, node)`` the SI columns a replay into ``Ingest(params)`` delivers, and the ingest."""
    ingest = Ingest(params)
    batches = []
    ingest.add_sample_listener(batches.append)
    replay_into(ingest, raw)
    cols = {}
    for gw, n in sorted({(b.gateway_id, int(n)) for b in batches for n in np.unique(b.node)}):
        sel = [s for b in batches if b.gateway_id == gw and len(s := b.select(b.node == n))]
        cols[(gw, n)] = {k: np.concatenate([getattr(b, k) for b in sel]) for k in ("t", "counter", "status")}
        for k in ("gyr", "acc", "mag"):
            cols[(gw, n)][k] = np.concatenate([getattr(b, k) for b in sel])
        cols[(gw, n)]["recv"] = np.concatenate([np.full(len(b), b.recv_time) for b in sel])
    return cols, ingest


def _assert_batch_equals_replay(raw, params: IngestParams = IngestParams()) -> dict:
    """The batch reader's columns, configs and counters are the replay's; returns its events."""
    batch = read_batch(raw, params)
    assert batch is not None
    cols, ingest = _reference(raw, params)
    assert sorted(batch.columns) == sorted(cols)
    for key, want in cols.items():
        got = batch.columns[key]
        for f, v in want.items():
            assert got[f].dtype == v.dtype and got[f].shape == v.shape, (key, f)
            np.testing.assert_array_equal(got[f], v, err_msg=f"{key} {f}")
    assert batch.configs == ingest.configs()
    snap = ingest.stats.snapshot()
    assert batch.bad_by_reason == snap["bad_by_reason"]
    assert batch.clock_jumps == snap["clock_jumps"]
    ev, counters = batch.events, ingest.stats.counters.values()
    assert ev["incomplete"] == ingest.stats.incomplete
    for name, attr in (
        ("lost", "lost"),
        ("duplicates", "duplicates"),
        ("late", "late"),
        ("resyncs", "resyncs"),
    ):
        assert ev[name] == sum(int(getattr(c, attr).sum()) for c in counters), name
    no_config = {
        (c.gateway_id, int(n)): int(c.no_config[n]) for c in counters for n in np.flatnonzero(c.no_config)
    }
    assert ev["no_config"] == no_config
    assert ev.get("over_node_cap", 0) == ingest.stats.dropped["over_node_cap"]
    return ev


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_batch_reader_equals_the_replay(tmp_path, fd):
    raw = _raw(tmp_path / "s", 6.0, fd, seed=3, loss=0.05)
    ev = _assert_batch_equals_replay(raw)
    assert ev["lost"] > 0  # the loss happened
    assert ev["incomplete"] > 0 if not fd else ev["incomplete"] == 0
    tampered = tmp_path / "tampered.imucraw"
    _tampered(raw, tampered, np.random.default_rng(7 + fd))
    ev = _assert_batch_equals_replay(tampered)
    nodes, info = read_samples(tampered)
    assert info["truncated"]
    bad = info["ingest"]["bad_by_reason"]
    assert {
        k: bad[k] for k in ("bad_frame", "bad_type", "bad_length", "bad_version", "bad_range")
    } == dict.fromkeys(("bad_frame", "bad_type", "bad_length", "bad_version", "bad_range"), 1)
    assert bad["bad_flags"] == 3
    assert info["ingest"]["clock_jumps"] >= 1  # the receive clock's jumps
    assert ev["no_config"][(256, 2)] > 0  # the late config
    assert ev["duplicates"] > 0 and ev["late"] > 0
    assert ev["resyncs"] >= (1 if fd else 0)  # the reset node (FD carries the status bits)
    assert {n.gateway_id for n in nodes} == {256}
    assert {n.node: n.rate_hz for n in nodes}[4] == 50.0


def test_two_buses_and_the_caps(tmp_path):
    """A classic bus (256) and an FD bus (257) in one file; then read with room for one bus and
    three nodes: the other bus's frames are dropped, the nodes over the cap are not configured."""
    a = list(read_raw(_raw(tmp_path / "a", 3.0, False, seed=21, loss=0.02)))
    b = list(read_raw(_raw(tmp_path / "b", 3.0, True, seed=22)))
    both = [(p.recv_time, p) for p in a] + [
        (p.recv_time + 0.0003, RawPacket(p.kind, p.recv_time + 0.0003, p.data, p.can_id, True, 257))
        for p in b
    ]
    both.sort(key=lambda x: x[0])
    raw = tmp_path / "two.imucraw"
    raw.write_bytes(RAW_MAGIC + b"".join(encode_record(p) for _, p in both))
    _assert_batch_equals_replay(raw)
    assert sorted({n.gateway_id for n in read_samples(raw)[0]}) == [256, 257]
    capped = IngestParams(max_gateways=1, max_nodes_per_gateway=3)
    ev = _assert_batch_equals_replay(raw, capped)
    assert ev["over_node_cap"] > 0 and ev["no_config"]
    batch = read_batch(raw, capped)
    assert {g for g, _ in batch.columns} == {256} and len(batch.columns) == 3
    assert batch.bad_by_reason["too_many_gateways"] > 0


def test_a_torn_file_and_one_with_udp_too(tmp_path):
    raw = _raw(tmp_path / "s", 2.0, False, seed=5)
    data = raw.read_bytes()
    cut = tmp_path / "cut.imucraw"
    for n in (len(data) - 7, 40, 8):
        cut.write_bytes(data[:n])
        assert_same_samples(cut)
    mixed = tmp_path / "mixed.imucraw"  # a UDP datagram among the frames: the reference path reads it
    mixed.write_bytes(data + encode_record(RawPacket(1, T0 + 3.0, b"IMUC" + bytes(30))))
    assert read_batch(mixed) is None
    assert_same_samples(mixed)


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_exports_are_the_same_bytes_from_both_paths(tmp_path, monkeypatch, fd):
    store, meta = _take(tmp_path, 6.0, fd, seed=9, loss=0.03)
    try:
        fast = {f: make_session_file(store, meta["id"], meta, f).data for f in ("bvh", "csv")}
        monkeypatch.setattr(processing, "read_batch", lambda *a, **k: None)  # the reference replay
        ref = {f: make_session_file(store, meta["id"], meta, f).data for f in ("bvh", "csv")}
    finally:
        store.close()
    assert fast["csv"].count(b"\n") > 500  # 6 s of frames
    assert fast == ref
