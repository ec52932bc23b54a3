"""The raw file decoded at once (:mod:`backend.ingest.raw_batch`) gives exactly the samples of the
reference, the per-packet replay through the ingest, on virtual takes with the faults a real
take has: lost datagrams (gaps), a gateway reboot, clock jumps both ways, retransmitted copies,
reordering, a datagram whose clock is forged (quarantined), bad datagrams, a node that drops out
and comes back, a node reset, a gateway clock stamped early now and then, and a torn last record."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from backend.ingest.raw_file import RAW_MAGIC, encode_record, read_raw
from backend.ingest.samples import RawPacket
from backend.protocol.layout import SAMPLE_DTYPE, Status
from backend.protocol.udp_codec import decode_datagram, encode_nack, encode_samples
from backend.sessions.processing import read_samples
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.raw_read_checks import assert_same_samples


def _take(folder, seconds: float, **params) -> bytes:
    """The raw file of a virtual take of 5 nodes."""
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, **params), segments=BODY_SEGMENTS[:5])
    meta = write_session(folder, suit, seconds=seconds, start_time=1.7e9)
    return (folder / meta["id"] / "raw.imucraw").read_bytes()


def _tampered(raw_path, out_path, rng: np.random.Generator) -> None:
    """The take with what the network and a hostile sender add: copies sent again later,
    swapped neighbours, a forged clock, corrupt and foreign datagrams, a silent node, a node
    reset, and a torn end."""
    pkts = list(read_raw(raw_path))
    out = []
    for i, p in enumerate(pkts):
        data = p.data
        dg = decode_datagram(data)
        rec = dg.records
        if dg.type == 1 and 300 <= i < 420:  # node 2 drops out for a while
            rec = rec[rec["node"] != 2]
        if dg.type == 1 and i == 500:  # node 3 resets
            rec = rec.copy()
            rec["status"][rec["node"] == 3] |= int(Status.RESET)
            rec["counter"][rec["node"] == 3] = 0
        time_us = dg.gateway_time_us
        if dg.type == 1 and i % 53 == 7:  # stamped early: the offset estimate drops, times must not
            time_us -= 20_000
        if dg.type == 1 and (len(rec) != len(dg.records) or i == 500 or time_us != dg.gateway_time_us):
            data = encode_samples(dg.gateway_id, dg.seq, time_us, rec.astype(SAMPLE_DTYPE))
        out.append(RawPacket(p.kind, p.recv_time, data))
        if i % 97 == 13 and i + 3 < len(pkts):  # sent again: a copy arrives a little later
            out.append(RawPacket(p.kind, pkts[i + 3].recv_time, data))
        if i == 200:  # forged clock, valid CRC: quarantined
            out.append(
                RawPacket(
                    p.kind,
                    p.recv_time,
                    encode_samples(dg.gateway_id, dg.seq + 1, dg.gateway_time_us + 300_000_000, dg.records),
                )
            )
        if i == 210:  # a bad checksum, a NACK, garbage, a datagram of another gateway
            out.append(RawPacket(p.kind, p.recv_time, data[:-1] + bytes([data[-1] ^ 1])))
            out.append(RawPacket(p.kind, p.recv_time, encode_nack(dg.gateway_id, 1, [(3, 2)])))
            out.append(RawPacket(p.kind, p.recv_time, b"IMUC" + bytes(30)))
            out.append(RawPacket(p.kind, p.recv_time, encode_samples(9, 0, dg.gateway_time_us, dg.records)))
    swap = rng.choice(np.arange(5, len(out) - 5), size=len(out) // 40, replace=False)
    for k in swap:  # reordered on the way (receive times stay in arrival order)
        a, b = out[k], out[k + 1]
        out[k], out[k + 1] = RawPacket(b.kind, a.recv_time, b.data), RawPacket(a.kind, b.recv_time, a.data)
    body = b"".join(encode_record(p) for p in out)
    last = encode_record(RawPacket(1, out[-1].recv_time + 0.01, out[-1].data))
    out_path.write_bytes(RAW_MAGIC + body + last[: len(last) // 2])


@pytest.mark.parametrize(
    "params",
    [
        {"seed": 3, "loss": 0.05, "restart_at_s": 4.0, "clock_jump": (300.0, 7.0)},
        {"seed": 4, "loss": 0.1, "jitter_s": 0.02, "clock_jump": (-2.0, 3.0)},
    ],
)
def test_fast_reader_equals_the_reference(tmp_path, params):
    raw = tmp_path / "take.imucraw"
    raw.write_bytes(_take(tmp_path, 10.0, **params))
    info = assert_same_samples(raw)
    assert info["ingest"]["clock_jumps"] + info["ingest"]["gateway_restarts"] >= 1  # the faults happened
    tampered = tmp_path / "tampered.imucraw"
    _tampered(raw, tampered, np.random.default_rng(params["seed"]))
    info = assert_same_samples(tampered)
    assert info["truncated"]
    bad = info["ingest"]["bad_by_reason"]
    assert bad["implausible_clock"] >= 1 and bad["bad_checksum"] == 1 and bad["bad_type"] == 1
    assert bad["bad_version"] == 1


def test_a_torn_file_and_an_empty_one(tmp_path):
    raw = tmp_path / "take.imucraw"
    data = _take(tmp_path, 2.0, seed=5)
    for cut in (len(data) - 7, 8, 30):
        raw.write_bytes(data[:cut])
        assert_same_samples(raw)
    raw.write_bytes(data[:100] + struct.pack("<I", 0) + data[104:])  # a corrupt record early on
    nodes, info = read_samples(raw)
    assert info["truncated"] and not nodes
    raw.write_bytes(b"not a raw file")
    with pytest.raises(ValueError, match="not an imucap raw file"):
        read_samples(raw)


def test_several_gateways_interleaved(tmp_path):
    """Three suits (gateway ids 1, 2, 3, each with its own clock and faults) in one file."""
    takes = []
    for gw, extra in ((1, {}), (2, {"restart_at_s": 2.0}), (3, {"clock_jump": (5.0, 3.0), "loss": 0.05})):
        data = _take(tmp_path / f"gw{gw}", 5.0, seed=20 + gw, gateway_id=gw, **extra)
        raw = tmp_path / f"gw{gw}.imucraw"
        raw.write_bytes(data)
        takes += [(p.recv_time + 0.0007 * gw, p) for p in read_raw(raw)]
    takes.sort(key=lambda x: x[0])
    raw = tmp_path / "three.imucraw"
    raw.write_bytes(RAW_MAGIC + b"".join(encode_record(RawPacket(p.kind, t, p.data)) for t, p in takes))
    info = assert_same_samples(raw)
    assert info["ingest"]["gateway_restarts"] == 1
    nodes, _ = read_samples(raw)
    assert sorted({n.gateway_id for n in nodes}) == [1, 2, 3]


def test_the_compiled_crcs_are_zlibs():
    import zlib

    from backend.ingest.raw_batch import crc32s

    rng = np.random.default_rng(4)
    buf = rng.integers(0, 256, 200_000).astype(np.uint8)
    starts = np.sort(rng.integers(0, 190_000, 3000))
    ends = starts + rng.integers(0, 1500, 3000)
    ends[:5] = starts[:5]  # empty spans
    want = [zlib.crc32(buf[a:b].tobytes()) for a, b in zip(starts.tolist(), ends.tolist(), strict=True)]
    np.testing.assert_array_equal(crc32s(buf, starts, ends), np.array(want, np.uint32), strict=True)
