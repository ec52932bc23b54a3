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
    for pkt in suit.packets("udp", duration_s=3.0):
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
