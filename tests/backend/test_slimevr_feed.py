"""SlimeVR trackers through the ingest (real codec, real hub, real raw file, no sockets): boards
become gateways, trackers nodes that bring their orientation; bad input is counted, never a
crash or a NaN; a recording of SlimeVR datagrams reads back through the same codec."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.ingest import Ingest, IngestParams, RawWriter
from backend.ingest.slimevr_feed import GATEWAY_BASE, address_key
from backend.live.pipeline import LivePipeline
from backend.live.poses import PoseHub
from backend.live.wizard import CalibrationWizard
from backend.protocol import slimevr as sv
from backend.sessions.processing import process_nodes, read_samples
from backend.sessions.tracker_assignments import load_assignments, save_assignments
from fusion.math import quaternion as qt
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.slimevr_helpers import board_packets
from tests.fusion.test_mounting_calibration import Suit

MAC = bytes([0x10, 0x20, 0x30, 0x40, 0x50, 0x60])
MAC_TEXT = "10:20:30:40:50:60"
KEY = address_key("192.168.1.23", 50000)


def _yaw(deg: float) -> np.ndarray:
    return qt.from_axis_angle([0, 0, 1], math.radians(deg))


def _feed(ingest, packets, t0=1000.0, dt=0.01, key=KEY, replies=None):
    for k, data in enumerate(packets):
        ingest.slimevr.feed(data, t0 + k * dt, key, reply=None if replies is None else replies.append)


def _rotation(number: int, q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> bytes:
    return sv.encode_packet(sv.Rotation(0, q_wxyz), number)


def test_a_board_becomes_a_gateway_and_its_trackers_nodes_with_their_orientation():
    ingest = Ingest()
    batches, replies = [], []
    ingest.add_sample_listener(batches.append)
    quats = [_yaw(a) for a in range(0, 50, 5)]
    _feed(ingest, board_packets(MAC, quats, sensor=2), replies=replies)
    assert replies[0] == sv.HANDSHAKE_REPLY
    assert len(batches) == len(quats)
    b = batches[-1]
    assert GATEWAY_BASE <= b.gateway_id < GATEWAY_BASE + 4096 and b.node.tolist() == [2]
    np.testing.assert_allclose(b.q_world_sensor[0], quats[-1], atol=1e-6)  # wxyz, as sent
    # angular rate from consecutive quaternions: 5 deg per 10 ms about z
    np.testing.assert_allclose(b.gyr[0], [0, 0, math.radians(5) / 0.01], rtol=1e-3)
    # specific force at rest: +g along the sensor's up
    np.testing.assert_allclose(qt.rotate(quats[-1], b.acc[0]), [0, 0, 9.80665], atol=1e-6)
    assert (b.gateway_id, 2) in ingest.configs()
    assert ingest.slimevr.status()[0]["mac"] == MAC_TEXT
    # battery, signal and temperature reach the tracker's status
    n = len(quats) + 1
    more = [sv.Battery(3.75, 0.5), sv.SignalStrength(255, -60), sv.Temperature(2, 31.5)]
    _feed(ingest, [sv.encode_packet(p, n + k) for k, p in enumerate(more)], t0=1001.0)
    assert ingest.status[(b.gateway_id, 2)] == {
        "battery_mv": 3750,
        "battery_level": 0.5,
        "rssi_dbm": -60,
        "temperature_c": 31.5,
    }


def test_the_pipeline_takes_the_trackers_orientation_and_says_so():
    ingest = Ingest()
    ingest.slimevr.assign(MAC_TEXT, 0, "pelvis")
    pipe = LivePipeline(PoseHub(), ingest.configs)
    ingest.add_sample_listener(pipe.on_samples)
    quats = [_yaw(a) for a in range(0, 90, 10)]
    _feed(ingest, board_packets(MAC, quats))
    (node,) = pipe.nodes()
    assert node["orientation"] == "tracker" and node["segment"] == "pelvis" and node["in_skeleton"]
    np.testing.assert_allclose(pipe.q_world_sensor()["pelvis"], quats[-1], atol=1e-6)
    assert pipe.poses == len(quats) and pipe.nan_replaced == 0


def test_an_assignment_reaches_a_connected_board_and_its_reconnect():
    ingest = Ingest()
    _feed(ingest, board_packets(MAC, [_yaw(0)]))
    gid = ingest.slimevr.status()[0]["gateway_id"]
    assert ingest.configs()[(gid, 0)].segment is None
    ingest.slimevr.assign(MAC_TEXT, 0, "chest")
    assert ingest.configs()[(gid, 0)].segment == "chest"
    # the board comes back from another address (a new DHCP lease): same id, same segment
    _feed(ingest, board_packets(MAC, [_yaw(10)]), t0=2000.0, key=address_key("192.168.1.99", 4000))
    assert ingest.slimevr.status()[0]["gateway_id"] == gid and len(ingest.slimevr.boards) == 1
    assert ingest.configs()[(gid, 0)].segment == "chest"
    with pytest.raises(ValueError):
        ingest.slimevr.assign(MAC_TEXT, 0, "tail")


def test_bad_input_is_counted_by_reason_and_never_delivered():
    ingest = Ingest(IngestParams(max_gateways=4, gateway_timeout_s=30.0))
    batches = []
    ingest.add_sample_listener(batches.append)
    _feed(ingest, board_packets(MAC, [_yaw(0)]))
    nan_q, big_q = bytearray(_rotation(5)), bytearray(_rotation(6))
    nan_q[14:18] = b"\x7f\xc0\x00\x00"  # x = NaN
    big_q[26:30] = b"\x40\x00\x00\x00"  # w = 2.0
    _feed(ingest, [bytes(nan_q), bytes(big_q)], t0=1001.0)
    _feed(ingest, [b"\x01\x02", b"\x00\x00\x03\xe7" + bytes(8)], t0=1002.0)  # garbage, unknown type
    _feed(ingest, [_rotation(1)], t0=1003.0)  # a packet number gone back
    _feed(ingest, [_rotation(9)], t0=1004.0, key=address_key("10.0.0.9", 1234))  # never said hello
    # a handshake flood: 200 boards within one second from one address
    flood = [sv.encode_packet(sv.Handshake(mac=k.to_bytes(6, "big")), 0) for k in range(200)]
    _feed(ingest, flood, t0=1005.0, dt=0.005, key=address_key("10.0.0.66", 666))
    bad = ingest.stats.bad
    assert bad["slimevr_bad_quaternion"] == 2
    assert bad["slimevr_too_short"] == 1 and bad["slimevr_unknown_type"] == 1
    assert bad["slimevr_stale_packet"] == 1 and bad["slimevr_no_handshake"] == 1
    assert bad["slimevr_handshake_flood"] > 100
    assert ingest.n_gateways <= 4 and len(ingest.slimevr.boards) <= 16
    assert len(batches) == 1 and all(np.isfinite(b.q_world_sensor).all() for b in batches)


def test_a_recording_of_slimevr_datagrams_reads_back_and_processes(tmp_path):
    ingest = Ingest()
    raw = tmp_path / "raw.bin"
    quats = np.array([_yaw(a) for a in np.linspace(0, 60, 61)])
    with RawWriter(raw) as w:
        ingest.add_raw_listener(w)
        _feed(ingest, board_packets(MAC, quats, sensor=1) + [b"garbage!!"])
    nodes, info = read_samples(raw, tracker_assignments={MAC_TEXT: {1: "pelvis"}})
    (ns,) = nodes
    assert (ns.segment, ns.node) == ("pelvis", 1)
    assert info["ingest"]["bad_by_reason"] == {"slimevr_too_short": 1}
    np.testing.assert_allclose(ns.q_world_sensor, quats, atol=1e-6)
    p = process_nodes(nodes)
    q_pelvis = p.q_world_segment[:, p.segments.index("pelvis")]
    sent = quats[np.clip(np.round(p.t / 0.01).astype(int), 0, len(quats) - 1)]
    assert np.degrees(qt.angle_between(q_pelvis, sent)).max() < 1.0


def test_assignments_are_kept_on_disk_and_an_unreadable_file_is_ignored(tmp_path):
    a = {MAC_TEXT: {0: "pelvis", 3: "foot_r"}, "aa:bb:cc:dd:ee:ff": {1: "head"}}
    save_assignments(tmp_path, a)
    assert load_assignments(tmp_path) == a
    (tmp_path / "slimevr_trackers.json").write_text('{"boards": {"x": {"0": "tail", "1": "chest"}}}')
    assert load_assignments(tmp_path) == {"x": {1: "chest"}}  # the unknown segment left out
    (tmp_path / "slimevr_trackers.json").write_text("{not json")
    assert load_assignments(tmp_path) == {}


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.sampled_from([int(t) for t in sv.PacketType]), st.binary(max_size=80)), max_size=20)
)
def test_any_packets_from_a_board_never_raise_nor_deliver_a_non_finite_sample(packets):
    ingest = Ingest(IngestParams(gateway_timeout_s=30.0))
    batches = []
    ingest.add_sample_listener(batches.append)
    _feed(ingest, board_packets(MAC, [_yaw(0)]), replies=[])
    data = [struct.pack(">iq", t, 2 + k) + body for k, (t, body) in enumerate(packets)]
    _feed(ingest, data, t0=1001.0, replies=[])
    for b in batches:
        assert np.isfinite(b.q_world_sensor).all() and np.isfinite(b.acc).all() and np.isfinite(b.gyr).all()
    assert ingest.stats.listener_errors == 0


def test_the_wizard_calibrates_trackers_from_their_own_orientations():
    """A suit of 15 trackers (each its own heading, known mountings) in an N-pose then a walk,
    sent as the firmware sends it (a bundle of rotations and linear accelerations a tick): the
    wizard finds the mountings from the trackers' quaternions, without a magnetometer."""
    suit = Suit(3)
    q_np, acc_np = suit.npose(T=300)
    q_w, acc_w = suit.walk()
    q, acc = np.concatenate([q_np, q_w]), np.concatenate([acc_np, acc_w])
    lin = acc - qt.rotate(qt.conj(q), np.array([0.0, 0.0, 9.80665]))  # what the firmware sends
    ingest, wizard = Ingest(), CalibrationWizard()
    for s, seg in enumerate(BODY_SEGMENTS):
        ingest.slimevr.assign(MAC_TEXT, s, seg)
    ingest.add_sample_listener(wizard.on_samples)
    _feed(ingest, board_packets(MAC, []))
    wizard.begin("calibration", None)
    for k in range(len(q)):
        if k in (1, 300):  # as the calibration routes do: the nodes' segments, then the step
            wizard.set_configs(ingest.configs())
            wizard.start_step(*(("npose", 2.5) if k == 1 else ("walk", (len(q) - 302) / 100.0)))
        items = []
        for s in range(len(BODY_SEGMENTS)):
            items += [sv.Rotation(s, tuple(q[k, s])), sv.Acceleration(s, tuple(lin[k, s]))]
        ingest.slimevr.feed(sv.encode_packet(sv.Bundle(tuple(items)), k + 1), 1000.0 + 0.01 * (k + 1), KEY)
    wizard.set_configs(ingest.configs())
    res = wizard.compute()
    assert wizard.own_orientation() is not None and res.quality["heading"]["mode"] == "per_node"
    err = np.degrees(qt.angle_between(res.q_segment_sensor, suit.q_seg_sensor))
    print("mounting error, deg: max", err.max().round(3), "median", np.median(err).round(3))
    assert err.max() < 2.0, err.round(2)


def test_unnumbered_packets_pass_as_slimevr_server_lets_them():
    ingest = Ingest()
    batches = []
    ingest.add_sample_listener(batches.append)
    _feed(ingest, board_packets(MAC, [_yaw(0), _yaw(10)]) + [_rotation(0, _yaw(20)), _rotation(0, _yaw(30))])
    assert len(batches) == 4 and not ingest.stats.bad


def test_a_linear_acceleration_is_paired_with_the_next_rotation_while_fresh():
    ingest = Ingest()
    batches = []
    ingest.add_sample_listener(batches.append)
    q = _yaw(30)
    lin = (1.0, -2.0, 0.5)  # m/s^2, sensor frame, gravity removed (as the firmware sends it)
    packets = board_packets(MAC, [q]) + [
        sv.encode_packet(sv.Acceleration(0, lin), 2),
        _rotation(3, q),  # 10 ms later: paired
    ]
    _feed(ingest, packets)
    _feed(ingest, [_rotation(4, q)], t0=1001.0)  # a second later: the acceleration is stale
    g_sensor = qt.rotate(qt.conj(q), [0, 0, 9.80665])
    np.testing.assert_allclose(batches[1].acc[0], np.add(lin, g_sensor), atol=1e-5)
    np.testing.assert_allclose(batches[2].acc[0], g_sensor, atol=1e-9)


def test_a_trackers_peak_angular_rate_is_held_for_half_a_second_then_drops():
    """``rate_rad_s`` of the status: the largest rate of the last 0.5 s, 0 once it is older."""
    ingest = Ingest()
    quats = [_yaw(0), _yaw(0), _yaw(5.7), _yaw(5.7), _yaw(5.7)]  # 0.1 rad in 0.01 s: 10 rad/s once
    _feed(ingest, board_packets(MAC, quats, sensor=0))  # at 1000.00 .. 1000.05 s

    def rate(now: float) -> float:
        return ingest.slimevr.status(now)[0]["trackers"][0]["rate_rad_s"]

    assert rate(1000.06) == pytest.approx(math.radians(5.7) / 0.01, rel=1e-6)
    assert rate(1000.5) == pytest.approx(math.radians(5.7) / 0.01, rel=1e-6)  # held
    assert rate(1000.6) == 0.0  # older than 0.5 s
    _feed(ingest, [_rotation(10, _yaw(5.7))], t0=1000.8)  # still: the hold has run out, 0 now
    assert rate(1000.8) == 0.0
