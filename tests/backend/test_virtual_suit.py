import numpy as np
import pytest

from backend.ingest import Ingest
from fusion.math import quaternion as quat
from tests.fusion.test_motion_imu import integrate


def test_integrating_the_measured_gyro_minus_its_bias_follows_the_truth(small_suit_factory):
    suit = small_suit_factory(rate_hz=100, hands=True)
    suit.generate(suit.motion.n_samples)
    tr = suit.truth()
    gyr = tr["gyr"] / tr["gyr_scale"] - tr["gyr_bias"]  # undo eq. 1's scale and bias; noise stays
    q = integrate(tr["q_world_sensor"][0], gyr[1:], 0.01)
    err = np.degrees(quat.angle_between(q, tr["q_world_sensor"][1:]))
    assert err.max() < 2.0  # 8 s of white noise only
    # while the raw gyro (with its ~1 deg/s turn-on bias) drifts visibly
    q_raw = integrate(tr["q_world_sensor"][0], tr["gyr"][1:], 0.01)
    assert np.degrees(quat.angle_between(q_raw, tr["q_world_sensor"][1:]))[-1].max() > 3.0


def test_at_rest_the_suit_reads_gravity_within_noise(small_suit_factory):
    suit = small_suit_factory()
    suit.generate(100)
    tr = suit.truth()
    # the CMU take starts standing: the pelvis accelerometer norm is about g
    acc = tr["acc"][:20, 0]
    assert abs(np.linalg.norm(acc, axis=-1).mean() - 9.81) < 1.5
    np.testing.assert_allclose(np.linalg.norm(tr["mag"], axis=-1).mean(), 50.0, atol=1.0)


def test_suit_sends_hello_status_and_saturation_flags(small_suit_factory):
    suit = small_suit_factory(rate_hz=200, hands=True)
    ing = Ingest()
    got = []
    ing.add_sample_listener(got.append)
    for p in suit.packets("udp", duration_s=2.0):
        ing.feed_datagram(p.payload, p.send_time)
    ing.flush(force=True)
    assert len(ing.status) == 45 and all(3300 <= s["battery_mv"] <= 4100 for s in ing.status.values())
    st = np.concatenate([b.status for b in got])
    # at 200 Hz the AK8963 (100 Hz) gives a fresh reading every other sample
    assert 0.45 < (st & 1).mean() < 0.55
    assert {c.segment for c in ing.configs().values()} == set(suit.motion.segments)


def test_can_packets_include_config_and_status(small_suit_factory):
    suit = small_suit_factory()
    ing = Ingest()
    for p in suit.packets("can", duration_s=0.5):
        f = p.payload
        ing.feed_can(f.arbitration_id, f.data, recv_time=p.send_time, is_fd=f.is_fd)
    assert len(ing.configs()) == 15 and len(ing.status) == 15
    assert ing.stats.bad_total == 0
    assert sum(s.received for s in ing.stats.nodes.values()) == 15 * 50


def test_batched_datagrams_carry_several_samples_per_node(small_suit_factory):
    from tests.backend.conftest import reconstruct

    suit = small_suit_factory(batch_samples=4, hands=True)  # 4 x 45 records: split over 3 datagrams
    ing = Ingest()
    got = []
    ing.add_sample_listener(got.append)
    n_dg = 0
    for p in suit.packets("udp", duration_s=1.0):
        ing.feed_datagram(p.payload, p.send_time)
        n_dg += 1
    ing.flush(force=True)
    per_node = reconstruct(got, suit.n_nodes)
    tr = suit.truth()
    for n, d in per_node.items():
        np.testing.assert_array_equal(d["counter"] - tr["counter"][0, n], np.arange(100))
        # the first datagram of a batch is built after its newest samples: the anchoring (a
        # minimum filter) settles within the first batches
        np.testing.assert_allclose(np.diff(d["t"][8:]), 0.01, atol=2e-5)  # <= 200 ppm x 40 ms creep
        assert np.all(np.diff(d["t"]) > 0)
    assert n_dg == 25 * 3 + 2 * 1  # 25 batches of 180 records (65 + 65 + 50), hello + status


def test_magnetometer_changes_only_when_fresh_at_200_hz(small_suit_factory):
    suit = small_suit_factory(rate_hz=200)
    rec = np.concatenate([suit.generate(131) for _ in range(3)])  # chunk boundaries not on a fresh tick
    changed = np.any(rec["mag"][1:] != rec["mag"][:-1], axis=-1)
    fresh = (rec["status"][1:] & 1).astype(bool)
    assert not np.any(changed & ~fresh)
    assert changed[fresh].mean() > 0.9


def _fused(tr):
    from fusion.orientation import estimate_orientation

    return estimate_orientation(tr["gyr"], tr["acc"], tr["mag"], rate_hz=float(tr["rate_hz"]))


def test_a_yaw_drift_turns_the_fused_heading_and_nothing_else(small_suit_factory):
    fused = []
    for drift in (0.0, 2.0):  # the same suit (seed) with and without the drift
        suit = small_suit_factory(yaw_drift_deg_s=drift, still_s=8.0)
        suit.generate(800)  # 8 s standing still in the N-pose
        tr = suit.truth()
        fused.append(_fused(tr))
    d = quat.mul(fused[1], quat.conj(fused[0]))[-50:]  # world-frame difference
    yaw = np.degrees(quat.heading(d))
    # the filter follows the turning field, behind it (it weighs the gyro, which saw no turn)
    assert np.all((yaw > 0.4 * 2.0 * tr["t"][-50:, None]) & (yaw < 2.0 * tr["t"][-50:, None])), yaw.mean(
        axis=0
    )
    tilt = np.degrees(quat.angle(quat.mul(quat.from_heading(-np.radians(yaw)), d)))
    assert tilt.max() < 1.0


def test_a_strap_slip_turns_one_node_on_its_segment(small_suit_factory):
    fused = []
    for slip in (None, ("thigh_l", 30.0, 3.0)):
        suit = small_suit_factory(strap_slip=slip, still_s=8.0)
        suit.generate(800)
        fused.append(_fused(suit.truth()))
    j = list(suit.motion.segments).index("thigh_l")
    # the slipped node reads as the same segment seen through the slipped mounting
    for t_s, k in ((2.0, 150), (8.0, 790)):
        q_ss, q_ss0 = suit.q_segment_sensor_at(t_s)[j], suit.q_segment_sensor_at(0.0)[j]
        seg_slipped = quat.mul(fused[1][k, j], quat.conj(q_ss))
        seg_clean = quat.mul(fused[0][k, j], quat.conj(q_ss0))
        assert np.degrees(quat.angle_between(seg_slipped, seg_clean)) < 1.0
    assert np.degrees(quat.angle_between(suit.q_segment_sensor_at(8.0)[j], q_ss0)) > 29.0
    others = [i for i in range(suit.n_nodes) if i != j]
    assert np.degrees(quat.angle_between(fused[1][:, others], fused[0][:, others])).max() < 1e-6


def test_a_strap_slip_on_a_segment_without_a_node_is_refused(small_suit_factory):
    with pytest.raises(ValueError, match="carries no node"):
        small_suit_factory(strap_slip=("tail", 30.0, 1.0))


def test_a_magnetic_disturbance_adds_a_world_fixed_field_at_one_node_for_a_while(small_suit_factory):
    mags = []
    for dist in (None, ("hand_r", 40.0, 2.0, 3.0)):  # the same suit (seed) with and without it
        suit = small_suit_factory(mag_disturbance=dist)
        suit.generate(800)
        tr = suit.truth()
        mags.append(tr["mag"])
    j = list(suit.motion.segments).index("hand_r")
    extra_world = quat.rotate(tr["q_world_sensor"], mags[1] - mags[0])  # (T, N, 3) uT
    during = (tr["t"] >= 2.0) & (tr["t"] < 5.0)
    np.testing.assert_allclose(extra_world[during, j], np.tile([40.0, 0, 0], (during.sum(), 1)), atol=4.0)
    assert np.abs(extra_world[~during]).max() < 1e-9
    others = [i for i in range(suit.n_nodes) if i != j]
    assert np.abs(extra_world[:, others]).max() < 1e-9


def test_a_magnetic_disturbance_on_a_segment_without_a_node_is_refused(small_suit_factory):
    with pytest.raises(ValueError, match="carries no node"):
        small_suit_factory(mag_disturbance=("tail", 40.0, 1.0, 2.0))
