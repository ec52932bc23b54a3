"""The browser pages in a real headless Chromium against a real server with the demo suit.

One ``imucap serve --demo --token ...`` in a subprocess (real uvicorn, the virtual suit over
real UDP) and one browser for the whole module; the tests run in file order and build on each
other (the recording made from the page is played back; the wizard runs last because the demo
actor then performs its scripted steps instead of the captured walk).

Needs the Debian ``chromium`` package and the Python ``playwright`` package (never
``playwright install``); skipped with the reason otherwise. Software WebGL costs ~1.6 cores, so
the 3D scene is opened only briefly. Screenshots go to the test's tmp dir, and with ``IMUCAP_UPDATE_DOC_IMAGES=1`` one per page to
``docs/img/ui_*.png``.
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from backend.testing.screenshots import colour_counts
from tests.backend.server_harness import parse_bvh, running_server
from tests.e2e.doc_images import shot

pw = pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

TOKEN = "e2e-pages-token-0123456789"
#: rows of the 3D view left out of the pixel checks (viser's connection panel and notices)
UI_ROWS = 160


# ---- fixtures -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("pages")


@pytest.fixture(scope="module")
def server(out):
    with running_server(out / "sessions", ready_timeout=120, token=TOKEN, view=True) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser():
    with chromium_browser() as b:
        yield b


@pytest.fixture(scope="module")
def page(browser, server):
    """A page of a context that opened the printed URL (with the token) once."""
    ctx = browser.new_context(viewport={"width": 1100, "height": 800}, accept_downloads=True)
    pg = ctx.new_page()
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.goto(f"{server.base}/?token={TOKEN}")
    assert "token=" not in pg.url, "the token stays in the address bar"
    yield pg
    ctx.close()


def live_poses(server, seconds: float, source: str = "live") -> tuple[list[str], list[dict]]:
    """Pose messages of WS /api/live for ``seconds`` (with the segment names)."""
    from websockets.sync.client import connect

    url = server.base.replace("http", "ws") + f"/api/live?rate=10&source={source}"
    segs, poses = [], []
    with connect(url, additional_headers={"Authorization": f"Bearer {TOKEN}"}, open_timeout=10) as ws:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                m = json.loads(ws.recv(timeout=max(0.05, t_end - time.monotonic())))
            except TimeoutError:
                break
            if m["type"] == "skeleton":
                segs = m["segments"]
            elif m["type"] == "pose":
                poses.append(m)
    return segs, poses


def wait_scene(pg, locator, need: int, timeout: float = 45.0) -> tuple[bytes, dict]:
    t0 = time.monotonic()
    while True:
        pg.wait_for_timeout(1000)
        png = locator.screenshot()
        c = colour_counts(png, UI_ROWS)
        if (c["left_blue"] >= need and c["right_orange"] >= need) or time.monotonic() - t0 > timeout:
            return png, c


# ---- the pages ------------------------------------------------------------------------------------
def test_dashboard_lists_the_suits_nodes(page, server, out):
    n = len(server.get("/api/nodes"))
    assert n >= 15
    page.goto(server.base + "/")
    page.wait_for_function(f"document.querySelectorAll('#nodes .node').length === {n}", timeout=15000)
    segs = page.eval_on_selector_all("#nodes .node", "els => els.map(e => e.dataset.segment)")
    assert {"pelvis", "head", "hand_l", "foot_r"} <= set(segs)
    page.wait_for_function("document.querySelector('#totals .stat') !== null", timeout=10000)
    assert "Calibration in force" in page.inner_text("#calibration-line")
    page.wait_for_timeout(1500)  # a live status message or two
    assert page.inner_text("#conn") == "live"
    shot(page, out, "ui_dashboard")
    assert not page.errors, page.errors


def test_record_from_the_page_and_download_its_bvh(page, server, out):
    page.goto(server.base + "/record.html")
    page.fill("#name", "e2e walk")
    page.click("#start")
    page.wait_for_selector("#stop:not([hidden])", timeout=10000)
    page.wait_for_timeout(2500)
    page.fill("#marker-label", "half way")
    page.click("#marker")
    page.wait_for_selector("#markers li", timeout=5000)
    page.wait_for_timeout(3500)
    shot(page, out, "ui_record")
    page.click("#stop")
    page.wait_for_selector("#done:not([hidden])", timeout=15000)
    with page.expect_download(timeout=60000) as dl:
        page.click("#downloads a[data-format=bvh]")
    path = dl.value.path()
    assert dl.value.suggested_filename.endswith(".bvh")
    bvh = parse_bvh(Path(path).read_text())
    (out / dl.value.suggested_filename).write_bytes(Path(path).read_bytes())
    assert bvh["frames"] > 400 and bvh["motion"].shape[0] == bvh["frames"], "a ~6 s recording at 100 Hz"
    sessions = server.get("/api/sessions")
    rec = next(s for s in sessions if s["name"] == "e2e walk")
    assert rec["markers"][0]["label"] == "half way" and 1.0 < rec["markers"][0]["t_s"] < 6.0
    assert 5.0 < rec["duration_s"] < 9.0
    assert not page.errors, page.errors


def test_sessions_playback_moves_the_figure(page, server, out):
    rec = next(s for s in server.get("/api/sessions") if s["name"] == "e2e walk")
    page.goto(server.base + f"/sessions.html#{rec['id']}")
    row = page.locator(f"tr[data-id='{rec['id']}']")
    row.wait_for(timeout=10000)
    assert row.locator("a[data-format]").count() == 5
    # the player is hidden until playing: set speed and loop as a person would have before
    page.eval_on_selector("#pb-speed", "e => { e.value = '0.5'; }")
    page.eval_on_selector("#pb-loop", "e => { e.checked = true; }")
    row.locator("button[data-action=play]").click()
    page.wait_for_selector("#player:not([hidden])", timeout=10000)
    segs, poses = live_poses(server, 2.0, source="playback")
    assert len(poses) >= 5, "playback poses arrive"
    q = np.array([p["q_world_segment"] for p in poses]).reshape(len(poses), -1, 4)
    ang = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q[0] * q[-1], axis=-1)), 0, 1)))
    assert ang.max() > 5.0, f"the figure does not move in playback: {ang}"
    st = server.get("/api/playback")
    assert st["active"] and st["speed"] == 0.5 and st["loop"], st
    # the figure moves on screen too: two frames of the 3D view differ
    frame = page.locator("#pb-view")
    _, c = wait_scene(page, frame, need=100)
    assert c["left_blue"] >= 100 and c["right_orange"] >= 100, f"no figure in the playback view: {c}"
    # seek with the scrubber, then two frames 1.5 s apart
    page.eval_on_selector("#pb-scrub", "e => { e.value = 0.5; e.dispatchEvent(new Event('change')); }")
    page.wait_for_timeout(800)
    assert server.get("/api/playback")["position_s"] < 2.5, "the scrubber seeks"
    png1 = frame.screenshot()
    page.wait_for_timeout(1500)
    png2 = frame.screenshot()
    (out / "playback_1.png").write_bytes(png1)
    (out / "playback_2.png").write_bytes(png2)
    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png1)).convert("L")).astype(int)[UI_ROWS:]
    b = np.asarray(Image.open(io.BytesIO(png2)).convert("L")).astype(int)[UI_ROWS:]
    assert np.sum(np.abs(a - b) > 40) > 50, f"the 3D view did not change during playback ({out})"
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, out, "ui_sessions")
    page.click("#pb-stop")
    page.wait_for_selector("#player", state="hidden", timeout=5000)
    assert not server.get("/api/playback")["active"]
    page.goto(server.base + f"/angles.html?id={rec['id']}")
    page.wait_for_selector(f"body[data-loaded='{rec['id']}']", timeout=60000)
    assert page.locator("#joints input:checked").count() >= 1
    shot(page, out, "ui_angles")
    assert not page.errors, page.errors


def test_body_and_hand_views_render_a_3d_scene(page, server, out):
    for view, need in (("body", 150), ("hand", 2000)):
        page.goto(server.base + f"/{view}.html")
        frame = page.locator("#view")
        frame.wait_for(timeout=10000)
        png, c = wait_scene(page, frame, need=need)
        shot(page, out, f"ui_{view}", full_page=False)
        assert c["std"] > 10.0, f"{view} view looks blank: {c}"
        assert c["left_blue"] >= need and c["right_orange"] >= need, f"{view} view: no skeleton drawn: {c}"
    page.goto("about:blank")  # stop the software WebGL
    page.goto(server.base + "/traces.html?node=forearm_l")
    page.wait_for_timeout(3000)
    assert "forearm_l" in page.inner_text("#node")
    shot(page, out, "ui_traces")
    assert not page.errors, page.errors


def test_wizard_from_start_to_accept_then_the_figure_stands_straight(page, server, out):
    page.set_viewport_size({"width": 412, "height": 900})  # a phone next to the actor
    page.goto(server.base + "/wizard.html")
    page.wait_for_selector("#intro:not([hidden])", timeout=10000)
    # a refusal of the server is shown as the instruction it is
    status, rec = server.post("/api/sessions", {"kind": "recording", "name": "in the way"})
    assert status == 201
    page.click("#begin")
    page.wait_for_selector("#message.warn", timeout=10000)
    assert "stop it first" in page.inner_text("#message") and page.is_visible("#intro")
    server.post(f"/api/sessions/{rec['id']}/stop")
    page.click("#begin")
    t_end = time.monotonic() + 200
    seen, rotate_shot = [], False
    while time.monotonic() < t_end:
        if page.is_visible("#result") and page.is_enabled("#accept"):
            break
        msg = page.locator("#message")
        if seen and "warn" in (msg.get_attribute("class") or "") and page.is_visible("#message"):
            pytest.fail(f"the wizard refused: {msg.inner_text()}")
        if page.is_visible("#step-ready"):
            seen.append(page.get_attribute("body", "data-phase"))
            page.click("#step-go")
            try:
                page.wait_for_selector("#step-ready", state="hidden", timeout=5000)
            except pw.TimeoutError:
                shot(page, out, "wizard_stuck")
                pytest.fail(f"the wizard's step {seen[-1]} did not start: {page.inner_text('main')}")
        if (
            not rotate_shot
            and page.get_attribute("body", "data-phase") == "rotate"
            and page.locator("#coverage figure").count() >= 10
        ):
            page.wait_for_timeout(8000)
            shot(page, out, "ui_wizard_rotate")
            rotate_shot = True
        page.wait_for_timeout(300)
    else:
        pytest.fail("the wizard did not reach its result")
    assert seen == ["still", "rotate", "npose", "tpose", "walk"], seen
    assert page.locator("#result-rows tr").count() >= 15
    page.wait_for_selector("#result-legs:not([hidden])", timeout=10000)  # the walk measured the legs
    assert "Legs measured by the walk" in page.inner_text("#result-legs")
    shot(page, out, "ui_wizard_result")
    page.click("#accept")
    page.wait_for_selector("#accepted:not([hidden])", timeout=15000)
    page.wait_for_selector("#kept-demo:not([hidden])", timeout=5000)  # a --demo restart does not keep it
    assert page.is_hidden("#kept-normal") and "--demo-stand-s" in page.inner_text("#kept-demo")
    h = server.get("/api/health")
    assert h["calibration"]["source"].startswith("calibration session")
    page.wait_for_timeout(2500)  # the demo actor stands (N-pose) from the result on
    segs, poses = live_poses(server, 1.5)
    assert poses, "no live pose"
    q = np.array(poses[-1]["q_world_segment"]).reshape(-1, 4)
    up = 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # world z of each segment's z (up in the N-pose)
    tilt = dict(zip(segs, np.degrees(np.arccos(np.clip(up, -1, 1)))))
    trunk_legs = ["pelvis", "chest", "head", "thigh_l", "thigh_r", "shank_l", "shank_r"]
    assert all(tilt[s] < 10.0 for s in trunk_legs), {s: round(tilt[s], 1) for s in trunk_legs}
    arms = ["upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r"]
    assert all(tilt[s] < 20.0 for s in arms), {s: round(tilt[s], 1) for s in arms}
    joints = np.array(poses[-1]["p_world_joint"]).reshape(-1, 3)
    assert joints[segs.index("head"), 2] - joints[segs.index("pelvis"), 2] > 0.4, "head above the pelvis"
    assert not page.errors, page.errors


def test_quick_resets_from_the_dashboard_keys_and_buttons(page, server, out):
    """After the wizard: H on the dashboard counts down 3 s and applies a heading reset; on a
    phone, the mounting reset's big button does the same (the demo actor squats for it)."""
    page.set_viewport_size({"width": 1100, "height": 800})
    page.goto(server.base + "/")
    page.wait_for_function("document.querySelector('#reset-actor option') !== null", timeout=15000)
    page.keyboard.press("h")
    page.wait_for_selector("#reset-countdown:not([hidden])", timeout=3000)
    assert page.inner_text("#reset-countdown") in ("3", "2")
    assert page.is_disabled("#reset-full")  # one reset at a time
    page.wait_for_function(
        "document.querySelector('#reset-status').textContent.includes('applied')", timeout=30000
    )
    assert "heading reset of suit 1 applied" in page.inner_text("#reset-status")
    assert server.get("/api/health")["calibration"]["source"].startswith("heading reset")
    page.set_viewport_size({"width": 412, "height": 900})
    box = page.locator("#reset-mounting").bounding_box()
    assert box["height"] >= 60, box  # big enough to hit from a few steps away
    page.click("#reset-mounting")
    page.wait_for_selector("#reset-countdown:not([hidden])", timeout=3000)
    shot(page, out, "ui_dashboard_resets", locator=page.locator("#resets"))
    page.wait_for_function(
        "document.querySelector('#reset-status').textContent.includes('applied')"
        " && document.querySelector('#reset-status').textContent.includes('mounting')",
        timeout=40000,
    )
    assert "mounting from the squat" in page.inner_text("#reset-status")
    assert server.get("/api/health")["calibration"]["source"].startswith("mounting reset")
    assert not page.errors, page.errors


def test_quick_wizard_skips_the_magnetometer_step(page, server, out):
    """The quick calibration: still, N-pose, a few steps; the magnetometer calibration in force is
    kept (no figure of eight)."""
    page.set_viewport_size({"width": 412, "height": 900})
    page.goto(server.base + "/wizard.html")
    page.wait_for_selector("#intro:not([hidden])", timeout=10000)
    page.click("#begin-quick")
    seen, t_end = [], time.monotonic() + 120
    while time.monotonic() < t_end and not (page.is_visible("#result") and page.is_enabled("#accept")):
        if page.is_visible("#step-ready"):
            seen.append(page.get_attribute("body", "data-phase"))
            page.click("#step-go")
            page.wait_for_selector("#step-ready", state="hidden", timeout=5000)
        page.wait_for_timeout(300)
    assert seen == ["still", "npose", "walk"], seen
    assert page.is_visible("#result"), page.inner_text("main")
    assert server.get("/api/calibration")["result_quality"]["magnetometer"] == {"kept": True}
    page.click("#accept")
    page.wait_for_selector("#accepted:not([hidden])", timeout=15000)
    assert not page.errors, page.errors


def test_token_flow_on_a_second_browser_context(browser, server, out):
    ctx = browser.new_context(viewport={"width": 412, "height": 800})
    try:
        pg = ctx.new_page()
        r = pg.goto(server.base + "/sessions.html")
        assert r.status == 401
        assert "needs its access token" in pg.inner_text("h1")
        shot(pg, out, "ui_token_needed")
        r = pg.goto(server.base + f"/?token={TOKEN}")
        assert r.status == 200 and "token=" not in pg.url
        pg.wait_for_function("document.querySelectorAll('#nodes .node').length >= 15", timeout=15000)
        pg.goto(server.base + "/record.html")  # the cookie carries on: pages, API and WebSocket
        pg.wait_for_function("document.querySelectorAll('#nodes .node').length >= 15", timeout=15000)
        # the API answers first ("online"), "live" once the WebSocket opened with the cookie; a
        # refused or failing one ends in "no access" or "reconnecting", which the assert reports
        pg.wait_for_function(
            "['live', 'no access', 'reconnecting'].includes(document.getElementById('conn').textContent)",
            timeout=10000,
        )
        assert pg.inner_text("#conn") == "live"
        ctx.clear_cookies()  # e.g. the server restarted with another token: the page says what to do
        pg.goto(server.base + f"/?token={TOKEN}")
        pg.wait_for_function("document.querySelectorAll('#nodes .node').length >= 15", timeout=15000)
        ctx.clear_cookies()
        pg.wait_for_selector("#token-banner:not([hidden])", timeout=10000)
        assert "access token" in pg.inner_text("#token-banner")
    finally:
        ctx.close()
