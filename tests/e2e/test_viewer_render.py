"""The body and hand views render a 3D skeleton in a real (headless) Chromium.

Needs the Debian ``chromium`` package and the Python ``playwright`` package (never
``playwright install``: it downloads a browser); skipped with the reason otherwise.
Software WebGL (SwiftShader) costs about 1.6 cores, so the test opens each view once.
Screenshots go to the test's tmp dir; with ``IMUCAP_UPDATE_DOC_IMAGES=1`` also one of each
view to ``docs/img/`` (a plain test run never writes into the repository).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from backend.testing.browser import CHROMIUM, FLAGS
from backend.testing.screenshots import colour_counts
from backend.testing.viewer_helpers import demo_pose, relayed_viewer
from fusion.skeleton.body_model import build_body

DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img"

pw = pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)


#: rows above this are left out of the pixel checks: viser's overlays (the connection panel
#: with a blue button, the orange-barred "software WebGL" notice) sit there
UI_ROWS = 160


@pytest.fixture(scope="module")
def served():
    sk = build_body(1.75, hands=True)
    with relayed_viewer(sk) as (viewer, srv):
        q, joints, root = demo_pose(sk)
        for k in range(30):  # a short stroll so the trail shows
            viewer.publish(q, joints + [0.02 * k, 0.0, 0.0], root + [0.02 * k, 0.0, 0.0])
            viewer.wait_drawn(k + 1, 2.0)
        yield srv, viewer


def test_body_and_hand_views_render_the_skeleton(served, tmp_path):
    srv, viewer = served
    need = {"body": 150, "hand": 3000}  # side-coloured pixels expected at 960 x 640
    results = {}
    with pw.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, args=FLAGS, headless=True,
            viewport={"width": 960, "height": 640},
        )  # fmt: skip
        try:
            page = ctx.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            for view in ("body", "hand"):
                page.goto(srv.url + f"/view/{view}")
                assert "initialCameraPosition=" in page.url
                t0 = time.monotonic()
                stats = {}
                while time.monotonic() - t0 < 40:  # until the scene is drawn
                    page.wait_for_timeout(1000)
                    png = page.screenshot()
                    stats = colour_counts(png, UI_ROWS)
                    if stats["left_blue"] >= need[view] and stats["right_orange"] >= need[view]:
                        break
                (tmp_path / f"viewer_{view}.png").write_bytes(png)
                if os.environ.get("IMUCAP_UPDATE_DOC_IMAGES"):
                    DOCS_IMG.mkdir(parents=True, exist_ok=True)
                    (DOCS_IMG / f"viewer_{view}.png").write_bytes(png)
                results[view] = (stats, time.monotonic() - t0)
            assert not errors, errors
        finally:
            ctx.close()
    for view, (stats, secs) in results.items():
        print(f"\n{view}: {stats} after {secs:.1f} s")
        assert stats["std"] > 10.0, f"{view} view looks blank: {stats}"
        assert stats["left_blue"] >= need[view], f"{view} view: no left (blue) skeleton: {stats}"
        assert stats["right_orange"] >= need[view], f"{view} view: no right (orange) skeleton: {stats}"
