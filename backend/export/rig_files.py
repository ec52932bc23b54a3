"""The rig and biomechanics downloads (``glb``, ``c3d``, ``opensim``) of one actor's frames, and
their entries in the session's zip: what :mod:`backend.export.session_files` registers.

``opensim`` downloads as a zip of ``<stem>_imu.sto`` (IMU orientations for OpenSense) and
``<stem>_angles.mot`` (joint angles, degrees), deflated at the session zip's level 1; the session's zip
holds the two files as they are.
"""

from __future__ import annotations

import io
import time
import zipfile
from collections.abc import Callable
from typing import BinaryIO

from backend.export.session_zip import member_info
from backend.export.text_rows import table_bytes
from backend.export.timecode import TakeClock
from backend.sessions.processing import Processed

__all__ = ["RIG_FORMATS", "RIG_README", "rig_file", "rig_entries", "write_opensim_zip"]

RIG_FORMATS = ("glb", "c3d", "opensim")

RIG_README = """Rig and biomechanics files (docs/integrations.md):
- *.glb: glTF 2.0 binary, the skeleton's nodes (named after the segments, Y up, metres) with one
  animation "take" (root translation, every joint's rotation, the take's times) and a box figure
  skinned to it, the session's markers in the animation's extras ("markers": t_s on the
  animation's time, label); opens in Blender (File > Import > glTF 2.0) and three.js viewers
- *.c3d: virtual markers at the joint centres and segment ends (mm, Z up, the take's rate, named
  after the joints), segment quaternions and joint angles (deg) as analog channels, the session's
  markers as C3D events (times from the c3d's first frame)
- the glb, c3d, sto and mot hold every processed frame: they start up to a datagram before the
  recording (the first datagrams carry samples measured before they arrived), so their times are
  the csv's plus the lead-in given below
- *_imu.sto: OpenSense IMU orientations (quaternions w,x,y,z, OpenSim's Y-up ground), one
  <segment>_imu column per measured segment
- *_angles.mot: joint angles, degrees (inDegrees=yes)
"""


def _opensim_files(p: Processed, stem: str) -> list[tuple[str, Callable[[BinaryIO], None], int]]:
    from backend.export.opensim import imu_segments, write_mot, write_sto

    F = len(p.t)
    return [
        (
            f"{stem}_imu.sto",
            lambda out: write_sto(out, p),
            table_bytes(F, 1 + 4 * len(imu_segments(p))) + 4096,
        ),
        (
            f"{stem}_angles.mot",
            lambda out: write_mot(out, p, stem),
            table_bytes(F, 1 + 3 * len(p.angle_names)) + 65536,
        ),
    ]


def rig_entries(
    p: Processed, stem: str, markers: list[dict], *, clock: TakeClock | None = None
) -> list[tuple[str, Callable[[BinaryIO], None], int]]:
    """``(file name, write(out), at most how many bytes)`` of every rig file of one actor, for the
    session's zip: ``write`` makes the file into the binary stream ``out`` when called (the
    OpenSim tables and the c3d a block of frames at a time). ``markers``: ``[{"t_s": s on the
    frames' time p.t, "label": str}]`` (the glb's and c3d's); ``clock``: the wall clock of the frames (the glb's and c3d's timecode), if known."""
    from backend.export.c3d import write_c3d
    from backend.export.gltf import write_glb

    F = len(p.t)
    return [
        (
            f"{stem}.glb",
            lambda out: write_glb(out, p, clock=clock, markers=markers),
            F * 64 * (len(p.segments) + 1) + (1 << 20),
        ),
        (
            f"{stem}.c3d",
            lambda out: write_c3d(out, p, markers, clock=clock),
            F * 16 * (8 * len(p.segments) + 3 * len(p.angle_names)) + (1 << 20),
        ),
        *_opensim_files(p, stem),
    ]


def rig_file(
    p: Processed,
    fmt: str,
    stem: str,
    markers: list[dict],
    *,
    created: float | None = None,
    clock: TakeClock | None = None,
) -> tuple[bytes, str, str]:
    """``(bytes, file name, media type)`` of one download of :data:`RIG_FORMATS`; ``p`` may be
    processed without joints (every file makes what it needs a block of frames at a time).

    ``created``: the session's creation time (s since the epoch), the date of the opensim zip's
    entries (so the same session always gives the same bytes); ``clock``: the wall clock of the
    frames (time 0: ``p.t`` = 0), the glb's and c3d's timecode. ValueError for another format.
    """
    if fmt == "glb":
        from backend.export.gltf import glb_bytes

        return glb_bytes(p, clock=clock, markers=markers), f"{stem}.glb", "model/gltf-binary"
    if fmt == "c3d":
        from backend.export.c3d import c3d_bytes

        return c3d_bytes(p, markers, clock=clock), f"{stem}.c3d", "application/octet-stream"
    if fmt == "opensim":
        buf = io.BytesIO()
        write_opensim_zip(buf, p, stem, created=created)
        return buf.getvalue(), f"{stem}_opensim.zip", "application/zip"
    raise ValueError(f"unknown rig format {fmt!r}; choose one of {', '.join(RIG_FORMATS)}")


def write_opensim_zip(out: BinaryIO, p: Processed, stem: str, *, created: float | None = None) -> None:
    """The ``opensim`` download (:func:`rig_file`) written to the seekable binary stream ``out``,
    its two tables each written into the zip as they are made."""
    stamp = max(time.gmtime(float(created or 0.0))[:6], (1980, 1, 1, 0, 0, 0))
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name, write, size in _opensim_files(p, stem):
            info = member_info(f"{stem}_opensim/{name}", stamp)  # deflate level 1, as the session's zip
            with z.open(info, "w", force_zip64=size * 1.05 > zipfile.ZIP64_LIMIT) as f:
                write(f)
