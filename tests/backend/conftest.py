import json
from pathlib import Path

import numpy as np
import pytest

from backend.suit.virtual_suit import SuitParams, VirtualSuit


@pytest.fixture(scope="session")
def small_suit_factory():
    """Build a virtual suit on the shipped motion (no ../shared at run time)."""

    def make(**kw):
        kw.setdefault("seed", 4)
        kw.setdefault("loop", False)
        kw.setdefault("record_truth", True)
        return VirtualSuit.from_bvh(params=SuitParams(**kw))

    return make


def reconstruct(batches, n_nodes):
    """Per node: unwrapped counters, times and SI values from a list of SampleBatch."""
    out = {}
    for n in range(n_nodes):
        bs = [b.select(b.node == n) for b in batches]
        bs = [b for b in bs if len(b)]
        if not bs:
            continue
        out[n] = {
            k: np.concatenate([getattr(b, k) for b in bs]) for k in ("counter", "t", "gyr", "acc", "mag")
        }
    return out


def sessions_calibrated_for(folder: Path, calibration) -> Path:
    """A sessions folder ``folder / "sessions"`` whose calibration in force is ``calibration``
    (the one of :func:`suits_sharing_mountings`), so a server started on it poses those suits."""
    sessions = folder / "sessions"
    sessions.mkdir()
    (sessions / "calibration_current.json").write_text(
        json.dumps({"source": "test: the suits' mountings", "calibration": calibration.to_dict()})
    )
    return sessions


def suits_sharing_mountings(gateways, **params):
    """Looping virtual suits on the shipped walk, one per gateway id (its own gateway clock,
    counters and sensor noise, seeded by the id) with the same sensor mountings, and the
    calibration that fits them all (the mountings known): ``(suits, calibration)``."""
    from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit
    from fusion.calibration.result import CalibrationResult
    from fusion.simulation.bvh import parse_bvh
    from fusion.simulation.motion_imu import MotionImuParams, suit_motion

    motion = suit_motion(
        parse_bvh(DEMO_MOTION.read_text()),
        MotionImuParams(rate_hz=100, loop=True),
        rng=np.random.default_rng(1),
    )
    suits = [
        VirtualSuit(motion, SuitParams(gateway_id=g, seed=g, loop=True, jitter_s=0.0, **params))
        for g in gateways
    ]
    return suits, CalibrationResult.identity(motion.segments).replace(
        q_segment_sensor=motion.q_segment_sensor
    )


def suits_with_own_mountings(gateways, **params):
    """Looping virtual suits on the shipped walk, one per gateway id, each with sensor mountings
    of its own (drawn from the gateway id; ids 1-3 differ by 40-170 deg per node), and each
    suit's calibration (its mountings known): ``(suits, {gateway id: calibration})``."""
    from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit
    from fusion.calibration.result import CalibrationResult
    from fusion.simulation.bvh import parse_bvh
    from fusion.simulation.motion_imu import MotionImuParams, suit_motion

    bvh = parse_bvh(DEMO_MOTION.read_text())
    suits, cals = [], {}
    for g in gateways:
        motion = suit_motion(bvh, MotionImuParams(rate_hz=100, loop=True), rng=np.random.default_rng(g))
        suits.append(VirtualSuit(motion, SuitParams(gateway_id=g, seed=g, loop=True, jitter_s=0.0, **params)))
        cals[g] = CalibrationResult.identity(motion.segments).replace(
            q_segment_sensor=motion.q_segment_sensor
        )
    return suits, cals
