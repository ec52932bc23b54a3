"""Fuzzing the running ingest with a real suit's traffic (complements test_ingest_fuzz.py): random
and mutated datagrams and CAN frames, interleaved with a
suit's valid traffic. No exception escapes, every bad packet is counted once under the reason
the codec gives, and the valid traffic still arrives complete.

(The million-packet run is ``benchmarks/fuzz_ingest.py``; here a modest example count.)
"""

import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.ingest import Ingest
from backend.protocol import can_codec
from backend.protocol.layout import DecodeError, NodeConfig
from backend.protocol.udp_codec import decode_datagram
from backend.suit.virtual_suit import SuitParams, VirtualSuit

N_VALID = 30  # valid datagrams (or CAN samples) per example
#: the tests' hypothesis settings (the suits' traffic is a module fixture)
FUZZ = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def valid_udp():
    suit = VirtualSuit.from_bvh(params=SuitParams(rate_hz=100, loop=False, jitter_s=0.0, seed=7))
    return [p.payload for p in suit.packets("udp", duration_s=N_VALID / 100)], suit.n_nodes


@pytest.fixture(scope="module")
def valid_can():
    suit = VirtualSuit.from_bvh(params=SuitParams(rate_hz=100, loop=False, jitter_s=0.0, seed=8))
    return [p.payload for p in suit.packets("can", duration_s=N_VALID / 100)], suit.n_nodes


def _recrc(b: bytes) -> bytes:
    body = bytes(b[:-4])
    return body + zlib.crc32(body).to_bytes(4, "little")


def _codec_reason(data: bytes):
    try:
        decode_datagram(data)
    except DecodeError as exc:
        return exc.reason.value
    return None


@st.composite
def hostile_datagram(draw, valid):
    """Random bytes, or a valid datagram mutated (bytes set, cut, extended, CRC re-made).
    A mutant that would decode is moved to another gateway id: a well-formed packet
    claiming to be the suit's gateway is indistinguishable from it (UDP has no sender
    authentication), so only the others can be asked not to disturb the suit's stream."""
    if draw(st.booleans()):
        return draw(st.binary(max_size=1600))
    b = bytearray(draw(st.sampled_from(valid)))
    for _ in range(draw(st.integers(1, 6))):  # XOR: always a change (an exact replay of a valid
        i = draw(st.integers(0, len(b) - 1))  # datagram is indistinguishable from it)
        b[i] ^= draw(st.integers(1, 255))
    cut = draw(st.sampled_from(["none", "cut", "extend"]))
    if cut == "cut":
        b = b[: draw(st.integers(0, len(b)))]
    elif cut == "extend":
        b += draw(st.binary(min_size=1, max_size=64))
    if len(b) >= 28 and draw(st.booleans()):
        b[6:8] = draw(st.integers(2, 0xFFFF)).to_bytes(2, "little")  # never the suit's gateway 1
        b = bytearray(_recrc(b))
    return bytes(b)


def _drawn_between(data, valid, items):
    """Up to 60 of ``items`` (a strategy) drawn, each before one of the ``valid`` packets:
    a list per valid packet, of the items to feed before it."""
    pairs = data.draw(st.lists(st.tuples(st.integers(0, len(valid) - 1), items), max_size=60))
    out = [[] for _ in range(len(valid))]
    for i, item in pairs:
        out[i].append(item)
    return out


def _complete(ingest, n_nodes, n_ticks, gateway_id):
    nodes = ingest.stats.nodes
    for n in range(n_nodes):
        s = nodes[(gateway_id, n)]
        assert s.received == n_ticks and s.lost == 0 and s.duplicates == 0 and s.late == 0, (n, s)


@FUZZ
@given(data=st.data())
def test_hostile_datagrams_are_counted_and_valid_traffic_arrives(valid_udp, data):
    valid, n_nodes = valid_udp
    ingest = Ingest()
    expected = {}
    t = 1000.0
    hostile = _drawn_between(data, valid, hostile_datagram(valid))
    for pkt, bads in zip(valid, hostile):
        for bad in bads:
            reason = _codec_reason(bad)
            if reason is not None:
                expected[reason] = expected.get(reason, 0) + 1
            ingest.feed_datagram(bad, t)  # must not raise
        ingest.feed_datagram(pkt, t)
        t += 0.01
    ingest.flush(t + 1.0, force=True)
    assert dict(ingest.stats.bad) == expected
    n_samples = sum(1 for p in valid if decode_datagram(p).type.name == "SAMPLES")
    _complete(ingest, n_nodes, n_samples, 1)
    snap = ingest.stats.snapshot()
    assert snap["bad_by_reason"] == dict(sorted(expected.items()))


@st.composite
def bad_can_frame(draw):
    """A frame that breaks the protocol: unknown kind, wrong length, wrong version/ranges/
    reserved bits, remote/error frame, 29-bit id, id > 0x7FF."""
    what = draw(
        st.sampled_from(["kind", "length", "config", "flags", "remote", "error", "extended", "big_id"])
    )
    node = draw(st.integers(0, 63))
    if what == "kind":
        kind = draw(st.sampled_from([6, 7] + list(range(9, 32))))
        return (kind << 6 | node, draw(st.binary(max_size=64)), {})
    if what == "length":
        kind = draw(st.sampled_from([0, 1, 2, 3, 4, 5, 8]))
        right = 24 if kind == 8 else 8
        n = draw(st.integers(0, 64).filter(lambda n: n != right))
        return (kind << 6 | node, draw(st.binary(min_size=n, max_size=n)), {"is_fd": n > 8})
    if what == "config":
        body = bytearray(can_codec.encode_config(NodeConfig(node)).data)
        i = draw(st.sampled_from([0, 2, 3, 4, 5]))  # version, ranges, mag mode, flags
        body[i] = draw(st.integers(4 if i in (2, 3) else 2, 255))
        return (5 << 6 | node, bytes(body), {})
    if what == "flags":
        body = bytearray(24)
        body[3] = draw(st.integers(1, 255))  # reserved byte of an FD sample
        return (8 << 6 | node, bytes(body), {"is_fd": True})
    if what == "remote":
        return (1 << 6 | node, b"", {"is_remote_frame": True})
    if what == "error":
        return (0, b"", {"is_error_frame": True})
    if what == "extended":
        return (draw(st.integers(0, 0x1FFFFFFF)), draw(st.binary(max_size=8)), {"is_extended_id": True})
    return (draw(st.integers(0x800, 0xFFFF)), draw(st.binary(max_size=8)), {})


@FUZZ
@given(data=st.data())
def test_bad_can_frames_on_the_suit_bus_are_counted_and_samples_arrive(valid_can, data):
    frames, n_nodes = valid_can
    ingest = Ingest()
    expected = {}
    t = 1000.0
    bad = _drawn_between(data, frames, bad_can_frame())
    for f, bads in zip(frames, bad):
        for arb, payload, flags in bads:
            try:
                can_codec.decode_frame(
                    arb,
                    payload,
                    is_extended_id=flags.get("is_extended_id", False),
                    is_remote_frame=flags.get("is_remote_frame", False),
                    is_error_frame=flags.get("is_error_frame", False),
                )
            except DecodeError as exc:
                expected[exc.reason.value] = expected.get(exc.reason.value, 0) + 1
            else:
                raise AssertionError(f"the strategy made a valid frame: {arb:#x} {payload!r} {flags}")
            ingest.feed_can(arb, payload, recv_time=t, **flags)
        ingest.feed_can(f.arbitration_id, f.data, recv_time=t, is_fd=f.is_fd)
        t += 0.0001
    assert dict(ingest.stats.bad) == expected
    _complete(ingest, n_nodes, N_VALID, 256)
    assert ingest.stats.incomplete == 0


@FUZZ
@given(data=st.data())
def test_random_can_frames_on_another_bus_never_escape(valid_can, data):
    frames, n_nodes = valid_can
    ingest = Ingest()
    frame = st.tuples(
        st.integers(-5, 0x900), st.binary(max_size=64), st.booleans(), st.booleans(), st.booleans()
    )
    noise = _drawn_between(data, frames, frame)
    for f, extra in zip(frames, noise):
        for arb, payload, fd, ext, rtr in extra:
            ingest.feed_can(
                arb,
                payload,
                recv_time=1000.0,
                is_fd=fd,
                is_extended_id=ext,
                is_remote_frame=rtr,
                gateway_id=257,
            )
        ingest.feed_can(f.arbitration_id, f.data, recv_time=1000.0, is_fd=f.is_fd)
    _complete(ingest, n_nodes, N_VALID, 256)
    assert ingest.stats.listener_errors == 0
