"""The true legs of an actor the virtual suit plays (for the tests of the walk's leg estimate)."""

from __future__ import annotations

import numpy as np

from backend.suit.virtual_suit import DEMO_MOTION
from fusion.math import quaternion as qt
from fusion.simulation.bvh import parse_bvh
from fusion.simulation.motion_imu import MotionImuParams, suit_motion


def true_legs(unit_m: float | None = None) -> dict:
    """``{"length_m", "vertical_m"}`` of the legs (mean of both sides) of the shipped demo motion
    (read with ``unit_m`` m per BVH unit; None: as the suit guesses it) at its first sample, where the scripted actions take their
    skeleton: hip to knee plus knee to ankle (m), and the same bones' extent in the sagittal plane
    of their segments (m; what the walk can measure: the legs' sideways splay in the N-pose is
    invisible to it)."""
    bvh = parse_bvh(DEMO_MOTION.read_text())
    motion = suit_motion(bvh, MotionImuParams(unit_m=unit_m), rng=np.random.default_rng(0))

    segs = list(motion.segments)
    p = motion.p_world_joint[0]
    q = motion.q_world_segment[0]
    length = vertical = 0.0
    for side in ("l", "r"):
        for a, b in ((f"thigh_{side}", f"shank_{side}"), (f"shank_{side}", f"foot_{side}")):
            bone = qt.rotate(qt.conj(q[segs.index(a)]), p[segs.index(b)] - p[segs.index(a)])
            length += np.linalg.norm(bone) / 2
            vertical += np.hypot(bone[0], bone[2]) / 2
    return {"length_m": float(length), "vertical_m": float(vertical)}
