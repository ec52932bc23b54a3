"""Virtual suits as the load of the server benchmarks (``benchmarks/soak.py``,
``benchmarks/jitter_buffer_loss.py``) and their tests: looping 100-Hz suits on the first
``n_nodes`` segments of the body-and-hands layout, playing the shipped CMU walk.
"""

from __future__ import annotations

__all__ = ["RATE_HZ", "MAX_NODES", "suit_segments", "build_suit"]

#: the suits' sample rate, Hz
RATE_HZ = 100
#: body (15) and both hands (30): :data:`fusion.skeleton.segments.ALL_SEGMENTS`
MAX_NODES = 45


def suit_segments(n_nodes: int) -> tuple[str, ...]:
    """The first ``n_nodes`` segments of the body-and-hands layout (body first, then the left
    hand's phalanges, then the right's): 15 is the body alone, 40 the body, the left hand and
    ten phalanges of the right (thumb, index, middle, ring1)."""
    from fusion.skeleton.segments import ALL_SEGMENTS

    if not 1 <= n_nodes <= len(ALL_SEGMENTS):
        raise ValueError(f"--nodes must be 1..{len(ALL_SEGMENTS)} (the body and hands layout), got {n_nodes}")
    return ALL_SEGMENTS[:n_nodes]


def build_suit(gateway_id: int, n_nodes: int, jitter_s: float = 0.0):
    """A looping 100-Hz virtual suit on :func:`suit_segments` (the shipped CMU walk), seeded by
    its gateway id, with ``jitter_s`` mean simulated WiFi delay per datagram (0: sent in order)."""
    from backend.suit.virtual_suit import SuitParams, VirtualSuit

    params = SuitParams(
        rate_hz=RATE_HZ,
        hands=n_nodes > 15,
        loop=True,
        gateway_id=gateway_id,
        seed=gateway_id,
        jitter_s=jitter_s,
    )
    return VirtualSuit.from_bvh(params=params, segments=suit_segments(n_nodes))
