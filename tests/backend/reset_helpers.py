"""What the quick-reset tests of the server (``test_quick_resets.py``) and of the dashboard
(``tests/e2e/test_reset_accuracy.py``) share, on a real ``imucap serve --demo`` whose virtual
suit has a fault (``--demo-yaw-drift``, ``--demo-strap-slip``): the demo actor calibrated through
the API (the wizard: still + N-pose, facing 0) and kept standing, the segments' mean orientations
from the live poses (what the figure is drawn from), the figure's heading, the waits for the
drift to grow and for the slip to happen."""

from __future__ import annotations

import time

import numpy as np
import pytest

from fusion.calibration.result import CalibrationResult
from fusion.math import quaternion as qt
from tests.backend.server_harness import Server, live_messages, run_wizard_steps

LEGS = ("thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
#: the strap slip, s after the demo suit started (with the server); the wizard (two 3-s steps)
#: was done 10.5 s after it on a 2-core machine shared with other tests
SLIP_AT_S = 25.0
#: the wizard must be done this long before the slip
SLIP_MARGIN_S = 5.0
STAND = ["--demo-stand-s", "inf"]  # the demo actor keeps standing after the calibration and resets


def demo_mountings() -> dict[str, np.ndarray]:
    """The true ``q_segment_sensor`` (wxyz) by segment of the server's demo suit (the shipped
    walk, the default ``demo_seed``: the suit ``imucap serve --demo`` builds), before any slip."""
    from backend.server.settings import Settings
    from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit

    seed = Settings.model_fields["demo_seed"].default
    suit = VirtualSuit.from_bvh(DEMO_MOTION, SuitParams(rate_hz=100, loop=True, seed=seed))
    return dict(zip(suit.motion.segments, suit.motion.q_segment_sensor))


def segments(srv: Server, seconds: float = 1.0) -> dict[str, np.ndarray]:
    """Mean ``q_world_segment`` (wxyz) by segment over ``seconds`` of live poses of actor 1."""
    msgs = live_messages(srv.base, "rate=30&source=live", seconds)
    skel = [m for m in msgs if m["type"] == "skeleton"]
    poses = [m for m in msgs if m["type"] == "pose"]
    assert poses and skel, "no live poses"
    segs = skel[-1]["segments"]
    q = np.array([p["q_world_segment"] for p in poses], dtype=float).reshape(len(poses), len(segs), 4)
    q = q * np.sign(np.sum(q * q[:1], axis=-1, keepdims=True))
    m = qt.normalize(q.mean(axis=0))
    return dict(zip(segs, m))


def yaw_deg(q) -> float:
    """Heading of ``q_world_segment`` about the world's vertical, deg."""
    return float(np.rad2deg(qt.heading(q)))


def pelvis_yaw_deg(srv: Server, seconds: float = 1.0) -> float:
    """The figure's heading: the pelvis yaw of ``seconds`` of live poses, deg."""
    return yaw_deg(segments(srv, seconds)["pelvis"])


def calibrate(srv: Server) -> CalibrationResult:
    """The wizard's calibration (still + N-pose, facing 0), accepted: the one in force."""
    res = run_wizard_steps(srv)
    status, acc = srv.post("/api/calibration/accept")
    assert status == 200 and acc["state"] == "accepted"
    return CalibrationResult.from_dict(res["calibration"])


def yaw_after_drift(srv: Server, from_deg: float, past_deg: float, timeout_s: float = 60.0) -> float:
    """The pelvis yaw (deg), read over one window after another until it is more than
    ``past_deg`` from ``from_deg`` (the last one read after ``timeout_s``: the caller checks it)."""
    t_end = time.monotonic() + timeout_s
    while True:
        y = pelvis_yaw_deg(srv)
        if abs(y - from_deg) > past_deg or time.monotonic() > t_end:
            return y


def suit_time_s(srv: Server) -> float:
    """How far the demo suit is on its own clock, s: the pelvis node's samples received or lost,
    over its rate."""
    node = next(n for n in srv.get("/api/nodes") if n["segment"] == "pelvis")
    return (node["received"] + node["lost"]) / node["rate_hz_announced"]


def calibrate_before_the_slip(srv: Server) -> CalibrationResult:
    """:func:`calibrate`, failing the test when the wizard ends less than
    :data:`SLIP_MARGIN_S` before the slip (on the suit's clock)."""
    wizard = calibrate(srv)
    t = suit_time_s(srv)
    print(f"wizard done {t:.1f} s after the suit started (the slip at {SLIP_AT_S:.0f} s)")
    if t > SLIP_AT_S - SLIP_MARGIN_S:
        pytest.fail(
            f"the wizard ended {t:.0f} s after the suit started, later than"
            f" {SLIP_AT_S - SLIP_MARGIN_S:.0f} s: too close to the slip at {SLIP_AT_S:.0f} s"
        )
    return wizard


def wait_past_the_slip(srv: Server, after_s: float = 2.0) -> None:
    """Sleep until the server has the suit's samples of ``after_s`` s after the slip."""
    while (t := suit_time_s(srv)) < SLIP_AT_S + after_s:
        time.sleep(min(1.0, SLIP_AT_S + after_s - t))
