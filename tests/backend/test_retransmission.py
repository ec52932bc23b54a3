"""Retransmission of lost datagrams (protocol v1 NACK): the codec, the jitter buffer's
requests, the suit answering them over real sockets, and the ingest end to end."""

import asyncio
import socket
import time
import zlib

import numpy as np
import pytest

from backend.ingest import Ingest, IngestParams, TimingParams, UdpSource
from backend.ingest.timing import ReorderBuffer
from backend.protocol.layout import NACK_DTYPE, UDP_MAX_NACK, DecodeError, MsgType, Reason
from backend.protocol.udp_codec import decode_datagram, encode_nack
from backend.suit.senders import UdpSender
from backend.suit.virtual_suit import SuitParams, VirtualSuit


def test_nack_round_trip_and_bad_nacks():
    dg = decode_datagram(encode_nack(7, 3, [(10, 2), (0xFFFFFFFF, 1)]))
    assert dg.type is MsgType.NACK and dg.gateway_id == 7 and dg.seq == 3
    assert dg.records.tolist() == [(10, 2, 0), (0xFFFFFFFF, 1, 0)]
    with pytest.raises(ValueError):
        encode_nack(7, 0, [])
    with pytest.raises(ValueError):
        encode_nack(7, 0, [(1, 1)] * (UDP_MAX_NACK + 1))
    with pytest.raises(ValueError):
        encode_nack(7, 0, [(1, 0)])
    # an empty range or reserved bytes set: rejected with a reason
    good = bytearray(encode_nack(7, 0, [(5, 1)]))
    rec = np.frombuffer(bytes(good[24:32]), NACK_DTYPE)[0]
    assert int(rec["first"]) == 5

    def recrc(b):
        b[-4:] = (zlib.crc32(bytes(b[:-4])) & 0xFFFFFFFF).to_bytes(4, "little")
        return bytes(b)

    empty = bytearray(good)
    empty[28:30] = (0).to_bytes(2, "little")
    with pytest.raises(DecodeError) as e:
        decode_datagram(recrc(empty))
    assert e.value.reason is Reason.BAD_LENGTH
    reserved = bytearray(good)
    reserved[30] = 1
    with pytest.raises(DecodeError) as e:
        decode_datagram(recrc(reserved))
    assert e.value.reason is Reason.BAD_FLAGS


def test_a_gap_is_requested_once_then_again_halfway_through_the_buffer():
    rb = ReorderBuffer(0.02, request_missing=64)
    assert rb.push(0, "d0", 0.0) == ["d0"]
    assert rb.push(3, "d3", 0.001) == []  # 1 and 2 missing
    assert rb.take_requests() == [(1, 2)]
    assert rb.push(5, "d5", 0.002) == []  # 4 missing too; 1-2 are not asked for twice
    assert rb.take_requests() == [(4, 1)]
    assert rb.due() == pytest.approx(0.011)  # the retry of 1-2 (asked at 0.001 + 0.01)
    assert rb.flush(0.0105) == [] and rb.take_requests() == []
    assert rb.flush(0.0112) == [] and rb.take_requests() == [(1, 2)]  # still missing: once more
    assert rb.flush(0.013) == [] and rb.take_requests() == [(4, 1)]
    assert rb.flush(0.02) == [] and rb.take_requests() == []  # no third request
    assert rb.push(1, "d1", 0.0205) == ["d1"]
    assert rb.push(2, "d2", 0.0206) == ["d2", "d3"]
    assert (rb.requested, rb.recovered, rb.lost) == (3, 2, 0)
    # 4 never comes: the buffer gives it up, and a copy that comes after that is dropped
    assert rb.flush(0.03) == ["d5"] and rb.lost == 1
    assert rb.push(4, "d4 late", 0.031) == [] and rb.too_late == 1
    assert rb.was_requested(4) and not rb.was_requested(5)
    # a copy of one delivered in time is passed on (its samples count as duplicates)
    assert rb.push(2, "d2 again", 0.032) == ["d2 again"]


def test_an_outage_or_no_buffer_asks_for_nothing():
    rb = ReorderBuffer(0.02, request_missing=8)
    rb.push(0, "d0", 0.0)
    rb.push(20, "d20", 0.001)  # 19 missing: an outage, the gateway's history will not help
    assert rb.take_requests() == [] and rb.requested == 0
    rb = ReorderBuffer(0.0, request_missing=8)  # no jitter buffer: nothing to wait with
    rb.push(0, "d0", 0.0)
    assert rb.push(2, "d2", 0.001) == ["d2"] and rb.take_requests() == [] and rb.lost == 1


def test_a_nack_sent_to_the_server_is_a_bad_packet():
    ingest = Ingest()
    ingest.feed_datagram(encode_nack(1, 0, [(3, 1)]))
    assert ingest.stats.bad[Reason.BAD_TYPE.value] == 1


@pytest.fixture(scope="module")
def suit_factory():
    base = VirtualSuit.from_bvh(params=SuitParams(rate_hz=100, loop=True, jitter_s=0.0, seed=1))
    return lambda: VirtualSuit(base.motion, base.params)


def test_the_suit_sends_asked_for_datagrams_again_unchanged(suit_factory):
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(2.0)
    sender = UdpSender(*server.getsockname(), history=4)
    try:
        sent = {}
        suit = suit_factory()
        for pkt in suit.packets("udp", duration_s=0.1):
            sender(pkt.payload)
            sent[decode_datagram(pkt.payload).seq] = pkt.payload
        got = [server.recvfrom(2048) for _ in sent]
        addr = got[0][1]
        newest = sorted(sent)[-4:]
        server.sendto(encode_nack(1, 0, [(newest[0], 2), (sorted(sent)[0], 1)]), addr)
        server.sendto(b"not a nack", addr)
        assert sender.wait(0.2) is False
        again = [server.recvfrom(2048)[0] for _ in range(2)]
        assert again == [sent[newest[0]], sent[newest[1]]]
        assert (sender.nacks, sender.resent, sender.not_in_history, sender.bad_requests) == (1, 2, 1, 1)
    finally:
        sender.close()
        server.close()


@pytest.mark.parametrize("nack", [True, False], ids=["nack", "no-nack"])
def test_lost_datagrams_come_back_through_a_lossy_relay(nack, suit_factory):
    """suit -> relay (20 % loss both ways) -> UdpSource: with NACKs most lost datagrams still
    arrive in the jitter buffer's time; without, none do."""
    from backend.testing.fault_relay import FaultParams, FaultRelay

    async def main():
        ingest = Ingest(IngestParams(timing=TimingParams(jitter_buffer_s=0.1)))
        src = UdpSource(ingest, "127.0.0.1", 0, nack=nack)
        await src.start()
        relay = FaultRelay(src.address, FaultParams(loss=0.2, spare_first=2, seed=5))
        await relay.start()
        sender = UdpSender(*relay.address)
        suit = suit_factory()

        def send():
            t0 = time.monotonic()
            for pkt in suit.packets("udp", duration_s=2.0):
                wait = t0 + pkt.send_time / 4 - time.monotonic()
                if wait > 0:
                    sender.wait(wait)
                sender(pkt.payload)
            sender.wait(0.3)

        await asyncio.get_running_loop().run_in_executor(None, send)
        await asyncio.sleep(0.2)
        await relay.stop()
        await src.stop()
        sender.close()
        return ingest.stats, relay.counts

    stats, relay = asyncio.run(main())
    snap = stats.snapshot()
    for key in ("datagrams_requested", "datagrams_recovered", "datagrams_too_late", "nacks_sent"):
        assert key in snap
    assert relay.lost > 20
    if nack:
        assert stats.nacks_sent > 0 and stats.datagrams_requested >= 0.5 * relay.lost
        assert stats.datagrams_recovered > 0.5 * stats.datagrams_requested
        assert stats.datagrams_lost < 0.3 * relay.lost
    else:
        assert stats.nacks_sent == 0 and stats.datagrams_requested == 0 and relay.replies == 0
        assert stats.datagrams_lost >= relay.lost - 2
