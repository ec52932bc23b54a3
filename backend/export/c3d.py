"""C3D export of a processed session (written with ``ezc3d``), for Visual3D, Vicon Nexus and other
biomechanics tools.

- **Points** (``POINT``, mm, the take's rate): a virtual marker at every segment's proximal
  joint, named after the joint (``hip_l``, ``knee_l``, ``shoulder_r`` ... ``docs/joint_angles.md``;
  the root's is ``pelvis``, the pelvis origin between the hips), and one at the distal end of every
  segment without a child (``head_end``, ``hand_l_end``, ``foot_l_end`` ...). Axes: imucap's world,
  ENU, Z up, right-handed (Visual3D's and Nexus' default lab frame is Z up too, so no rotation).
  Residuals are 0 (every marker is computed, never occluded).
- **Analog channels** (``ANALOG``, one sample per frame, ``ANALOG:RATE`` = ``POINT:RATE``,
  scale 1, offset 0): every segment's orientation ``q_world_segment`` as four channels
  ``<segment>_qw``, ``_qx``, ``_qy``, ``_qz`` (unit ``1``, scalar first, ENU world), then every
  joint angle as ``<joint>_<angle>`` (``knee_l_flexion``...) in degrees (unit ``deg``).
- **Events** (``EVENT``: ``USED``, ``LABELS``, ``CONTEXTS`` = ``General``, ``TIMES`` as
  minutes and seconds from the first frame, ``DESCRIPTIONS``, ``ICON_IDS``, ``GENERIC_FLAGS``):
  the session's markers (their ``t_s`` on the frames' time, s from ``p.t`` = 0: the session's
  download shifts them from the recording's start by its time on the frames,
  :func:`backend.export.session_files.take_start_s`).
- **Timecode** (``TIMECODE``, with the take's wall clock, :mod:`backend.export.timecode`): the
  group name Vicon writes, with ``DROP_FRAMES`` (0, non-drop) and ``SUBFRAMESPERFRAME`` (1) as
  we understand Vicon's (not checked against a file Vicon wrote), then imucap's own for the start: ``START`` (the first frame's time-of-day timecode ``HH:MM:SS:FF``, local time),
  ``START_HMSF`` (the same as four integers), ``RATE`` (the timecode's whole frames per second)
  and ``START_ISO`` (the first frame's wall-clock time, ISO 8601 with the zone's offset).
"""

from __future__ import annotations

import io
import os
import struct
import tempfile

import numpy as np

from backend.export.timecode import TakeClock
from backend.sessions.processing import Processed
from fusion.math import quaternion as qt
from fusion.skeleton.joint_angles import ALL_JOINTS

__all__ = ["c3d_bytes", "write_c3d", "point_labels", "analog_labels", "point_positions_m"]

_JOINT_OF_CHILD = {j.child: j.name for j in ALL_JOINTS}
_FRAMES_PER_BLOCK = 4096  # frames written at once


def point_labels(p: Processed) -> list[str]:
    """The virtual markers, in the file's order: every segment's joint, then the leaves' ends."""
    joints = [
        p.segments[i] if par < 0 else _JOINT_OF_CHILD.get(s, f"{s}_joint")
        for i, (s, par) in enumerate(zip(p.segments, p.parents))
    ]
    leaves = [s for i, s in enumerate(p.segments) if i not in p.parents]
    return joints + [f"{s}_end" for s in leaves]


def point_positions_m(p: Processed) -> np.ndarray:
    """``(F, P, 3)`` world positions of :func:`point_labels`, m (ENU)."""
    leaves = [i for i in range(len(p.segments)) if i not in p.parents]
    ends = p.p_world_joint[:, leaves] + qt.rotate(p.q_world_segment[:, leaves], p.p_segment_end[leaves])
    return np.concatenate([p.p_world_joint, ends], axis=1)


def analog_labels(p: Processed) -> tuple[list[str], list[str]]:
    """Analog channel labels and their units: segment quaternions (``1``), joint angles (``deg``)."""
    labels = [f"{s}_q{c}" for s in p.segments for c in "wxyz"]
    units = ["1"] * len(labels)
    for j in _joint_names(p):
        labels += [f"{j}_{n}" for n in p.angle_names[j]]
        units += ["deg"] * 3
    return labels, units


def _joint_names(p: Processed) -> list[str]:
    """The joints whose angles the file holds, in order (those of ``angle_names`` when ``p`` was
    processed without joints: the same ones)."""
    return list(p.angles) if p.p_world_joint is not None else list(p.angle_names)


def _markers(markers: list[dict]) -> tuple[list[str], np.ndarray]:
    labels, times = [], []
    for m in markers or []:
        try:
            t = float(m["t_s"])
        except (KeyError, TypeError, ValueError):
            continue  # a marker without a time cannot be an event
        if np.isfinite(t):
            labels.append(str(m.get("label", "")) or "marker")
            times.append(t)
    return labels, np.array(times, dtype=float)


def _frames(p: Processed, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``a..b-1`` as the file holds them, float64: ``(points (n, P, 3) mm, analogs (n, A))``;
    from the frames' own arrays, or made a block at a time when ``p`` has no joints (every value
    a frame's own: the same bits)."""
    names = _joint_names(p)
    if p.p_world_joint is not None:
        q, joints, angles = p.q_world_segment[a:b], p.p_world_joint[a:b], {j: p.angles[j][a:b] for j in names}
    else:
        q = p.q_world_segment_rows(a, b)
        joints, angles = p.pose_rows(q, p.p_world_root[a:b])
    leaves = [i for i in range(len(p.segments)) if i not in p.parents]
    ends = joints[:, leaves] + qt.rotate(q[:, leaves], p.p_segment_end[leaves])
    pts = np.concatenate([joints, ends], axis=1) * 1000.0  # mm
    ang = [np.degrees(angles[j]) for j in names]
    n = len(q)
    return pts, np.concatenate([q.reshape(n, -1), *ang], axis=1) if ang else q.reshape(n, -1)


def _c3d(p: Processed, pts: np.ndarray, analogs: np.ndarray, markers, clock):
    """The ``ezc3d.c3d`` of ``p``'s parameters holding the frames ``pts`` (n, P, 3) mm and
    ``analogs`` (n, A)."""
    import ezc3d

    F, P = pts.shape[:2]
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([float(p.rate_hz)])
    c["parameters"]["POINT"]["LABELS"]["value"] = point_labels(p)
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = ["imucap virtual marker"] * P
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    data = np.ones((4, P, F))
    data[:3] = pts.transpose(2, 1, 0)
    c["data"]["points"] = data
    c["data"]["meta_points"] = {
        "residuals": np.zeros((1, P, F)),
        "camera_masks": np.zeros((7, P, F), dtype=bool),
    }

    labels, units = analog_labels(p)
    A = analogs.shape[1]
    c["parameters"]["ANALOG"]["RATE"]["value"] = np.array([float(p.rate_hz)])
    c["parameters"]["ANALOG"]["LABELS"]["value"] = labels
    c["parameters"]["ANALOG"]["DESCRIPTIONS"]["value"] = [
        "segment orientation q_world_segment" if u == "1" else "joint angle" for u in units
    ]
    c["parameters"]["ANALOG"]["UNITS"]["value"] = units
    c["parameters"]["ANALOG"]["SCALE"]["value"] = np.ones(A)
    c["parameters"]["ANALOG"]["OFFSET"]["value"] = np.zeros(A, dtype=int)
    c["parameters"]["ANALOG"]["GEN_SCALE"]["value"] = np.array([1.0])
    c["data"]["analogs"] = analogs.T[None, :, :]

    ev_labels, ev_t = _markers(markers or [])
    if len(ev_labels):
        n = len(ev_labels)
        times = np.vstack([np.floor(ev_t / 60.0), ev_t - 60.0 * np.floor(ev_t / 60.0)])
        c.add_parameter("EVENT", "USED", [n])
        c.add_parameter("EVENT", "LABELS", ev_labels)
        c.add_parameter("EVENT", "CONTEXTS", ["General"] * n)
        c.add_parameter("EVENT", "TIMES", times)
        c.add_parameter("EVENT", "DESCRIPTIONS", ["imucap session marker"] * n)
        c.add_parameter("EVENT", "ICON_IDS", [0] * n)
        c.add_parameter("EVENT", "GENERIC_FLAGS", [0] * n)
    if clock is not None and len(p.t):
        first = clock.shifted(float(p.t[0]))
        tc = first.timecode()
        c.add_parameter("TIMECODE", "DROP_FRAMES", [0])
        c.add_parameter("TIMECODE", "SUBFRAMESPERFRAME", [1])
        c.add_parameter("TIMECODE", "START", [tc])
        c.add_parameter("TIMECODE", "START_HMSF", [int(x) for x in tc.split(":")])
        c.add_parameter("TIMECODE", "RATE", [first.fps])
        c.add_parameter("TIMECODE", "START_ISO", [first.iso()])
    c.add_parameter("MANUFACTURER", "COMPANY", ["imucap"])
    return c


def _written(c) -> bytes:
    """The bytes ezc3d writes for the c3d ``c``."""
    fd, path = tempfile.mkstemp(suffix=".c3d")
    os.close(fd)
    try:
        c.write(path)
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def _parameter_offsets(head: bytes) -> dict[str, int]:
    """``{"GROUP:NAME": offset of its value}`` of the parameters of a C3D file's first blocks
    (the C3D parameter section: records of name, group id, offset to the next, type, dims)."""
    pos = (head[0] - 1) * 512 + 4
    groups, params = {}, {}
    while pos + 2 < len(head):
        n, gid = abs(struct.unpack_from("<b", head, pos)[0]), struct.unpack_from("<b", head, pos + 1)[0]
        if n == 0:
            break
        name = head[pos + 2 : pos + 2 + n].decode("ascii", "replace")
        at = pos + 2 + n
        step = struct.unpack_from("<h", head, at)[0]
        if gid < 0:
            groups[-gid] = name
        else:
            params[(gid, name)] = at + 4 + head[at + 3]
        if step == 0:
            break
        pos = at + step
    return {f"{groups.get(g, g)}:{n}": v for (g, n), v in params.items()}


def c3d_bytes(
    p: Processed,
    markers: list[dict] | None = None,
    *,
    clock: TakeClock | None = None,
    reference: bool = False,
) -> bytes:
    """The session's frames ``p`` and ``markers`` (``[{"t_s": s on p.t, "label": str}]``) as a C3D file
    (see the module's docstring); ``clock``: the frames' wall clock (time 0: ``p.t`` = 0), if known.
    ``reference``: ezc3d writes the whole take (every frame in its memory), the same bytes as
    :func:`write_c3d`'s blocks."""
    if reference:
        return _written(_c3d(p, *_frames(p, 0, len(p.t)), markers, clock))
    out = io.BytesIO()
    write_c3d(out, p, markers, clock=clock)
    return out.getvalue()


def write_c3d(
    out, p: Processed, markers: list[dict] | None = None, *, clock: TakeClock | None = None
) -> None:
    """:func:`c3d_bytes` written to the binary stream ``out`` a block of frames at a time; ``p``
    may be processed without joints (they are made a block at a time).

    The header and the parameters are ezc3d's for the take's first frame, with the three values
    that count frames set for the whole take as ezc3d sets them (the header's last frame and
    ``POINT:FRAMES``: the frame count, at most 65535; ``ROTATION:DATA_START``: the block after
    the frames' data, modulo 2**16); then every frame as ezc3d writes it in floats (each point's
    x, y, z and a 0 for its residual and cameras, then the analog channels plus 0, so -0 is 0),
    padded with zeros up to that block: the same bytes as ezc3d writing the whole take, in the
    memory of a block."""
    F = len(p.t)
    if F == 0:
        raise ValueError("no frames to export")
    pts, analogs = _frames(p, 0, 1)
    head = _written(_c3d(p, pts, analogs, markers, clock))
    data_block = struct.unpack_from("<H", head, 16)[0]
    head = bytearray(head[: (data_block - 1) * 512])
    at = _parameter_offsets(bytes(head))
    P, A = pts.shape[1], analogs.shape[1]
    frame_bytes = 4 * (4 * P + A)
    struct.pack_into("<H", head, 8, min(F, 65535))
    struct.pack_into("<H", head, at["POINT:FRAMES"], min(F, 65535))
    if "ROTATION:DATA_START" in at:
        struct.pack_into(
            "<H", head, at["ROTATION:DATA_START"], (data_block + F * frame_bytes // 512 + 1) % 65536
        )
    out.write(head)
    for a in range(0, F, _FRAMES_PER_BLOCK):
        pts, analogs = _frames(p, a, min(F, a + _FRAMES_PER_BLOCK))
        n = len(pts)
        rows = np.zeros((n, 4 * P + A), "<f4")
        rows[:, : 4 * P].reshape(n, P, 4)[..., :3] = pts
        rows[:, 4 * P :] = analogs + 0.0  # as ezc3d writes them: -0.0 as 0.0
        out.write(rows.tobytes())
    blocks = F * frame_bytes // 512 + 1  # ezc3d's: a block more when the frames fill theirs
    out.write(bytes(blocks * 512 - F * frame_bytes))
