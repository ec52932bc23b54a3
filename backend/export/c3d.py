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

import os
import tempfile

import numpy as np

from backend.export.timecode import TakeClock
from backend.sessions.processing import Processed
from fusion.math import quaternion as qt
from fusion.skeleton.joint_angles import ALL_JOINTS

__all__ = ["c3d_bytes", "point_labels", "analog_labels", "point_positions_m"]

_JOINT_OF_CHILD = {j.child: j.name for j in ALL_JOINTS}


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
    for j in p.angles:
        labels += [f"{j}_{n}" for n in p.angle_names[j]]
        units += ["deg"] * 3
    return labels, units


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


def c3d_bytes(p: Processed, markers: list[dict] | None = None, *, clock: TakeClock | None = None) -> bytes:
    """The session's frames ``p`` and ``markers`` (``[{"t_s": s on p.t, "label": str}]``) as a C3D file
    (see the module's docstring); ``clock``: the frames' wall clock (time 0: ``p.t`` = 0), if known."""
    import ezc3d

    F = len(p.t)
    c = ezc3d.c3d()
    pts = point_positions_m(p) * 1000.0  # mm
    P = pts.shape[1]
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
    q = p.q_world_segment.reshape(F, -1)
    ang = [np.degrees(a) for a in p.angles.values()]
    analogs = np.concatenate([q, *ang], axis=1) if ang else q  # (F, A)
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
    if clock is not None and F:
        first = clock.shifted(float(p.t[0]))
        tc = first.timecode()
        c.add_parameter("TIMECODE", "DROP_FRAMES", [0])
        c.add_parameter("TIMECODE", "SUBFRAMESPERFRAME", [1])
        c.add_parameter("TIMECODE", "START", [tc])
        c.add_parameter("TIMECODE", "START_HMSF", [int(x) for x in tc.split(":")])
        c.add_parameter("TIMECODE", "RATE", [first.fps])
        c.add_parameter("TIMECODE", "START_ISO", [first.iso()])
    c.add_parameter("MANUFACTURER", "COMPANY", ["imucap"])
    fd, path = tempfile.mkstemp(suffix=".c3d")
    os.close(fd)
    try:
        c.write(path)
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)
