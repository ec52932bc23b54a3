"""VRChat's OSC trackers (docs.vrchat.com, "OSC Trackers"): up to 8 full-body trackers.

Per tracker ``n`` (1..8) two messages, one datagram each::

    /tracking/trackers/n/position  (float) x y z        m, Unity's frame (y up)
    /tracking/trackers/n/rotation  (float) x y z        Euler degrees, applied z, x, y (Unity's order)

imucap sends 1 hip, 2 chest, 3 left foot, 4 right foot, 5 left knee, 6 right knee, 7 left elbow,
8 right elbow: each at its joint (the hip at the pelvis, the chest halfway up the chest, a foot
at the ankle, a knee at the knee, an elbow at the elbow) with its bone's world rotation
(T-pose rest, :mod:`backend.streams.humanoid`). VRChat's own calibration lines the avatar up.
"""

from __future__ import annotations

import functools
import struct

import numpy as np
from pythonosc.osc_message_builder import OscMessageBuilder

from backend.streams.humanoid import HumanPose
from backend.streams.unity import euler_zxy_deg

__all__ = ["TRACKERS", "vrchat_datagrams", "DEFAULT_VRCHAT_PORT"]

#: VRChat listens for OSC on this port by default
DEFAULT_VRCHAT_PORT = 9000

#: tracker number -> the humanoid bone whose position and world rotation it carries
TRACKERS: dict[int, str] = {
    1: "Hips",
    2: "Chest",
    3: "LeftFoot",
    4: "RightFoot",
    5: "LeftLowerLeg",
    6: "RightLowerLeg",
    7: "LeftLowerArm",
    8: "RightLowerArm",
}


@functools.lru_cache(maxsize=32)
def _prefix(address: str) -> bytes:
    """python-osc's message for ``address`` with three floats, without the floats (made once)."""
    m = OscMessageBuilder(address=address)
    for _ in range(3):
        m.add_arg(0.0, "f")
    return m.build().dgram[:-12]


_XYZ = struct.Struct(">3f")


def vrchat_datagrams(pose: HumanPose) -> list[bytes]:
    """The tracker datagrams of one pose (two per tracker whose bone the pose has)."""
    where = {n: i for i, n in enumerate(pose.names)}
    rows = [(k, where[b]) for k, b in TRACKERS.items() if b in where]
    if not rows:
        return []
    sel = np.array([i for _, i in rows])
    pos = pose.p_world[sel].tolist()
    rot = euler_zxy_deg(pose.q_world[sel]).tolist()
    out = []
    for (k, _), p, r in zip(rows, pos, rot):
        out.append(_prefix(f"/tracking/trackers/{k}/position") + _XYZ.pack(*p))
        out.append(_prefix(f"/tracking/trackers/{k}/rotation") + _XYZ.pack(*r))
    return out
