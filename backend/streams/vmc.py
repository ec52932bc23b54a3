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

from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from backend.streams.humanoid import HumanPose

__all__ = ["vmc_bundle", "DEFAULT_VMC_PORT"]

#: the port VMC receivers listen on by default (VSeeFace, VNyan, EVMC4U, the Blender add-on)
DEFAULT_VMC_PORT = 39539


def _message(address: str, *args) -> object:
    m = OscMessageBuilder(address=address)
    for a in args:
        m.add_arg(a)
    return m.build()


def _pos(address: str, name: str, p, q) -> object:
    m = OscMessageBuilder(address=address)
    m.add_arg(name, "s")
    for v in (p[0], p[1], p[2], q[1], q[2], q[3], q[0]):  # wxyz -> VMC's xyzw
        m.add_arg(float(v), "f")
    return m.build()


def vmc_bundle(pose: HumanPose, t: float) -> bytes:
    """One VMC bundle (the datagram) for ``pose`` at time ``t`` (s)."""
    b = OscBundleBuilder(IMMEDIATELY)
    b.add_content(_message("/VMC/Ext/OK", 1))
    b.add_content(_message("/VMC/Ext/T", float(t)))
    b.add_content(_pos("/VMC/Ext/Root/Pos", "root", pose.p_root, (1.0, 0.0, 0.0, 0.0)))
    for name, p, q in zip(pose.names, pose.p_local, pose.q_local):
        b.add_content(_pos("/VMC/Ext/Bone/Pos", name, p, q))
    return b.build().dgram
