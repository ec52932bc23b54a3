"""Quick resets against a real ``imucap serve --demo`` whose virtual suit has a fault.

The wizard calibrates the demo actor through the API (still + N-pose, facing 0). Then:

- heading drift (``--demo-yaw-drift``): the figure's heading (pelvis yaw of the ``/api/live``
  poses) walks away from the calibration's forward; ``POST /api/calibration/reset`` with
  ``kind: heading`` brings it back within 3 deg;
- strap slip (``--demo-strap-slip thigh_l:30@AT``): the left thigh's node turns by 30 deg on the
  thigh after the calibration, the figure's thigh with it; ``kind: mounting`` (the demo actor
  squats) finds the new mounting and the leg segments are back within 5 deg of the N-pose.

The figures measured are printed (``-s``). The same resets from the dashboard's key and button, in
Chromium: ``tests/e2e/test_reset_accuracy.py`` (what both share: ``reset_helpers.py``).
"""

from __future__ import annotations

import numpy as np

from fusion.calibration.result import CalibrationResult
from fusion.math import quaternion as qt
from tests.backend.reset_helpers import (
    LEGS,
    SLIP_AT_S,
    STAND,
    calibrate,
    calibrate_before_the_slip,
    demo_mountings,
    pelvis_yaw_deg,
    segments,
    wait_past_the_slip,
    yaw_after_drift,
    yaw_deg,
)
from tests.backend.server_harness import running_server


def _reset(srv, kind: str) -> dict:
    status, res = srv.post("/api/calibration/reset", {"kind": kind, "actor": 1})
    assert status == 200 and res["state"] == "applied" and res["kind"] == kind, res
    return res


def test_heading_reset_removes_a_yaw_drift(tmp_path):
    with running_server(tmp_path / "sessions", extra=[*STAND, "--demo-yaw-drift", "1.0"]) as srv:
        calibrate(srv)
        y0 = pelvis_yaw_deg(srv)
        y = yaw_after_drift(srv, y0, 8.0)  # the drift grows
        print(f"heading drift: pelvis yaw {y0:.2f} deg after the calibration, {y:.2f} deg before the reset")
        assert abs(y - y0) > 8.0
        age_before = min(n["calibration_age_s"] for n in srv.get("/api/nodes"))
        res = _reset(srv, "heading")
        assert res["facing_deg"] == 0.0 and srv.get("/api/health")["calibration"]["source"].startswith(
            "heading reset"
        )
        y1 = pelvis_yaw_deg(srv)
        print(f"heading reset: pelvis yaw {y1:.2f} deg after it (truth: 0, the calibration's forward)")
        assert abs(y1) < 3.0
        # the nodes' calibration in force is the reset's, made just now
        assert max(n["calibration_age_s"] for n in srv.get("/api/nodes")) < age_before
        # kept over a restart like an accepted calibration, with when it was made
        saved = (srv.sessions / "calibration_current.json").read_text()
        assert '"heading reset' in saved and '"made_at": null' not in saved
        # the drift goes on; a full reset removes it too (and re-levels every mounting)
        y = yaw_after_drift(srv, 0.0, 4.0)
        res = _reset(srv, "full")
        after = segments(srv)
        y2, tilt = yaw_deg(after["pelvis"]), {s: float(np.rad2deg(qt.angle(q))) for s, q in after.items()}
        print(
            f"full reset: pelvis yaw {y:.2f} -> {y2:.2f} deg, largest segment error vs the N-pose {max(tilt.values()):.2f} deg"
        )
        assert abs(y) > 4.0 and abs(y2) < 3.0 and max(tilt.values()) < 5.0


def test_mounting_reset_recovers_a_strap_slip(tmp_path):
    with running_server(
        tmp_path / "sessions", extra=[*STAND, "--demo-strap-slip", f"thigh_l:30@{SLIP_AT_S}"]
    ) as srv:
        wizard = calibrate_before_the_slip(srv)
        wait_past_the_slip(srv)
        before = segments(srv)
        err_before = {s: float(np.rad2deg(qt.angle_between(before[s], before["pelvis"]))) for s in LEGS}
        print(
            "strap slip: leg segments vs the pelvis before the reset (deg):",
            {k: round(v, 1) for k, v in err_before.items()},
        )
        assert err_before["thigh_l"] > 20.0
        res = _reset(srv, "mounting")
        assert res["nodes"]["thigh_l"]["method"] == "axis", res["nodes"]
        after = segments(srv)
        # the demo actor stands in the N-pose again, facing the calibration's forward (0)
        err = {s: float(np.rad2deg(qt.angle_between(after[s], qt.IDENTITY))) for s in LEGS}
        print(
            "mounting reset: leg segments vs the N-pose after it (deg):",
            {k: round(v, 1) for k, v in err.items()},
        )
        print("mounting reset, per node:", res["nodes"])
        assert max(err.values()) < 5.0
        # standing alone cannot tell a slip about the thigh's long axis: the mounting changed by
        # it. The legs that turn in the squat (thighs, shanks) are judged against the demo suit's
        # true mountings (the slipped thigh's turned by the slip), not the wizard's: the wizard's
        # own were 1-5 deg off them on a quiet host and up to 10 on a busy one, and the reset
        # puts that right too (a change from the wizard's is not the reset's error). The feet,
        # which a squat does not turn, are only re-levelled: their mountings stay the wizard's
        new = CalibrationResult.from_dict(res["calibration"])
        truth = demo_mountings()
        truth["thigh_l"] = qt.mul(
            qt.from_heading(np.deg2rad(30.0)), truth["thigh_l"]
        )  # Rz(30) in the segment
        off = {
            s: {
                c: round(
                    float(np.rad2deg(qt.angle_between(cal.for_segment(s).q_segment_sensor, truth[s]))), 2
                )
                for c, cal in (("wizard", wizard), ("reset", new))
            }
            for s in LEGS
        }
        feet = {
            s: round(float(np.rad2deg(qt.angle_between(new.for_segment(s).q_segment_sensor, wizard.for_segment(s).q_segment_sensor))), 2)
            for s in ("foot_l", "foot_r")
        }  # fmt: skip
        print(f"mounting reset: mountings vs the true ones (deg) {off}; the feet changed by {feet}")
        assert all(off[s]["reset"] < 5.0 for s in ("thigh_l", "shank_l", "thigh_r", "shank_r")), off
        assert max(feet.values()) < 5.0, feet
