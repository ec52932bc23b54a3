"""BVH export of a processed session: HIERARCHY and MOTION (names, rest pose, units, rate and
extra joints: :mod:`backend.export.bvh_rig`; by default segment names, N-pose rest, metres).

Axes: BVH readers (Blender, MotionBuilder, most viewers) expect Y up. The body's FLU axes map
to BVH as X = left (y_flu), Y = up (z_flu), Z = forward (x_flu), a cyclic permutation, so
handedness is kept; the figure faces +Z in its rest pose. The root has six channels
``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every other joint three
rotations in the same order: a point of a joint's frame maps to its parent's frame by
``R = Rz(a) Rx(b) Ry(c)`` (angles in degrees) plus the joint's OFFSET. Every segment's rest
frame is parallel to the world's (all FLU in the N-pose), so rotations are the relative
segment rotations, and the root's is its world rotation.
"""

from __future__ import annotations

import io

import numpy as np
from scipy.spatial.transform import Rotation

from backend.export.bvh_rig import UNITS, BvhOptions, bone_orientations, frame_times, resample, rig_bones
from backend.export.text_rows import RowFormat, write_rows
from backend.sessions.processing import Processed
from fusion.math import quaternion as qt

__all__ = ["write_bvh", "bvh_text", "FLU_TO_BVH", "BvhOptions"]

#: rows: BVH axes X, Y, Z in FLU coordinates
FLU_TO_BVH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _v(p: np.ndarray) -> np.ndarray:
    return np.asarray(p) @ FLU_TO_BVH.T


def _zxy_deg(q_wxyz: np.ndarray) -> np.ndarray:
    """(F, 4) FLU quaternions -> (F, 3) BVH Z, X, Y angles, degrees."""
    R = qt.to_matrix(q_wxyz)  # (F, 3, 3)
    R_bvh = FLU_TO_BVH @ R @ FLU_TO_BVH.T
    return Rotation.from_matrix(R_bvh).as_euler("ZXY", degrees=True)


def _fmt(x: float) -> str:
    return f"{x:.6f}"


def bvh_text(p: Processed, opts: BvhOptions | None = None, *, duration_s: float | None = None) -> str:
    """The BVH of ``p`` as text (see :func:`write_bvh`)."""
    return write_bvh(p, io.StringIO(), opts, duration_s=duration_s).getvalue()


def write_bvh(p: Processed, out, opts: BvhOptions | None = None, *, duration_s: float | None = None):
    """Write the BVH of ``p`` to the text stream ``out`` and return it.

    ``opts``: names, rest pose, units, rate and extra joints (:class:`BvhOptions`; None: the
    defaults). ``duration_s``: the take's duration (the session's ``duration_s``), which sets the
    frame count (:func:`~backend.export.bvh_rig.frame_times`); None: the frames' span.
    """
    opts = opts or BvhOptions()
    scale = UNITS[opts.units]
    bones = rig_bones(p.segments, p.parents, p.p_parent_joint, p.p_segment_end, opts)
    q_rest = [np.asarray(b.q_segment_bone) for b in bones]
    lines: list[str] = ["HIERARCHY"]
    children = {k: [c for c, b in enumerate(bones) if b.parent == k] for k in range(len(bones))}

    def vec(k: int, v: np.ndarray) -> str:
        """A rest vector (world FLU) in bone ``k``'s rest frame, BVH axes, in the units."""
        local = qt.rotate(qt.conj(q_rest[k]), v) if k >= 0 else v
        return " ".join(_fmt(x) for x in _v(local) * scale)

    def joint(k: int, depth: int) -> None:
        ind = "  " * depth
        b = bones[k]
        if b.parent < 0:
            lines.append(f"ROOT {b.name}")
            off = "0.000000 0.000000 0.000000"
            chans = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
        else:
            lines.append(f"{ind}JOINT {b.name}")
            off = vec(b.parent, b.origin - bones[b.parent].origin)
            chans = "CHANNELS 3 Zrotation Xrotation Yrotation"
        lines.extend([f"{ind}{{", f"{ind}  OFFSET {off}", f"{ind}  {chans}"])
        for c in children[k]:
            joint(c, depth + 1)
        if b.end is not None:
            end = vec(k, b.end - b.origin)
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET {end}", f"{ind}  }}"])
        lines.append(f"{ind}}}")

    joint(0, 0)
    t = frame_times(len(p.t), p.rate_hz, duration_s, opts.fps)
    q_seg = resample(p.q_world_segment, p.rate_hz, t, rotation=True)
    root = resample(p.p_world_root, p.rate_hz, t, rotation=False)
    q_bone = bone_orientations(bones, p.parents, q_seg)
    fps = p.rate_hz if opts.fps is None else opts.fps
    lines += ["MOTION", f"Frames: {len(t)}", f"Frame Time: {1.0 / fps:.6f}"]
    cols = [_v(root) * scale]
    for k, b in enumerate(bones):  # bones are parents first, the order of the hierarchy
        q = q_bone[:, k] if b.parent < 0 else qt.mul(qt.conj(q_bone[:, b.parent]), q_bone[:, k])
        cols.append(_zxy_deg(q))
    data = np.concatenate(cols, axis=1)
    out.write("\n".join(lines) + "\n")
    write_rows(out, data, RowFormat("%.5f", data.shape[1], " "))  # what np.savetxt writes
    return out
