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
from numba import njit
from scipy.spatial.transform import Rotation

from backend.export.bvh_rig import (
    UNITS,
    BvhOptions,
    bone_orientations,
    frame_times,
    resample,
    resample_rows,
    rig_bones,
    segment_driven,
)
from backend.export.text_rows import RowFormat, write_rows, write_text
from backend.halves import in_halves
from backend.sessions.processing import Processed
from fusion.math import quaternion as qt
from fusion.math.euler import RAD_TO_DEG, euler_scalar, matrix_to_xyzw, sequence_axes
from fusion.math.qscalar import qmul

__all__ = ["write_bvh", "bvh_text", "FLU_TO_BVH", "BvhOptions", "zxy_deg", "bvh_matrices", "bone_angles"]

#: rows: BVH axes X, Y, Z in FLU coordinates
FLU_TO_BVH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

_FRAMES_PER_BLOCK = 4096  # frames whose joint angles are computed at once
_ZXY = sequence_axes("ZXY")  # the BVH's channel order, as SciPy reads it


def _v(p: np.ndarray) -> np.ndarray:
    return np.asarray(p) @ FLU_TO_BVH.T


def zxy_deg(q_wxyz: np.ndarray, *, reference: bool = False) -> np.ndarray:
    """(F, 4) FLU quaternions -> (F, 3) BVH Z, X, Y angles, degrees.

    The matrices in BVH axes are made by one compiled loop (the products by the axis
    permutation's 0s and 1s are exact, so any order of the sums gives the matmul's bits, signed
    zeros included), and scipy is told they are rotations when every quaternion has unit norm
    to 1e-14 (its orthogonality test would pass; it skips the determinants and Gram matrices).
    ``reference``: ``qt.to_matrix``, the matmul and scipy's checks, as before; bit for bit the same.
    """
    q = np.asarray(q_wxyz, dtype=float)
    if reference:
        R = qt.to_matrix(q)  # (F, 3, 3)
        R_bvh = FLU_TO_BVH @ R @ FLU_TO_BVH.T
        return Rotation.from_matrix(R_bvh).as_euler("ZXY", degrees=True)
    q = np.ascontiguousarray(q.reshape(-1, 4))
    R_bvh = np.empty((len(q), 3, 3))
    bvh_matrices(q, FLU_TO_BVH, R_bvh)
    unit = bool(np.all(np.abs(np.einsum("ij,ij->i", q, q) - 1.0) < 1e-14))
    return Rotation.from_matrix(R_bvh, assume_valid=unit).as_euler("ZXY", degrees=True)


@njit(cache=True)
def bvh_matrices(q, P, out):
    """``out[f] = P @ qt.to_matrix(q[f]) @ P.T`` for ``q (F, 4)`` wxyz, ``P (3, 3)``."""
    R = np.empty((3, 3))
    M = np.empty((3, 3))
    for f in range(q.shape[0]):
        w, x, y, z = q[f, 0], q[f, 1], q[f, 2], q[f, 3]
        R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        for i in range(3):
            for j in range(3):
                M[i, j] = P[i, 0] * R[0, j] + P[i, 1] * R[1, j] + P[i, 2] * R[2, j]
        for i in range(3):
            for j in range(3):
                out[f, i, j] = M[i, 0] * P[j, 0] + M[i, 1] * P[j, 1] + M[i, 2] * P[j, 2]


def bone_angles(
    q_bone: np.ndarray,
    parent: np.ndarray,
    *,
    segment: np.ndarray | None = None,
    q_segment_bone: np.ndarray | None = None,
    reference: bool = False,
) -> np.ndarray:
    """The BVH's rotation channels ``(F, 3 B)`` (degrees, Z X Y of each bone) of the bones'
    world orientations ``q_bone (F, B, 4)`` (FLU, wxyz; ``parent (B,)``: each bone's parent
    bone, -1 for a root): a root's is its world rotation, every other bone's the one relative
    to its parent, ``conj(q_parent) * q_bone``. With ``segment (B,)`` and ``q_segment_bone
    (B, 4)``, ``q_bone`` is the segments' orientations ``(F, S, 4)`` and the bones' are
    ``normalize(q_bone[:, segment] * q_segment_bone)`` (the bones every segment drives whole,
    :func:`~backend.export.bvh_rig.bone_orientations`).

    One compiled loop does the products, the matrix in BVH axes, SciPy's quaternion of it and
    its Euler angles (:mod:`fusion.math.euler`), the arithmetic of ``qt.mul``, ``qt.normalize``
    and :func:`zxy_deg` (the same bits), the frames in two halves at once
    (:mod:`backend.halves`), when every relative rotation is unit to 1e-14 (what lets
    :func:`zxy_deg` tell SciPy they are rotations); else, and with ``reference``, those
    functions.
    """
    q_in = np.ascontiguousarray(q_bone, dtype=float)
    parent = np.asarray(parent, np.int64)
    own = segment is not None
    seg = np.asarray(segment if own else np.arange(q_in.shape[1]), np.int64)
    q_sb = np.ascontiguousarray(q_segment_bone if own else np.zeros((len(seg), 4)), dtype=float)
    F, B = len(q_in), len(seg)
    if not reference:
        out = np.empty((F, 3 * B))

        def rows(a: int, b: int) -> int:
            return _bone_angles_kernel(q_in[a:b], own, seg, q_sb, parent, FLU_TO_BVH, *_ZXY, out[a:b])

        if not sum(in_halves(rows, F)):
            return out
    q = qt.normalize(qt.mul(q_in[:, seg], q_sb)) if own else q_in
    child = np.flatnonzero(parent >= 0)
    q_rel = q.copy()
    q_rel[:, child] = qt.mul(qt.conj(q[:, parent[child]]), q[:, child])
    return zxy_deg(q_rel.reshape(-1, 4)).reshape(F, -1)


@njit(cache=True, nogil=True, error_model="numpy")
def _bone_angles_kernel(
    q_in, own, seg, q_sb, parent, P, i, j, k, sign, symmetric, extrinsic, out
):  # pragma: no cover
    """:func:`bone_angles` into ``out (F, 3 B)``; returns how many relative rotations were not
    unit to 1e-14 or bones of zero norm (``out`` is then not complete)."""
    B = len(seg)
    Q = np.empty((B, 4))
    R = np.empty((3, 3))
    M = np.empty((3, 3))
    bad = 0
    for f in range(q_in.shape[0]):
        for b in range(B):
            s = seg[b]
            if own:  # qt.normalize(qt.mul(q_seg, q_sb)): np.linalg.norm's sum in its order
                w, x, y, z = qmul(
                    q_in[f, s, 0], q_in[f, s, 1], q_in[f, s, 2], q_in[f, s, 3],
                    q_sb[b, 0], q_sb[b, 1], q_sb[b, 2], q_sb[b, 3],
                )  # fmt: skip
                n = np.sqrt(w * w + x * x + y * y + z * z)
                if n == 0.0:
                    bad += 1
                Q[b, 0], Q[b, 1], Q[b, 2], Q[b, 3] = w / n, x / n, y / n, z / n
            else:
                Q[b, 0], Q[b, 1], Q[b, 2], Q[b, 3] = (
                    q_in[f, s, 0],
                    q_in[f, s, 1],
                    q_in[f, s, 2],
                    q_in[f, s, 3],
                )
        for b in range(B):
            w, x, y, z = Q[b, 0], Q[b, 1], Q[b, 2], Q[b, 3]
            pb = parent[b]
            if pb >= 0:
                w, x, y, z = qmul(Q[pb, 0], -Q[pb, 1], -Q[pb, 2], -Q[pb, 3], w, x, y, z)
            if not abs(w * w + x * x + y * y + z * z - 1.0) < 1e-14:
                bad += 1
                continue
            R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
            R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
            R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
            for r in range(3):  # P R P.T as bvh_matrices
                for c in range(3):
                    M[r, c] = P[r, 0] * R[0, c] + P[r, 1] * R[1, c] + P[r, 2] * R[2, c]
            for r in range(3):
                for c in range(3):
                    R[r, c] = M[r, 0] * P[c, 0] + M[r, 1] * P[c, 1] + M[r, 2] * P[c, 2]
            qx, qy, qz, qw = matrix_to_xyzw(
                R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2]
            )
            a0, a1, a2 = euler_scalar(qx, qy, qz, qw, i, j, k, sign, symmetric, extrinsic)
            out[f, 3 * b] = a0 * RAD_TO_DEG
            out[f, 3 * b + 1] = a1 * RAD_TO_DEG
            out[f, 3 * b + 2] = a2 * RAD_TO_DEG
    return bad


def _fmt(x: float) -> str:
    return f"{x:.6f}"


def bvh_text(p: Processed, opts: BvhOptions | None = None, *, duration_s: float | None = None) -> str:
    """The BVH of ``p`` as text (see :func:`write_bvh`)."""
    return write_bvh(p, io.StringIO(), opts, duration_s=duration_s).getvalue()


def write_bvh(p: Processed, out, opts: BvhOptions | None = None, *, duration_s: float | None = None):
    """Write the BVH of ``p`` to the text or binary (UTF-8) stream ``out`` and return it.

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
    root = _v(resample(p.p_world_root, p.rate_hz, t, rotation=False)) * scale
    fps = p.rate_hz if opts.fps is None else opts.fps
    lines += ["MOTION", f"Frames: {len(t)}", f"Frame Time: {1.0 / fps:.6f}"]
    write_text(out, "\n".join(lines) + "\n")
    # bones are parents first, the order of the hierarchy; a root bone's rotation is its world
    # one. A block of frames at a time, resampled, turned into angles and written: every step
    # is per frame, so the blocks give the bits the whole take at once gave, and only a block's
    # orientations are ever held (all the bones' matrices at once would take 2 KB a frame)
    parent = np.array([b.parent for b in bones])
    whole = all(segment_driven(bones, p.parents))
    segment = np.array([b.segment for b in bones])
    q_sb = np.array([b.q_segment_bone for b in bones], dtype=float)
    fmt = RowFormat("%.5f", 3 + 3 * len(bones), " ")  # what np.savetxt writes
    for a in range(0, len(t), _FRAMES_PER_BLOCK):
        q_seg = resample_rows(p.q_world_segment_rows, len(p.t), p.rate_hz, t[a : a + _FRAMES_PER_BLOCK])
        data = np.empty((len(q_seg), 3 + 3 * len(bones)))
        data[:, :3] = root[a : a + len(q_seg)]
        if whole:  # every bone its segment's: their orientations made in the compiled loop
            data[:, 3:] = bone_angles(q_seg, parent, segment=segment, q_segment_bone=q_sb)
        else:
            data[:, 3:] = bone_angles(bone_orientations(bones, p.parents, q_seg), parent)
        del q_seg
        write_rows(out, data, fmt)
    return out
