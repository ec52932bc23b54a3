"""glTF 2.0 binary (``.glb``) export of a processed session: the skeleton as a node hierarchy,
one animation, and a simple skinned mesh (a box per bone) so viewers show a figure.

Frames: glTF is Y up, right-handed, metres, and a model faces +Z. imucap's world is ENU z up
and a segment's frame is FLU (x forward, y left, z up) in the N-pose. :func:`to_gltf` maps
imucap's axes to glTF's once, for vectors and quaternions alike: glTF X = imucap y (left),
Y = imucap z (up), Z = imucap x (forward), a cyclic permutation (a proper rotation, so
handedness is kept), the same axes as the BVH export (:data:`backend.export.bvh.FLU_TO_BVH`).

Nodes: one per segment, named after it, children under their parent segment; the rest
translation of a node is its joint's offset in the parent segment (m), its rest rotation the
identity (the N-pose, where every segment frame is parallel to the world's). The animation
(``"take"``) has a LINEAR translation channel for the root (the pelvis origin, m) and a LINEAR
rotation channel for every segment: the root's world rotation, every other segment's rotation
relative to its parent, at the take's frame times (s from the first frame).

Mesh: one box from each segment's joint to its end (4 cm wide; 8 cm cube where a segment has
no length), every vertex skinned to its segment only (``JOINTS_0``/``WEIGHTS_0``), with the
inverse bind matrices of the rest pose; the mesh node sits at the scene's root untransformed.

Markers: the session's markers as ``animations[0].extras.markers``, a list of ``{"t_s": s on
the animation's time, "label": str}`` (a marker without a numeric time is left out).

Timecode: with the take's wall clock, ``asset.extras.timecode`` holds the wall-clock time of the
animation's time 0 (``start``, ISO 8601 local with offset; ``start_utc``; ``start_unix_s``), the
rate, and the time-of-day timecode of its first and last frame (``start_timecode``,
``end_timecode``, ``HH:MM:SS:FF`` at ``fps``; :mod:`backend.export.timecode`).
"""

from __future__ import annotations

import io
import struct
import tempfile
from typing import BinaryIO

import numpy as np
import pygltflib as gl

from backend.export.timecode import TakeClock
from backend.sessions.processing import Processed
from fusion.math import quaternion as qt

__all__ = ["IMUCAP_TO_GLTF", "to_gltf", "quat_to_gltf", "glb_bytes", "write_glb", "BOX_WIDTH_M", "GENERATOR"]

#: rows: glTF axes X, Y, Z in imucap's (ENU world / FLU segment) coordinates
IMUCAP_TO_GLTF = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
#: width of each bone's box, m
BOX_WIDTH_M = 0.04
GENERATOR = "imucap"

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_FRAMES_PER_BLOCK = 4096  # frames whose rotations are made at once
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def to_gltf(v) -> np.ndarray:
    """Points or directions ``(..., 3)`` in imucap's axes (ENU z up / FLU) -> glTF's (Y up), m."""
    return np.asarray(v, dtype=float) @ IMUCAP_TO_GLTF.T


def quat_to_gltf(q_wxyz) -> np.ndarray:
    """Rotations ``(..., 4)`` wxyz in imucap's axes -> the same rotations in glTF's axes, **xyzw**
    (glTF's order). A rotation's axis is a direction, so it maps as one: ``(w, M v)``."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([to_gltf(q[..., 1:]), q[..., :1]], axis=-1)


def _local_rotations(p: Processed, spill) -> None:
    """Into the binary file ``spill``, each segment's frames after the other (``S`` arrays of
    ``(F, 4)`` float32, glTF's xyzw in its axes): the root's world rotation, every other segment's
    in its parent's, normalised. Made a block of frames at a time (every value is a frame's own:
    the bits of the whole take at once) and written to the file, not kept: an hour of 45
    segments is 260 MB."""
    F = len(p.t)
    for a in range(0, F, _FRAMES_PER_BLOCK):
        q = p.q_world_segment_rows(a, min(F, a + _FRAMES_PER_BLOCK))
        local = np.empty_like(q)
        for i, par in enumerate(p.parents):
            local[:, i] = q[:, i] if par < 0 else qt.mul(qt.conj(q[:, par]), q[:, i])
        rows = quat_to_gltf(qt.normalize(local)).astype(np.float32)
        for i in range(rows.shape[1]):
            spill.seek((i * F + a) * 16)
            spill.write(np.ascontiguousarray(rows[:, i]).tobytes())


def _write_glb(out: BinaryIO, g: gl.GLTF2, b: _Bin) -> None:
    """The binary glTF container of ``g`` and its one buffer ``b`` (its views laid out in order,
    each at a multiple of 4 bytes, padded to 4) to ``out``: the bytes ``GLTF2.save_to_bytes``
    joins (which copies the buffer twice more)."""
    align = g.required_alignment()
    if align != 4 or b.length % 4:
        raise ValueError("the glb's buffer must be padded to 4 bytes")
    json_blob = g.gltf_to_json(separators=(",", ":"), indent=None).encode("utf-8")
    json_blob += b" " * (-(12 + len(json_blob)) % align)
    length = 12 + 2 * 8 + len(json_blob) + b.length
    out.write(gl.MAGIC + struct.pack("<II", gl.GLTF_VERSION, length))
    out.write(struct.pack("<I", len(json_blob)) + gl.JSON.encode() + json_blob)
    out.write(struct.pack("<I", b.length) + gl.BIN.encode())
    b.write(out)


def _markers(markers: list[dict]) -> list[dict]:
    """``[{"t_s": float, "label": str}]`` of the markers with a finite numeric time."""
    out = []
    for m in markers:
        try:
            t = float(m["t_s"])
        except (KeyError, TypeError, ValueError):
            continue
        if np.isfinite(t):
            out.append({"t_s": t, "label": str(m.get("label") or "marker")})
    return out


def _box(a: np.ndarray, b: np.ndarray, width: float) -> np.ndarray:
    """8 corners of a box of square section ``width`` from ``a`` to ``b`` (or a cube at ``a``)."""
    d = b - a
    n = float(np.linalg.norm(d))
    if n < 1e-6:
        h = width
        c = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        return a + c
    d = d / n
    e = np.cross(d, [0.0, 1.0, 0.0] if abs(d[1]) < 0.9 else [1.0, 0.0, 0.0])
    e /= np.linalg.norm(e)
    f = np.cross(d, e)
    h = width / 2
    return np.array([base + s * h * e + t * h * f for base in (a, b) for s in (-1, 1) for t in (-1, 1)])


# the 12 triangles of a box whose corners are ordered as _box orders them (outward faces)
_BOX_FACES = np.array(
    [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # ends
        [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
        [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ]
)  # fmt: skip


class _Bin:
    """The binary chunk under construction: aligned buffer views and their accessors; the views'
    arrays are kept as they are (no copy) and written out in order by :meth:`write`."""

    def __init__(self, g: gl.GLTF2):
        self.g = g
        self.pieces: list = []
        self.length = 0

    def pad(self) -> None:
        """Zeros up to the next multiple of 4 bytes."""
        if self.length % 4:
            self.pieces.append(bytes(4 - self.length % 4))
            self.length += 4 - self.length % 4

    def add(self, arr: np.ndarray, ctype: int, atype: str, target: int | None = None, minmax=False) -> int:
        self.pad()
        raw = np.ascontiguousarray(arr)
        self.g.bufferViews.append(
            gl.BufferView(buffer=0, byteOffset=self.length, byteLength=raw.nbytes, target=target)
        )
        self.pieces.append(raw)
        self.length += raw.nbytes
        count = arr.shape[0]
        acc = gl.Accessor(
            bufferView=len(self.g.bufferViews) - 1, componentType=ctype, count=count, type=atype
        )
        if minmax:
            flat = arr.reshape(count, -1)
            acc.min = [float(x) for x in flat.min(axis=0)]
            acc.max = [float(x) for x in flat.max(axis=0)]
        self.g.accessors.append(acc)
        return len(self.g.accessors) - 1

    def add_file(self, f, offset: int, count: int, ctype: int, atype: str, nbytes: int) -> int:
        """A view of ``nbytes`` bytes of the binary file ``f`` from ``offset`` (``count`` elements)."""
        self.pad()
        self.g.bufferViews.append(gl.BufferView(buffer=0, byteOffset=self.length, byteLength=nbytes))
        self.pieces.append((f, offset, nbytes))
        self.length += nbytes
        acc = gl.Accessor(
            bufferView=len(self.g.bufferViews) - 1, componentType=ctype, count=count, type=atype
        )
        self.g.accessors.append(acc)
        return len(self.g.accessors) - 1

    def write(self, out: BinaryIO) -> None:
        for piece in self.pieces:
            if isinstance(piece, tuple):  # a span of a file, copied a megabyte at a time
                f, offset, left = piece
                f.seek(offset)
                while left > 0:
                    chunk = f.read(min(left, 1 << 20))
                    out.write(chunk)
                    left -= len(chunk)
            else:
                out.write(piece.reshape(-1).view(np.uint8) if isinstance(piece, np.ndarray) else piece)


def glb_bytes(
    p: Processed, *, mesh: bool = True, clock: TakeClock | None = None, markers: list[dict] | None = None
) -> bytes:
    """The session's frames ``p`` as a binary glTF 2.0 file (see the module's docstring).

    ``mesh``: add the skinned box figure (default); without it, only nodes and the animation.
    ``clock``: the frames' wall clock (time 0: ``p.t`` = 0, the animation's time 0), written as
    ``asset.extras.timecode`` (:meth:`backend.export.timecode.TakeClock.to_dict`). ``markers``:
    ``[{"t_s": s on the frames' time, "label": str}]``, written as the animation's extras.
    """
    out = io.BytesIO()
    write_glb(out, p, mesh=mesh, clock=clock, markers=markers)
    return out.getvalue()


def write_glb(
    out: BinaryIO,
    p: Processed,
    *,
    mesh: bool = True,
    clock: TakeClock | None = None,
    markers: list[dict] | None = None,
) -> None:
    """:func:`glb_bytes` written to the binary stream ``out``, with no copy of the file in memory:
    the rotations of every segment (float32) are made a block of frames at a time into a
    temporary file and copied from there."""
    S, F = len(p.segments), len(p.t)
    extras = {} if clock is None or not F else {"timecode": clock.to_dict(float(p.t[-1]))}
    g = gl.GLTF2(asset=gl.Asset(version="2.0", generator=GENERATOR, extras=extras))
    b = _Bin(g)
    rest = to_gltf(p.p_parent_joint)
    root = p.parents.index(-1)
    for i, s in enumerate(p.segments):
        kids = [j for j in range(S) if p.parents[j] == i]
        node = gl.Node(name=s, children=kids or [])
        if i != root:
            node.translation = [float(x) for x in rest[i]]
        g.nodes.append(node)
    scene_nodes = [root]

    # the animation: times, root translation, every segment's rotation
    t = np.asarray(p.t, dtype=np.float32)
    t_acc = b.add(t, _FLOAT, gl.SCALAR, minmax=True)
    ch, sm = [], []
    tr = to_gltf(p.p_world_root).astype(np.float32)
    sm.append(gl.AnimationSampler(input=t_acc, output=b.add(tr, _FLOAT, gl.VEC3), interpolation="LINEAR"))
    ch.append(gl.AnimationChannel(sampler=0, target=gl.AnimationChannelTarget(node=root, path="translation")))
    spill = tempfile.TemporaryFile()  # noqa: SIM115 - closed below, after the file is written
    _local_rotations(p, spill)
    for i in range(S):
        acc = b.add_file(spill, i * F * 16, F, _FLOAT, gl.VEC4, F * 16)
        sm.append(gl.AnimationSampler(input=t_acc, output=acc, interpolation="LINEAR"))
        ch.append(
            gl.AnimationChannel(
                sampler=len(sm) - 1, target=gl.AnimationChannelTarget(node=i, path="rotation")
            )
        )
    take_extras = {"markers": _markers(markers)} if markers else {}
    g.animations.append(gl.Animation(name="take", samplers=sm, channels=ch, extras=take_extras))

    if mesh:
        # rest pose, glTF axes: every joint's global position (rest rotations are the identity)
        glob = np.zeros((S, 3))
        for i in range(S):
            if p.parents[i] >= 0:
                glob[i] = glob[p.parents[i]] + rest[i]
        ends = glob + to_gltf(p.p_segment_end)
        pos = np.concatenate([_box(glob[i], ends[i], BOX_WIDTH_M) for i in range(S)]).astype(np.float32)
        joints = np.zeros((8 * S, 4), np.uint16)
        joints[:, 0] = np.repeat(np.arange(S), 8)
        weights = np.zeros((8 * S, 4), np.float32)
        weights[:, 0] = 1.0
        idx = np.concatenate([_BOX_FACES + 8 * i for i in range(S)]).astype(np.uint32).reshape(-1)
        ibm = np.tile(np.eye(4, dtype=np.float32), (S, 1, 1))
        ibm[:, 3, :3] = -glob  # column-major: the translation is the last column
        prim = gl.Primitive(
            attributes=gl.Attributes(
                POSITION=b.add(pos, _FLOAT, gl.VEC3, _ARRAY_BUFFER, minmax=True),
                JOINTS_0=b.add(joints, _USHORT, gl.VEC4, _ARRAY_BUFFER),
                WEIGHTS_0=b.add(weights, _FLOAT, gl.VEC4, _ARRAY_BUFFER),
            ),
            indices=b.add(idx, _UINT, gl.SCALAR, _ELEMENT_ARRAY_BUFFER),
        )
        g.meshes.append(gl.Mesh(name="figure", primitives=[prim]))
        ibm_acc = b.add(ibm.reshape(S, 16), _FLOAT, gl.MAT4)
        g.skins.append(
            gl.Skin(name="skeleton", joints=list(range(S)), skeleton=root, inverseBindMatrices=ibm_acc)
        )
        g.nodes.append(gl.Node(name="figure", mesh=0, skin=0))
        scene_nodes.append(len(g.nodes) - 1)

    g.scenes.append(gl.Scene(name="imucap", nodes=scene_nodes))
    g.scene = 0
    b.pad()
    g.buffers.append(gl.Buffer(byteLength=b.length))
    try:
        if F == 0:
            raise ValueError("no frames to export")
        _write_glb(out, g, b)
    finally:
        spill.close()
