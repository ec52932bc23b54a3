"""The virtual suit performs the calibration wizard's actions (scripted motion mode)."""

import numpy as np
import pytest


def test_perform_switches_the_actor_and_runs_past_the_clip(small_suit_factory):
    suit = small_suit_factory(rate_hz=100)
    assert suit.action is None
    suit.generate(120)
    k = suit.perform("npose")
    assert k == 120 and suit.action == "npose"
    T = 1200  # beyond the end of the (non-looping) captured clip: the actor keeps standing
    rec = suit.generate(T)
    assert rec.shape == (T, suit.n_nodes)
    tr = suit.truth()
    gyr_true = tr["gyr_true"][-500:]
    assert np.abs(gyr_true).max() < 1e-9
    # what goes on the wire is still quantised, noisy sensor data
    assert rec["gyr"].dtype == np.int16 and np.any(rec["gyr"][-500:] != 0)


def test_perform_while_packets_flow(small_suit_factory):
    suit = small_suit_factory(rate_hz=100)
    n = 0
    for _pkt in suit.packets("udp", duration_s=3.0):
        n += 1
        if n == 50:
            suit.perform("walk")
    assert n > 50 and suit.action == "walk"
    tr = suit.truth()
    assert np.all(np.isfinite(tr["acc_true"]))


def test_unknown_action(small_suit_factory):
    suit = small_suit_factory()
    with pytest.raises(ValueError, match="unknown action"):
        suit.perform("cartwheel")


def test_action_time_is_on_the_servers_sample_clock(small_suit_factory):
    # the wizard opens a demo step's window at suit.action_time_s(k): on the clock a server
    # gives the suit's samples, when the actor has blended into the action
    from backend.ingest import Ingest

    suit = small_suit_factory(rate_hz=100)
    ing, times = Ingest(), []
    ing.add_sample_listener(lambda b: times.append(b.t))
    for pkt in suit.packets("udp", duration_s=1.0):
        ing.feed_datagram(pkt.payload)
    ing.flush(force=True)
    assert np.concatenate(times).max() == pytest.approx(suit.action_time_s(99), abs=1e-6)  # the last tick

    suit = small_suit_factory(rate_hz=100)
    suit.generate(100)
    k = suit.perform("walk")
    suit.generate(600)
    tr = suit.truth()
    pelvis = tr["p_world_joint"][:, list(tr["segments"]).index("pelvis"), :2]
    go = int(round((suit.action_time_s(k) - suit.gateway_t0_us * 1e-6) * 100))  # the tick it means
    assert go == k + 100  # after the 1-s blend
    moved = np.linalg.norm(pelvis - pelvis[k], axis=1)
    assert moved[k:go].max() < 0.02  # still standing until then (the walk's window opens here)
    assert moved[go + 150] > 0.3  # walking 1.5 s later
