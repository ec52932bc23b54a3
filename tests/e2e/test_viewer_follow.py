"""The body view's follow camera in a real (headless) Chromium on a phone-sized viewport: the
figure walks 4 m away from where the page's initial camera looks, and the browser's own camera
(as it reports it to viser) follows it, with the figure on screen.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise.
Software WebGL costs about 1.6 cores: the test opens one page, once.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from backend.testing.browser import CHROMIUM, FLAGS
from backend.testing.screenshots import colour_counts
from backend.testing.viewer_helpers import relayed_viewer
from backend.viewer.figure_state import FigureBody
from fusion.skeleton.body_model import build_body
from fusion.skeleton.coupled_joints import coupled_skeleton

pw = pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

UI_ROWS = 160  # viser's overlays sit above this


def test_the_body_view_follows_a_walking_figure_on_a_phone(tmp_path):
    sk = coupled_skeleton(build_body(1.75, hands=True))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(sk.segments), 1))
    q[sk.index("upper_arm_l")] = [0.0, 1.0, 0.0, 0.0]  # the left arm straight up: a raised shoulder
    standing = FigureBody.of(sk).rest_pose(0.0)[1][0]
    with relayed_viewer(sk) as (viewer, srv), pw.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, args=FLAGS, headless=True,
            viewport={"width": 390, "height": 844}, device_scale_factor=1,
        )  # fmt: skip
        try:
            page = ctx.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(srv.url + "/view/body")

            def camera():
                clients = list(viewer.server.get_clients().values())
                try:
                    return clients[0].camera if clients else None
                except AssertionError:
                    return None

            t0 = time.monotonic()
            while time.monotonic() - t0 < 40 and camera() is None:
                page.wait_for_timeout(250)
            assert camera() is not None, "the browser never reported its camera"
            # the camera as the browser reports it (viser's handle holds what the server set at once)
            reported = []
            list(viewer.server.get_clients().values())[0].camera.on_update(
                lambda cam: reported.append((np.array(cam.look_at), np.array(cam.position)))
            )
            page.wait_for_timeout(2000)  # the scene's first render settles
            for x in np.linspace(0.0, 4.0, 81):
                viewer.publish(q, None, standing + [x, 0.0, 0.0], stance=("r",))
                page.wait_for_timeout(25)
            end = time.monotonic() + 15
            while time.monotonic() < end:  # standing at x = 4 m until the follow target is there
                viewer.publish(q, None, standing + [4.0, 0.0, 0.0], stance=("r",))
                page.wait_for_timeout(25)
                pts = viewer.placed(*viewer.drawn()[:2]).ball_pos
                middle = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
                if np.linalg.norm(viewer.follow_target() - middle) < 0.01:
                    break
            # until the browser has the camera the server last set (a busy host lags behind)
            sent = np.array(camera().look_at), np.array(camera().position)
            t_sent = time.monotonic()
            end = t_sent + 15
            while time.monotonic() < end and not (
                reported and all(np.allclose(r, s, atol=1e-3) for r, s in zip(reported[-1], sent))
            ):
                page.wait_for_timeout(100)
            lag_s = time.monotonic() - t_sent
            t0 = time.monotonic()
            while True:  # until the figure is drawn in colour (software WebGL can be slow)
                png = page.screenshot()
                stats = colour_counts(png, UI_ROWS)
                if min(stats["left_blue"], stats["right_orange"]) > 300 or time.monotonic() - t0 > 15:
                    break
                page.wait_for_timeout(1000)
            (tmp_path / "follow_phone.png").write_bytes(png)
            assert reported, "the browser never reported its camera after the server moved it"
            look_at, position = reported[-1]
            print(
                f"\nbrowser camera: look_at {np.round(look_at, 2)}, position {np.round(position, 2)}"
                f" ({lag_s:.1f} s after the server set it, {len(reported)} reports); {stats}"
            )
            assert not errors, errors
            np.testing.assert_allclose(look_at, middle, atol=0.05)  # the browser's camera followed
            assert np.linalg.norm(position - look_at) > 2.5  # backed off to frame the figure
            assert stats["left_blue"] > 300 and stats["right_orange"] > 300, stats  # the figure is on screen
        finally:
            ctx.close()
