"""OpenSim exports of a processed session (plain text): IMU orientations as a ``.sto`` quaternion
table in the layout OpenSense's IMU placer and IMU inverse kinematics read, joint angles as a
``.mot``.

``.sto`` (``DataRate=``, ``DataType=Quaternion``, ``version=3``, ``OpenSimVersion=4.x``,
``endheader``), then a tab-separated table: ``time`` (s from the first frame) and one column per
IMU named ``<segment>_imu`` whose cells are ``w,x,y,z``. One IMU per segment that a node of the
actor measures (every segment when none is known): a virtual IMU aligned with the segment's
calibrated frame, so its orientation is ``q_world_segment``.

Frame: OpenSim's ground is Y up (X forward, Y up, Z right); imucap's world is ENU, Z up. Every
orientation is pre-multiplied by :data:`Q_OPENSIM_WORLD`, a rotation of -90 deg about X (which
takes Z up to Y up and Y to -Z), applied once on the world side: ``q = Q_OPENSIM_WORLD *
q_world_segment``. It is the rotation OpenSense's ``sensor_to_opensim_rotations = -1.5707963 0 0``
would apply to Z-up data, so with these files set ``sensor_to_opensim_rotations`` to ``0 0 0``.
The IMU's own (sensor) axes are left as they are: the IMU placer finds each IMU's offset in its
body from the first frame (stand in the model's default pose there), and ``base_heading_axis``
(``x``, the pelvis IMU's forward axis) turns the model to face the way the actor faced.

``.mot`` (``version=1``, ``nRows``, ``nColumns``, ``inDegrees=yes``, ``endheader``): ``time`` and
every joint angle ``<joint>_<angle>`` in degrees (imucap's angles, ``docs/joint_angles.md``; they
are not OpenSim model coordinates, e.g. to compare with an IK result).
"""

from __future__ import annotations

import io

import numpy as np

from backend.export.text_rows import BLOCK_ROWS, RowFormat, write_rows, write_text
from backend.sessions.processing import Processed
from fusion.math import quaternion as qt

__all__ = [
    "Q_OPENSIM_WORLD",
    "OPENSIM_VERSION",
    "imu_segments",
    "sto_text",
    "mot_text",
    "write_sto",
    "write_mot",
]

#: imucap's ENU world (z up) -> OpenSim's ground (y up): -90 deg about x, wxyz
Q_OPENSIM_WORLD = np.array([np.cos(np.pi / 4), -np.sin(np.pi / 4), 0.0, 0.0])
OPENSIM_VERSION = "4.5"


def imu_segments(p: Processed) -> list[str]:
    """The segments given an IMU column: those a node of the actor measures, in skeleton order
    (every segment when the session's nodes name none)."""
    measured = {ns.segment for ns in p.nodes if ns.gateway_id == p.actor and ns.segment}
    segs = [s for s in p.segments if s in measured]
    return segs or list(p.segments)


def sto_text(p: Processed) -> str:
    """The IMU orientations of ``p`` as an OpenSense ``.sto`` quaternion table (module docstring)."""
    out = io.StringIO()
    write_sto(out, p)
    return out.getvalue()


def write_sto(out, p: Processed) -> None:
    """:func:`sto_text` written to the text or binary stream ``out`` a block of frames at a time
    (every value is a frame's own: the same bytes as the whole take at once)."""
    segs = imu_segments(p)
    idx = [p.segments.index(s) for s in segs]
    write_text(
        out,
        f"DataRate={p.rate_hz:.6f}\nDataType=Quaternion\nversion=3\nOpenSimVersion={OPENSIM_VERSION}\nendheader\n",
    )
    write_text(out, "\t".join(["time", *(f"{s}_imu" for s in segs)]) + "\n")
    fmt = RowFormat("\t".join(["%.6f"] + [",".join(["%.8f"] * 4)] * len(segs)))  # time, each IMU's wxyz
    F = len(p.t)
    for a in range(0, F, BLOCK_ROWS):
        q = qt.mul(Q_OPENSIM_WORLD, p.q_world_segment_rows(a, min(F, a + BLOCK_ROWS))[:, idx])
        q = np.where(q[..., :1] < 0, -q, q)
        write_rows(out, np.concatenate([p.t[a : a + len(q), None], q.reshape(len(q), -1)], axis=1), fmt)


def mot_text(p: Processed, name: str = "imucap_joint_angles") -> str:
    """The joint angles of ``p`` as an OpenSim ``.mot`` table in degrees (module docstring)."""
    out = io.StringIO()
    write_mot(out, p, name)
    return out.getvalue()


def write_mot(out, p: Processed, name: str = "imucap_joint_angles") -> None:
    """:func:`mot_text` written to the text or binary stream ``out`` a block of frames at a time;
    a take processed without joints has its angles made a block at a time (the same bytes)."""
    joints = list(p.angles) if p.p_world_joint is not None else list(p.angle_names)
    head = ["time"]
    for j in joints:
        head += [f"{j}_{n}" for n in p.angle_names[j]]
    F = len(p.t)
    write_text(out, f"{name}\nversion=1\nnRows={F}\nnColumns={len(head)}\ninDegrees=yes\nendheader\n")
    write_text(out, "\t".join(head) + "\n")
    fmt = RowFormat("%.6f", len(head), "\t")  # what np.savetxt writes
    for a in range(0, F, BLOCK_ROWS):
        b = min(F, a + BLOCK_ROWS)
        if p.p_world_joint is not None:
            angles = {j: p.angles[j][a:b] for j in joints}
        else:
            angles = p.pose_rows(p.q_world_segment_rows(a, b), p.p_world_root[a:b])[1]
        write_rows(
            out, np.concatenate([p.t[a:b, None]] + [np.degrees(angles[j]) for j in joints], axis=1), fmt
        )
