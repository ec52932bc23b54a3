"""The VMC protocol's datagrams (OSC over UDP; protocol.vmc.info, "performer" side).

One OSC bundle per frame holds::

    /VMC/Ext/OK        (int) 1                         the avatar is loaded
    /VMC/Ext/T         (float) time, s                 the pose's time
    /VMC/Ext/Root/Pos  (str) "root" p.x p.y p.z q.x q.y q.z q.w
    /VMC/Ext/Bone/Pos  (str) HumanBodyBones name p.x p.y p.z q.x q.y q.z q.w    one per bone

positions in m and quaternions **xyzw**, Unity's frame, local to the parent bone
(:mod:`backend.streams.humanoid` says what the rest pose is).
"""

from __future__ import annotations

import functools
import struct

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from backend.streams.humanoid import HumanPose

__all__ = ["vmc_bundle", "DEFAULT_VMC_PORT"]

#: the port VMC receivers listen on by default (VSeeFace, VNyan, EVMC4U, the Blender add-on)
DEFAULT_VMC_PORT = 39539


def _message(address: str, *args) -> bytes:
    m = OscMessageBuilder(address=address)
    for a in args:
        m.add_arg(a)
    return m.build().dgram


@functools.lru_cache(maxsize=256)
def _pos_prefix(address: str, name: str) -> bytes:
    """The bytes of a ``(str) name, 7 floats`` message before its floats, made once by python-osc
    (the floats are the last 28 bytes of its message)."""
    m = OscMessageBuilder(address=address)
    m.add_arg(name, "s")
    for _ in range(7):
        m.add_arg(0.0, "f")
    return m.build().dgram[:-28]


_FLOATS = struct.Struct(">7f")
_SIZE = struct.Struct(">i")
_OK = _message("/VMC/Ext/OK", 1)
_IMMEDIATELY = OscBundleBuilder(IMMEDIATELY).build().dgram  # "#bundle\0" and the time tag


def _element(gram: bytes) -> bytes:
    return _SIZE.pack(len(gram)) + gram


def vmc_bundle(pose: HumanPose, t: float) -> bytes:
    """One VMC bundle (the datagram) for ``pose`` at time ``t`` (s).

    The messages are python-osc's (built once per bone name); only their floats are packed per
    frame, which takes ~40 us a bundle where python-osc's builders take ~3 ms for 50 bones.
    """
    parts = [_IMMEDIATELY, _element(_OK), _element(_message("/VMC/Ext/T", float(t)))]
    root = _pos_prefix("/VMC/Ext/Root/Pos", "root") + _FLOATS.pack(*pose.p_root, 0.0, 0.0, 0.0, 1.0)
    parts.append(_element(root))
    p, q = pose.p_local, pose.q_local
    vals = np.concatenate([p, q[:, 1:], q[:, :1]], axis=1).tolist()  # wxyz -> VMC's xyzw
    for name, v in zip(pose.names, vals):
        parts.append(_element(_pos_prefix("/VMC/Ext/Bone/Pos", name) + _FLOATS.pack(*v)))
    return b"".join(parts)
