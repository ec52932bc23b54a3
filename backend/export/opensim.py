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

from backend.export.text_rows import RowFormat, write_rows
from backend.sessions.processing import Processed
from fusion.math import quaternion as qt

__all__ = ["Q_OPENSIM_WORLD", "OPENSIM_VERSION", "imu_segments", "sto_text", "mot_text"]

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
    segs = imu_segments(p)
    idx = [p.segments.index(s) for s in segs]
    q = qt.mul(Q_OPENSIM_WORLD, p.q_world_segment[:, idx])
    q = np.where(q[..., :1] < 0, -q, q)
    out = io.StringIO()
    out.write(
        f"DataRate={p.rate_hz:.6f}\nDataType=Quaternion\nversion=3\nOpenSimVersion={OPENSIM_VERSION}\nendheader\n"
    )
    out.write("\t".join(["time", *(f"{s}_imu" for s in segs)]) + "\n")
    fmt = "\t".join(["%.6f"] + [",".join(["%.8f"] * 4)] * len(segs))  # time, then each IMU's wxyz
    write_rows(out, np.concatenate([p.t[:, None], q.reshape(len(p.t), -1)], axis=1), RowFormat(fmt))
    return out.getvalue()


def mot_text(p: Processed, name: str = "imucap_joint_angles") -> str:
    """The joint angles of ``p`` as an OpenSim ``.mot`` table in degrees (module docstring)."""
    head = ["time"]
    cols = [p.t[:, None]]
    for j, a in p.angles.items():
        head += [f"{j}_{n}" for n in p.angle_names[j]]
        cols.append(np.degrees(a))
    data = np.concatenate(cols, axis=1)
    out = io.StringIO()
    out.write(
        f"{name}\nversion=1\nnRows={data.shape[0]}\nnColumns={data.shape[1]}\ninDegrees=yes\nendheader\n"
    )
    out.write("\t".join(head) + "\n")
    write_rows(out, data, RowFormat("%.6f", data.shape[1], "\t"))  # what np.savetxt writes
    return out.getvalue()
