"""A processed session made without a recording, for the exports' tests: the body skeleton moving
every segment about its own axis, a walking root, the joint angles of those rotations."""

from __future__ import annotations

import io

import numpy as np

from backend.sessions.processing import Processed
from fusion.math import quaternion as qt
from fusion.skeleton.joint_angles import ALL_JOINTS, joint_angles
from fusion.skeleton.rig import Rig
from fusion.skeleton.segments import BODY_SEGMENTS

MARKERS = [{"t_s": 0.5, "label": "jump"}, {"t_s": 1.25, "label": "land"}]

#: the frames CSV's text columns (every other column is a number)
TEXT_COLUMNS = ("timecode", "marker")


def numeric_frames(text: str) -> np.ndarray:
    """A frames CSV's numbers, ``(F, C)``: every column but :data:`TEXT_COLUMNS`, which come
    last, so a column's index in the header is its index here."""
    head = text.splitlines()[0].split(",")
    keep = [i for i, h in enumerate(head) if h not in TEXT_COLUMNS]
    return np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2, usecols=keep)


def synthetic_processed(frames: int = 90, rate_hz: float = 60.0, seed: int = 3) -> Processed:
    rig = Rig(BODY_SEGMENTS, 1.75)
    S = len(rig.segments)
    t = np.arange(frames) / rate_hz
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(S, 3))
    amp = rng.uniform(0.2, 1.2, size=S)
    phase = rng.uniform(0, 2 * np.pi, size=S)
    rotvec = (
        (amp * np.sin(2 * np.pi * 0.7 * t[:, None] + phase))[:, :, None]
        * axes
        / np.linalg.norm(axes, axis=1, keepdims=True)
    )
    q_local = qt.from_rotvec(rotvec)  # (F, S, 4)
    q = np.empty_like(q_local)
    for i, par in enumerate(rig.parents):
        q[:, i] = q_local[:, i] if par < 0 else qt.mul(q[:, par], q_local[:, i])
    return processed_from(rig, q, rate_hz)


def processed_from(rig: Rig, q_world_segment: np.ndarray, rate_hz: float) -> Processed:
    """A processed take of ``rig``'s segments with these orientations ``(F, S, 4)`` wxyz, a
    walking root, the joint angles of those rotations."""
    q = qt.normalize(q_world_segment)
    q = np.where(q[..., :1] < 0, -q, q)
    t = np.arange(len(q)) / rate_hz
    root = np.column_stack([0.8 * t, 0.1 * np.sin(t), 0.95 + 0.02 * np.cos(3 * t)])
    fk = rig.forward_kinematics(q, root)
    angles = joint_angles(rig.segments, q)
    names = {j.name: j.names for j in ALL_JOINTS if j.name in angles}
    return Processed(
        7,
        (7,),
        rate_hz,
        12.5,
        t,
        rig.segments,
        rig.parents,
        rig.skeleton.p_parent_joint,
        rig.skeleton.p_segment_end,
        q,
        root,
        fk.joints,
        angles,
        names,
        [],
    )


def segment_ends(p: Processed) -> np.ndarray:
    """``(F, S, 3)`` world positions of every segment's distal end, m."""
    return p.p_world_joint + qt.rotate(p.q_world_segment, p.p_segment_end)
