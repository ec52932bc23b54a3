"""The legs measured from a walk (:mod:`fusion.skeleton.walk_legs`) on the virtual suit's scripted
walk: the demo actor, and the same actor scaled down, whose true legs are known. The orientations
are the true ones (the whole chain, calibration included, is in test_actor_walk_estimate.py); the
feet's signals are the suit's, with its sensor errors."""

from __future__ import annotations

import numpy as np
import pytest

from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit
from fusion.simulation.bvh import guess_unit_m, parse_bvh
from fusion.simulation.motion_imu import MotionImuParams, suit_motion
from fusion.skeleton.walk_legs import WalkLegs, WalkLegsError, legs_from_walk
from tests.backend.walk_truth import true_legs

RATE = 100
LEGS = ("pelvis", "thigh_l", "shank_l", "thigh_r", "shank_r")


def _unit_m(scale: float) -> float:
    return scale * guess_unit_m(parse_bvh(DEMO_MOTION.read_text()))


def _suit(scale: float) -> VirtualSuit:
    bvh = parse_bvh(DEMO_MOTION.read_text())
    mp = MotionImuParams(rate_hz=RATE, unit_m=_unit_m(scale))
    return VirtualSuit(
        suit_motion(bvh, mp, rng=np.random.default_rng(4)), SuitParams(seed=4, record_truth=True)
    )


def _measure(suit: VirtualSuit, action: str = "walk"):
    suit.generate(100)
    suit.perform("npose")
    suit.generate(200)
    k = suit.perform(action)
    suit.generate(700)
    tr = suit.truth()
    segs = list(tr["segments"])
    go = int(round((suit.action_time_s(k) - suit.gateway_t0_us * 1e-6) * RATE))
    sl = slice(go - 50, go + 650)  # standing, the walk, standing again
    feet = [segs.index("foot_l"), segs.index("foot_r")]
    q = {s: tr["q_world_segment"][sl, segs.index(s)] for s in LEGS}
    gyr = tr["gyr"][sl][:, feet] - tr["gyr_bias"][sl][:, feet]  # the still step's bias removed
    return legs_from_walk(q, gyr, tr["acc"][sl][:, feet], tr["q_world_sensor"][sl][:, feet], rate_hz=RATE)


@pytest.mark.parametrize("scale", [1.0, 0.8])
def test_the_walk_measures_the_legs_of_actors_of_two_heights(scale):
    suit = _suit(scale)
    legs = _measure(suit)
    truth = true_legs(_unit_m(scale))
    # the scripted walk's steps are 0.4 m whatever the legs: only the legs' angles tell them apart
    assert legs.leg_m == pytest.approx(truth["vertical_m"], rel=0.03)
    assert legs.leg_sd_m < 0.02 and len(legs.steps_m) == 5
    assert np.abs(legs.steps_m) == pytest.approx(0.4, abs=0.04)
    assert WalkLegs.from_quality(legs.quality()).height_m == pytest.approx(legs.height_m, abs=1e-3)


def test_standing_still_measures_nothing():
    with pytest.raises(WalkLegsError, match="walk at least"):
        _measure(_suit(1.0), "npose")


def test_bad_input_is_refused_with_what_is_wrong():
    T = 300
    q = {s: np.tile([1.0, 0, 0, 0], (T, 1)) for s in LEGS if s != "shank_r"}
    imu = np.zeros((T, 2, 3))
    with pytest.raises(ValueError, match="shank_r"):
        legs_from_walk(q, imu, imu, np.zeros((T, 2, 4)), rate_hz=RATE)
    q["shank_r"] = q["shank_l"]
    with pytest.raises(ValueError, match=r"\(T, 2, 3\)"):
        legs_from_walk(q, imu[:, :1], imu, np.zeros((T, 2, 4)), rate_hz=RATE)


def test_an_estimate_from_the_walk_takes_its_height_and_its_spread():
    from fusion.skeleton.body_estimate import estimate_body
    from fusion.skeleton.body_model import BodyLengthError

    walk = WalkLegs(
        1.62, 0.03, 0.491 * 1.62, 0.491 * 0.03, np.array([0.4, -0.4]), np.array([0.25, -0.25]), 0.01, 2.0
    )
    est = estimate_body(1.75, measured_m={"forearm": 0.25}, walk=walk)
    assert est.height_from == "walk" and est.height_m == pytest.approx(1.62)
    assert est.lengths_m["thigh"] == pytest.approx(0.40) and est.lengths_m["forearm"] == 0.25  # kept
    assert est.uncertainty_m["thigh"] == pytest.approx(0.245 * 0.03, abs=1e-3)  # the walk's own scatter
    assert est.uncertainty_m["upper_arm"] > 0.05 * 0.186 * 1.62  # the ratio's spread on top
    with pytest.raises(BodyLengthError, match="not both"):
        estimate_body(1.75, height_m=1.8, walk=walk)
