"""The dashboard's quick resets undo what they are for, in a real headless Chromium against a real
``imucap serve --demo`` whose virtual suit has a fault (the demo actor calibrated through the API
by the wizard, then kept standing; ``tests/backend/reset_helpers.py``):

- desktop size: the suit's heading drifts (``--demo-yaw-drift 1.0``) until the figure's heading
  is more than 8 deg off; the user presses H, the dashboard counts down and says the heading
  reset is applied, and the figure's heading is back within 3 deg of the calibration's forward;
- phone size (412 px wide): the left thigh's node slips by 30 deg on its strap after the
  calibration; the user taps the big mounting-reset button, the demo actor squats for it, and
  the leg segments are back within 5 deg of the N-pose the actor stands in.

The figure is read from the server's live poses (``WS /api/live``), which the 3D view draws. The
accuracy of the resets through the API alone: ``tests/backend/test_quick_resets.py``. The figures
measured are printed (``-s``). Needs the Debian ``chromium`` package and the Python
``playwright`` package; skipped otherwise.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from fusion.math import quaternion as qt
from tests.backend.reset_helpers import (
    LEGS,
    SLIP_AT_S,
    STAND,
    calibrate,
    calibrate_before_the_slip,
    pelvis_yaw_deg,
    segments,
    wait_past_the_slip,
    yaw_after_drift,
)
from tests.backend.server_harness import running_server

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

DESKTOP = {"viewport": {"width": 1100, "height": 800}}
PHONE = {"viewport": {"width": 412, "height": 915}, "is_mobile": True, "has_touch": True}
APPLIED = "document.querySelector('#reset-status').textContent.includes('{kind} reset of suit 1 applied')"


@pytest.fixture(scope="module")
def browser():
    with chromium_browser() as b:
        yield b


@contextlib.contextmanager
def _dashboard(browser, srv, device: dict):
    """The dashboard on a new page of ``device`` size, once it knows the suit; its page errors in
    ``page.errors``. Closed at the end."""
    ctx = browser.new_context(**device)
    try:
        page = ctx.new_page()
        page.errors = []
        page.on("pageerror", lambda e: page.errors.append(str(e)))
        page.goto(srv.base + "/")
        page.wait_for_function("document.querySelector('#reset-actor option') !== null", timeout=15000)
        yield page
    finally:
        ctx.close()


def _wait_applied(page, kind: str, timeout_ms: float) -> str:
    """The reset status once the countdown has shown and the ``kind`` reset is applied."""
    page.wait_for_selector("#reset-countdown:not([hidden])", timeout=3000)
    page.wait_for_function(APPLIED.format(kind=kind), timeout=timeout_ms)
    return page.inner_text("#reset-status")


def test_heading_reset_from_the_h_key_after_a_yaw_drift(browser, tmp_path):
    with running_server(tmp_path / "sessions", extra=[*STAND, "--demo-yaw-drift", "1.0"]) as srv:
        calibrate(srv)
        with _dashboard(browser, srv, DESKTOP) as page:
            y0 = pelvis_yaw_deg(srv)
            y = yaw_after_drift(srv, y0, 8.0)
            print(f"heading drift: pelvis yaw {y0:.2f} deg after the calibration, {y:.2f} deg before H")
            assert abs(y - y0) > 8.0
            page.keyboard.press("h")
            _wait_applied(page, "heading", 20000)
            y1 = pelvis_yaw_deg(srv, 0.5)
            print(f"heading reset from the dashboard: pelvis yaw {y1:.2f} deg after it (truth: 0)")
            assert abs(y1) < 3.0
            assert not page.errors, page.errors


def test_mounting_reset_from_a_phone_after_a_strap_slip(browser, tmp_path):
    slip = ["--demo-strap-slip", f"thigh_l:30@{SLIP_AT_S}"]
    with running_server(tmp_path / "sessions", extra=[*STAND, *slip]) as srv:
        calibrate_before_the_slip(srv)
        with _dashboard(browser, srv, PHONE) as page:
            wait_past_the_slip(srv)
            before = segments(srv)
            thigh = float(np.rad2deg(qt.angle_between(before["thigh_l"], before["pelvis"])))
            print(f"strap slip: the left thigh {thigh:.1f} deg from the pelvis before the reset")
            assert thigh > 20.0
            page.tap("#reset-mounting")
            status = _wait_applied(page, "mounting", 30000)
            assert "mounting from the squat" in status, status
            after = segments(srv)
            # the demo actor stands in the N-pose again, facing the calibration's forward (0)
            err = {s: round(float(np.rad2deg(qt.angle_between(after[s], qt.IDENTITY))), 2) for s in LEGS}
            print("mounting reset from a phone: leg segments vs the N-pose after it (deg):", err)
            assert max(err.values()) < 5.0
            assert not page.errors, page.errors
