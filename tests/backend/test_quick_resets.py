"""Quick resets against a real ``imucap serve --demo`` whose virtual suit has a fault.

The wizard calibrates the demo actor through the API (still + N-pose, facing 0). Then:

- heading drift (``--demo-yaw-drift``): the figure's heading (pelvis yaw of the ``/api/live``
  poses) walks away from the calibration's forward; ``POST /api/calibration/reset`` with
  ``kind: heading`` brings it back within 3 deg;
- strap slip (``--demo-strap-slip thigh_l:30@AT``): the left thigh's node turns by 30 deg on the
  thigh after the calibration, the figure's thigh with it; ``kind: mounting`` (the demo actor
  squats) finds the new mounting and the leg segments are back within 5 deg of the N-pose.

The figures measured are printed (``-s``).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from fusion.calibration.result import CalibrationResult
from fusion.math import quaternion as qt
from tests.backend.server_harness import live_messages, run_wizard_steps, running_server

LEGS = ("thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
SLIP_AT_S = 40.0  # the wizard is done long before on an idle machine
STAND = ["--demo-stand-s", "inf"]  # the demo actor keeps standing after the calibration and resets


def _segments(srv, seconds: float = 1.0) -> dict[str, np.ndarray]:
    """Mean ``q_world_segment`` by segment over ``seconds`` of live poses of actor 1."""
    msgs = live_messages(srv.base, "rate=30&source=live", seconds)
    skel = [m for m in msgs if m["type"] == "skeleton"]
    poses = [m for m in msgs if m["type"] == "pose"]
    assert poses and skel, "no live poses"
    segs = skel[-1]["segments"]
    q = np.array([p["q_world_segment"] for p in poses], dtype=float).reshape(len(poses), len(segs), 4)
    q = q * np.sign(np.sum(q * q[:1], axis=-1, keepdims=True))
    m = qt.normalize(q.mean(axis=0))
    return dict(zip(segs, m))


def _yaw_deg(q) -> float:
    return float(np.rad2deg(qt.heading(q)))


def _reset(srv, kind: str) -> dict:
    status, res = srv.post("/api/calibration/reset", {"kind": kind, "actor": 1})
    assert status == 200 and res["state"] == "applied" and res["kind"] == kind, res
    return res


def _calibrate(srv) -> CalibrationResult:
    res = run_wizard_steps(srv)
    status, acc = srv.post("/api/calibration/accept")
    assert status == 200 and acc["state"] == "accepted"
    return CalibrationResult.from_dict(res["calibration"])


def test_heading_reset_removes_a_yaw_drift(tmp_path):
    with running_server(tmp_path / "sessions", extra=[*STAND, "--demo-yaw-drift", "1.0"]) as srv:
        _calibrate(srv)
        y0 = _yaw_deg(_segments(srv)["pelvis"])
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:  # the drift grows
            y = _yaw_deg(_segments(srv)["pelvis"])
            if abs(y - y0) > 8.0:
                break
            time.sleep(2.0)
        print(f"heading drift: pelvis yaw {y0:.2f} deg after the calibration, {y:.2f} deg before the reset")
        assert abs(y - y0) > 8.0
        age_before = min(n["calibration_age_s"] for n in srv.get("/api/nodes"))
        res = _reset(srv, "heading")
        assert res["facing_deg"] == 0.0 and srv.get("/api/health")["calibration"]["source"].startswith(
            "heading reset"
        )
        y1 = _yaw_deg(_segments(srv)["pelvis"])
        print(f"heading reset: pelvis yaw {y1:.2f} deg after it (truth: 0, the calibration's forward)")
        assert abs(y1) < 3.0
        # the nodes' calibration in force is the reset's, made just now
        assert max(n["calibration_age_s"] for n in srv.get("/api/nodes")) < age_before
        # kept over a restart like an accepted calibration, with when it was made
        saved = (srv.sessions / "calibration_current.json").read_text()
        assert '"heading reset' in saved and '"made_at": null' not in saved
        # the drift goes on; a full reset removes it too (and re-levels every mounting)
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and abs(y := _yaw_deg(_segments(srv)["pelvis"])) < 4.0:
            time.sleep(2.0)
        res = _reset(srv, "full")
        after = _segments(srv)
        y2, tilt = _yaw_deg(after["pelvis"]), {s: float(np.rad2deg(qt.angle(q))) for s, q in after.items()}
        print(
            f"full reset: pelvis yaw {y:.2f} -> {y2:.2f} deg, largest segment error vs the N-pose {max(tilt.values()):.2f} deg"
        )
        assert abs(y) >= 4.0 and abs(y2) < 3.0 and max(tilt.values()) < 5.0


def test_mounting_reset_recovers_a_strap_slip(tmp_path):
    with running_server(
        tmp_path / "sessions", extra=[*STAND, "--demo-strap-slip", f"thigh_l:30@{SLIP_AT_S}"]
    ) as srv:
        t_start = time.monotonic()
        wizard = _calibrate(srv)
        if time.monotonic() - t_start > SLIP_AT_S - 5:
            pytest.fail(
                f"the wizard took longer than {SLIP_AT_S - 5:.0f} s: the slip came before the calibration"
            )
        time.sleep(max(0.0, SLIP_AT_S + 3.0 - (time.monotonic() - t_start)))
        before = _segments(srv)
        err_before = {s: float(np.rad2deg(qt.angle_between(before[s], before["pelvis"]))) for s in LEGS}
        print(
            "strap slip: leg segments vs the pelvis before the reset (deg):",
            {k: round(v, 1) for k, v in err_before.items()},
        )
        assert err_before["thigh_l"] > 20.0
        res = _reset(srv, "mounting")
        assert res["nodes"]["thigh_l"]["method"] == "axis", res["nodes"]
        after = _segments(srv)
        # the demo actor stands in the N-pose again, facing the calibration's forward (0)
        err = {s: float(np.rad2deg(qt.angle_between(after[s], qt.IDENTITY))) for s in LEGS}
        print(
            "mounting reset: leg segments vs the N-pose after it (deg):",
            {k: round(v, 1) for k, v in err.items()},
        )
        print("mounting reset, per node:", res["nodes"])
        assert max(err.values()) < 5.0
        # standing alone cannot tell a slip about the thigh's long axis: the mounting changed by it
        new = CalibrationResult.from_dict(res["calibration"])
        change = {}
        for s in LEGS:
            a, b = new.for_segment(s).q_segment_sensor, wizard.for_segment(s).q_segment_sensor
            change[s] = qt.mul(a, qt.conj(b))  # in the segment frame: Rz(30 deg) for the slipped thigh
        slip = float(np.rad2deg(qt.angle_between(change["thigh_l"], qt.from_heading(np.deg2rad(30.0)))))
        others = {s: round(float(np.rad2deg(qt.angle(change[s]))), 2) for s in LEGS if s != "thigh_l"}
        print(
            f"mounting reset: thigh_l mounting {slip:.2f} deg from the slip's; other legs changed by {others}"
        )
        assert slip < 5.0 and max(others.values()) < 5.0
