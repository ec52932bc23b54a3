"""Which node sits on which segment, and how segments without a node move.

Body: the paper's 15-node layout, one node per body segment (paper Fig. 2a).
Hands (paper Fig. 2b): a node per phalanx (``"full"``), or fewer nodes with the missing
joints coupled to measured ones:

- ``"two"`` (default hand layout): nodes on the proximal and intermediate phalanges
  (thumb: metacarpal and proximal); each distal joint flexes 2/3 as much as the joint
  before it (DIP = 2/3 PIP; thumb IP = 2/3 MCP), the classic coupling of finger joints
  (e.g. Rijpkema & Girard, SIGGRAPH 1991; Lee & Kunii 1995);
- ``"one"``: a node on the proximal phalanx only; PIP = 1.0 x MCP flexion (a modelling
  choice that gives a plausible curled hand), DIP = 2/3 PIP;
- ``None``: no finger nodes; fingers stay straight on the palm.

A body segment without a node (a reduced suit) follows its parent rigidly.

Coupling acts on flexion only: the coupled joint's rotation is a rotation about the
segment's flexion axis (x in the N-pose frame, see ``docs/joint_angles.md``) by ``ratio``
times the flexion (twist about x) of its source joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.math import quaternion as qt
from fusion.skeleton.body_model import Skeleton
from fusion.skeleton.segments import BODY_SEGMENTS, FINGERS, PARENT, SIDES, finger_segment

__all__ = [
    "Coupling",
    "NodeMap",
    "HAND_LAYOUTS",
    "default_node_map",
    "twist_angle",
    "segment_orientations",
]


@dataclass(frozen=True)
class Coupling:
    """``segment`` has no node: ``q_parent_segment = Rx(ratio * flexion(source joint))``.

    ``source`` names the child segment of the source joint (its flexion is measured in
    ``q_parent(source)_source``); ``axis`` is the flexion axis in the segment frame.
    """

    segment: str
    source: str
    ratio: float
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)


@dataclass(frozen=True)
class NodeMap:
    """Node ``i`` is strapped to segment ``node_segments[i]``; ``couplings`` fill the gaps.

    Couplings are applied in order, so a coupling may use a segment coupled earlier.
    """

    node_segments: tuple[str, ...]
    couplings: tuple[Coupling, ...] = ()

    def __post_init__(self):
        if len(set(self.node_segments)) != len(self.node_segments):
            raise ValueError("each segment can carry at most one node")
        for n in self.node_segments:
            if n not in PARENT:
                raise ValueError(f"unknown segment {n!r}; see fusion.skeleton.segments.ALL_SEGMENTS")
        have = set(self.node_segments)
        for c in self.couplings:
            if c.segment in have:
                raise ValueError(f"segment {c.segment!r} has a node and cannot also be coupled")
            if c.source not in PARENT:
                raise ValueError(f"coupling source {c.source!r} is not a segment")
            have.add(c.segment)

    @property
    def n_nodes(self) -> int:
        return len(self.node_segments)

    def to_dict(self) -> dict:
        return {
            "node_segments": list(self.node_segments),
            "couplings": [
                {"segment": c.segment, "source": c.source, "ratio": c.ratio, "axis": list(c.axis)}
                for c in self.couplings
            ],
        }

    @classmethod
    def from_dict(cls, d) -> NodeMap:
        return cls(
            tuple(d["node_segments"]),
            tuple(
                Coupling(c["segment"], c["source"], float(c["ratio"]), tuple(c["axis"]))
                for c in d.get("couplings", ())
            ),
        )


#: DIP/PIP flexion ratio used by the hand layouts
DISTAL_RATIO = 2.0 / 3.0
HAND_LAYOUTS = (None, "one", "two", "full")


def _hand(layout: str | None, side: str) -> tuple[list[str], list[Coupling]]:
    nodes: list[str] = []
    coup: list[Coupling] = []
    if layout is None:
        return nodes, coup
    for f in FINGERS:
        p1, p2, p3 = (finger_segment(f, k, side) for k in (1, 2, 3))
        if layout == "full":
            nodes += [p1, p2, p3]
        elif layout == "two":
            nodes += [p1, p2]
            coup.append(Coupling(p3, p2, DISTAL_RATIO))
        elif layout == "one":
            nodes.append(p1)
            coup += [Coupling(p2, p1, 1.0), Coupling(p3, p2, DISTAL_RATIO)]
        else:
            raise ValueError(f"unknown hand layout {layout!r}; choose one of {HAND_LAYOUTS}")
    return nodes, coup


def default_node_map(hands: str | None = None) -> NodeMap:
    """The paper's 15 body nodes, plus finger nodes for the hand ``layout`` (see module doc)."""
    if hands not in HAND_LAYOUTS:
        raise ValueError(f"unknown hand layout {hands!r}; choose one of {HAND_LAYOUTS}")
    nodes = list(BODY_SEGMENTS)
    coup: list[Coupling] = []
    for s in SIDES:
        n, c = _hand(hands, s)
        nodes += n
        coup += c
    return NodeMap(tuple(nodes), tuple(coup))


def twist_angle(q, axis) -> np.ndarray:
    """Angle (rad, in (-pi, pi]) of the twist of ``q`` about the unit ``axis`` (swing-twist)."""
    q = np.asarray(q, dtype=float)
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    return _wrap(2.0 * np.arctan2(q[..., 1:] @ a, q[..., 0]))


def _wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


def segment_orientations(node_map: NodeMap, skeleton: Skeleton, q_world_segment_nodes) -> np.ndarray:
    """Orientation of every skeleton segment from the nodes' segment orientations.

    Parameters
    ----------
    q_world_segment_nodes : (..., N, 4) array
        ``q_world_segment`` of the segment under each node (after calibration), in
        ``node_map.node_segments`` order.

    Returns
    -------
    (..., S, 4) array
        ``q_world_segment`` for ``skeleton.segments``: nodes copied, coupled segments
        from their source joint, other segments rigid on their parent.
    """
    q_nodes = np.asarray(q_world_segment_nodes, dtype=float)
    N = node_map.n_nodes
    if q_nodes.shape[-2:] != (N, 4):
        raise ValueError(f"q_world_segment_nodes must have shape (..., {N}, 4), got {q_nodes.shape}")
    by_seg = {s: i for i, s in enumerate(node_map.node_segments)}
    coup = {c.segment: c for c in node_map.couplings}
    out = np.empty(q_nodes.shape[:-2] + (len(skeleton.segments), 4))
    done: dict[str, np.ndarray] = {}
    for i, (name, parent) in enumerate(zip(skeleton.segments, skeleton.parents)):
        if name in by_seg:
            q = q_nodes[..., by_seg[name], :]
        elif parent is None:
            raise ValueError(f"the root segment {name!r} needs a node")
        elif name in coup:
            c = coup[name]
            src_parent = PARENT[c.source]
            if c.source not in done or src_parent not in done:
                raise ValueError(f"coupling of {name!r}: source {c.source!r} is not known yet")
            q_rel_src = qt.mul(qt.conj(done[src_parent]), done[c.source])
            ang = c.ratio * twist_angle(q_rel_src, c.axis)
            q = qt.mul(done[parent], qt.from_axis_angle(np.broadcast_to(c.axis, ang.shape + (3,)), ang))
        else:
            q = done[parent]
        done[name] = q
        out[..., i, :] = q
    return out
